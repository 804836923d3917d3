//! How much a capture would tell the calibration: Bayesian D-optimal selection.
//!
//! The maximum-likelihood problem of [`crate::calib`] (kinematic offsets, hand-eye,
//! intrinsics, the board pose) is linearised at the current estimate with the corners
//! a candidate pose is predicted to see; [`crate::calib::ba_evaluate`] gives its
//! information `JᵀJ / σ²` (σ: corner noise, pixels). The gauge freedoms of the problem
//! (joint 1's offsets against the board pose, the flange row against the hand-eye) make
//! `JᵀJ` singular for any set of poses, so a weak Gaussian prior on every parameter
//! (the uncertainty of the nominal values) is added. In the prior-whitened
//! coordinates `x' = x / σ_prior` the prior is the identity and a set of poses S scores
//! `log det(I + Σ_{c∈S} S Jcᵀ Jc S / σ²)`, which is the (negative) log volume of the
//! posterior uncertainty ellipsoid. Greedy selection adds the candidate of largest
//! gain `log det(A + I_c) - log det(A)`; the criterion is monotone submodular, so greedy
//! is within (1 - 1/e) of the best set of the same size.

use crate::calib::{Blocks, Layout, Loss, ParamId, Problem, State, ba_evaluate};
use crate::camera_model::Intrinsics;
use crate::dataset::{Capture, DATASET_FORMAT, Dataset, Split};
use crate::geometry::Pose;
use crate::kinematics::{Mdh, RobotModel};
use crate::target::{BoardSpec, ImageSize};
use nalgebra::{DMatrix, DVector};

/// Prior standard deviations of the parameters (how far the truth may be from the
/// estimate) and the corner noise. Metres, radians, pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PriorOptions {
    /// Kinematic lengths (a, d), metres.
    pub kin_length: f64,
    /// Kinematic angles (alpha, beta, theta), radians.
    pub kin_angle: f64,
    /// Hand-eye rotation, radians.
    pub hand_eye_rotation: f64,
    /// Hand-eye translation, metres.
    pub hand_eye_translation: f64,
    /// Focal lengths, as a fraction of the focal length.
    pub focal_fraction: f64,
    /// Principal point, pixels.
    pub principal_px: f64,
    /// Radial distortion coefficients k1, k2, k3.
    pub radial: f64,
    /// Tangential distortion coefficients p1, p2.
    pub tangential: f64,
    /// Board rotation, radians.
    pub board_rotation: f64,
    /// Board translation, metres.
    pub board_translation: f64,
    /// Corner detection noise, pixels.
    pub corner_noise_px: f64,
}

impl Default for PriorOptions {
    fn default() -> Self {
        Self {
            kin_length: 2e-3,
            kin_angle: 2e-3,
            hand_eye_rotation: 0.03,
            hand_eye_translation: 0.01,
            focal_fraction: 0.02,
            principal_px: 10.0,
            radial: 0.1,
            tangential: 0.005,
            board_rotation: 0.05,
            board_translation: 0.02,
            corner_noise_px: 0.5,
        }
    }
}

/// The linearised calibration problem at the current estimate.
#[derive(Debug, Clone)]
pub struct InformationModel {
    model: RobotModel,
    board: BoardSpec,
    image: ImageSize,
    state: State,
    layout: Layout,
    scale: DVector<f64>,
    noise2: f64,
}

