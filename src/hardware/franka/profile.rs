//! Joint-space motion profile of the Franka driver: a straight line in joint space,
//! timed so that every joint respects its velocity, acceleration and jerk caps, with
//! continuous velocity and acceleration (Franka's controller rejects steps in either:
//! `joint_motion_generator_velocity_discontinuity`, `..._acceleration_discontinuity`).
//!
//! All joints follow `q_i(t) = start_i + s(t) (goal_i - start_i)` with the path
//! parameter `s` going from 0 to 1. `s` has a cosine-ramp velocity profile:
//!
//! ```text
//!   ramp up   (0 <= t < Ta):          ds/dt = V/2 (1 - cos(pi t / Ta))
//!   cruise    (Ta <= t < Ta + Tc):    ds/dt = V
//!   ramp down (the next Ta):          ds/dt = V/2 (1 + cos(pi tau / Ta))
//! ```
//!
//! Peak acceleration is `V pi / (2 Ta)` and peak jerk `V pi^2 / (2 Ta^2)`, so
//! `Ta = max(V pi / (2 A), pi sqrt(V / (2 J)))` for the path-space caps `V`, `A`, `J`
//! (each the smallest of the per-joint caps divided by that joint's travel). A move too
//! short to reach `V` lowers `V` until the two ramps alone cover it.
//!
//! **Stopping.** [`JointProfile::stop_at`] shortens the cruise: the ramp up in progress
//! (if any) is finished, then the same ramp down brings the arm to rest. That never
//! leaves the caps the plan was made with, never overshoots the goal, and takes at
//! most `2 Ta` from the request to rest (`Ta` when cruising). A request during the
//! ramp down changes nothing: the plan is already the quickest smooth way to rest.
//!
//! Units: rad, rad/s, rad/s², rad/s³, seconds.

use std::f64::consts::PI;

/// Per-joint caps a profile must respect.
#[derive(Debug, Clone, PartialEq)]
pub struct ProfileLimits {
    /// rad/s per joint.
    pub velocity: Vec<f64>,
    /// rad/s² per joint.
    pub acceleration: Vec<f64>,
    /// rad/s³ per joint.
    pub jerk: Vec<f64>,
}

/// A timed straight-line joint move; evaluate it with [`JointProfile::sample`].
#[derive(Debug, Clone, PartialEq)]
pub struct JointProfile {
    start: Vec<f64>,
    delta: Vec<f64>,
    /// Peak path speed, 1/s.
    v: f64,
    /// Ramp duration, s.
    ta: f64,
    /// Cruise duration, s (shortened by a stop).
    tc: f64,
    stopped: bool,
}

/// Joint positions, velocities and accelerations at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct ProfileSample {
    pub q: Vec<f64>,
    pub dq: Vec<f64>,
    pub ddq: Vec<f64>,
    /// True from the end of the profile on (the arm commanded at rest).
    pub done: bool,
}

impl JointProfile {
    /// Plans the move from `start` to `goal` within `limits` (all vectors one entry a
    /// joint, caps > 0). A move shorter than 1e-9 rad on every joint takes no time.
    pub fn new(start: &[f64], goal: &[f64], limits: &ProfileLimits) -> JointProfile {
        let delta: Vec<f64> = goal.iter().zip(start).map(|(g, s)| g - s).collect();
        let (mut v, mut a, mut j) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
        for (i, d) in delta.iter().enumerate() {
            let d = d.abs();
            if d < 1e-9 {
                continue;
            }
            v = v.min(limits.velocity[i] / d);
            a = a.min(limits.acceleration[i] / d);
            j = j.min(limits.jerk[i] / d);
        }
        if !v.is_finite() {
            return JointProfile {
                start: start.to_vec(),
                delta,
                v: 0.0,
                ta: 0.0,
                tc: 0.0,
                stopped: false,
            };
        }
        // Both ramps must fit in the unit path: V * Ta(V) <= 1 (see the module doc).
        let v = v
            .min((2.0 * a / PI).sqrt())
            .min(((2.0 * j).sqrt() / PI).powf(2.0 / 3.0));
        let ta = (v * PI / (2.0 * a)).max(PI * (v / (2.0 * j)).sqrt());
        let tc = ((1.0 - v * ta) / v).max(0.0);
        JointProfile {
            start: start.to_vec(),
            delta,
            v,
            ta,
            tc,
            stopped: false,
        }
    }

