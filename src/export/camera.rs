//! The camera formats: ROS `camera_info` YAML and OpenCV FileStorage YAML, both with
//! OpenCV's pinhole + 5-coefficient (`plumb_bob`) model, and a reader for each.
//!
//! ROS layout (as `camera_calibration_parsers` writes and reads it, `parse_yml.cpp`):
//! `image_width`, `image_height`, `camera_name`, `camera_matrix` (3x3), `distortion_model:
//! plumb_bob`, `distortion_coefficients` (1x5: k1 k2 p1 p2 k3), `rectification_matrix`
//! (3x3 identity for a monocular camera) and `projection_matrix` (3x4). Matrices are
//! `{rows, cols, data: [row-major]}`. `P` is `[K | 0]`: the rectified image of a
//! monocular camera with the same camera matrix (ROS's `camera_calibration` instead
//! stores `getOptimalNewCameraMatrix(alpha = 0)`; both are valid, `K` keeps every pixel
//! of the distorted image's centre region at its scale).
//!
//! OpenCV layout (what `cv::FileStorage` writes for `fs << "camera_matrix" << K`):
//! `%YAML:1.0`, `---`, then `name: !!opencv-matrix` maps with `rows`, `cols`, `dt: d`
//! (CV_64F) and row-major `data`. Keys follow OpenCV's `calibration.cpp` sample
//! (`image_width`, `image_height`, `camera_matrix`, `distortion_coefficients` as 5x1),
//! plus `T_ee_cam` (4x4, metres: flange to camera optical frame) and the robot name.

use super::{ExportError, fmt_list, parse_list};
use crate::calib::Calibration;
use crate::camera_model::Intrinsics;
use crate::geometry::pose_from_rows;
use crate::target::ImageSize;
use std::collections::BTreeMap;
use std::fmt::Write;

/// What the camera formats carry, as read back.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFile {
    /// Image size, pixels.
    pub image: ImageSize,
    /// `camera_name` (ROS) or `robot` (OpenCV).
    pub name: String,
    /// Camera matrix and distortion.
    pub intrinsics: Intrinsics,
    /// ROS `projection_matrix`, row-major 3x4 (ROS only).
    pub projection: Option<[f64; 12]>,
    /// ROS `rectification_matrix`, row-major 3x3 (ROS only).
    pub rectification: Option<[f64; 9]>,
    /// `T_ee_cam`, row-major 4x4, metres (OpenCV only).
    pub t_ee_cam: Option<[[f64; 4]; 4]>,
}

fn k_matrix(i: &Intrinsics) -> [f64; 9] {
    [i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0]
}

fn distortion(i: &Intrinsics) -> [f64; 5] {
    [i.k1, i.k2, i.p1, i.p2, i.k3]
}

fn checked_intrinsics(cal: &Calibration, image: ImageSize) -> Result<Intrinsics, ExportError> {
    cal.intrinsics.validate()?;
    if image.width == 0 || image.height == 0 {
        return Err(ExportError::Unsupported {
            robot: cal.robot.clone(),
            format: "camera info",
            reason: format!("image size {}x{} is empty", image.width, image.height),
        });
    }
    Ok(cal.intrinsics)
}

/// ROS `camera_info` YAML (`camera_calibration_parsers` layout) for `cal`'s intrinsics
/// at resolution `image` (pixels). The camera is named `<robot>_camera`.
pub fn ros_camera_info(cal: &Calibration, image: ImageSize) -> Result<String, ExportError> {
    let i = checked_intrinsics(cal, image)?;
    let name = format!("{}_camera", super::safe_name(&cal.robot));
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# ROS camera_info of robot '{}' (armcal {}, method {}): pinhole + plumb_bob (OpenCV k1 k2 p1 p2 k3)",
        cal.robot, cal.armcal_version, cal.method
    );
    let _ = writeln!(s, "image_width: {}", image.width);
    let _ = writeln!(s, "image_height: {}", image.height);
    let _ = writeln!(s, "camera_name: {name}");
    let mat = |s: &mut String, key: &str, rows: usize, cols: usize, data: &[f64]| {
        let _ = writeln!(
            s,
            "{key}:\n  rows: {rows}\n  cols: {cols}\n  data: [{}]",
            fmt_list(data)
        );
    };
    mat(&mut s, "camera_matrix", 3, 3, &k_matrix(&i));
    let _ = writeln!(s, "distortion_model: plumb_bob");
    mat(&mut s, "distortion_coefficients", 1, 5, &distortion(&i));
    mat(
        &mut s,
        "rectification_matrix",
        3,
        3,
        &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
    );
    mat(
        &mut s,
        "projection_matrix",
        3,
        4,
        &[
            i.fx, 0.0, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    );
    Ok(s)
}

