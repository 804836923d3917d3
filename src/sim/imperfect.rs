//! The error sources of a real arm, for the simulated cell: what makes the true flange
//! pose differ from the kinematics of the reported joints by more than any kinematic
//! parameter explains.
//!
//! The chain of one capture, joint by joint (every angle in radians):
//!
//! ```text
//! q_enc(t)  = q_target + r(t)                       servo position after the move
//! reported  = round((q_enc(t_read) + n) / s) * s     encoder noise n, resolution s
//! q_link    = q_enc(t_exp) + ±h/2 + φ(τ(q_link))     lost motion, compliance
//! t_base_ee = fk(mdh_true(ΔT(t_exp)), q_link)        thermal growth of a and d
//! ```
//!
//! * `r(t)`: residual motion after the controller reports the arrival, a decaying
//!   oscillation along each joint's direction of travel ([`SettlingOptions`]). The joints
//!   are read at `t_read` and the frame exposed a little later at `t_exp`, so the arm has
//!   moved in between.
//! * `±h/2`: lost motion of the gear, on the side of the joint's last direction of
//!   approach ([`LostMotionOptions`]).
//! * `φ(τ)`: the gear's torsion under the static gravity torque `τ` of the true link
//!   masses and the true payload ([`crate::kinematics::gravity`]), on a three-segment
//!   stiffness curve that is softer at low torque, as harmonic drives are
//!   ([`StiffnessCurve`]); a linear compliance fitted to it cannot explain it exactly.
//! * `ΔT(t)`: the links warm up over the session and every MDH length grows by
//!   `α ΔT` ([`ThermalOptions`]).
//!
//! [`ArmImperfections`] holds the magnitudes (each with its source);
//! [`ArmImperfections::draw`] makes an [`ImperfectArm`] with the per-arm draws (true
//! masses, true payload, per-joint lost motion), which is what `truth.json` records.
//! [`ArmImperfections::ideal`] turns everything off: the arm is then exactly its true
//! kinematics.
//!
//! About 650 lines of code; the rest of the file is its unit tests.

use crate::geometry::Pose;
use crate::kinematics::gravity::{Payload, gravity_torques};
use crate::kinematics::{KinematicsError, LinkInertial, Mdh, ParamKind, RobotModel, fk};
use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

/// A harmonic drive's torsion curve as its manufacturer states it: three linear
/// segments, softest below `t1_nm`, stiffest above `t2_nm`, symmetric in the sign of
/// the torque.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StiffnessCurve {
    /// End of the low-torque segment, Nm.
    pub t1_nm: f64,
    /// End of the middle segment, Nm.
    pub t2_nm: f64,
    /// Stiffness below `t1_nm`, Nm/rad.
    pub k1_nm_per_rad: f64,
    /// Stiffness between `t1_nm` and `t2_nm`, Nm/rad.
    pub k2_nm_per_rad: f64,
    /// Stiffness above `t2_nm`, Nm/rad.
    pub k3_nm_per_rad: f64,
}

impl StiffnessCurve {
    /// Torsion under `torque` (Nm), rad, with the torque's sign.
    pub fn deflection(&self, torque: f64) -> f64 {
        let t = torque.abs();
        let phi = if t <= self.t1_nm {
            t / self.k1_nm_per_rad
        } else if t <= self.t2_nm {
            self.t1_nm / self.k1_nm_per_rad + (t - self.t1_nm) / self.k2_nm_per_rad
        } else {
            self.t1_nm / self.k1_nm_per_rad
                + (self.t2_nm - self.t1_nm) / self.k2_nm_per_rad
                + (t - self.t2_nm) / self.k3_nm_per_rad
        };
        phi.copysign(torque)
    }
}

