//! The calibration methods and the types every solver shares: options, errors and the
//! solution. The pipelines are in [`super::solve`] (ba, hand-eye, tracker) and
//! [`super::paper`] (the paper's eq. 9 and RGB-D).

use super::covariance::{Correlation, Covariance};
use super::identify::Unidentifiable;
use super::init::InitError;
use super::lm::{LmOptions, LmReport};
use super::pose_error::{NoiseLevels, RobotNoise};
use super::problem::{Loss, Problem, Skipped};
use super::state::{Layout, State};
use crate::camera_model::Intrinsics;
use crate::geometry::{HandEyeMethod, Pose};

/// Calibration methods (names are a CLI and API contract).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Method {
    /// Maximum likelihood over kinematics, hand-eye, intrinsics and board poses.
    Ba,
    /// Hand-eye and intrinsics with nominal kinematics (the paper's Table 1 baseline).
    HandEye,
    /// Closed-form hand-eye on nominal kinematics and PnP poses.
    HandEyeClosedForm(HandEyeMethod),
    /// The paper's eq. (9), Small preset (hand-eye + 23 DH).
    PaperSmall,
    /// The paper's eq. (9), Medium preset (Small + intrinsics).
    PaperMedium,
    /// The paper's eq. (9), Full preset (Medium + per-image poses).
    PaperFull,
    /// The paper's RGB-D variant: 3D corners from depth, intrinsics fixed (Table 2).
    Rgbd,
    /// Kinematics from laser-tracker measurements, then hand-eye (Table 3).
    Tracker,
}

impl Method {
    /// The contract name.
    pub fn name(&self) -> &'static str {
        match self {
            Method::Ba => "ba",
            Method::HandEye => "hand-eye",
            Method::HandEyeClosedForm(_) => "hand-eye-closed-form",
            Method::PaperSmall => "paper-small",
            Method::PaperMedium => "paper-medium",
            Method::PaperFull => "paper-full",
            Method::Rgbd => "rgbd",
            Method::Tracker => "tracker",
        }
    }
    /// Parses a contract name; `variant` selects the closed form.
    pub fn parse(name: &str, variant: Option<HandEyeMethod>) -> Result<Self, String> {
        Ok(match name {
            "ba" => Method::Ba,
            "hand-eye" => Method::HandEye,
            "hand-eye-closed-form" => {
                Method::HandEyeClosedForm(variant.unwrap_or(HandEyeMethod::Park))
            }
            "paper-small" => Method::PaperSmall,
            "paper-medium" => Method::PaperMedium,
            "paper-full" => Method::PaperFull,
            "rgbd" => Method::Rgbd,
            "tracker" => Method::Tracker,
            _ => {
                return Err(format!(
                    "unknown method '{name}': use ba, hand-eye, hand-eye-closed-form, paper-small, paper-medium, paper-full, rgbd or tracker"
                ));
            }
        })
    }
    /// Whether the method calibrates kinematics (needs joint angles).
    pub fn needs_joints(&self) -> bool {
        matches!(
            self,
            Method::Ba
                | Method::PaperSmall
                | Method::PaperMedium
                | Method::PaperFull
                | Method::Rgbd
                | Method::Tracker
        )
    }
}

/// Tunables of a solve.
#[derive(Debug, Clone)]
pub struct SolveOptions {
    /// Robust loss.
    pub loss: Loss,
    /// Corners farther than this many robust σ from their prediction are rejected.
    pub outlier_sigma: f64,
    /// Never reject corners closer than this (px).
    pub outlier_min_px: f64,
    /// Unexplained fraction below which a parameter counts as redundant.
    pub identifiability_tolerance: f64,
    /// Optimiser settings.
    pub lm: LmOptions,
    /// Parameters to hold fixed (names; a trailing `*` matches a prefix).
    pub fix: Vec<String>,
    /// Parameters to free even if a preset fixes them.
    pub free: Vec<String>,
    /// Nominal intrinsics (else Zhang's method).
    pub nominal_intrinsics: Option<Intrinsics>,
    /// Nominal hand-eye (only a fallback; the closed form initialises).
    pub nominal_hand_eye: Option<Pose>,
    /// Kinematics to start from instead of the model's nominal table (e.g. from a
    /// laser-tracker calibration); methods that hold kinematics fixed use it as is.
    pub kinematics: Option<crate::kinematics::Mdh>,
    /// How `ba` and `hand-eye` treat the robot's reported poses: as exact, with a pose
    /// error of known size per capture, or with one whose size (and the pixel noise)
    /// is estimated from the data. Exact by default until the estimated model is shown
    /// to cost nothing on an exact arm (see BENCHMARKS.md, "Robot pose error").
    pub robot_noise: RobotNoise,
    /// Corner noise to weigh the pose-error prior with before it is estimated, px.
    pub pixel_sigma_px: f64,
    /// Prior standard deviations of the intrinsics around `nominal_intrinsics`
    /// ([`crate::camera_model::INTRINSIC_NAMES`] order; px, then unitless), for known
    /// intrinsics that may still move a little (`ba`, `hand-eye`); `None`: no prior.
    pub intrinsics_prior: Option<[f64; 9]>,
    /// Whether `ba` estimates each joint's compliance under gravity (rad/Nm; see
    /// [`super::State::compliance`]), where the robot model has link inertials and the
    /// captures have joints. Off by default, like `robot_noise`, until it is shown to
    /// cost nothing on a rigid arm.
    pub compliance: bool,
}