/// OpenCV FileStorage YAML with the camera matrix, distortion (5x1), image size and
/// `T_ee_cam` (4x4, metres).
pub fn opencv_yaml(cal: &Calibration, image: ImageSize) -> Result<String, ExportError> {
    let i = checked_intrinsics(cal, image)?;
    pose_from_rows(&cal.hand_eye)?;
    let mut s = String::from("%YAML:1.0\n---\n");
    let _ = writeln!(s, "image_width: {}", image.width);
    let _ = writeln!(s, "image_height: {}", image.height);
    let _ = writeln!(s, "robot: \"{}\"", cal.robot.replace(['"', '\\'], "_"));
    let _ = writeln!(s, "method: \"{}\"", cal.method.replace(['"', '\\'], "_"));
    let mat = |s: &mut String, key: &str, rows: usize, cols: usize, data: &[f64]| {
        let _ = writeln!(
            s,
            "{key}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [ {} ]",
            fmt_list(data)
        );
    };
    mat(&mut s, "camera_matrix", 3, 3, &k_matrix(&i));
    mat(&mut s, "distortion_coefficients", 5, 1, &distortion(&i));
    // Written as stored (bit-exact), not re-orthonormalised; it was checked rigid.
    let stored: Vec<f64> = cal.hand_eye.iter().flatten().copied().collect();
    mat(&mut s, "T_ee_cam", 4, 4, &stored);
    Ok(s)
}

/// A flat `key` / `parent.key` → (value, line) map of the simple YAML both formats use:
/// top-level keys, one level of indented keys, flow lists that may span lines,
/// `#` comments, `%` directives and `---`.
fn simple_yaml(
    text: &str,
    format: &'static str,
) -> Result<BTreeMap<String, (String, usize)>, ExportError> {
    let mut out = BTreeMap::new();
    let mut parent: Option<String> = None;
    let mut pending: Option<(String, String, usize)> = None;
    for (n, raw) in text.lines().enumerate() {
        let line_no = n + 1;
        let line = match raw.find('#') {
            Some(p) if !raw[..p].contains('"') => &raw[..p],
            _ => raw,
        };
        if let Some((key, mut value, at)) = pending.take() {
            value.push(' ');
            value.push_str(line.trim());
            if line.contains(']') {
                out.insert(key, (value, at));
            } else {
                pending = Some((key, value, at));
            }
            continue;
        }
        if line.trim().is_empty() || line.starts_with('%') || line.trim() == "---" {
            continue;
        }
        let indented = line.starts_with(' ') || line.starts_with('\t');
        let Some((k, v)) = line.split_once(':') else {
            return Err(ExportError::Parse {
                format,
                line: line_no,
                reason: format!("expected 'key: value', got '{}'", line.trim()),
            });
        };
        let k = k.trim().to_string();
        let v = v.trim().to_string();
        let key = if indented {
            match &parent {
                Some(p) => format!("{p}.{k}"),
                None => {
                    return Err(ExportError::Parse {
                        format,
                        line: line_no,
                        reason: format!("indented key '{k}' without a parent"),
                    });
                }
            }
        } else {
            parent = Some(k.clone());
            k
        };
        if v.starts_with('[') && !v.contains(']') {
            pending = Some((key, v, line_no));
        } else {
            out.insert(key, (v, line_no));
        }
    }
    if let Some((key, _, at)) = pending {
        return Err(ExportError::Parse {
            format,
            line: at,
            reason: format!("list '{key}' is not closed with ']'"),
        });
    }
    Ok(out)
}

struct Fields {
    map: BTreeMap<String, (String, usize)>,
    format: &'static str,
}

impl Fields {
    fn get(&self, key: &str) -> Result<(&str, usize), ExportError> {
        self.map
            .get(key)
            .map(|(v, l)| (v.as_str(), *l))
            .ok_or_else(|| ExportError::Parse {
                format: self.format,
                line: 0,
                reason: format!("missing '{key}'"),
            })
    }