// Harmonic Drive AG, "CHA Servo Actuators" manual 1018854 (08/2018), section 6.20,
// tables 54.3 and 54.4: limit torques T1, T2 and torsional stiffness K1, K2, K3 for
// ratios above 50.
/// Harmonic Drive size 14 (ratio > 50).
pub const HARMONIC_DRIVE_14: StiffnessCurve = curve(2.0, 6.9, 4.7e3, 6.1e3, 7.1e3);
/// Harmonic Drive size 17 (ratio > 50).
pub const HARMONIC_DRIVE_17: StiffnessCurve = curve(3.9, 12.0, 10e3, 14e3, 16e3);
/// Harmonic Drive size 20 (ratio > 50).
pub const HARMONIC_DRIVE_20: StiffnessCurve = curve(7.0, 25.0, 16e3, 25e3, 29e3);
/// Harmonic Drive size 25 (ratio > 50).
pub const HARMONIC_DRIVE_25: StiffnessCurve = curve(14.0, 48.0, 31e3, 50e3, 57e3);
/// Harmonic Drive size 32 (ratio > 50).
pub const HARMONIC_DRIVE_32: StiffnessCurve = curve(29.0, 108.0, 67e3, 110e3, 120e3);

const fn curve(t1: f64, t2: f64, k1: f64, k2: f64, k3: f64) -> StiffnessCurve {
    StiffnessCurve {
        t1_nm: t1,
        t2_nm: t2,
        k1_nm_per_rad: k1,
        k2_nm_per_rad: k2,
        k3_nm_per_rad: k3,
    }
}

/// Joint compliance under gravity and payload.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ComplianceOptions {
    /// One torsion curve per joint.
    pub joints: Vec<StiffnessCurve>,
    /// Relative standard deviation of each true link mass from the model file's
    /// published one (centres of mass as published).
    pub mass_sigma: f64,
    /// The payload as the cell's owner declares it (`dataset.json`'s `"payload"`).
    pub payload: Payload,
    /// Relative standard deviation of the true payload mass from the declared one.
    pub payload_mass_sigma: f64,
    /// Standard deviation of the true payload centre of mass from the declared one, per
    /// axis, m.
    pub payload_com_sigma_m: f64,
}

/// Lost motion (backlash and hysteresis) of each joint's gear.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LostMotionOptions {
    /// Largest full width, rad; each joint draws its own in `[min_fraction, 1] × this`.
    pub max_rad: f64,
    /// Smallest drawn width as a fraction of `max_rad`.
    pub min_fraction: f64,
}

/// The joint encoders as the controller reads them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EncoderOptions {
    /// Quantisation step, rad.
    pub resolution_rad: f64,
    /// Standard deviation of the reading noise, rad.
    pub noise_rad: f64,
}

/// Residual motion after a move and the delay from reading the joints to the exposure.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SettlingOptions {
    /// Amplitude of the residual oscillation when the controller reports the arrival, rad.
    pub amplitude_rad: f64,
    /// Its decay time constant, s.
    pub decay_s: f64,
    /// Its frequency, Hz.
    pub frequency_hz: f64,
    /// From the reported arrival to the joint reading, s (datasets; the simulated
    /// robot reads whenever it is asked).
    pub read_after_s: f64,
    /// From the joint reading to the exposure: uniform in this range, s (datasets).
    pub exposure_delay_s: (f64, f64),
}

/// Thermal growth of the links over a session.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ThermalOptions {
    /// Linear expansion coefficient of the links, 1/K.
    pub expansion_per_k: f64,
    /// Temperature rise of the links from the session's start to their steady state, K.
    pub rise_k: f64,
    /// Time constant of the warm-up, s.
    pub time_constant_s: f64,
}

/// The error sources of a real arm and their magnitudes; `None` turns a source off.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ArmImperfections {
    /// Joint compliance under gravity and payload.
    pub compliance: Option<ComplianceOptions>,
    /// Gear lost motion by direction of approach.
    pub lost_motion: Option<LostMotionOptions>,
    /// Encoder quantisation and noise.
    pub encoder: Option<EncoderOptions>,
    /// Residual motion between the joint reading and the exposure.
    pub settling: Option<SettlingOptions>,
    /// Thermal growth of the link lengths.
    pub thermal: Option<ThermalOptions>,
}