    /// Total duration, s (shorter after [`Self::stop_at`]).
    pub fn duration(&self) -> f64 {
        2.0 * self.ta + self.tc
    }

    /// Whether [`Self::stop_at`] was called.
    pub fn stopped(&self) -> bool {
        self.stopped
    }

    /// Brings the arm to rest as soon as the caps allow, from time `t` (s since the
    /// start of the profile); see the module doc.
    pub fn stop_at(&mut self, t: f64) {
        self.stopped = true;
        self.tc = self.tc.min((t - self.ta).max(0.0));
    }

    /// Path parameter and its first two derivatives at `t`.
    fn path(&self, t: f64) -> (f64, f64, f64) {
        let (v, ta, tc) = (self.v, self.ta, self.tc);
        if ta <= 0.0 {
            return (1.0, 0.0, 0.0);
        }
        let t = t.max(0.0);
        let w = PI / ta;
        if t < ta {
            let s = v / 2.0 * (t - (w * t).sin() / w);
            return (
                s,
                v / 2.0 * (1.0 - (w * t).cos()),
                v / 2.0 * w * (w * t).sin(),
            );
        }
        if t < ta + tc {
            return (v * ta / 2.0 + v * (t - ta), v, 0.0);
        }
        let tau = t - ta - tc;
        let end = v * (ta + tc);
        if tau >= ta {
            return (end, 0.0, 0.0);
        }
        let s = v * ta / 2.0 + v * tc + v / 2.0 * (tau + (w * tau).sin() / w);
        (
            s.min(end),
            v / 2.0 * (1.0 + (w * tau).cos()),
            -v / 2.0 * w * (w * tau).sin(),
        )
    }

