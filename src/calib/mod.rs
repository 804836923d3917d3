//! Calibration: observations, the parameter layout, solvers, identifiability,
//! covariance and evaluation. Pure: no IO; the CLI and service feed it observations.
//!
//! Conventions are [`crate::geometry`]'s. The default method `ba` is maximum
//! likelihood: minimise over kinematic offsets θ, `t_ee_cam`, intrinsics and one
//! `t_base_board` per placement the robust sum of squared pixel residuals
//! `x_obs − π(K, dist, (fk(q; θ) t_ee_cam)⁻¹ t_base_board X)`.

mod camera_only;
mod covariance;
mod evaluate;
mod identify;
mod init;
mod lm;
mod method;
mod model_check;
mod noise;
mod output;
mod paper;
mod pnp;
mod pose_error;
mod problem;
mod solve;
mod state;
mod tracker;
mod uncertainty;

pub use camera_only::{CameraOnly, calibrate_camera_only};
pub use covariance::{Correlation, Covariance};
pub use evaluate::{
    CameraArm, HandEyeError, ImageErrors, KinematicsError, LiftedCorners, PaperMetric,
    PaperMetricDetail, Stats, TruthMetrics, paper_metric, paper_metric_detail, truth_metrics,
    truth_metrics_at,
};
pub use identify::{Unidentifiable, find_unidentifiable, find_unidentifiable_named};
pub use init::{InitError, initialize, mean_pose};
pub use lm::{Linearization, LmOptions, LmReport, minimize};
pub use method::{Method, Outlier, Solution, SolveError, SolveOptions, Timings};
pub use model_check::{HeldOutFit, ModelCheck, PoseOutlier, Verdict, chi2_sf, held_out_fit};
pub use noise::{VarianceComponents, variance_components};
pub use output::{
    CALIBRATION_FORMAT, Calibration, CalibrationError, FixedParam, NoiseReport, ResidualSummary,
};
pub use paper::calibrate_camera;
pub use paper::paper_dh_set;
pub use pnp::{
    PnpError, PnpOptions, PnpResult, homography, reprojection_errors, solve_pnp, zhang_intrinsics,
};
pub use pose_error::{
    NoiseLevels, RobotNoise, RobotSigma, error_pose, perturbed_pose, prior_weight,
};
pub use problem::{
    DepthImage, Evaluation, Loss, ObsSchur, Observation, Problem, Residuals, Skipped, Split,
    TrackerMeasurement, ba_corner_jacobian, ba_corner_pose_error_jacobian, ba_evaluate,
    ba_evaluate_with,
};
pub use solve::solve;
pub use state::{Blocks, Layout, POSE_NAMES, ParamId, ParamInfo, State};
pub use tracker::{TrackerError, TrackerSolution, calibrate_from_tracker, parse_tracker_csv};
pub use uncertainty::{
    PredictedError, predicted_point_in_camera, predicted_point_in_camera_rms_mm,
};