/// A gripper and the wrist camera: the payload the simulated cell carries, in the
/// flange frame.
pub fn sim_payload() -> Payload {
    // The Franka Hand (franka_description end_effectors/franka_hand/inertials.yaml:
    // 0.73 kg at (-0.01, 0, 0.03) m in the hand frame, which is the flange frame turned
    // by -45° about z) and a RealSense D435 (72 g, Intel RealSense D400 series
    // datasheet) at the simulated mount's nominal position (0, 0.06, 0.04) m.
    let (c, s) = (
        (-std::f64::consts::FRAC_PI_4).cos(),
        (-std::f64::consts::FRAC_PI_4).sin(),
    );
    let hand = (0.73, [-0.01 * c, -0.01 * s, 0.03]);
    let camera = (0.072, [0.0, 0.06, 0.04]);
    let m = hand.0 + camera.0;
    let com = [0, 1, 2].map(|i| (hand.0 * hand.1[i] + camera.0 * camera.1[i]) / m);
    Payload {
        mass_kg: m,
        com_m: com,
    }
}

impl ArmImperfections {
    /// No error source: the arm is exactly its true kinematics (today's simulated cell).
    pub fn ideal() -> Self {
        Self::default()
    }

    /// Whether every source is off.
    pub fn is_ideal(&self) -> bool {
        *self == Self::ideal()
    }

    /// The error sources of a real `model` arm with magnitudes from datasheets and
    /// papers (cited at each value). Compliance needs the model's link inertials and is
    /// off for a model file without them.
    pub fn realistic(model: &RobotModel) -> Self {
        let n = model.joints();
        // Which Harmonic Drive size each joint holds. Neither Franka nor UR publishes
        // it; we take the size whose rated and peak torques match the joint's torque
        // limit (Panda 87 Nm for joints 1-4 and 12 Nm for 5-7, Franka's control
        // parameters page; UR5e 150 Nm / 28 Nm and UR10e 330 / 150 / 56 Nm from UR's
        // joint sizes): Panda 20 and 14, UR5e 25 and 14, UR10e 32, 25 and 17.
        let gear = |j: usize| match (model.name.as_str(), j) {
            ("panda", 0..=3) => HARMONIC_DRIVE_20,
            ("panda", _) => HARMONIC_DRIVE_14,
            ("ur10e", 0..=1) => HARMONIC_DRIVE_32,
            ("ur10e", 2) => HARMONIC_DRIVE_25,
            ("ur10e", _) => HARMONIC_DRIVE_17,
            (_, 0..=2) => HARMONIC_DRIVE_25,
            _ => HARMONIC_DRIVE_14,
        };
        // Encoder noise: about a third of the datasheet's ISO 9283 pose repeatability
        // (Panda ±0.1 mm, Franka datasheet; UR5e ±0.03 mm and UR10e ±0.05 mm, UR
        // e-Series datasheets) spread over the joints at a 0.6 m lever (0.9 m UR10e).
        let (repeatability_m, lever_m) = match model.name.as_str() {
            "panda" => (0.1e-3, 0.6),
            "ur10e" => (0.05e-3, 0.9),
            _ => (0.03e-3, 0.6),
        };
        let noise_rad = repeatability_m / 3.0 / (lever_m * (n as f64).sqrt());
        Self {
            compliance: model.inertials.as_ref().map(|_| ComplianceOptions {
                joints: (0..n).map(gear).collect(),
                // "A few percent": identified and catalogue masses miss cables,
                // screws and grease (assumed, no published spread).
                mass_sigma: 0.03,
                payload: sim_payload(),
                // The owner weighs the tool but not the cable dress and adapter
                // (assumed).
                payload_mass_sigma: 0.05,
                payload_com_sigma_m: 0.005,
            }),
            // Harmonic Drive CHA manual 1018854, table 54.1: lost motion < 1 arcmin,
            // hysteresis loss < 1 arcmin for ratios above 50.
            lost_motion: Some(LostMotionOptions {
                max_rad: (1.0f64 / 60.0).to_radians(),
                min_fraction: 0.3,
            }),
            // A 20-bit absolute joint encoder, the class used in harmonic-drive joint
            // modules (assumed; neither vendor publishes it).
            encoder: Some(EncoderOptions {
                resolution_rad: std::f64::consts::TAU / f64::from(1u32 << 20),
                noise_rad,
            }),
            // The ringing amplitude of the simulated robot's settling phase
            // (hardware::sim::SimOptions::settle_overshoot, 2e-4 rad), decaying at the
            // 6-10 Hz of a light arm's first structural mode (assumed); the joints are
            // read 50 ms after the arrival and the frame is the next one of a 30 fps
            // D435 colour stream (Intel D400 datasheet), 0-33 ms later.
            settling: Some(SettlingOptions {
                amplitude_rad: 2e-4,
                decay_s: 0.06,
                frequency_hz: 8.0,
                read_after_s: 0.05,
                exposure_delay_s: (0.0, 1.0 / 30.0),
            }),
            // Aluminium links: 23e-6/K (6061/A356 alloys, ASM handbook); a warm-up of
            // 8 K with a 30 min time constant (assumed; joint temperatures of UR and
            // Franka arms rise by 10-20 K in use, the links by less).
            thermal: Some(ThermalOptions {
                expansion_per_k: 23e-6,
                rise_k: 8.0,
                time_constant_s: 1800.0,
            }),
        }
    }

