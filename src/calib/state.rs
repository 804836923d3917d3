//! The solver's state and its explicit parameter layout.
//!
//! [`State`] holds every quantity a method may estimate, in physical form: the MDH table,
//! `t_ee_cam`, intrinsics, `t_base_board` per placement and `t_cam_board` per
//! observation. [`Layout`] lists the scalar parameters by name (`joint3.alpha`,
//! `hand_eye.tx`, `intrinsics.fx`, `board2.rz`, `image5.tx`, `joint2.compliance`) with
//! a free/fixed flag and the reason a fixed one is fixed. Only free parameters get a
//! column in Jacobians, normal equations and covariances, and every report indexes
//! through the layout.
//!
//! Pose blocks are updated by box-plus (see [`crate::geometry::perturb`]): `rx, ry, rz`
//! rotate about the parent frame's axes (radians), `tx, ty, tz` translate in the parent
//! frame (metres). Hand-eye's parent is the flange, a board's is the base, an image
//! pose's is the camera.

use crate::camera_model::{INTRINSIC_NAMES, Intrinsics};
use crate::geometry::{Pose, perturb};
use crate::kinematics::{Mdh, ParamKind};
use nalgebra::{DVector, Vector3, Vector6};

/// Everything a method can estimate.
#[derive(Debug, Clone)]
pub struct State {
    /// Kinematics (absolute values).
    pub mdh: Mdh,
    /// `t_ee_cam`.
    pub t_ee_cam: Pose,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
    /// `t_base_board` per placement.
    pub boards: Vec<Pose>,
    /// `t_cam_board` per observation (paper methods, evaluation).
    pub image_poses: Vec<Pose>,
    /// Robot pose error `ξ = (ρ, φ)` per observation (flange frame; metres, radians;
    /// see [`super::pose_error`]); empty when the method takes the poses as exact.
    pub pose_errors: Vec<Vector6<f64>>,
    /// Joint compliance `c_j`, rad/Nm, one per joint (empty: a rigid arm): the arm
    /// stands at `q + c ⊙ τ(q)` where its encoders read `q` and gravity loads its
    /// joints with torques `τ(q)` ([`super::Problem::gravity_torques`]).
    pub compliance: Vec<f64>,
}

/// Which physical quantity a scalar parameter is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ParamId {
    /// Kinematic parameter `(row, kind)`.
    Kin(usize, ParamKind),
    /// Hand-eye component 0..6 (rx, ry, rz, tx, ty, tz).
    HandEye(usize),
    /// Intrinsic 0..9 in [`INTRINSIC_NAMES`] order.
    Intrinsic(usize),
    /// Board pose component of a placement.
    Board(usize, usize),
    /// Per-observation `t_cam_board` component.
    Image(usize, usize),
    /// Compliance of a joint (0-based), rad/Nm.
    Compliance(usize),
}

/// Names of the six pose components.
pub const POSE_NAMES: [&str; 6] = ["rx", "ry", "rz", "tx", "ty", "tz"];

/// One scalar parameter of the layout.
#[derive(Debug, Clone)]
pub struct ParamInfo {
    /// What it is.
    pub id: ParamId,
    /// Report name.
    pub name: String,
    /// Column in the free set, if free.
    pub column: Option<usize>,
    /// Why it is held fixed.
    pub fixed_reason: Option<String>,
}

/// The parameter layout: every parameter of a method, free or fixed.
#[derive(Debug, Clone)]
pub struct Layout {
    /// In processing order (boards, hand-eye, intrinsics, image poses, kinematics).
    pub params: Vec<ParamInfo>,
    /// Free-column lookups for the hot loops.
    pub kin_cols: Vec<Option<usize>>,
    /// Hand-eye columns.
    pub he_cols: [Option<usize>; 6],
    /// Intrinsics columns.
    pub intr_cols: [Option<usize>; 9],
    /// Board pose columns per placement.
    pub board_cols: Vec<[Option<usize>; 6]>,
    /// Image pose columns per observation.
    pub image_cols: Vec<[Option<usize>; 6]>,
    /// Compliance columns per joint (empty when the method has no compliance block).
    pub compliance_cols: Vec<Option<usize>>,
    /// Number of free parameters.
    pub n_free: usize,
    /// `Mdh::parameters()` order, cached.
    pub kin_params: Vec<(usize, ParamKind)>,
}

