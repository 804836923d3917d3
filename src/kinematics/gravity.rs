//! Static joint torques under gravity and the joint deflection of a linear compliance.
//!
//! Gravity acts along −z of the base frame with [`GRAVITY_M_S2`] (the arm stands upright
//! on a level base). Link `i` (the body joint `i` moves, [`LinkInertial`]) has its mass
//! at its centre of mass `p_i = t_base_frame_i * com_i`; the payload (tool, camera) sits
//! at its centre of mass in the flange frame. Joint `j` turns everything beyond it about
//! its axis (unit `z_j` through `o_j`, both in the base frame), so the torque gravity
//! exerts on it is
//!
//! ```text
//! τ_j = Σ_{i ≥ j} (z_j × (p_i − o_j)) · m_i g  =  z_j · ((S_j − M_j o_j) × g)
//! ```
//!
//! with `g = (0, 0, −9.81)`, `M_j = Σ_{i ≥ j} m_i` and `S_j = Σ_{i ≥ j} m_i p_i` (the
//! payload counted in every sum). This is `Σ J_com,iᵀ m_i g`, the negative gradient of
//! the potential energy `V = Σ m_i 9.81 z_i`: the generalised force of gravity, positive
//! where gravity would turn the joint the positive way. A joint held by a spring of
//! compliance `c_j` (rad/Nm) behind its position sensor therefore sits at
//! `Δq_j = c_j τ_j` from where the sensor says ([`deflection`]).

use super::fk::fk_all;
use super::model::{KinematicsError, LinkInertial, Mdh};
use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Standard gravity used by the static model, m/s².
pub const GRAVITY_M_S2: f64 = 9.81;

/// A payload on the flange: tool, camera, mounting plate, cables.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Payload {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Centre of mass in the flange frame, m.
    pub com_m: [f64; 3],
}

impl Payload {
    /// Checks that the mass is finite and not negative and the centre of mass finite;
    /// the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.mass_kg.is_finite() && self.mass_kg >= 0.0) {
            return Err(format!(
                "payload mass {} kg must be finite and >= 0",
                self.mass_kg
            ));
        }
        if !self.com_m.iter().all(|v| v.is_finite()) {
            return Err(format!(
                "payload centre of mass {:?} m must be finite",
                self.com_m
            ));
        }
        Ok(())
    }
}

/// Static joint torques of gravity at joints `q` (Nm, one per joint, the module docs'
/// sign): links `inertials` (one per joint row of `mdh`) plus `payload`.
pub fn gravity_torques(
    mdh: &Mdh,
    inertials: &[LinkInertial],
    q: &[f64],
    payload: &Payload,
) -> Result<Vec<f64>, KinematicsError> {
    let n = mdh.joints();
    if inertials.len() != n {
        return Err(KinematicsError::InertialCount {
            expected: n,
            actual: inertials.len(),
        });
    }
    let frames = fk_all(mdh, q)?;
    let g = Vector3::new(0.0, 0.0, -GRAVITY_M_S2);
    let at =
        |frame: usize, com: &[f64; 3]| (frames[frame] * Point3::new(com[0], com[1], com[2])).coords;
    // Suffix sums from the payload inwards: M_j and S_j of the module docs.
    let mut mass = payload.mass_kg;
    let mut moment = payload.mass_kg * at(n, &payload.com_m);
    let mut tau = vec![0.0; n];
    for j in (0..n).rev() {
        mass += inertials[j].mass_kg;
        moment += inertials[j].mass_kg * at(j, &inertials[j].com_m);
        let axis = frames[j].rotation * Vector3::z();
        let origin = frames[j].translation.vector;
        tau[j] = axis.dot(&(moment - mass * origin).cross(&g));
    }
    Ok(tau)
}

/// Deflection `Δq_j = c_j τ_j` of joints with linear compliances `compliance` (rad/Nm)
/// under torques `torques` (Nm); a joint without a compliance entry does not deflect.
pub fn deflection(compliance: &[f64], torques: &[f64]) -> Vec<f64> {
    torques
        .iter()
        .enumerate()
        .map(|(j, t)| compliance.get(j).copied().unwrap_or(0.0) * t)
        .collect()
}