    fn uint(&self, key: &str) -> Result<u32, ExportError> {
        let (v, line) = self.get(key)?;
        v.parse().map_err(|_| ExportError::Parse {
            format: self.format,
            line,
            reason: format!("{key} '{v}' is not a non-negative integer"),
        })
    }

    fn string(&self, key: &str) -> Result<String, ExportError> {
        Ok(self.get(key)?.0.trim_matches('"').to_string())
    }

    /// A `{rows, cols, data}` matrix of the given shape, row-major.
    fn matrix(&self, key: &str, rows: u32, cols: u32) -> Result<Vec<f64>, ExportError> {
        let (r, c) = (
            self.uint(&format!("{key}.rows"))?,
            self.uint(&format!("{key}.cols"))?,
        );
        let (data, line) = self.get(&format!("{key}.data"))?;
        if (r, c) != (rows, cols) {
            return Err(ExportError::Parse {
                format: self.format,
                line,
                reason: format!("{key} is {r}x{c}, expected {rows}x{cols}"),
            });
        }
        let v = parse_list(data, self.format, line)?;
        if v.len() != (rows * cols) as usize {
            return Err(ExportError::Parse {
                format: self.format,
                line,
                reason: format!("{key} has {} values, expected {}", v.len(), rows * cols),
            });
        }
        Ok(v)
    }
}

fn intrinsics_from(
    f: &Fields,
    k: &[f64],
    d: &[f64],
    line: usize,
) -> Result<Intrinsics, ExportError> {
    if k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
        return Err(ExportError::Parse {
            format: f.format,
            line,
            reason: "camera_matrix has skew or is not [fx 0 cx; 0 fy cy; 0 0 1]".into(),
        });
    }
    let i = Intrinsics {
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        k1: d[0],
        k2: d[1],
        p1: d[2],
        p2: d[3],
        k3: d[4],
    };
    i.validate()?;
    Ok(i)
}

/// Reads a ROS `camera_info` YAML (the layout of [`ros_camera_info`]; `plumb_bob` with
/// 5 coefficients only).
pub fn parse_ros_camera_info(text: &str) -> Result<CameraFile, ExportError> {
    const F: &str = "ROS camera_info";
    let f = Fields {
        map: simple_yaml(text, F)?,
        format: F,
    };
    let model = f.string("distortion_model")?;
    if model != "plumb_bob" {
        return Err(ExportError::Parse {
            format: F,
            line: f.get("distortion_model")?.1,
            reason: format!("distortion_model '{model}', only plumb_bob is read"),
        });
    }
    let k = f.matrix("camera_matrix", 3, 3)?;
    let d = f.matrix("distortion_coefficients", 1, 5)?;
    let line = f.get("camera_matrix.data")?.1;
    let mut projection = [0.0; 12];
    projection.copy_from_slice(&f.matrix("projection_matrix", 3, 4)?);
    let mut rectification = [0.0; 9];
    rectification.copy_from_slice(&f.matrix("rectification_matrix", 3, 3)?);
    Ok(CameraFile {
        image: ImageSize {
            width: f.uint("image_width")?,
            height: f.uint("image_height")?,
        },
        name: f.string("camera_name")?,
        intrinsics: intrinsics_from(&f, &k, &d, line)?,
        projection: Some(projection),
        rectification: Some(rectification),
        t_ee_cam: None,
    })
}