    /// Draws one arm from these magnitudes: true link masses and payload, lost motion
    /// per joint. `model` must be the one the magnitudes were made for.
    pub fn draw(
        &self,
        model: &RobotModel,
        rng: &mut impl Rng,
    ) -> Result<ImperfectArm, KinematicsError> {
        let n = model.joints();
        let std_normal = Normal::new(0.0, 1.0).expect("unit normal");
        let (true_inertials, true_payload) = match (&self.compliance, &model.inertials) {
            (Some(c), Some(links)) => {
                if c.joints.len() != n {
                    return Err(KinematicsError::JointCount {
                        robot: model.name.clone(),
                        expected: n,
                        actual: c.joints.len(),
                    });
                }
                let links: Vec<LinkInertial> = links
                    .iter()
                    .map(|l| LinkInertial {
                        mass_kg: l.mass_kg * factor(c.mass_sigma, rng),
                        com_m: l.com_m,
                    })
                    .collect();
                let payload = Payload {
                    mass_kg: c.payload.mass_kg * factor(c.payload_mass_sigma, rng),
                    com_m: c
                        .payload
                        .com_m
                        .map(|v| v + c.payload_com_sigma_m * std_normal.sample(rng)),
                };
                (Some(links), payload)
            }
            _ => (None, Payload::default()),
        };
        let lost_motion_rad = match &self.lost_motion {
            Some(l) => (0..n)
                .map(|_| l.max_rad * rng.random_range(l.min_fraction.min(1.0)..=1.0))
                .collect(),
            None => vec![0.0; n],
        };
        Ok(ImperfectArm {
            options: self.clone(),
            true_inertials,
            true_payload,
            lost_motion_rad,
        })
    }
}

/// `1 + sigma * N(0, 1)`, the normal draw clamped at ±3 so that no factor turns a mass
/// negative.
fn factor(sigma: f64, rng: &mut impl Rng) -> f64 {
    let n: f64 = Normal::new(0.0, 1.0).expect("unit normal").sample(rng);
    1.0 + sigma * n.clamp(-3.0, 3.0)
}

/// One arm drawn from [`ArmImperfections`] (see the module docs for the chain).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImperfectArm {
    /// The magnitudes it was drawn from.
    pub options: ArmImperfections,
    /// True link masses and centres of mass (with compliance only).
    pub true_inertials: Option<Vec<LinkInertial>>,
    /// True payload (with compliance only; else none).
    pub true_payload: Payload,
    /// Full lost-motion width per joint, rad.
    pub lost_motion_rad: Vec<f64>,
}

/// Joint states and poses of one simulated capture, with what each error source alone
/// does to the flange pose.
#[derive(Debug, Clone)]
pub struct CaptureSim {
    /// What the controller reports, rad.
    pub reported: Vec<f64>,
    /// True link-side joint angles at the exposure, rad.
    pub link: Vec<f64>,
    /// Temperature rise of the links at the exposure, K.
    pub temperature_rise_k: f64,
    /// True `t_base_ee` at the exposure.
    pub t_base_ee: Pose,
    /// Per source ([`SOURCES`] order), how far that source alone moves the flange.
    pub by_source: Vec<(&'static str, PoseError)>,
}

/// How far one flange pose is from another.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct PoseError {
    /// Distance between the flange origins, m.
    pub translation_m: f64,
    /// Angle of the relative rotation, rad.
    pub rotation_rad: f64,
}