/// A calibrated arm's joint deflection under gravity: where the arm stands for an
/// encoder reading, and which reading puts it at a wanted configuration. The torques
/// are computed on `nominal` (the table the calibration started from), as the solver
/// computed them.
#[derive(Debug, Clone, PartialEq)]
pub struct Sag {
    /// Compliance per joint, rad/Nm.
    pub compliance: Vec<f64>,
    /// The chain the gravity torques are computed on.
    pub nominal: Mdh,
    /// Link masses and centres of mass, one per joint.
    pub inertials: Vec<LinkInertial>,
    /// What the flange carries.
    pub payload: Payload,
}

/// Fixed-point rounds of [`Sag::encoder_joints`]: each shrinks the error by the
/// product of compliance and torque gradient (about 1e-3 on a light arm), so a few
/// are exact to machine precision.
const SAG_ROUNDS: usize = 6;

impl Sag {
    /// The joints the arm stands at where its encoders read `q`: `q + c ⊙ τ(q)`.
    pub fn arm_joints(&self, q: &[f64]) -> Result<Vec<f64>, KinematicsError> {
        let tau = gravity_torques(&self.nominal, &self.inertials, q, &self.payload)?;
        Ok(q.iter()
            .zip(deflection(&self.compliance, &tau))
            .map(|(q, d)| q + d)
            .collect())
    }

    /// The encoder reading at which the arm stands at `q_arm` (the inverse of
    /// [`Sag::arm_joints`]): `q = q_arm − c ⊙ τ(q)`, by fixed-point iteration.
    pub fn encoder_joints(&self, q_arm: &[f64]) -> Result<Vec<f64>, KinematicsError> {
        let mut q = q_arm.to_vec();
        for _ in 0..SAG_ROUNDS {
            let tau = gravity_torques(&self.nominal, &self.inertials, &q, &self.payload)?;
            q = q_arm
                .iter()
                .zip(deflection(&self.compliance, &tau))
                .map(|(q, d)| q - d)
                .collect();
        }
        Ok(q)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{RobotModel, builtin_models};
    use rand::{Rng, SeedableRng};

    /// Potential energy of the links and the payload, J.
    fn potential(mdh: &Mdh, links: &[LinkInertial], q: &[f64], payload: &Payload) -> f64 {
        let frames = fk_all(mdh, q).unwrap();
        let height = |f: usize, c: &[f64; 3]| (frames[f] * Point3::new(c[0], c[1], c[2])).z;
        let n = mdh.joints();
        let links: f64 = links
            .iter()
            .enumerate()
            .map(|(i, l)| l.mass_kg * height(i, &l.com_m))
            .sum();
        GRAVITY_M_S2 * (links + payload.mass_kg * height(n, &payload.com_m))
    }

    fn random_q(m: &RobotModel, rng: &mut impl Rng) -> Vec<f64> {
        m.limits
            .iter()
            .map(|l| rng.random_range(l.lower..l.upper))
            .collect()
    }

    #[test]
    fn torques_are_minus_the_gradient_of_the_potential_energy() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let payload = Payload {
            mass_kg: 1.3,
            com_m: [0.02, -0.01, 0.06],
        };
        for name in builtin_models() {
            let m = RobotModel::load(name).unwrap();
            let links = m
                .inertials
                .clone()
                .expect("built-in models carry inertials");
            for _ in 0..20 {
                let q = random_q(&m, &mut rng);
                let tau = gravity_torques(&m.nominal, &links, &q, &payload).unwrap();
                let h = 1e-6;
                for j in 0..q.len() {
                    let (mut qp, mut qm) = (q.clone(), q.clone());
                    qp[j] += h;
                    qm[j] -= h;
                    let dv = (potential(&m.nominal, &links, &qp, &payload)
                        - potential(&m.nominal, &links, &qm, &payload))
                        / (2.0 * h);
                    // Central difference of a smooth function of size ~100 J: error
                    // O(h²) plus rounding ~1e-14 * 100 / h ≈ 1e-6 Nm.
                    assert!(
                        (tau[j] + dv).abs() < 1e-5 * (1.0 + dv.abs()),
                        "{name} joint {}: torque {} vs -dV/dq {}",
                        j + 1,
                        tau[j],
                        -dv
                    );
                }
            }
        }
    }

