//! Serial-arm kinematics on modified (Craig) DH parameters.
//!
//! Each joint row is `T_{i-1,i} = RotX(alpha) TransX(a) RotY(beta) RotZ(theta + q_i)
//! TransZ(d)`, followed by one fixed flange row without a joint. `beta` is Hayati's
//! extra rotation: plain DH is ill-conditioned where consecutive joint axes are
//! parallel (UR joints 2-4): a tilt of a few millidegrees between two parallel axes
//! moves their common normal far away and needs a huge `d`. With `beta` the tilt is
//! one small, well-conditioned parameter; such rows keep `d` at nominal as it is then
//! redundant with the next row's `d`. `beta` is enabled automatically on rows whose
//! twist `alpha` is 0 or π (parallel to the previous axis), except the first row, whose
//! previous frame is the arbitrary base frame. The choice is data-driven at solve time
//! too: the calibration's rank-revealing step fixes whatever the data cannot separate.
//!
//! Frames follow [`crate::geometry`]'s conventions: `fk` returns `t_base_ee`.
//! Jacobians are exact: every parameter and joint enters the chain as one elementary
//! rotation or translation, whose derivative is a spatial twist `(omega, v)` in the
//! base frame (`dT T^-1 = [omega]x, v`), so a point `p` fixed after that element moves
//! by `dp = omega x p + v`.
//!
//! Model files may also give each link's mass and centre of mass ([`LinkInertial`]);
//! [`gravity`] turns them into static joint torques and compliance deflections.

mod fk;
pub mod gravity;
mod ik;
mod model;

pub use fk::{ChainJacobian, Twist, fk, fk_all, fk_with_jacobians};
pub use ik::{IkError, IkOptions, solve_ik};
pub use model::{
    JointLimit, KinematicsError, LinkInertial, Mdh, MdhRow, NominalTable, ParamKind, RobotModel,
    builtin_models,
};
