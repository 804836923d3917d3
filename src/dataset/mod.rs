//! The `armcal-dataset/1` exchange format and the simulator's `truth.json`: reading,
//! validating and writing dataset directories. `docs/formats.md` describes every key
//! for users; keep it in step.
//!
//! A dataset directory holds `dataset.json` plus the images it names (relative paths
//! inside the directory). Optional per capture: `"corners"` (pre-detected or simulated
//! corners in OpenCV order, pixels) which solvers use instead of detecting;
//! `"flange_pose"` instead of `"joints"`. Optional at the top level:
//! `"payload": {"mass_kg": m, "com_m": [x, y, z]}`, what the arm carries on its flange
//! (tool, camera, mount) as its owner declares it: mass in kg and centre of mass in the
//! flange frame in metres, for models of joint compliance under gravity
//! ([`crate::kinematics::gravity`]).
//!
//! `truth.json` may also hold, from a simulated cell with a real arm's error sources,
//! `"arm_errors"` (every source and its values, as the simulator records them) and
//! `"captures"`: per capture its `"id"`, the true flange pose at the exposure
//! `"t_base_ee"` (row-major 4x4, metres) that the reported joints do not quite give,
//! the true link-side `"joints"` (radians) and the links' `"temperature_rise_k"`.
//! Writers produce a directory atomically: everything goes to a hidden sibling
//! directory that is renamed into place only when complete.

mod problem;

pub use crate::calib::Split;
use crate::camera_model::Intrinsics;
use crate::kinematics::gravity::Payload;
use crate::kinematics::{KinematicsError, MdhRow, NominalTable, RobotModel};
pub use crate::target::{BoardSpec, ImageSize, MAX_BOARD_SIDE};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::path::{Component, Path, PathBuf};

/// Format tag of `dataset.json`.
pub const DATASET_FORMAT: &str = "armcal-dataset/1";

/// Placement indices must be below this: consumers allocate per placement index.
pub const MAX_PLACEMENTS: usize = 1000;

/// One capture: an arm pose and the image taken there.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Capture {
    /// Unique id.
    pub id: String,
    /// Board placement index (0-based).
    pub placement: usize,
    /// Train or test.
    pub split: Split,
    /// Joint angles, radians, in the model's order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints: Option<Vec<f64>>,
    /// Controller-reported `t_base_ee`, row-major 4x4, metres (instead of joints).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flange_pose: Option<[[f64; 4]; 4]>,
    /// Image path relative to the dataset directory.
    pub image: String,
    /// 16-bit depth PNG (mm) aligned to the image, relative path, or null.
    #[serde(default)]
    pub depth: Option<String>,
    /// Pre-detected corners in OpenCV order (pixels), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub corners: Option<Vec<[f64; 2]>>,
}

/// `dataset.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dataset {
    /// Always [`DATASET_FORMAT`].
    pub format: String,
    /// Robot model name (or model file path).
    pub robot: String,
    /// Board geometry.
    pub board: BoardSpec,
    /// Image size.
    pub camera: ImageSize,
    /// The nominal kinematics the captures were planned with when they are not the
    /// model file's (e.g. a UR controller's factory calibration): solvers start from
    /// them and report offsets against them. Absent: the model's own table.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nominal: Option<NominalTable>,
    /// What the flange carries, as declared (see the module docs); absent: unknown.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub payload: Option<Payload>,
    /// Captures in order.
    pub captures: Vec<Capture>,
}

/// `truth.json` (simulation only; no solver reads it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// Robot model name.
    pub robot: String,
    /// Absolute true MDH rows (joints, then flange).
    pub mdh: Vec<MdhRow>,
    /// True `t_ee_cam`, row-major.
    pub hand_eye: [[f64; 4]; 4],
    /// True intrinsics.
    pub intrinsics: Intrinsics,
    /// True `t_base_board` per placement.
    pub boards: Vec<[[f64; 4]; 4]>,
    /// Board geometry.
    pub board: BoardSpec,
    /// Laser tracker ground truth, where simulated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tracker: Option<TrackerTruth>,
    /// The arm's error sources and their values, as the simulator records them
    /// (`sim::ImperfectArm` with a per-source summary); absent for an ideal arm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm_errors: Option<serde_json::Value>,
    /// Per capture, the true state at the exposure; empty for an ideal arm, whose true
    /// flange pose is the true kinematics of the reported joints.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub captures: Vec<CaptureTruth>,
}