impl PoseError {
    /// From pose `a` to pose `b`.
    pub fn between(a: &Pose, b: &Pose) -> Self {
        Self {
            translation_m: (b.translation.vector - a.translation.vector).norm(),
            rotation_rad: (b.rotation * a.rotation.inverse()).angle(),
        }
    }
}

/// Names of the sources in [`CaptureSim::by_source`] order.
pub const SOURCES: [&str; 5] = [
    "encoder",
    "settling",
    "lost_motion",
    "compliance",
    "thermal",
];

impl ImperfectArm {
    /// The ideal arm of `joints` joints: no source on.
    pub fn ideal(joints: usize) -> Self {
        Self {
            options: ArmImperfections::ideal(),
            true_inertials: None,
            true_payload: Payload::default(),
            lost_motion_rad: vec![0.0; joints],
        }
    }

    /// Whether no source is on.
    pub fn is_ideal(&self) -> bool {
        self.options.is_ideal()
    }

    /// Temperature rise of the links `t` seconds into the session, K.
    pub fn temperature_rise(&self, t: f64) -> f64 {
        match &self.options.thermal {
            Some(th) if th.time_constant_s > 0.0 => {
                th.rise_k * (1.0 - (-t.max(0.0) / th.time_constant_s).exp())
            }
            _ => 0.0,
        }
    }

    /// `mdh` with every length (a, d) grown by the thermal expansion `t` seconds into
    /// the session.
    pub fn thermal_mdh(&self, mdh: &Mdh, t: f64) -> Mdh {
        let Some(th) = &self.options.thermal else {
            return mdh.clone();
        };
        let scale = 1.0 + th.expansion_per_k * self.temperature_rise(t);
        let mut out = mdh.clone();
        for row in &mut out.rows {
            *row.get_mut(ParamKind::A) *= scale;
            *row.get_mut(ParamKind::D) *= scale;
        }
        out
    }

    /// Residual motion `since` seconds after the arrival of a move whose joints
    /// travelled in the directions `travel` (+1, -1, or 0 for a joint that did not move).
    pub fn residual(&self, since: f64, travel: &[f64]) -> Vec<f64> {
        let Some(s) = &self.options.settling else {
            return vec![0.0; travel.len()];
        };
        if !(since > 0.0) || !(s.decay_s > 0.0) {
            return vec![0.0; travel.len()];
        }
        let f = s.amplitude_rad
            * (-since / s.decay_s).exp()
            * (std::f64::consts::TAU * s.frequency_hz * since).sin();
        travel.iter().map(|d| d * f).collect()
    }

    /// The controller's reading of encoder positions `q`: noise `noise()` (standard
    /// normal samples) times the noise level, then quantisation.
    pub fn read(&self, q: &[f64], noise: &mut impl FnMut() -> f64) -> Vec<f64> {
        let Some(e) = &self.options.encoder else {
            return q.to_vec();
        };
        q.iter()
            .map(|v| {
                let v = v + e.noise_rad * noise();
                if e.resolution_rad > 0.0 {
                    (v / e.resolution_rad).round() * e.resolution_rad
                } else {
                    v
                }
            })
            .collect()
    }

    /// Lost-motion offsets for the last directions of approach `approach` (+1 / -1).
    pub fn lost_motion(&self, approach: &[f64]) -> Vec<f64> {
        approach
            .iter()
            .zip(&self.lost_motion_rad)
            .map(|(a, h)| 0.5 * h * a.signum())
            .collect()
    }

    /// Compliance deflection of a joint configuration that sits at `q_held` before the
    /// gears twist, under the gravity of the true masses and payload (solved for the
    /// deflected pose, whose torques it depends on). Zero without compliance.
    pub fn deflection(&self, mdh: &Mdh, q_held: &[f64]) -> Result<Vec<f64>, KinematicsError> {
        let (Some(c), Some(links)) = (&self.options.compliance, &self.true_inertials) else {
            return Ok(vec![0.0; q_held.len()]);
        };
        let mut delta = vec![0.0; q_held.len()];
        // Fixed point of Δ = φ(τ(q + Δ)): Δ is a few 1e-4 rad and τ changes by about
        // Δ relative, so three rounds leave an error far below a nanoradian.
        for _ in 0..3 {
            let q: Vec<f64> = q_held.iter().zip(&delta).map(|(a, b)| a + b).collect();
            let tau = gravity_torques(mdh, links, &q, &self.true_payload)?;
            delta = tau
                .iter()
                .zip(&c.joints)
                .map(|(t, k)| k.deflection(*t))
                .collect();
        }
        Ok(delta)
    }