impl Default for SolveOptions {
    fn default() -> Self {
        Self {
            loss: Loss::Huber(1.0),
            outlier_sigma: 5.0,
            outlier_min_px: 1.0,
            identifiability_tolerance: 1e-8,
            lm: LmOptions::default(),
            fix: Vec::new(),
            free: Vec::new(),
            nominal_intrinsics: None,
            nominal_hand_eye: None,
            kinematics: None,
            robot_noise: RobotNoise::Exact,
            pixel_sigma_px: 0.3,
            intrinsics_prior: None,
            compliance: false,
        }
    }
}

/// Why a solve failed.
#[derive(Debug, thiserror::Error)]
pub enum SolveError {
    /// Initialisation failed.
    #[error(transparent)]
    Init(#[from] InitError),
    /// The data cannot support the method.
    #[error("{0}")]
    Unsupported(String),
    /// The optimiser produced a non-finite state.
    #[error("the solve diverged ({0}); check the corner detections and the robot model")]
    Diverged(String),
    /// A user-named parameter does not exist.
    #[error(
        "unknown parameter '{0}' in --fix/--free: names look like joint3.alpha, hand_eye.tx, intrinsics.k3"
    )]
    UnknownParameter(String),
}

/// A rejected corner.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Outlier {
    /// Capture id.
    pub capture: String,
    /// Corner index (OpenCV order).
    pub corner: usize,
    /// Its residual, px.
    pub residual_px: f64,
}

/// Timings of a solve, milliseconds.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct Timings {
    /// Initial values.
    pub init_ms: f64,
    /// Optimisation, identifiability, outliers, covariance.
    pub solve_ms: f64,
}

/// Result of a solve.
#[derive(Debug, Clone)]
pub struct Solution {
    /// Method used.
    pub method: Method,
    /// Estimated state.
    pub state: State,
    /// Parameter layout with fixed parameters and reasons.
    pub layout: Layout,
    /// The problem as solved (observations after skips and order resolution).
    pub problem: Problem,
    /// Corner mask after outlier rejection.
    pub mask: Vec<Vec<bool>>,
    /// Captures left out.
    pub skipped: Vec<Skipped>,
    /// Corners rejected as outliers.
    pub outliers: Vec<Outlier>,
    /// Parameters fixed because the data cannot identify them.
    pub unidentifiable: Vec<Unidentifiable>,
    /// Covariance of the free parameters.
    pub covariance: Option<Covariance>,
    /// RMS reprojection error of the training corners at the start and end, px.
    pub rms_px: (f64, f64),
    /// Optimiser report.
    pub lm: Option<LmReport>,
    /// Timings.
    pub timings: Timings,
    /// Strongest correlations.
    pub correlations: Vec<Correlation>,
    /// Noise levels the solve weighed the data with (estimated, or as given), where the
    /// method models them.
    pub noise: Option<NoiseLevels>,
    /// Whether the robot's noise levels were estimated from the data.
    pub noise_estimated: bool,
    /// Whether the data agree with the model (methods that have one).
    pub model_check: Option<super::model_check::ModelCheck>,
}

impl Solution {
    /// The solved joint deflection under gravity, where the solve estimated a
    /// compliance that is not zero everywhere (`None`: a rigid arm).
    pub fn sag(&self) -> Option<crate::kinematics::gravity::Sag> {
        let inertials = self.problem.model.inertials.clone()?;
        self.state
            .compliance
            .iter()
            .any(|c| *c != 0.0)
            .then(|| crate::kinematics::gravity::Sag {
                compliance: self.state.compliance.clone(),
                nominal: self.problem.model.nominal.clone(),
                inertials,
                payload: self.problem.payload,
            })
    }
}