    /// The commanded joint state at `t` (s since the start of the profile).
    pub fn sample(&self, t: f64) -> ProfileSample {
        let (s, ds, dds) = self.path(t);
        let done = t >= self.duration();
        let s = if done {
            self.path(self.duration()).0
        } else {
            s
        };
        ProfileSample {
            q: self
                .start
                .iter()
                .zip(&self.delta)
                .map(|(q0, d)| q0 + s * d)
                .collect(),
            dq: self.delta.iter().map(|d| ds * d).collect(),
            ddq: self.delta.iter().map(|d| dds * d).collect(),
            done,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> ProfileLimits {
        // Panda caps at a fifth of velocity and acceleration, half of jerk.
        ProfileLimits {
            velocity: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
                .iter()
                .map(|v| v * 0.2)
                .collect(),
            acceleration: [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
                .iter()
                .map(|v| v * 0.2)
                .collect(),
            jerk: [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0]
                .iter()
                .map(|v| v * 0.5)
                .collect(),
        }
    }

    /// Samples at 1 kHz and checks position, finite-difference velocity, acceleration
    /// and jerk against the caps (1 % slack for the differencing).
    fn check_within(p: &JointProfile, l: &ProfileLimits, stop_at: Option<f64>) -> Vec<f64> {
        let mut p = p.clone();
        let dt = 1e-3;
        let mut prev: Option<(Vec<f64>, Vec<f64>, Vec<f64>)> = None;
        let mut k = 0usize;
        loop {
            let t = k as f64 * dt;
            if let Some(ts) = stop_at
                && (t - ts).abs() < dt / 2.0
            {
                p.stop_at(t);
            }
            let s = p.sample(t);
            for i in 0..7 {
                assert!(s.dq[i].abs() <= l.velocity[i] * 1.0001, "v joint {i} t {t}");
                assert!(s.ddq[i].abs() <= l.acceleration[i] * 1.0001, "a joint {i}");
            }
            if let Some((q0, dq0, ddq0)) = &prev {
                for i in 0..7 {
                    let v = (s.q[i] - q0[i]) / dt;
                    assert!(v.abs() <= l.velocity[i] * 1.01, "fd v joint {i} t {t}");
                    let a = (s.dq[i] - dq0[i]) / dt;
                    assert!(a.abs() <= l.acceleration[i] * 1.01, "fd a joint {i} t {t}");
                    let j = (s.ddq[i] - ddq0[i]) / dt;
                    assert!(j.abs() <= l.jerk[i] * 1.01, "fd j joint {i} t {t}: {j}");
                }
            }
            if s.done {
                assert!(s.dq.iter().chain(&s.ddq).all(|v| v.abs() < 1e-9));
                return s.q;
            }
            prev = Some((s.q, s.dq, s.ddq));
            k += 1;
            assert!(k < 10_000_000, "profile never ends");
        }
    }

    #[test]
    fn reaches_the_goal_within_the_caps() {
        let l = limits();
        let start = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
        for goal in [
            [1.2, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
            [0.1, -0.685, 0.1, -2.256, 0.1, 1.671, 0.885],
            [-2.0, 0.5, 1.0, -1.0, 2.0, 3.0, -2.0],
            [0.0001, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
        ] {
            let p = JointProfile::new(&start, &goal, &l);
            let end = check_within(&p, &l, None);
            for i in 0..7 {
                assert!((end[i] - goal[i]).abs() < 1e-12, "{goal:?}");
            }
            // Time-optimal for this profile shape: some joint reaches a cap.
            let peak_v = p.v
                * p.delta
                    .iter()
                    .zip(&l.velocity)
                    .map(|(d, v)| d.abs() / v)
                    .fold(0.0, f64::max);
            let peak_a = p.v * PI / (2.0 * p.ta)
                * p.delta
                    .iter()
                    .zip(&l.acceleration)
                    .map(|(d, a)| d.abs() / a)
                    .fold(0.0, f64::max);
            let peak_j = p.v * PI * PI / (2.0 * p.ta * p.ta)
                * p.delta
                    .iter()
                    .zip(&l.jerk)
                    .map(|(d, j)| d.abs() / j)
                    .fold(0.0, f64::max);
            assert!(
                (peak_v - 1.0).abs() < 1e-9
                    || (peak_a - 1.0).abs() < 1e-9
                    || (peak_j - 1.0).abs() < 1e-9,
                "{peak_v} {peak_a} {peak_j}"
            );
        }
    }

    #[test]
    fn long_move_cruises_at_the_speed_cap() {
        let l = limits();
        let start = [0.0; 7];
        let mut goal = [0.0; 7];
        goal[0] = 2.0;
        let p = JointProfile::new(&start, &goal, &l);
        assert!(p.tc > 0.0);
        let mid = p.sample(p.duration() / 2.0);
        assert!((mid.dq[0] - l.velocity[0]).abs() < 1e-9);
        // Trapezoid-like: 2 rad at 0.435 rad/s with 3 rad/s² ramps.
        assert!((p.duration() - (2.0 / l.velocity[0] + p.ta)).abs() < 1e-9);
    }

    #[test]
    fn stop_decelerates_smoothly_and_short_of_the_goal() {
        let l = limits();
        let start = [0.0; 7];
        let goal = [1.2, 0.3, 0.0, -0.2, 0.0, 0.5, 0.0];
        let p = JointProfile::new(&start, &goal, &l);
        // During the ramp up, mid-cruise and during the ramp down.
        for ts in [p.ta * 0.3, p.ta + p.tc / 2.0, p.ta + p.tc + p.ta / 2.0] {
            let ts = (ts * 1000.0).round() / 1000.0;
            let end = check_within(&p, &l, Some(ts));
            let mut q = p.clone();
            q.stop_at(ts);
            assert!(q.stopped());
            assert!(q.duration() <= ts + 2.0 * p.ta + 1e-9, "stop took too long");
            if ts < p.ta + p.tc {
                assert!(
                    (end[0] - goal[0]).abs() > 1e-3,
                    "stopped at the goal anyway"
                );
            }
            for i in 0..7 {
                // Never past the goal.
                assert!((end[i] - start[i]).abs() <= (goal[i] - start[i]).abs() + 1e-12);
            }
        }
    }

    #[test]
    fn zero_move_is_done_at_once() {
        let l = limits();
        let q = [0.3; 7];
        let p = JointProfile::new(&q, &q, &l);
        let s = p.sample(0.0);
        assert!(s.done);
        assert_eq!(s.q, q.to_vec());
        assert_eq!(p.duration(), 0.0);
    }
}