    /// One capture at `q_target` after a move whose joints travelled in directions
    /// `travel` (0 for a joint that did not move), with last directions of approach
    /// `approach`, `t` seconds into the session. Random draws (encoder noise, exposure
    /// delay) come from `rng`.
    pub fn capture(
        &self,
        true_mdh: &Mdh,
        q_target: &[f64],
        travel: &[f64],
        approach: &[f64],
        t: f64,
        rng: &mut impl Rng,
    ) -> Result<CaptureSim, KinematicsError> {
        let std_normal = Normal::new(0.0, 1.0).expect("unit normal");
        let (t_read, t_exp) = match &self.options.settling {
            Some(s) => {
                let (lo, hi) = s.exposure_delay_s;
                let delay = if hi > lo {
                    rng.random_range(lo..hi)
                } else {
                    lo
                };
                (s.read_after_s, s.read_after_s + delay)
            }
            None => (0.0, 0.0),
        };
        let add =
            |a: &[f64], b: &[f64]| -> Vec<f64> { a.iter().zip(b).map(|(x, y)| x + y).collect() };
        let q_read = add(q_target, &self.residual(t_read, travel));
        let reported = self.read(&q_read, &mut || std_normal.sample(rng));
        let q_exp = add(q_target, &self.residual(t_exp, travel));
        let lost = self.lost_motion(approach);
        let mdh_t = self.thermal_mdh(true_mdh, t + t_exp);
        let q_held = add(&q_exp, &lost);
        let defl = self.deflection(&mdh_t, &q_held)?;
        let link = add(&q_held, &defl);
        let t_base_ee = fk(&mdh_t, &link)?;
        // Each source alone against the pose without it.
        let base = fk(true_mdh, q_target)?;
        let err = |p: Pose, reference: Pose| PoseError::between(&reference, &p);
        let by_source = vec![
            (
                "encoder",
                err(fk(true_mdh, &q_read)?, fk(true_mdh, &reported)?),
            ),
            (
                "settling",
                err(fk(true_mdh, &q_exp)?, fk(true_mdh, &q_read)?),
            ),
            (
                "lost_motion",
                err(fk(true_mdh, &add(q_target, &lost))?, base),
            ),
            (
                "compliance",
                err(
                    fk(
                        true_mdh,
                        &add(q_target, &self.deflection(true_mdh, q_target)?),
                    )?,
                    base,
                ),
            ),
            ("thermal", err(fk(&mdh_t, q_target)?, base)),
        ];
        Ok(CaptureSim {
            reported,
            link,
            temperature_rise_k: self.temperature_rise(t + t_exp),
            t_base_ee,
            by_source,
        })
    }
}

/// One arm through a session: where it was and which way each joint last approached
/// (lost motion depends on the direction of approach), so that consecutive captures
/// carry the history a real arm would.
#[derive(Debug, Clone)]
pub struct ArmSession<'a> {
    arm: &'a ImperfectArm,
    last_q: Vec<f64>,
    approach: Vec<f64>,
}

impl<'a> ArmSession<'a> {
    /// A session of `arm` starting at joints `home` (rad), every joint last approached
    /// in the positive direction.
    pub fn new(arm: &'a ImperfectArm, home: &[f64]) -> Self {
        ArmSession {
            arm,
            last_q: home.to_vec(),
            approach: vec![1.0; home.len()],
        }
    }