/// The truth of one capture of an imperfect simulated arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaptureTruth {
    /// The capture's id in `dataset.json`.
    pub id: String,
    /// True `t_base_ee` at the exposure, row-major, metres.
    pub t_base_ee: [[f64; 4]; 4],
    /// True link-side joint angles at the exposure, radians.
    pub joints: Vec<f64>,
    /// Temperature rise of the links at the exposure, K.
    #[serde(default)]
    pub temperature_rise_k: f64,
}

/// Where the simulated laser tracker and its marker were.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackerTruth {
    /// `t_tracker_base`, row-major.
    pub t_tracker_base: [[f64; 4]; 4],
    /// Marker position in the flange frame, metres.
    pub marker_in_ee: [f64; 3],
}

/// Problems with a dataset directory.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// File-system error.
    #[error("{path}: {source}")]
    Io {
        /// Path involved.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// JSON that does not parse or does not match the schema.
    #[error("{path}: not a valid armcal dataset: {source}")]
    Parse {
        /// File.
        path: String,
        /// The parser's error: its line and column, and whether the text is not JSON
        /// at all, ends early, or does not fit the schema
        /// ([`serde_json::Error::classify`]).
        #[source]
        source: serde_json::Error,
    },
    /// Content that parses but is wrong.
    #[error("{path}: {reason}")]
    Invalid {
        /// File.
        path: String,
        /// What is wrong and what to do.
        reason: String,
    },
    /// Output directory already holds something.
    #[error(
        "output directory {path} already exists and is not empty: choose another --out or remove it"
    )]
    OutputExists {
        /// The directory.
        path: String,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// A relative path that stays inside the dataset directory.
fn safe_relative(p: &str) -> bool {
    let path = Path::new(p);
    !p.is_empty()
        && path
            .components()
            .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
}

impl Dataset {
    /// Reads and validates `DIR/dataset.json` (or the file itself if given).
    pub fn load(path: &Path) -> Result<(Self, PathBuf), DatasetError> {
        let (dir, file) = if path.is_dir() {
            (path.to_path_buf(), path.join("dataset.json"))
        } else {
            (
                path.parent().map(Path::to_path_buf).unwrap_or_default(),
                path.to_path_buf(),
            )
        };
        let text = std::fs::read_to_string(&file).map_err(io_err(&file))?;
        let ds = Self::from_json_str(&text, &file.display().to_string())?;
        Ok((ds, dir))
    }

    /// Parses and validates the text of a `dataset.json` without touching the file
    /// system; `origin` names the text in errors (what [`Dataset::load`] does after
    /// reading the file).
    pub fn from_json_str(text: &str, origin: &str) -> Result<Self, DatasetError> {
        let ds: Dataset = serde_json::from_str(text).map_err(|source| DatasetError::Parse {
            path: origin.to_string(),
            source,
        })?;
        ds.validate().map_err(|reason| DatasetError::Invalid {
            path: origin.to_string(),
            reason,
        })?;
        Ok(ds)
    }

    /// The robot model the dataset names, with its recorded nominal table if any.
    pub fn model(&self) -> Result<RobotModel, KinematicsError> {
        RobotModel::load_with(&self.robot, self.nominal.as_ref())
    }

    /// Checks everything that can be checked without the robot model or the images.
    pub fn validate(&self) -> Result<(), String> {
        if self.format != DATASET_FORMAT {
            return Err(format!(
                "format is '{}', expected '{DATASET_FORMAT}'",
                self.format
            ));
        }
        if self.board.cols < 2 || self.board.rows < 2 || !(self.board.square_mm > 0.0) {
            return Err(format!(
                "board must have at least 2x2 inner corners and a positive square size, got {}x{} with {} mm",
                self.board.cols, self.board.rows, self.board.square_mm
            ));
        }
        if self.board.cols > MAX_BOARD_SIDE || self.board.rows > MAX_BOARD_SIDE {
            return Err(format!(
                "board of {}x{} inner corners: at most {MAX_BOARD_SIDE} corners a side are supported",
                self.board.cols, self.board.rows
            ));
        }
        if !self.board.square_mm.is_finite() {
            return Err(format!(
                "board square size {} mm is not finite",
                self.board.square_mm
            ));
        }
        if self.camera.width == 0 || self.camera.height == 0 {
            return Err("camera width and height must be positive".into());
        }
        if self.captures.is_empty() {
            return Err("no captures".into());
        }
        if let Some(p) = &self.payload {
            p.validate()?;
        }
        let mut ids = HashSet::new();
        for c in &self.captures {
            if !ids.insert(c.id.as_str()) {
                return Err(format!(
                    "duplicated capture id '{}': ids must be unique",
                    c.id
                ));
            }
            if c.placement >= MAX_PLACEMENTS {
                return Err(format!(
                    "capture '{}' has placement {}: placement indices must be below {MAX_PLACEMENTS}",
                    c.id, c.placement
                ));
            }
            match (&c.joints, &c.flange_pose) {
                (None, None) => {
                    return Err(format!(
                        "capture '{}' has neither joints nor flange_pose",
                        c.id
                    ));
                }
                (Some(q), _) if q.iter().any(|v| !v.is_finite()) => {
                    return Err(format!("capture '{}' has a non-finite joint value", c.id));
                }
                (_, Some(m)) if m.iter().flatten().any(|v| !v.is_finite()) => {
                    return Err(format!(
                        "capture '{}' has a non-finite flange_pose value",
                        c.id
                    ));
                }
                _ => {}
            }
            if !safe_relative(&c.image) {
                return Err(format!(
                    "capture '{}': image path '{}' must be relative and inside the dataset directory",
                    c.id, c.image
                ));
            }
            if let Some(d) = &c.depth
                && !safe_relative(d)
            {
                return Err(format!(
                    "capture '{}': depth path '{d}' must be relative and inside the dataset directory",
                    c.id
                ));
            }
            if let Some(corners) = &c.corners {
                if corners.len() != self.board.corner_count() {
                    return Err(format!(
                        "capture '{}' has {} corners, the {}x{} board has {}",
                        c.id,
                        corners.len(),
                        self.board.cols,
                        self.board.rows,
                        self.board.corner_count()
                    ));
                }
                if corners.iter().flatten().any(|v| !v.is_finite()) {
                    return Err(format!("capture '{}' has a non-finite corner", c.id));
                }
            }
        }
        Ok(())
    }

    /// Number of placements (largest index + 1).
    pub fn placements(&self) -> usize {
        self.captures
            .iter()
            .map(|c| c.placement + 1)
            .max()
            .unwrap_or(0)
    }
}

impl Truth {
    /// Reads `truth.json` from a dataset directory, if present.
    pub fn load(dir: &Path) -> Result<Option<Self>, DatasetError> {
        let file = dir.join("truth.json");
        if !file.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&file).map_err(io_err(&file))?;
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|source| DatasetError::Parse {
                path: file.display().to_string(),
                source,
            })
    }
}

