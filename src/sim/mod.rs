//! A ground-truth world for testing calibration: a robot whose true kinematics differ
//! from nominal, a camera on its flange, chessboards on a table, a renderer that
//! draws what the camera sees, a depth camera and a laser tracker.
//!
//! Everything is seeded: the same seed gives the same world, poses and pixels.
//! The true parameters live in [`World`] and are written only to `truth.json`.
//!
//! The arm can be exact (the true kinematics of the reported joints, the library's
//! default) or carry the error sources of a real arm ([`ArmImperfections`]: compliance
//! under gravity, lost motion, encoder noise, residual motion at the exposure, thermal
//! growth), which no kinematic parameter explains.

mod export;
mod imperfect;
mod render;
mod world;

pub use export::{SimDatasetOptions, write_dataset};
pub use imperfect::{
    ArmImperfections, ArmSession, CaptureSim, ComplianceOptions, EncoderOptions, HARMONIC_DRIVE_14,
    HARMONIC_DRIVE_17, HARMONIC_DRIVE_20, HARMONIC_DRIVE_25, HARMONIC_DRIVE_32, ImperfectArm,
    LostMotionOptions, PoseError, SOURCES, SettlingOptions, StiffnessCurve, ThermalOptions,
    sim_payload,
};
pub use render::{DepthModel, RenderOptions, render_board, render_depth};
pub use world::{TrackerSimulation, World, WorldError, WorldOptions};
