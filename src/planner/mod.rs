//! Pose planner: where to put the arm so that a wrist camera's captures of a board
//! calibrate the robot, hand-eye and intrinsics well, safely and quickly.
//!
//! # Algorithm
//! 1. **Validate** the request ([`plan::prepare`]): contradictory limits (min distance
//!    above max distance, a board that cannot be big enough or cannot fit in the
//!    image, margins that leave nothing) and impossible placements (board below the
//!    table, every camera position on the viewing cap under the table, the nearest
//!    camera position beyond an upper bound of the arm's reach) fail at once with a
//!    typed [`PlanError`] naming the constraint.
//! 2. **Sample** camera viewpoints on the spherical cap of directions within the view
//!    angle of the board's outward normal, at distances in the allowed range, aimed at
//!    the board centre with a stratified roll about the optical axis
//!    ([`view`]). Cheap checks go first: viewpoint above the table and outside keep-out
//!    boxes, then the predicted view (distance, angle, whole board in frame with the
//!    pixel margin, board size in pixels) under the current intrinsics and hand-eye.
//!    Survivors get IK (damped least squares from the last solution, the start, home
//!    and random seeds; the solution keeps the joint-limit margin), then a collision
//!    check of the capsule model ([`collision`]): self collision, table, keep-out
//!    boxes and the board, with the gripper and camera volumes on the flange.
//! 3. **Select** `count` of the feasible candidates: greedy Bayesian D-optimal design
//!    on the maximum-likelihood problem's information at the current estimate
//!    ([`observability`]), or at random as a baseline. The last pick must make the
//!    roll spread reach its minimum.
//! 4. **Order** by nearest neighbour plus 2-opt on joint-move time, checking every
//!    joint-space segment at a fine resolution ([`path`]); a pose no clear segment
//!    reaches is replaced by re-selecting without it.
//!
//! All poses follow [`crate::geometry`]'s conventions (`t_to_from`, metres, radians).
//! [`experiment`] measures what observability-driven selection buys in simulation;
//! [`cli`] is `armcal plan`.

pub mod cli;
pub mod collision;
pub mod experiment;
pub mod observability;
pub mod path;
pub mod plan;
pub mod view;

pub use collision::{
    Capsule, Checker, CollisionModel, CollisionModelError, Contact, Environment, KeepOutBox,
};
pub use observability::{InformationModel, PriorOptions, greedy_select, log_det};
pub use plan::{
    Candidate, Constraint, Estimate, Plan, PlanError, PlanOptions, PlanRequest, PlanStats,
    PlannedPose, Rejections, Selection, plan, prepare, sample_candidates,
};
pub use view::{PredictedView, ViewOptions};
