//! Finding the Intel RealSense D435 colour node by walking sysfs.
//!
//! No V4L2 ioctl is made here (the actual capture is not implemented). Layout used
//! (Linux uvcvideo): `<root>/class/video4linux/videoN` links to the node's directory
//! under the USB *interface* that owns it; that directory has `name` and `index`
//! (0 = the interface's first capture node, metadata nodes come after it) and a `device`
//! link to the interface (`bInterfaceNumber`), whose parent is the USB device
//! (`idVendor`, `idProduct`, `serial`). On a D435 (8086:0B07) the depth function is
//! interface 0 and the RGB module's video-control interface is 3 (librealsense's "mi").

use std::fs;
use std::path::{Path, PathBuf};

use super::camera::CameraError;

pub const INTEL_VENDOR: u16 = 0x8086;
pub const D435_PRODUCT: u16 = 0x0B07;
/// USB interface number of the D435's RGB module.
pub const D435_COLOR_INTERFACE: u8 = 3;

/// One `/dev/videoN` node as sysfs describes it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VideoNode {
    /// `videoN`; the device file is `/dev/videoN`.
    pub node: String,
    /// V4L2 device name (`name`).
    pub name: String,
    /// `index`: 0 for the interface's first (capture) node; metadata nodes have higher indices.
    pub index: u32,
    pub interface_number: Option<u8>,
    pub vendor: Option<u16>,
    pub product: Option<u16>,
    pub serial: Option<String>,
}

impl VideoNode {
    /// Path of the device file.
    pub fn dev_path(&self) -> PathBuf {
        Path::new("/dev").join(&self.node)
    }
}

fn read_trim(p: &Path) -> Option<String> {
    fs::read_to_string(p).ok().map(|s| s.trim().to_string())
}

fn read_hex_u16(p: &Path) -> Option<u16> {
    u16::from_str_radix(&read_trim(p)?, 16).ok()
}

/// Every video4linux node under `sysfs_root` (normally `/sys`), sorted by node name.
pub fn list_video_nodes(sysfs_root: &Path) -> Result<Vec<VideoNode>, CameraError> {
    let class = sysfs_root.join("class/video4linux");
    let rd = fs::read_dir(&class).map_err(|e| CameraError::Disconnected {
        what: format!(
            "cannot list {}: {e} (is this Linux with V4L2?)",
            class.display()
        ),
    })?;
    let mut nodes = Vec::new();
    for entry in rd.flatten() {
        let node = entry.file_name().to_string_lossy().into_owned();
        if !node.starts_with("video") {
            continue;
        }
        // Resolve to the node's real directory, then to the owning interface.
        let dir = fs::canonicalize(entry.path()).unwrap_or_else(|_| entry.path());
        let name = read_trim(&dir.join("name")).unwrap_or_default();
        let index = read_trim(&dir.join("index"))
            .and_then(|s| s.parse().ok())
            .unwrap_or(0);
        let intf = fs::canonicalize(dir.join("device")).ok();
        let interface_number = intf
            .as_ref()
            .and_then(|i| read_trim(&i.join("bInterfaceNumber")))
            .and_then(|s| u8::from_str_radix(&s, 16).ok());
        let usb = intf
            .as_ref()
            .and_then(|i| i.parent().map(Path::to_path_buf));
        let vendor = usb.as_ref().and_then(|u| read_hex_u16(&u.join("idVendor")));
        let product = usb
            .as_ref()
            .and_then(|u| read_hex_u16(&u.join("idProduct")));
        let serial = usb.as_ref().and_then(|u| read_trim(&u.join("serial")));
        nodes.push(VideoNode {
            node,
            name,
            index,
            interface_number,
            vendor,
            product,
            serial,
        });
    }
    nodes.sort_by_key(|a| natural_key(&a.node));
    Ok(nodes)
}

fn natural_key(s: &str) -> (String, u64) {
    let digits: String = s
        .chars()
        .rev()
        .take_while(|c| c.is_ascii_digit())
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect();
    (
        s[..s.len() - digits.len()].to_string(),
        digits.parse().unwrap_or(0),
    )
}