    /// Moves to `q_target` (rad) and captures `t` seconds into the session
    /// ([`ImperfectArm::capture`]).
    pub fn capture(
        &mut self,
        true_mdh: &Mdh,
        q_target: &[f64],
        t: f64,
        rng: &mut impl Rng,
    ) -> Result<CaptureSim, KinematicsError> {
        let travel: Vec<f64> = q_target
            .iter()
            .zip(&self.last_q)
            .map(|(a, b)| {
                if a > b {
                    1.0
                } else if a < b {
                    -1.0
                } else {
                    0.0
                }
            })
            .collect();
        for (a, t) in self.approach.iter_mut().zip(&travel) {
            if *t != 0.0 {
                *a = *t;
            }
        }
        self.last_q = q_target.to_vec();
        self.arm
            .capture(true_mdh, q_target, &travel, &self.approach, t, rng)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn stiffness_curves_are_softer_at_low_torque_and_continuous() {
        for c in [
            HARMONIC_DRIVE_14,
            HARMONIC_DRIVE_17,
            HARMONIC_DRIVE_20,
            HARMONIC_DRIVE_25,
            HARMONIC_DRIVE_32,
        ] {
            assert!(c.k1_nm_per_rad < c.k2_nm_per_rad && c.k2_nm_per_rad < c.k3_nm_per_rad);
            // Continuous at the limit torques, odd in the torque.
            for t in [c.t1_nm, c.t2_nm] {
                let (a, b) = (c.deflection(t - 1e-9), c.deflection(t + 1e-9));
                assert!((a - b).abs() < 1e-12, "{c:?} at {t}");
            }
            assert_eq!(c.deflection(-5.0), -c.deflection(5.0));
            // Not a line through the origin: the secant compliance falls with torque.
            let low = c.deflection(0.5 * c.t1_nm) / (0.5 * c.t1_nm);
            let high = c.deflection(3.0 * c.t2_nm) / (3.0 * c.t2_nm);
            assert!(low > 1.2 * high, "{c:?}: {low} vs {high}");
        }
        // The manual's worked example (size 32, T = 60 Nm): 7.15e-4 rad.
        assert!((HARMONIC_DRIVE_32.deflection(60.0) - 7.15e-4).abs() < 5e-7);
    }

    #[test]
    fn ideal_arm_changes_nothing() {
        let model = RobotModel::load("panda").unwrap();
        let arm = ArmImperfections::ideal()
            .draw(&model, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1))
            .unwrap();
        assert!(arm.is_ideal());
        let q = model.home.clone();
        let c = arm
            .capture(
                &model.nominal,
                &q,
                &[1.0; 7],
                &[1.0; 7],
                600.0,
                &mut rand_chacha::ChaCha8Rng::seed_from_u64(2),
            )
            .unwrap();
        assert_eq!(c.reported, q);
        assert_eq!(c.link, q);
        assert_eq!(c.t_base_ee, fk(&model.nominal, &q).unwrap());
        for (_, e) in c.by_source {
            assert!(e.translation_m == 0.0 && e.rotation_rad < 1e-15, "{e:?}");
        }
    }