/// Which blocks a method estimates.
#[derive(Debug, Clone, Copy)]
pub struct Blocks {
    /// Kinematic offsets (subject to identifiability or a preset).
    pub kinematics: bool,
    /// Hand-eye transform.
    pub hand_eye: bool,
    /// Intrinsics and distortion.
    pub intrinsics: bool,
    /// One board pose per placement.
    pub boards: bool,
    /// One camera-board pose per observation.
    pub image_poses: bool,
    /// Joint compliance under gravity (one per joint; needs the model's link inertials).
    pub compliance: bool,
}

impl Blocks {
    /// Nothing estimated (evaluating a given state).
    pub const NONE: Blocks = Blocks {
        kinematics: false,
        hand_eye: false,
        intrinsics: false,
        boards: false,
        image_poses: false,
        compliance: false,
    };
    /// The blocks of `ba`: everything but per-image poses and joint compliance.
    pub const BA: Blocks = Blocks {
        kinematics: true,
        hand_eye: true,
        intrinsics: true,
        boards: true,
        image_poses: false,
        compliance: false,
    };
}

impl Layout {
    /// All parameters of the blocks, free unless `fixed(id)` returns a reason.
    pub fn new(
        mdh: &Mdh,
        placements: usize,
        observations: usize,
        blocks: Blocks,
        fixed: &dyn Fn(ParamId) -> Option<String>,
    ) -> Self {
        let kin_params = mdh.parameters();
        let mut ids: Vec<(ParamId, String, Option<String>)> = Vec::new();
        let not_estimated = |what: &str| Some(format!("{what} not estimated by this method"));
        for p in 0..placements {
            for (k, n) in POSE_NAMES.iter().enumerate() {
                ids.push((
                    ParamId::Board(p, k),
                    format!("board{p}.{n}"),
                    if blocks.boards {
                        None
                    } else {
                        not_estimated("board poses")
                    },
                ));
            }
        }
        for (k, n) in POSE_NAMES.iter().enumerate() {
            ids.push((
                ParamId::HandEye(k),
                format!("hand_eye.{n}"),
                if blocks.hand_eye {
                    None
                } else {
                    not_estimated("hand-eye")
                },
            ));
        }
        for (k, n) in INTRINSIC_NAMES.iter().enumerate() {
            ids.push((
                ParamId::Intrinsic(k),
                format!("intrinsics.{n}"),
                if blocks.intrinsics {
                    None
                } else {
                    not_estimated("intrinsics")
                },
            ));
        }
        if blocks.image_poses {
            for o in 0..observations {
                for (k, n) in POSE_NAMES.iter().enumerate() {
                    ids.push((ParamId::Image(o, k), format!("image{o}.{n}"), None));
                }
            }
        }
        for (row, kind) in &kin_params {
            ids.push((
                ParamId::Kin(*row, *kind),
                mdh.param_name(*row, *kind),
                if blocks.kinematics {
                    None
                } else {
                    Some("kinematics held at nominal by this method".into())
                },
            ));
        }
        // Last: where a compliance and a kinematic offset explain the same motion, the
        // compliance is the one found redundant.
        let compliance_joints = if blocks.compliance { mdh.joints() } else { 0 };
        for j in 0..compliance_joints {
            ids.push((
                ParamId::Compliance(j),
                format!("{}.compliance", mdh.row_name(j)),
                None,
            ));
        }
        let mut layout = Layout {
            params: Vec::with_capacity(ids.len()),
            kin_cols: vec![None; kin_params.len()],
            he_cols: [None; 6],
            intr_cols: [None; 9],
            board_cols: vec![[None; 6]; placements],
            image_cols: vec![[None; 6]; observations],
            compliance_cols: vec![None; compliance_joints],
            n_free: 0,
            kin_params,
        };
        for (id, name, reason) in ids {
            let reason = reason.or_else(|| fixed(id));
            layout.params.push(ParamInfo {
                id,
                name,
                column: None,
                fixed_reason: reason,
            });
        }
        layout.reindex();
        layout
    }