/// Reads an OpenCV FileStorage YAML (the layout of [`opencv_yaml`]; `dt: d` only).
pub fn parse_opencv_yaml(text: &str) -> Result<CameraFile, ExportError> {
    const F: &str = "OpenCV YAML";
    if !text.starts_with("%YAML:1.0") && !text.starts_with("%YAML 1.0") {
        return Err(ExportError::Parse {
            format: F,
            line: 1,
            reason: "missing the '%YAML:1.0' header OpenCV writes".into(),
        });
    }
    let map = simple_yaml(text, F)?;
    let f = Fields { map, format: F };
    for key in ["camera_matrix", "distortion_coefficients", "T_ee_cam"] {
        let (tag, line) = f.get(key)?;
        if tag != "!!opencv-matrix" || f.get(&format!("{key}.dt"))?.0 != "d" {
            return Err(ExportError::Parse {
                format: F,
                line,
                reason: format!("{key} is not a !!opencv-matrix of doubles (dt: d)"),
            });
        }
    }
    let k = f.matrix("camera_matrix", 3, 3)?;
    let d = f.matrix("distortion_coefficients", 5, 1)?;
    let line = f.get("camera_matrix.data")?.1;
    let t = f.matrix("T_ee_cam", 4, 4)?;
    let mut t_ee_cam = [[0.0; 4]; 4];
    for (i, v) in t.iter().enumerate() {
        t_ee_cam[i / 4][i % 4] = *v;
    }
    pose_from_rows(&t_ee_cam)?;
    Ok(CameraFile {
        image: ImageSize {
            width: f.uint("image_width")?,
            height: f.uint("image_height")?,
        },
        name: f.string("robot")?,
        intrinsics: intrinsics_from(&f, &k, &d, line)?,
        projection: None,
        rectification: None,
        t_ee_cam: Some(t_ee_cam),
    })
}

/// Intrinsics from a file a user has, with its image size where the file gives one:
/// an armcal `calibration.json`, a ROS `camera_info` YAML (`plumb_bob`), or an OpenCV
/// FileStorage YAML with `camera_matrix` and 5 `distortion_coefficients` (as OpenCV's
/// calibration sample and armcal's `opencv` export write it; other keys are ignored).
pub fn parse_intrinsics(text: &str) -> Result<(Intrinsics, Option<ImageSize>), ExportError> {
    let trimmed = text.trim_start();
    if trimmed.starts_with('{') {
        let cal = super::parse_json(text)?;
        cal.intrinsics.validate()?;
        return Ok((cal.intrinsics, None));
    }
    if trimmed.starts_with("%YAML:1.0") || trimmed.starts_with("%YAML 1.0") {
        const F: &str = "OpenCV YAML";
        let f = Fields {
            map: simple_yaml(trimmed, F)?,
            format: F,
        };
        let k = f.matrix("camera_matrix", 3, 3)?;
        let d = f
            .matrix("distortion_coefficients", 5, 1)
            .or_else(|_| f.matrix("distortion_coefficients", 1, 5))?;
        let line = f.get("camera_matrix.data")?.1;
        let image = match (f.uint("image_width"), f.uint("image_height")) {
            (Ok(width), Ok(height)) => Some(ImageSize { width, height }),
            _ => None,
        };
        return Ok((intrinsics_from(&f, &k, &d, line)?, image));
    }
    let cam = parse_ros_camera_info(text)?;
    Ok((cam.intrinsics, Some(cam.image)))
}