    #[test]
    fn realistic_arm_errs_by_a_fraction_of_a_millimetre_per_source() {
        for name in ["panda", "ur5e", "ur10e"] {
            let model = RobotModel::load(name).unwrap();
            let imp = ArmImperfections::realistic(&model);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let arm = imp.draw(&model, &mut rng).unwrap();
            let n = model.joints();
            let links = arm.true_inertials.as_ref().unwrap();
            let published = model.inertials.as_ref().unwrap();
            assert!(
                links
                    .iter()
                    .zip(published)
                    .any(|(a, b)| a.mass_kg != b.mass_kg)
            );
            assert!(
                links
                    .iter()
                    .zip(published)
                    .all(|(a, b)| (a.mass_kg / b.mass_kg - 1.0).abs() <= 0.09 + 1e-12)
            );
            let q = model.home.clone();
            let c = arm
                .capture(
                    &model.nominal,
                    &q,
                    &vec![1.0; n],
                    &vec![1.0; n],
                    900.0,
                    &mut rng,
                )
                .unwrap();
            for (source, e) in &c.by_source {
                let mm = e.translation_m * 1e3;
                assert!(mm < 2.0, "{name} {source}: {mm} mm");
            }
            let total = fk(&model.nominal, &c.reported).unwrap().inverse() * c.t_base_ee;
            let mm = total.translation.vector.norm() * 1e3;
            assert!(mm > 0.01 && mm < 3.0, "{name}: total {mm} mm");
            // The compliance alone is the largest repeatable part: tens of micrometres
            // or more at home.
            let compliance = c.by_source[3].1.translation_m;
            assert!(compliance > 2e-5, "{name}: compliance {compliance} m");
            // Quantised readings.
            let step = imp.encoder.unwrap().resolution_rad;
            for v in &c.reported {
                assert!(((v / step) - (v / step).round()).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn lost_motion_follows_the_direction_of_approach() {
        let model = RobotModel::load("ur5e").unwrap();
        let mut imp = ArmImperfections::ideal();
        imp.lost_motion = ArmImperfections::realistic(&model).lost_motion;
        let arm = imp
            .draw(&model, &mut rand_chacha::ChaCha8Rng::seed_from_u64(4))
            .unwrap();
        let up = arm.lost_motion(&[1.0; 6]);
        let down = arm.lost_motion(&[-1.0; 6]);
        for j in 0..6 {
            assert!(up[j] > 0.0 && (up[j] + down[j]).abs() < 1e-18);
            assert!((up[j] - down[j] - arm.lost_motion_rad[j]).abs() < 1e-18);
            assert!(arm.lost_motion_rad[j] <= (1.0f64 / 60.0).to_radians());
        }
    }

    #[test]
    fn compliance_is_the_curve_of_the_gravity_torque_and_grows_with_the_payload() {
        let model = RobotModel::load("ur10e").unwrap();
        let mut imp = ArmImperfections::ideal();
        imp.compliance = ArmImperfections::realistic(&model).compliance;
        let mut arm = imp
            .draw(&model, &mut rand_chacha::ChaCha8Rng::seed_from_u64(5))
            .unwrap();
        let q = model.home.clone();
        let d = arm.deflection(&model.nominal, &q).unwrap();
        let q_link: Vec<f64> = q.iter().zip(&d).map(|(a, b)| a + b).collect();
        let tau = gravity_torques(
            &model.nominal,
            arm.true_inertials.as_ref().unwrap(),
            &q_link,
            &arm.true_payload,
        )
        .unwrap();
        let curves = &imp.compliance.as_ref().unwrap().joints;
        for j in 0..6 {
            assert!(
                (d[j] - curves[j].deflection(tau[j])).abs() < 1e-12,
                "joint {j}"
            );
        }
        assert!(
            d[1].abs() > 1e-4,
            "the UR10e shoulder twists by > 0.1 mrad: {}",
            d[1]
        );
        arm.true_payload.mass_kg += 5.0;
        let heavier = arm.deflection(&model.nominal, &q).unwrap();
        assert!(heavier[1].abs() > d[1].abs());
    }

    #[test]
    fn thermal_growth_scales_lengths_along_a_warm_up_curve() {
        let model = RobotModel::load("panda").unwrap();
        let mut imp = ArmImperfections::ideal();
        imp.thermal = ArmImperfections::realistic(&model).thermal;
        let arm = imp
            .draw(&model, &mut rand_chacha::ChaCha8Rng::seed_from_u64(6))
            .unwrap();
        assert_eq!(arm.temperature_rise(0.0), 0.0);
        let tau = imp.thermal.unwrap().time_constant_s;
        assert!((arm.temperature_rise(tau) - 8.0 * (1.0 - (-1.0f64).exp())).abs() < 1e-12);
        let warm = arm.thermal_mdh(&model.nominal, 1e9);
        assert!((warm.rows[2].d / model.nominal.rows[2].d - (1.0 + 23e-6 * 8.0)).abs() < 1e-12);
        assert_eq!(warm.rows[1].alpha, model.nominal.rows[1].alpha);
    }

    #[test]
    fn settling_decays_and_reading_precedes_the_exposure() {
        let model = RobotModel::load("panda").unwrap();
        let imp = ArmImperfections::realistic(&model);
        let arm = imp
            .draw(&model, &mut rand_chacha::ChaCha8Rng::seed_from_u64(7))
            .unwrap();
        let travel = [1.0, -1.0, 0.0, 1.0, 1.0, 1.0, 1.0];
        assert_eq!(arm.residual(0.0, &travel), vec![0.0; 7]);
        let early = arm.residual(0.01, &travel);
        let late = arm.residual(1.0, &travel);
        assert!(early[0].abs() > 1e-5 && late[0].abs() < 1e-10);
        assert_eq!(early[2], 0.0);
        assert_eq!(early[1], -early[0]);
    }
}