/// A dataset directory being written: files go to a hidden staging directory beside
/// the target, which [`StagedDir::commit`] renames into place. Dropping it without
/// committing removes the staging directory, so no half-written dataset remains.
pub struct StagedDir {
    staging: PathBuf,
    target: PathBuf,
    committed: bool,
}

impl StagedDir {
    /// Prepares `target` (which must not exist or be an empty directory).
    pub fn new(target: &Path) -> Result<Self, DatasetError> {
        if target.exists() {
            let empty = std::fs::read_dir(target)
                .map_err(io_err(target))?
                .next()
                .is_none();
            if !empty {
                return Err(DatasetError::OutputExists {
                    path: target.display().to_string(),
                });
            }
        }
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_else(|| "dataset".into());
        let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
        if staging.exists() {
            std::fs::remove_dir_all(&staging).map_err(io_err(&staging))?;
        }
        std::fs::create_dir_all(&staging).map_err(io_err(&staging))?;
        Ok(Self {
            staging,
            target: target.to_path_buf(),
            committed: false,
        })
    }

    /// Path inside the staging directory.
    pub fn path(&self, rel: &str) -> PathBuf {
        self.staging.join(rel)
    }

    /// Writes a file (creating parent directories).
    pub fn write(&self, rel: &str, bytes: &[u8]) -> Result<(), DatasetError> {
        let p = self.path(rel);
        if let Some(dir) = p.parent() {
            std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        }
        std::fs::write(&p, bytes).map_err(io_err(&p))
    }

