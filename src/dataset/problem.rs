//! A dataset as a calibration problem: the captures the solvers can use, and the
//! reason for each one they cannot.

use super::Dataset;
use crate::calib::{Observation, Problem, Skipped, Split};
use crate::kinematics::RobotModel;

impl Problem {
    /// Builds a problem from a dataset and per-capture corners (`None`: no board
    /// found). Captures that cannot be used are listed with the reason, never
    /// silently dropped; placements are renumbered densely.
    pub fn from_dataset(
        ds: &Dataset,
        model: RobotModel,
        corners: Vec<Option<Vec<[f64; 2]>>>,
    ) -> (Self, Vec<Skipped>) {
        let mut skipped = Vec::new();
        let mut observations = Vec::new();
        let n = ds.board.corner_count();
        for (c, corners) in ds.captures.iter().zip(corners) {
            let skip = |reason: String| Skipped {
                id: c.id.clone(),
                reason,
            };
            let Some(corners) = corners else {
                skipped.push(skip("no complete board detected".into()));
                continue;
            };
            if corners.len() != n {
                skipped.push(skip(format!(
                    "{} corners detected, the board has {n}",
                    corners.len()
                )));
                continue;
            }
            if let Some(q) = &c.joints
                && let Err(e) = model.check_joints(q)
            {
                skipped.push(skip(e.to_string()));
                continue;
            }
            let flange_pose = match &c.flange_pose {
                Some(m) => match crate::geometry::pose_from_rows(m) {
                    Ok(p) => Some(p),
                    Err(e) => {
                        skipped.push(skip(format!("flange_pose: {e}")));
                        continue;
                    }
                },
                None => None,
            };
            observations.push(Observation {
                id: c.id.clone(),
                placement: c.placement,
                split: c.split,
                joints: c.joints.clone(),
                flange_pose,
                corners,
                depth: None,
                reversed: false,
            });
        }
        // Placements need two training captures to tie the board to the arm's motion.
        let max_p = observations
            .iter()
            .map(|o| o.placement + 1)
            .max()
            .unwrap_or(0);
        let mut train_count = vec![0usize; max_p];
        for o in &observations {
            if o.split == Split::Train {
                train_count[o.placement] += 1;
            }
        }
        let mut remap = vec![None; max_p];
        let mut next = 0;
        for (p, count) in train_count.iter().enumerate() {
            if *count >= 2 {
                remap[p] = Some(next);
                next += 1;
            }
        }
        observations.retain_mut(|o| match remap[o.placement] {
            Some(p) => {
                o.placement = p;
                true
            }
            None => {
                skipped.push(Skipped {
                    id: o.id.clone(),
                    reason: format!(
                        "placement {} has fewer than 2 usable training captures",
                        o.placement
                    ),
                });
                false
            }
        });
        let problem = Problem {
            model,
            board: ds.board,
            image: ds.camera,
            observations,
            placements: next,
            object_points: ds.board.object_points(),
            tracker: Vec::new(),
            payload: ds.payload.unwrap_or_default(),
        };
        (problem, skipped)
    }
}