impl InformationModel {
    /// Sets up the problem for one board placement with all blocks free.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        model: &RobotModel,
        mdh: &Mdh,
        t_ee_cam: &Pose,
        intrinsics: &Intrinsics,
        board: BoardSpec,
        image: ImageSize,
        t_base_board: &Pose,
        prior: &PriorOptions,
    ) -> Self {
        let blocks = Blocks {
            kinematics: true,
            hand_eye: true,
            intrinsics: true,
            boards: true,
            image_poses: false,
            compliance: false,
        };
        let layout = Layout::new(mdh, 1, 0, blocks, &|_| None);
        let mut scale = DVector::zeros(layout.n_free);
        for p in &layout.params {
            let Some(c) = p.column else { continue };
            scale[c] = match p.id {
                ParamId::Kin(_, kind) => {
                    if kind.is_angle() {
                        prior.kin_angle
                    } else {
                        prior.kin_length
                    }
                }
                ParamId::HandEye(k) if k < 3 => prior.hand_eye_rotation,
                ParamId::HandEye(_) => prior.hand_eye_translation,
                ParamId::Intrinsic(k) => match k {
                    0 => prior.focal_fraction * intrinsics.fx,
                    1 => prior.focal_fraction * intrinsics.fy,
                    2 | 3 => prior.principal_px,
                    6 | 7 => prior.tangential,
                    _ => prior.radial,
                },
                ParamId::Board(_, k) if k < 3 => prior.board_rotation,
                ParamId::Board(_, _) | ParamId::Image(_, _) => prior.board_translation,
                // Not in this layout (no compliance block); a light arm's joint
                // compliance is of the order of 1e-4 rad/Nm.
                ParamId::Compliance(_) => 1e-4,
            };
        }
        let state = State {
            mdh: mdh.clone(),
            t_ee_cam: *t_ee_cam,
            intrinsics: *intrinsics,
            boards: vec![*t_base_board],
            image_poses: vec![],
            pose_errors: vec![],
            compliance: Vec::new(),
        };
        Self {
            model: model.clone(),
            board,
            image,
            state,
            layout,
            scale,
            noise2: prior.corner_noise_px.powi(2).max(1e-12),
        }
    }

    /// Number of parameters.
    pub fn dim(&self) -> usize {
        self.layout.n_free
    }

    /// Prior-whitened information `S JᵀJ S / σ²` of captures at these joints seeing
    /// these corners (one matrix per capture).
    pub fn information(&self, views: &[(Vec<f64>, Vec<[f64; 2]>)]) -> Vec<DMatrix<f64>> {
        if views.is_empty() {
            return Vec::new();
        }
        // Through the dataset path (the stable interface of `calib`); a placement needs
        // two training captures, so a single view is paired with a copy of itself.
        let mut captures: Vec<Capture> = views
            .iter()
            .enumerate()
            .map(|(i, (q, corners))| Capture {
                id: format!("c{i}"),
                placement: 0,
                split: Split::Train,
                joints: Some(q.clone()),
                flange_pose: None,
                image: format!("c{i}.png"),
                depth: None,
                corners: Some(corners.clone()),
            })
            .collect();
        if captures.len() == 1 {
            let mut copy = captures[0].clone();
            copy.id = "copy".into();
            copy.image = "copy.png".into();
            captures.push(copy);
        }
        let corners = captures.iter().map(|c| c.corners.clone()).collect();
        let ds = Dataset {
            format: DATASET_FORMAT.into(),
            robot: self.model.name.clone(),
            board: self.board,
            camera: self.image,
            nominal: None,
            payload: None,
            captures,
        };
        let (problem, _) = Problem::from_dataset(&ds, self.model.clone(), corners);
        let mask = vec![vec![true; problem.object_points.len()]; problem.observations.len()];
        let n = self.layout.n_free;
        (0..views.len())
            .map(|i| {
                let id = format!("c{i}");
                let Some(o) = problem.observations.iter().position(|ob| ob.id == id) else {
                    return DMatrix::zeros(n, n);
                };
                let (lin, _) = ba_evaluate(
                    &problem,
                    &[o],
                    &self.state,
                    &self.layout,
                    Loss::None,
                    &mask,
                    true,
                );
                let mut m = lin.jtj;
                for i in 0..m.nrows() {
                    for j in 0..m.ncols() {
                        m[(i, j)] *= self.scale[i] * self.scale[j] / self.noise2;
                    }
                }
                m
            })
            .collect()
    }
}

/// `log det` of a symmetric positive definite matrix, `None` if it is not.
pub fn log_det(m: &DMatrix<f64>) -> Option<f64> {
    let c = m.clone().cholesky()?;
    Some(c.l_dirty().diagonal().iter().map(|d| 2.0 * d.ln()).sum())
}

/// Greedy D-optimal selection of `count` of the candidates' information matrices,
/// starting from the prior `I` plus `base` (already captured poses). `admissible(chosen,
/// c)` may veto a candidate given the ones chosen so far. Returns `(index, gain)` in
/// the order chosen; fewer than `count` if the candidates run out.
pub fn greedy_select(
    infos: &[DMatrix<f64>],
    base: Option<&DMatrix<f64>>,
    count: usize,
    admissible: &dyn Fn(&[usize], usize) -> bool,
) -> Vec<(usize, f64)> {
    let Some(n) = infos.first().map(|m| m.nrows()) else {
        return Vec::new();
    };
    let mut a = DMatrix::<f64>::identity(n, n);
    if let Some(b) = base {
        a += b;
    }
    let mut current = log_det(&a).unwrap_or(0.0);
    let mut chosen: Vec<usize> = Vec::new();
    let mut out = Vec::new();
    while out.len() < count {
        let mut best: Option<(usize, f64)> = None;
        for (c, info) in infos.iter().enumerate() {
            if chosen.contains(&c) || !admissible(&chosen, c) {
                continue;
            }
            let Some(ld) = log_det(&(&a + info)) else {
                continue;
            };
            if best.is_none_or(|(_, g)| ld - current > g) {
                best = Some((c, ld - current));
            }
        }
        let Some((c, gain)) = best else { break };
        a += &infos[c];
        current += gain;
        chosen.push(c);
        out.push((c, gain));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn greedy_prefers_new_directions() {
        // Three candidates: two identical, one informing another direction.
        let mut a = DMatrix::zeros(2, 2);
        a[(0, 0)] = 10.0;
        let mut b = DMatrix::zeros(2, 2);
        b[(1, 1)] = 5.0;
        let infos = vec![a.clone(), a, b];
        let got = greedy_select(&infos, None, 2, &|_, _| true);
        assert_eq!(got[0].0, 0);
        assert_eq!(got[1].0, 2, "{got:?}");
        assert!((got[0].1 - 11f64.ln()).abs() < 1e-12);
        assert!((got[1].1 - 6f64.ln()).abs() < 1e-12);
        // A veto is honoured.
        let got = greedy_select(&infos, None, 3, &|_, c| c != 2);
        assert_eq!(got.iter().map(|g| g.0).collect::<Vec<_>>(), vec![0, 1]);
        assert!(log_det(&DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0])).is_none());
    }
}