    /// Writes a value as pretty JSON.
    pub fn write_json<T: Serialize>(&self, rel: &str, value: &T) -> Result<(), DatasetError> {
        let text = serde_json::to_string_pretty(value).map_err(|e| DatasetError::Invalid {
            path: rel.into(),
            reason: e.to_string(),
        })?;
        self.write(rel, text.as_bytes())
    }

    /// Moves the finished directory into place.
    pub fn commit(mut self) -> Result<PathBuf, DatasetError> {
        if self.target.exists() {
            std::fs::remove_dir(&self.target).map_err(io_err(&self.target))?;
        }
        std::fs::rename(&self.staging, &self.target).map_err(io_err(&self.target))?;
        self.committed = true;
        Ok(self.target.clone())
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Dataset {
        Dataset {
            format: DATASET_FORMAT.into(),
            robot: "panda".into(),
            board: BoardSpec {
                cols: 7,
                rows: 5,
                square_mm: 30.0,
            },
            camera: ImageSize {
                width: 1920,
                height: 1080,
            },
            nominal: None,
            payload: None,
            captures: vec![Capture {
                id: "p0-000".into(),
                placement: 0,
                split: Split::Train,
                joints: Some(vec![0.0; 7]),
                flange_pose: None,
                image: "images/p0-000.png".into(),
                depth: None,
                corners: None,
            }],
        }
    }

    #[test]
    fn matches_design_example_shape() {
        let v = serde_json::to_value(sample()).unwrap();
        assert_eq!(v["format"], "armcal-dataset/1");
        assert_eq!(v["board"]["cols"], 7);
        assert_eq!(v["captures"][0]["split"], "train");
        assert!(v["captures"][0]["depth"].is_null());
        assert!(v["captures"][0].get("corners").is_none());
    }

    #[test]
    fn validation_names_problems() {
        let mut d = sample();
        d.captures.push(d.captures[0].clone());
        assert!(d.validate().unwrap_err().contains("duplicated capture id"));
        let mut d = sample();
        d.captures[0].joints = Some(vec![f64::NAN; 7]);
        assert!(d.validate().unwrap_err().contains("non-finite"));
        let mut d = sample();
        d.captures[0].image = "../../etc/passwd".into();
        assert!(
            d.validate()
                .unwrap_err()
                .contains("inside the dataset directory")
        );
        let mut d = sample();
        d.captures[0].joints = None;
        assert!(d.validate().unwrap_err().contains("neither joints"));
        let mut d = sample();
        d.format = "other/2".into();
        assert!(d.validate().is_err());
    }

    /// Found while writing the `dataset` fuzz target (reproducers in
    /// fuzz/regressions/dataset): huge boards overflowed `corner_count` or allocated their
    /// object points without bound, and a placement of usize::MAX overflowed
    /// `placements()` (the solver allocates a table per placement index).
    #[test]
    fn validation_bounds_board_and_placement_sizes() {
        for (cols, rows) in [(1 << 32, 1 << 32), (100_000, 100_000), (1001, 2)] {
            let mut d = sample();
            d.board.cols = cols;
            d.board.rows = rows;
            d.captures[0].corners = Some(Vec::new());
            let err = d.validate().unwrap_err();
            assert!(err.contains("at most 1000 corners a side"), "{err}");
        }
        let mut d = sample();
        d.board.square_mm = f64::INFINITY;
        assert!(d.validate().unwrap_err().contains("not finite"));
        for p in [MAX_PLACEMENTS, usize::MAX] {
            let mut d = sample();
            d.captures[0].placement = p;
            let err = d.validate().unwrap_err();
            assert!(
                err.contains("placement indices must be below 1000"),
                "{err}"
            );
        }
        let mut d = sample();
        d.board.cols = MAX_BOARD_SIDE;
        d.captures[0].placement = MAX_PLACEMENTS - 1;
        assert!(d.validate().is_ok());
        assert_eq!(d.placements(), MAX_PLACEMENTS);
    }

    #[test]
    fn payload_is_optional_and_checked() {
        let v = serde_json::to_value(sample()).unwrap();
        assert!(v.get("payload").is_none(), "absent, not null");
        let mut d = sample();
        d.payload = Some(Payload {
            mass_kg: 0.8,
            com_m: [0.0, 0.01, 0.03],
        });
        let json = serde_json::to_string(&d).unwrap();
        assert!(json.contains(r#""payload":{"mass_kg":0.8,"com_m":[0.0,0.01,0.03]}"#));
        assert_eq!(Dataset::from_json_str(&json, "x").unwrap(), d);
        d.payload = Some(Payload {
            mass_kg: -0.8,
            com_m: [0.0; 3],
        });
        assert!(d.validate().unwrap_err().contains("payload mass"));
    }

    #[test]
    fn truth_without_arm_errors_reads_and_writes_as_before() {
        let truth = Truth {
            robot: "panda".into(),
            mdh: RobotModel::load("panda").unwrap().nominal.rows,
            hand_eye: crate::geometry::pose_to_rows(&crate::geometry::Pose::identity()),
            intrinsics: Intrinsics::pinhole(1000.0, 1000.0, 960.0, 540.0),
            boards: vec![],
            board: sample().board,
            tracker: None,
            arm_errors: None,
            captures: vec![],
        };
        let v = serde_json::to_value(&truth).unwrap();
        assert!(v.get("arm_errors").is_none() && v.get("captures").is_none());
        let back: Truth = serde_json::from_value(v).unwrap();
        assert_eq!(back, truth);
    }

    #[test]
    fn from_json_str_is_what_load_reads() {
        let json = serde_json::to_string(&sample()).unwrap();
        assert_eq!(Dataset::from_json_str(&json, "x").unwrap(), sample());
        let tmp = tempfile::tempdir().unwrap();
        std::fs::write(tmp.path().join("dataset.json"), &json).unwrap();
        let (ds, dir) = Dataset::load(tmp.path()).unwrap();
        assert_eq!((ds, dir.as_path()), (sample(), tmp.path()));
        // Errors name the origin; schema and validation errors keep their variants.
        let err = Dataset::from_json_str("{", "in.json").unwrap_err();
        assert!(matches!(&err, DatasetError::Parse { path, .. } if path == "in.json"));
        // The parser's error is the typed source: a caller can tell a cut-off file
        // (EOF) from a schema mismatch and point at the line.
        let DatasetError::Parse { source, .. } = &err else {
            unreachable!()
        };
        assert!(source.is_eof(), "{source}");
        assert_eq!(source.line(), 1);
        let err = Dataset::from_json_str("{\n \"format\": 3\n}", "in.json").unwrap_err();
        let source = std::error::Error::source(&err)
            .and_then(|s| s.downcast_ref::<serde_json::Error>())
            .expect("a serde_json source");
        assert!(source.is_data() && source.line() == 2, "{source}");
        let mut bad = sample();
        bad.captures.clear();
        let json = serde_json::to_string(&bad).unwrap();
        let err = Dataset::from_json_str(&json, "in.json").unwrap_err();
        assert!(matches!(&err, DatasetError::Invalid { reason, .. } if reason == "no captures"));
    }

    #[test]
    fn object_points_in_opencv_order() {
        let b = BoardSpec {
            cols: 3,
            rows: 2,
            square_mm: 10.0,
        };
        let p = b.object_points();
        assert_eq!(p.len(), 6);
        assert!((p[1].x - 0.01).abs() < 1e-15 && p[1].y == 0.0);
        assert!((p[3].y - 0.01).abs() < 1e-15 && p[3].x == 0.0);
    }

    #[test]
    fn staged_dir_is_atomic() {
        let tmp = tempfile::tempdir().unwrap();
        let target = tmp.path().join("out");
        {
            let s = StagedDir::new(&target).unwrap();
            s.write("a/b.txt", b"x").unwrap();
            // dropped without commit
        }
        assert!(!target.exists());
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
        let s = StagedDir::new(&target).unwrap();
        s.write("a/b.txt", b"x").unwrap();
        s.commit().unwrap();
        assert_eq!(std::fs::read(target.join("a/b.txt")).unwrap(), b"x");
        assert!(matches!(
            StagedDir::new(&target),
            Err(DatasetError::OutputExists { .. })
        ));
    }
}