/// Largest pixel difference between projecting `points` (camera frame, metres, in
/// front of the camera) with `a` and with `b`.
pub fn max_projection_difference_px(
    a: &Intrinsics,
    b: &Intrinsics,
    points: &[nalgebra::Vector3<f64>],
) -> Result<f64, ExportError> {
    let mut worst: f64 = 0.0;
    for p in points {
        let d = (a.project(p)? - b.project(p)?).norm();
        worst = worst.max(d);
    }
    Ok(worst)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::testing::perturbed;
    use nalgebra::Vector3;
    use rand::{Rng, SeedableRng};

    const IMAGE: ImageSize = ImageSize {
        width: 1920,
        height: 1080,
    };

    fn random_points(n: usize, seed: u64) -> Vec<Vector3<f64>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let z = rng.random_range(0.2..3.0);
                Vector3::new(
                    rng.random_range(-0.7..0.7) * z,
                    rng.random_range(-0.4..0.4) * z,
                    z,
                )
            })
            .collect()
    }

    #[test]
    fn ros_camera_info_reads_back_and_projects_identically() {
        let (_, cal) = perturbed("panda", 3, 1e-3);
        let text = ros_camera_info(&cal, IMAGE).unwrap();
        assert!(text.contains("distortion_model: plumb_bob\n"), "{text}");
        let back = parse_ros_camera_info(&text).unwrap();
        assert_eq!(back.image, IMAGE);
        assert_eq!(back.name, "panda_camera");
        assert_eq!(back.intrinsics, cal.intrinsics, "bit-exact");
        let i = cal.intrinsics;
        assert_eq!(
            back.projection,
            Some([
                i.fx, 0.0, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0
            ])
        );
        assert_eq!(
            back.rectification,
            Some([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
        );
        let err =
            max_projection_difference_px(&cal.intrinsics, &back.intrinsics, &random_points(500, 4))
                .unwrap();
        assert!(err <= 1e-9, "{err} px");
    }

    #[test]
    fn opencv_yaml_reads_back_and_projects_identically() {
        let (_, cal) = perturbed("ur5e", 5, 1e-3);
        let text = opencv_yaml(&cal, IMAGE).unwrap();
        assert!(text.starts_with("%YAML:1.0\n---\n"), "{text}");
        assert!(
            text.contains("camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n")
        );
        let back = parse_opencv_yaml(&text).unwrap();
        assert_eq!(back.image, IMAGE);
        assert_eq!(back.name, "ur5e");
        assert_eq!(back.intrinsics, cal.intrinsics);
        assert_eq!(back.t_ee_cam, Some(cal.hand_eye));
        let err =
            max_projection_difference_px(&cal.intrinsics, &back.intrinsics, &random_points(500, 6))
                .unwrap();
        assert!(err <= 1e-9, "{err} px");
    }

    #[test]
    fn readers_accept_opencv_style_multiline_lists_and_reject_bad_files() {
        let text = "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\nrobot: \"x\"\n\
            camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 5.0e+2, 0., 3.2e+2, 0.,\n       5.0e+2, 2.4e+2, 0., 0., 1. ]\n\
            distortion_coefficients: !!opencv-matrix\n   rows: 5\n   cols: 1\n   dt: d\n   data: [ 1.0e-1, 0., 0., 0., 0. ]\n\
            T_ee_cam: !!opencv-matrix\n   rows: 4\n   cols: 4\n   dt: d\n   data: [ 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1. ]\n";
        let back = parse_opencv_yaml(text).unwrap();
        assert_eq!(back.intrinsics.cx, 320.0);
        assert_eq!(back.intrinsics.k1, 0.1);
        let bad = text.replace("rows: 5", "rows: 4");
        let e = parse_opencv_yaml(&bad).unwrap_err().to_string();
        assert!(e.contains("distortion_coefficients is 4x1"), "{e}");
        let e = parse_ros_camera_info("image_width: 3\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing"), "{e}");
        let (_, cal) = perturbed("panda", 3, 1e-3);
        let ros = ros_camera_info(&cal, IMAGE)
            .unwrap()
            .replace("plumb_bob", "equidistant");
        assert!(parse_ros_camera_info(&ros).is_err());
    }

    #[test]
    fn intrinsics_files_of_every_kind_read_back() {
        let (_, cal) = perturbed("panda", 3, 0.01);
        let image = ImageSize {
            width: 1920,
            height: 1080,
        };
        let from_ros = parse_intrinsics(&ros_camera_info(&cal, image).unwrap()).unwrap();
        let from_cv = parse_intrinsics(&opencv_yaml(&cal, image).unwrap()).unwrap();
        let from_json = parse_intrinsics(&serde_json::to_string(&cal).unwrap()).unwrap();
        for (got, size) in [from_ros, from_cv, from_json] {
            let (a, b) = (got.to_array(), cal.intrinsics.to_array());
            for i in 0..9 {
                assert!(
                    (a[i] - b[i]).abs() <= 1e-9 * (1.0 + b[i].abs()),
                    "{i}: {a:?} vs {b:?}"
                );
            }
            assert!(size.is_none() || size == Some(image));
        }
        // OpenCV's own sample writes the coefficients as a 1x5 row and no T_ee_cam.
        let sample = "%YAML:1.0\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 536.07, 0., 342.37, 0., 536.02, 235.54, 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ -0.265, -0.0467, 0.00183, -0.000315, 0.252 ]\n";
        let (k, size) = parse_intrinsics(sample).unwrap();
        assert_eq!(
            size,
            Some(ImageSize {
                width: 640,
                height: 480
            })
        );
        assert!((k.fx - 536.07).abs() < 1e-12 && (k.k3 - 0.252).abs() < 1e-12);
        assert!(parse_intrinsics("camera_name: x\n").is_err());
    }
}