    #[test]
    fn encoder_joints_invert_arm_joints() {
        let panda = RobotModel::load("panda").unwrap();
        let sag = Sag {
            compliance: vec![1e-4, 5e-5, 1e-4, 5e-5, 2e-4, 2e-4, 2e-4],
            nominal: panda.nominal.clone(),
            inertials: panda.inertials.clone().unwrap(),
            payload: Payload {
                mass_kg: 1.0,
                com_m: [0.02, 0.0, 0.06],
            },
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        for _ in 0..10 {
            let q = random_q(&panda, &mut rng);
            let arm = sag.arm_joints(&q).unwrap();
            assert!(
                arm.iter().zip(&q).any(|(a, b)| (a - b).abs() > 1e-4),
                "it sags"
            );
            let back = sag.encoder_joints(&arm).unwrap();
            for (a, b) in back.iter().zip(&q) {
                assert!((a - b).abs() < 1e-12, "{a} vs {b}");
            }
        }
    }

    #[test]
    fn a_vertical_axis_carries_no_gravity_torque() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        let payload = Payload {
            mass_kg: 2.0,
            com_m: [0.05, 0.0, 0.1],
        };
        let panda = RobotModel::load("panda").unwrap();
        let links = panda.inertials.clone().unwrap();
        for _ in 0..10 {
            let mut q = random_q(&panda, &mut rng);
            let tau = gravity_torques(&panda.nominal, &links, &q, &payload).unwrap();
            // Joint 1 turns about the base z axis at every pose.
            assert!(tau[0].abs() < 1e-9, "joint 1: {}", tau[0]);
            // With joint 2 at zero, joint 3's axis is vertical too.
            q[1] = 0.0;
            let tau = gravity_torques(&panda.nominal, &links, &q, &payload).unwrap();
            assert!(tau[2].abs() < 1e-9, "joint 3 at q2 = 0: {}", tau[2]);
            assert!(tau[1].abs() > 1e-3, "joint 2 still carries the arm");
        }
    }

    #[test]
    fn the_payload_adds_its_weight_times_its_lever_arm() {
        let ur = RobotModel::load("ur5e").unwrap();
        let links = ur.inertials.clone().unwrap();
        let q = ur.home.clone();
        let bare = gravity_torques(&ur.nominal, &links, &q, &Payload::default()).unwrap();
        let payload = Payload {
            mass_kg: 1.5,
            com_m: [0.0, 0.0, 0.08],
        };
        let loaded = gravity_torques(&ur.nominal, &links, &q, &payload).unwrap();
        // The payload alone: a point mass at its centre of mass.
        let frames = fk_all(&ur.nominal, &q).unwrap();
        let p = frames[6] * Point3::new(0.0, 0.0, 0.08);
        for j in 0..6 {
            let axis = frames[j].rotation * Vector3::z();
            let arm = p.coords - frames[j].translation.vector;
            let expected = axis.dot(&arm.cross(&Vector3::new(0.0, 0.0, -1.5 * GRAVITY_M_S2)));
            assert!(
                (loaded[j] - bare[j] - expected).abs() < 1e-9,
                "joint {}: {} vs {}",
                j + 1,
                loaded[j] - bare[j],
                expected
            );
        }
        // At UR's home the upper arm stands up and the forearm is level: the shoulder
        // and the elbow each hold the forearm, the wrist and the payload (about 20 Nm).
        assert!(
            loaded[1].abs() > 10.0 && loaded[2].abs() > 10.0,
            "{loaded:?}"
        );
        assert!(
            (loaded[1] - bare[1]).abs() > 1.5 * GRAVITY_M_S2 * 0.3,
            "{loaded:?}"
        );
    }

    #[test]
    fn deflection_is_compliance_times_torque_and_counts_are_checked() {
        assert_eq!(
            deflection(&[1e-4, 2e-4], &[10.0, -5.0, 3.0]),
            vec![1e-3, -1e-3, 0.0]
        );
        let panda = RobotModel::load("panda").unwrap();
        let links = panda.inertials.clone().unwrap();
        let err = gravity_torques(
            &panda.nominal,
            &links[..6],
            &panda.home,
            &Payload::default(),
        )
        .unwrap_err();
        assert!(matches!(
            err,
            KinematicsError::InertialCount {
                expected: 7,
                actual: 6
            }
        ));
        assert!(
            Payload {
                mass_kg: -1.0,
                com_m: [0.0; 3]
            }
            .validate()
            .is_err()
        );
        assert!(
            Payload {
                mass_kg: 1.0,
                com_m: [f64::NAN, 0.0, 0.0]
            }
            .validate()
            .unwrap_err()
            .contains("centre of mass")
        );
    }
}