/// The colour capture node of a D435 (USB 8086:0B07, RGB interface, not a metadata or
/// depth node). With `serial`, only that camera matches.
pub fn find_d435_color(sysfs_root: &Path, serial: Option<&str>) -> Result<VideoNode, CameraError> {
    let nodes = list_video_nodes(sysfs_root)?;
    let d435: Vec<&VideoNode> = nodes
        .iter()
        .filter(|n| n.vendor == Some(INTEL_VENDOR) && n.product == Some(D435_PRODUCT))
        .filter(|n| serial.is_none() || n.serial.as_deref() == serial)
        .collect();
    if d435.is_empty() {
        let seen: Vec<String> = nodes
            .iter()
            .map(|n| {
                format!(
                    "{} {:04x}:{:04x} {:?}",
                    n.node,
                    n.vendor.unwrap_or(0),
                    n.product.unwrap_or(0),
                    n.name
                )
            })
            .collect();
        return Err(CameraError::Disconnected {
            what: format!(
                "no RealSense D435 (USB 8086:0b07{}) among video nodes [{}]; plug it into a USB 3 port",
                serial.map(|s| format!(", serial {s}")).unwrap_or_default(),
                seen.join("; ")
            ),
        });
    }
    d435.iter()
        .find(|n| n.interface_number == Some(D435_COLOR_INTERFACE) && n.index == 0)
        .map(|n| (*n).clone())
        .ok_or_else(|| CameraError::Disconnected {
            what: format!(
                "D435 found but none of its nodes [{}] is the RGB capture node (interface {D435_COLOR_INTERFACE}, index 0); check the uvcvideo driver / kernel",
                d435.iter().map(|n| format!("{} intf {:?} index {}", n.node, n.interface_number, n.index)).collect::<Vec<_>>().join("; ")
            ),
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::symlink;

    struct Tree(PathBuf);
    impl Drop for Tree {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.0);
        }
    }

    fn write(p: &Path, s: &str) {
        fs::create_dir_all(p.parent().unwrap()).unwrap();
        fs::write(p, s).unwrap();
    }

    /// A sysfs-like tree: a D435 on 2-1 (depth intf 0: video0 capture, video1 metadata,
    /// video2 capture (IR), video3 metadata; RGB intf 3: video4 capture, video5 metadata)
    /// and a Logitech webcam on 1-4 (video6, video7).
    fn fixture(tag: &str, with_d435: bool) -> Tree {
        let root = std::env::temp_dir().join(format!("armcal-sysfs-{tag}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&root);
        let usb = root.join("devices/pci0000:00/0000:00:14.0/usb2");
        let add =
            |dev: &str, vid: &str, pid: &str, serial: &str, intf: &str, nodes: &[(u32, u32)]| {
                let d = usb.join(dev);
                write(&d.join("idVendor"), &format!("{vid}\n"));
                write(&d.join("idProduct"), &format!("{pid}\n"));
                write(&d.join("serial"), &format!("{serial}\n"));
                let i = d.join(format!("{dev}:1.{intf}"));
                write(&i.join("bInterfaceNumber"), &format!("0{intf}\n"));
                for (n, index) in nodes {
                    let v = i.join(format!("video4linux/video{n}"));
                    write(&v.join("name"), "Intel(R) RealSense(TM) Depth Ca\n");
                    write(&v.join("index"), &format!("{index}\n"));
                    symlink("../..", v.join("device")).unwrap();
                    fs::create_dir_all(root.join("class/video4linux")).unwrap();
                    symlink(&v, root.join(format!("class/video4linux/video{n}"))).unwrap();
                }
            };
        if with_d435 {
            add(
                "2-1",
                "8086",
                "0b07",
                "012345678901",
                "0",
                &[(0, 0), (1, 1), (2, 2), (3, 3)],
            );
            add(
                "2-1",
                "8086",
                "0b07",
                "012345678901",
                "3",
                &[(4, 0), (5, 1)],
            );
        }
        add("1-4", "046d", "0825", "ABC", "0", &[(6, 0), (7, 1)]);
        Tree(root)
    }

    #[test]
    fn finds_the_rgb_capture_node() {
        let t = fixture("ok", true);
        let nodes = list_video_nodes(&t.0).unwrap();
        assert_eq!(nodes.len(), 8);
        assert_eq!(nodes[0].node, "video0");
        assert_eq!(nodes[4].interface_number, Some(3));
        let n = find_d435_color(&t.0, None).unwrap();
        assert_eq!(n.node, "video4");
        assert_eq!(n.dev_path(), PathBuf::from("/dev/video4"));
        assert_eq!(n.serial.as_deref(), Some("012345678901"));
        assert_eq!(
            find_d435_color(&t.0, Some("012345678901")).unwrap().node,
            "video4"
        );
        assert!(find_d435_color(&t.0, Some("999")).is_err());
    }

    #[test]
    fn reports_what_it_saw_when_absent() {
        let t = fixture("absent", false);
        let e = find_d435_color(&t.0, None).unwrap_err().to_string();
        assert!(
            e.contains("no RealSense D435") && e.contains("video6 046d:0825"),
            "{e}"
        );
        assert!(list_video_nodes(&t.0.join("nope")).is_err());
    }
}
