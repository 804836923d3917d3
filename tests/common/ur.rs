//! The fake UR controller (loopback, random ports) and the UR driver connected to it,
//! as the hardware tests use them.

use std::time::Duration;

use armcal::hardware::ur::fake::{FakeUr, FakeUrConfig, FakeUrHandle, Kinematics};
use armcal::hardware::ur::{UrConfig, UrRobot};

/// The joints the fake starts at (rad).
pub const Q0: [f64; 6] = [0.0, -1.2, 1.0, -0.5, 0.3, 0.1];

/// Toy forward kinematics: position from the first three joints, rotation about z by q5.
pub fn toy_fk() -> Kinematics {
    Box::new(|q: &[f64]| {
        let (s, c) = q[5].sin_cos();
        [
            [c, -s, 0.0, 0.1 * q[0]],
            [s, c, 0.0, 0.1 * q[1]],
            [0.0, 0.0, 1.0, 0.1 * q[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    })
}

/// A fake at [`Q0`] with [`toy_fk`], changed by `f` before it starts.
pub fn fake_with(f: impl FnOnce(&mut FakeUrConfig)) -> FakeUrHandle {
    let mut cfg = FakeUrConfig::new(Q0, toy_fk());
    f(&mut cfg);
    FakeUr::start(cfg).expect("start fake UR")
}

/// The driver's config for `fake`: its ports, short timeouts and back-offs (a fault
/// surfaces in well under a second), a fast stop.
pub fn driver_cfg(fake: &FakeUrHandle) -> UrConfig {
    let mut c = UrConfig::new("127.0.0.1", "ur5e");
    c.rtde_port = fake.rtde_port();
    c.script_port = fake.script_port();
    c.dashboard_port = fake.dashboard_port();
    c.stream_timeout = Duration::from_millis(400);
    c.io_timeout = Duration::from_secs(2);
    c.stop_deceleration = 20.0;
    c.reconnect_attempts = 3;
    c.reconnect_backoff = Duration::from_millis(50);
    c
}

/// The driver connected to `fake` with [`driver_cfg`].
pub fn connect(fake: &FakeUrHandle) -> UrRobot {
    UrRobot::connect(driver_cfg(fake)).expect("connect to fake UR")
}
