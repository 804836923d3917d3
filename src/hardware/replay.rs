//! File-replay camera: a directory of images played back in capture order.
//!
//! Colour frames are every `*.png`, `*.jpg`, `*.jpeg` file (case-insensitive) in the
//! directory, in byte-wise file-name order (name them `0001.png`, `0002.png`, … so that
//! this is capture order). A file `<stem>.depth.png` (16-bit grey, millimetres) next to
//! `<stem>.png` is attached as that frame's depth image and is not a colour frame itself.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::SystemTime;

use super::camera::{Camera, CameraError, CameraInfo, DepthImage, Frame, PixelFormat};

/// What to do when the last file has been played.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndBehaviour {
    /// Start again at the first file.
    Loop,
    /// Return [`CameraError::Exhausted`].
    Stop,
}

#[derive(Debug)]
struct Entry {
    colour: PathBuf,
    depth: Option<PathBuf>,
}

/// Replays a directory of images as a [`Camera`].
#[derive(Debug)]
pub struct ReplayCamera {
    entries: Vec<Entry>,
    info: CameraInfo,
    end: EndBehaviour,
    // (next index, next sequence number)
    cursor: Mutex<(usize, u64)>,
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> CameraError {
    CameraError::Io {
        what: format!("{}: {e}", path.display()),
    }
}

impl ReplayCamera {
    /// Open `dir`. Fails if it holds no image or if the first image cannot be read.
    pub fn open(dir: impl AsRef<Path>, end: EndBehaviour) -> Result<Self, CameraError> {
        let dir = dir.as_ref();
        let rd = std::fs::read_dir(dir).map_err(|e| CameraError::Disconnected {
            what: format!("cannot read replay directory {}: {e}", dir.display()),
        })?;
        let mut names: Vec<String> = Vec::new();
        for item in rd {
            let item = item.map_err(|e| io_err(dir, e))?;
            if item.file_type().map(|t| t.is_file()).unwrap_or(false)
                && let Some(n) = item.file_name().to_str()
            {
                names.push(n.to_string());
            }
        }
        names.sort();
        let lower: Vec<String> = names.iter().map(|n| n.to_ascii_lowercase()).collect();
        let mut entries = Vec::new();
        for (name, low) in names.iter().zip(&lower) {
            let is_image = low.ends_with(".png") || low.ends_with(".jpg") || low.ends_with(".jpeg");
            if !is_image || low.ends_with(".depth.png") {
                continue;
            }
            let stem = &name[..name.rfind('.').unwrap_or(name.len())];
            let depth_name = format!("{stem}.depth.png");
            let depth = names
                .iter()
                .find(|n| **n == depth_name)
                .map(|n| dir.join(n));
            entries.push(Entry {
                colour: dir.join(name),
                depth,
            });
        }
        if entries.is_empty() {
            return Err(CameraError::Disconnected {
                what: format!(
                    "replay directory {} holds no .png/.jpg images",
                    dir.display()
                ),
            });
        }
        let first = image::open(&entries[0].colour).map_err(|e| CameraError::BadFrame {
            reason: format!("cannot decode {}: {e}", entries[0].colour.display()),
        })?;
        let format = if first.color().has_color() {
            PixelFormat::Rgb8
        } else {
            PixelFormat::Gray8
        };
        let info = CameraInfo {
            width: first.width(),
            height: first.height(),
            format,
            has_depth: entries.iter().all(|e| e.depth.is_some()),
        };
        Ok(ReplayCamera {
            entries,
            info,
            end,
            cursor: Mutex::new((0, 0)),
        })
    }

    /// Number of colour frames in the directory.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Always false: [`ReplayCamera::open`] refuses empty directories.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Path of the colour file the next [`Camera::grab`] will return (None when exhausted).
    pub fn next_path(&self) -> Option<PathBuf> {
        let cur = self.cursor.lock().unwrap_or_else(|p| p.into_inner());
        self.entries.get(cur.0).map(|e| e.colour.clone())
    }

    fn load(&self, entry: &Entry, sequence: u64) -> Result<Frame, CameraError> {
        let img = image::open(&entry.colour).map_err(|e| CameraError::BadFrame {
            reason: format!("cannot decode {}: {e}", entry.colour.display()),
        })?;
        if img.width() != self.info.width || img.height() != self.info.height {
            return Err(CameraError::BadFrame {
                reason: format!(
                    "{} is {}x{} but the sequence is {}x{}; all replay images must have one size",
                    entry.colour.display(),
                    img.width(),
                    img.height(),
                    self.info.width,
                    self.info.height
                ),
            });
        }
        let data = match self.info.format {
            PixelFormat::Gray8 => img.to_luma8().into_raw(),
            _ => img.to_rgb8().into_raw(),
        };
        let depth = match &entry.depth {
            None => None,
            Some(p) => {
                let d = image::open(p)
                    .map_err(|e| CameraError::BadFrame {
                        reason: format!("cannot decode depth {}: {e}", p.display()),
                    })?
                    .to_luma16();
                if d.width() != self.info.width || d.height() != self.info.height {
                    return Err(CameraError::BadFrame {
                        reason: format!(
                            "depth {} is {}x{}, colour is {}x{}",
                            p.display(),
                            d.width(),
                            d.height(),
                            self.info.width,
                            self.info.height
                        ),
                    });
                }
                Some(DepthImage {
                    width: d.width(),
                    height: d.height(),
                    data_mm: d.into_raw(),
                })
            }
        };
        Ok(Frame {
            width: self.info.width,
            height: self.info.height,
            format: self.info.format,
            data,
            timestamp: SystemTime::now(),
            sequence,
            depth,
        })
    }
}

impl Camera for ReplayCamera {
    fn info(&self) -> CameraInfo {
        self.info.clone()
    }

    fn grab(&self) -> Result<Frame, CameraError> {
        let mut cur = self.cursor.lock().unwrap_or_else(|p| p.into_inner());
        if cur.0 >= self.entries.len() {
            match self.end {
                EndBehaviour::Loop => cur.0 = 0,
                EndBehaviour::Stop => {
                    return Err(CameraError::Exhausted {
                        what: format!("all {} replay images were played", self.entries.len()),
                    });
                }
            }
        }
        let (index, seq) = *cur;
        // Advance even when the file is bad so one broken image does not wedge the replay.
        *cur = (index + 1, seq + 1);
        drop(cur);
        self.load(&self.entries[index], seq)
    }
}