    /// Recomputes the free columns after `fixed_reason` changes.
    pub fn reindex(&mut self) {
        let mut col = 0;
        self.kin_cols.iter_mut().for_each(|c| *c = None);
        self.he_cols = [None; 6];
        self.intr_cols = [None; 9];
        self.board_cols.iter_mut().for_each(|c| *c = [None; 6]);
        self.image_cols.iter_mut().for_each(|c| *c = [None; 6]);
        self.compliance_cols.iter_mut().for_each(|c| *c = None);
        for p in &mut self.params {
            if p.fixed_reason.is_some() {
                p.column = None;
                continue;
            }
            p.column = Some(col);
            match p.id {
                ParamId::Kin(row, kind) => {
                    if let Some(i) = self.kin_params.iter().position(|x| *x == (row, kind)) {
                        self.kin_cols[i] = Some(col);
                    }
                }
                ParamId::HandEye(k) => self.he_cols[k] = Some(col),
                ParamId::Intrinsic(k) => self.intr_cols[k] = Some(col),
                ParamId::Board(b, k) => self.board_cols[b][k] = Some(col),
                ParamId::Image(o, k) => self.image_cols[o][k] = Some(col),
                ParamId::Compliance(j) => self.compliance_cols[j] = Some(col),
            }
            col += 1;
        }
        self.n_free = col;
    }

    /// Fixes a parameter with a reason.
    pub fn fix(&mut self, index: usize, reason: String) {
        self.params[index].fixed_reason = Some(reason);
    }

    /// Free parameters in column order.
    pub fn free(&self) -> impl Iterator<Item = &ParamInfo> {
        self.params.iter().filter(|p| p.column.is_some())
    }

    /// Applies a step `delta` (one entry per free column) to a state.
    pub fn apply(&self, state: &State, delta: &DVector<f64>) -> State {
        let mut s = state.clone();
        let get = |c: Option<usize>| c.map(|c| delta[c]).unwrap_or(0.0);
        for (i, (row, kind)) in self.kin_params.iter().enumerate() {
            *s.mdh.rows[*row].get_mut(*kind) += get(self.kin_cols[i]);
        }
        let step = |cols: &[Option<usize>; 6], p: &Pose| {
            if cols.iter().all(Option::is_none) {
                return *p;
            }
            let w = Vector3::new(get(cols[0]), get(cols[1]), get(cols[2]));
            let v = Vector3::new(get(cols[3]), get(cols[4]), get(cols[5]));
            perturb(p, &w, &v)
        };
        // Hand-eye's parent frame is the flange: box-plus on t_ee_cam directly.
        s.t_ee_cam = step(&self.he_cols, &state.t_ee_cam);
        let mut a = state.intrinsics.to_array();
        for (k, v) in a.iter_mut().enumerate() {
            *v += get(self.intr_cols[k]);
        }
        s.intrinsics = Intrinsics::from_array(&a);
        for (b, pose) in s.boards.iter_mut().enumerate() {
            *pose = step(&self.board_cols[b], pose);
        }
        for (o, pose) in s.image_poses.iter_mut().enumerate() {
            if o < self.image_cols.len() {
                *pose = step(&self.image_cols[o], pose);
            }
        }
        if self.compliance_cols.iter().any(Option::is_some) {
            s.compliance.resize(self.compliance_cols.len(), 0.0);
            for (c, col) in s.compliance.iter_mut().zip(&self.compliance_cols) {
                *c += get(*col);
            }
        }
        s
    }

    /// Name of a free column.
    pub fn column_name(&self, col: usize) -> &str {
        self.params
            .iter()
            .find(|p| p.column == Some(col))
            .map(|p| p.name.as_str())
            .unwrap_or("?")
    }
}
