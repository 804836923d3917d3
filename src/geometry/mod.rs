//! Rigid-body geometry: SE(3) helpers, the paper's rotation angles, point-set
//! registration (Kabsch/Umeyama) and closed-form hand-eye solvers.
//!
//! # Conventions (used everywhere in armcal)
//!
//! - **Transforms are named `t_to_from`** (`T_to_from` in prose): `t_base_ee` maps a
//!   point expressed in the end-effector (flange) frame into the base frame, so
//!   `p_base = t_base_ee * t_ee_cam * p_cam`. Composition reads right to left and
//!   inner frame names cancel.
//! - Units: metres, radians, pixels. Files and reports may show mm and degrees; the
//!   code never stores them.
//! - Camera frame: OpenCV's optical frame (x right, y down, z forward along the
//!   optical axis). Pixel centres sit at integer coordinates.
//! - Board frame: origin at inner corner 0, x along the first row of corners, y along
//!   the columns, z into the board (OpenCV's object-point convention).
//! - The paper's angles: `R = Rz(gamma) * Ry(beta) * Rx(alpha)` ([`rot_zyx`]).
//! - Poses are [`Pose`] = `nalgebra::Isometry3<f64>`; files carry them as row-major
//!   4x4 matrices ([`pose_from_rows`], [`pose_to_rows`]).
//! - Small pose perturbations ("box-plus") used by solvers: `R' = Exp(omega) * R`,
//!   `t' = t + v`, with `(omega, v)` expressed in the parent ("to") frame
//!   ([`perturb`]).

mod handeye;
mod se3;
mod umeyama;

pub use handeye::{
    HandEyeError, HandEyeMethod, HandEyeOptions, check_motion_diversity, solve_hand_eye,
    solve_hand_eye_grouped,
};
pub use se3::{
    GeometryError, Pose, perturb, pose_from_rows, pose_to_rows, rot_zyx, rotation_angle, skew,
    zyx_angles,
};
pub use umeyama::{Similarity, kabsch, umeyama};
