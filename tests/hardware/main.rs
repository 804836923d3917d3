//! The hardware layer against fakes and recorded data: the UR driver on the fake UR
//! controller (`ur`), the conformance suite on every implementation (`conformance`),
//! the replay camera and frame decoding (`camera`), raw V4L2-style buffers
//! (`raw_frames`), and behind their features the Franka driver on the fake Franka
//! (`franka`, feature `franka`) and the ur_rtde binding (`ur_rtde`, feature `ur-rtde`).

#[path = "../common/mod.rs"]
mod common;

mod camera;
mod conformance;
#[cfg(feature = "franka")]
mod franka;
mod raw_frames;
mod ur;
#[cfg(feature = "ur-rtde")]
mod ur_rtde;
