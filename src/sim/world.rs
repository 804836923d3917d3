//! The simulated cell: true robot, camera, boards, and a simple view sampler.

use crate::camera_model::Intrinsics;
use crate::geometry::{Pose, rot_zyx};
use crate::kinematics::{IkOptions, Mdh, ParamKind, RobotModel, fk, fk_all, solve_ik};
use crate::target::{BoardSpec, ImageSize};
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// Tunables of a simulated cell. Lengths in metres, angles in radians.
#[derive(Debug, Clone)]
pub struct WorldOptions {
    /// Robot model name or file.
    pub robot: String,
    /// Number of board placements.
    pub placements: usize,
    /// Standard deviation of true length offsets (a, d), metres.
    pub length_sigma: f64,
    /// Standard deviation of true twist offsets (alpha, beta), radians.
    pub twist_sigma: f64,
    /// Standard deviation of true joint zero offsets (theta), radians.
    pub zero_sigma: f64,
    /// Camera-to-board distance range, metres.
    pub distance: (f64, f64),
    /// Largest angle between the viewing direction and the board normal, radians.
    pub max_view_angle: f64,
    /// Pixels kept free between every corner and the image border.
    pub image_margin: f64,
    /// Board geometry.
    pub board: BoardSpec,
    /// Image size.
    pub image: ImageSize,
}

impl Default for WorldOptions {
    fn default() -> Self {
        Self {
            robot: "panda".into(),
            placements: 6,
            length_sigma: 0.7e-3,
            twist_sigma: 0.07f64.to_radians(),
            zero_sigma: 0.1f64.to_radians(),
            distance: (0.3, 1.0),
            max_view_angle: 45f64.to_radians(),
            image_margin: 30.0,
            board: BoardSpec {
                cols: 7,
                rows: 5,
                square_mm: 30.0,
            },
            image: ImageSize {
                width: 1920,
                height: 1080,
            },
        }
    }
}

/// Why a world or a view could not be made.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// Bad options.
    #[error("{0}")]
    Options(String),
    /// Robot model problem.
    #[error(transparent)]
    Kinematics(#[from] crate::kinematics::KinematicsError),
    /// No reachable view found.
    #[error(
        "placement {placement}: no reachable view of the whole board found in {attempts} attempts; the board may be out of reach (try fewer placements or a larger distance range)"
    )]
    NoView {
        /// Placement index.
        placement: usize,
        /// Attempts made.
        attempts: usize,
    },
}

/// A simulated cell with its ground truth.
#[derive(Debug, Clone)]
pub struct World {
    /// Nominal robot model (what a solver starts from).
    pub model: RobotModel,
    /// True kinematics.
    pub true_mdh: Mdh,
    /// True `t_ee_cam`.
    pub t_ee_cam: Pose,
    /// Nominal `t_ee_cam` (the mounting drawing).
    pub t_ee_cam_nominal: Pose,
    /// True intrinsics.
    pub intrinsics: Intrinsics,
    /// Nominal intrinsics (data sheet).
    pub intrinsics_nominal: Intrinsics,
    /// Image size.
    pub image: ImageSize,
    /// Board geometry.
    pub board: BoardSpec,
    /// True `t_base_board` per placement.
    pub boards: Vec<Pose>,
    /// Height of the table top in the base frame, metres.
    pub table_z: f64,
    /// The options used.
    pub options: WorldOptions,
}

/// Attempts per requested view before giving up.
const VIEW_ATTEMPTS: usize = 400;

impl World {
    /// Builds a random world from the options.
    pub fn new(opts: &WorldOptions, rng: &mut impl Rng) -> Result<Self, WorldError> {
        if opts.placements == 0 {
            return Err(WorldError::Options("placements must be at least 1".into()));
        }
        if !(opts.distance.0 > 0.0 && opts.distance.0 < opts.distance.1) {
            return Err(WorldError::Options(format!(
                "distance range {:?} must be positive and increasing",
                opts.distance
            )));
        }
        let model = RobotModel::load(&opts.robot)?;
        let mut true_mdh = model.nominal.clone();
        let len =
            Normal::new(0.0, opts.length_sigma).map_err(|e| WorldError::Options(e.to_string()))?;
        let tw =
            Normal::new(0.0, opts.twist_sigma).map_err(|e| WorldError::Options(e.to_string()))?;
        let zero =
            Normal::new(0.0, opts.zero_sigma).map_err(|e| WorldError::Options(e.to_string()))?;
        // The flange row stays concentric with the last joint's axis (its a, alpha and
        // beta keep their nominal values; the draw is made anyway so that the random
        // stream is the same). A flange off that axis or tilted to it is invisible to a
        // wrist camera, which the hand-eye transform absorbs, and moves a tool centre
        // off the approach line: that is the tool's own calibration, not the arm's.
        // Along and about the axis (d, theta) it is drawn like every other row.
        let flange_row = true_mdh.rows.len() - 1;
        for (row, kind) in true_mdh.parameters() {
            let delta = match kind {
                ParamKind::A | ParamKind::D => len.sample(rng),
                ParamKind::Alpha | ParamKind::Beta => tw.sample(rng),
                ParamKind::Theta => zero.sample(rng),
            };
            let off_axis = matches!(kind, ParamKind::A | ParamKind::Alpha | ParamKind::Beta);
            if !(row == flange_row && off_axis) {
                *true_mdh.rows[row].get_mut(kind) += delta;
            }
        }
        // A D435-like camera under the gripper, looking along the flange z axis.
        let t_ee_cam_nominal = Isometry3::from_parts(
            Translation3::new(0.0, 0.06, 0.04),
            UnitQuaternion::from_rotation_matrix(&rot_zyx(0.0, 0.0, -std::f64::consts::FRAC_PI_2)),
        );
        let mount_err = Isometry3::from_parts(
            Translation3::new(
                rng.random_range(-3e-3..3e-3),
                rng.random_range(-3e-3..3e-3),
                rng.random_range(-3e-3..3e-3),
            ),
            UnitQuaternion::from_scaled_axis(Vector3::new(
                rng.random_range(-0.02..0.02),
                rng.random_range(-0.02..0.02),
                rng.random_range(-0.02..0.02),
            )),
        );
        let t_ee_cam = t_ee_cam_nominal * mount_err;
        let w = opts.image.width as f64;
        let h = opts.image.height as f64;
        let scale = w / 1920.0;
        let intrinsics_nominal =
            Intrinsics::pinhole(1385.0 * scale, 1385.0 * scale, w / 2.0 - 0.5, h / 2.0 - 0.5);
        let intrinsics = Intrinsics {
            fx: 1385.0 * scale * (1.0 + rng.random_range(-0.01..0.01)),
            fy: 1383.0 * scale * (1.0 + rng.random_range(-0.01..0.01)),
            cx: intrinsics_nominal.cx + rng.random_range(-5.0..5.0) * scale,
            cy: intrinsics_nominal.cy + rng.random_range(-5.0..5.0) * scale,
            k1: 0.1 + rng.random_range(-0.02..0.02),
            k2: -0.2 + rng.random_range(-0.02..0.02),
            p1: 0.001 + rng.random_range(-5e-4..5e-4),
            p2: -0.0007 + rng.random_range(-5e-4..5e-4),
            k3: 0.05 + rng.random_range(-0.02..0.02),
        };
        let table_z = 0.0;
        let reach = reach_radius(&model);
        let mut boards = Vec::with_capacity(opts.placements);
        let bw = (opts.board.cols - 1) as f64 * opts.board.square_mm * 1e-3;
        let bh = (opts.board.rows - 1) as f64 * opts.board.square_mm * 1e-3;
        for p in 0..opts.placements {
            // Boards spread over the front half-circle, on the table or on low stands,
            // tilted a little toward the robot.
            let az = -std::f64::consts::FRAC_PI_2
                + std::f64::consts::PI * (p as f64 + 0.5) / opts.placements as f64
                + rng.random_range(-0.1..0.1);
            let radius = reach * rng.random_range(0.45..0.65);
            let centre = Vector3::new(
                radius * az.cos(),
                radius * az.sin(),
                table_z + rng.random_range(0.0..0.12),
            );
            let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let tilt = rng.random_range(0.0..20f64.to_radians());
            // Flat board: z into the table (down). Tilt about the tangential axis.
            let flat = Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
                * Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
            let tilt_axis = nalgebra::Unit::new_normalize(Vector3::new(-az.sin(), az.cos(), 0.0));
            let r = Rotation3::from_axis_angle(&tilt_axis, tilt) * flat;
            let centre_in_board = Vector3::new(bw / 2.0, bh / 2.0, 0.0);
            let t = centre - r * centre_in_board;
            boards.push(Isometry3::from_parts(
                Translation3::from(t),
                UnitQuaternion::from_rotation_matrix(&r),
            ));
        }
        Ok(Self {
            model,
            true_mdh,
            t_ee_cam,
            t_ee_cam_nominal,
            intrinsics,
            intrinsics_nominal,
            image: opts.image,
            board: opts.board,
            boards,
            table_z,
            options: opts.clone(),
        })
    }

    /// True camera pose `t_base_cam` at joints `q`.
    pub fn t_base_cam(&self, q: &[f64]) -> Result<Pose, WorldError> {
        Ok(fk(&self.true_mdh, q)? * self.t_ee_cam)
    }

    /// True pixel positions of the board's corners at joints `q` (OpenCV order), or
    /// `None` if a corner is behind the camera.
    pub fn project_corners(
        &self,
        q: &[f64],
        placement: usize,
    ) -> Result<Option<Vec<[f64; 2]>>, WorldError> {
        Ok(self.project_corners_at(&fk(&self.true_mdh, q)?, placement))
    }

    /// True pixel positions of the board's corners with the flange at `t_base_ee`
    /// (OpenCV order), or `None` if a corner is behind the camera.
    pub fn project_corners_at(&self, t_base_ee: &Pose, placement: usize) -> Option<Vec<[f64; 2]>> {
        let t_cam_board = (t_base_ee * self.t_ee_cam).inverse() * self.boards[placement];
        project_points(&self.intrinsics, &t_cam_board, &self.board.object_points())
    }

    /// Samples a reachable joint configuration that sees the whole board of
    /// `placement`, within the joint limits (with margin) and clear of the table.
    pub fn sample_view(
        &self,
        placement: usize,
        prev: Option<&[f64]>,
        rng: &mut impl Rng,
    ) -> Result<Vec<f64>, WorldError> {
        let board = self.boards[placement];
        let s = self.board.square_mm * 1e-3;
        let centre_in_board = Point3::new(
            (self.board.cols - 1) as f64 * s / 2.0,
            (self.board.rows - 1) as f64 * s / 2.0,
            0.0,
        );
        let centre = board * centre_in_board;
        // Outward normal: the board's z points into the board.
        let normal = -(board.rotation * Vector3::z());
        let ik = IkOptions::default();
        for _ in 0..VIEW_ATTEMPTS {
            let dist = rng.random_range(self.options.distance.0..self.options.distance.1);
            let dir = random_in_cone(&normal, self.options.max_view_angle, rng);
            let cam_pos = centre + dir * dist;
            let look_at = centre
                + board.rotation
                    * Vector3::new(
                        rng.random_range(-0.03..0.03),
                        rng.random_range(-0.03..0.03),
                        0.0,
                    );
            let roll = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let Some(t_base_cam) = look_at_pose(&cam_pos, &look_at, roll) else {
                continue;
            };
            let target = t_base_cam * self.t_ee_cam.inverse();
            let mut seeds = Vec::new();
            if let Some(p) = prev {
                seeds.push(p.to_vec());
            }
            seeds.push(self.model.home.clone());
            // A random seed in the middle 60 % of each joint's range.
            let random_seed = self
                .model
                .limits
                .iter()
                .map(|l| {
                    let (mid, half) = (0.5 * (l.lower + l.upper), 0.5 * (l.upper - l.lower));
                    rng.random_range(mid - 0.6 * half..mid + 0.6 * half)
                })
                .collect();
            seeds.push(random_seed);
            let Ok(q) = solve_ik(&self.model, &self.true_mdh, &target, &seeds, &ik) else {
                continue;
            };
            if self.view_ok(&q, placement)? {
                return Ok(q);
            }
        }
        Err(WorldError::NoView {
            placement,
            attempts: VIEW_ATTEMPTS,
        })
    }

    /// Whether a configuration sees the whole board inside the margin and keeps the arm
    /// and camera above the table.
    pub fn view_ok(&self, q: &[f64], placement: usize) -> Result<bool, WorldError> {
        let frames = fk_all(&self.true_mdh, q)?;
        // Joint frames from the elbow on, the flange and the camera stay above the table.
        if frames
            .iter()
            .skip(2)
            .any(|f| f.translation.z < self.table_z + 0.08)
        {
            return Ok(false);
        }
        let cam = frames[frames.len() - 1] * self.t_ee_cam;
        if cam.translation.z < self.table_z + 0.1 {
            return Ok(false);
        }
        let Some(px) = self.project_corners(q, placement)? else {
            return Ok(false);
        };
        let m = self.options.image_margin;
        let (w, h) = (self.image.width as f64, self.image.height as f64);
        Ok(px
            .iter()
            .all(|p| p[0] >= m && p[0] <= w - 1.0 - m && p[1] >= m && p[1] <= h - 1.0 - m))
    }
}

/// A simulated laser-tracker session: where the tracker and marker were, and what it
/// measured.
#[derive(Debug, Clone)]
pub struct TrackerSimulation {
    /// `t_tracker_base` (unknown to solvers).
    pub t_tracker_base: Pose,
    /// Marker position in the flange frame, metres (unknown to solvers).
    pub marker_in_ee: Vector3<f64>,
    /// Per measurement: joint angles (radians) and the measured marker position in the
    /// tracker frame (metres).
    pub measurements: Vec<(Vec<f64>, Vector3<f64>)>,
}

impl World {
    /// Simulates an AT960-like laser tracker about 2 m from the base measuring a marker
    /// on the flange at `count` random configurations above the table, with noise
    /// ±(15 µm + 6 µm/m) taken as 2σ per axis.
    pub fn simulate_tracker(
        &self,
        count: usize,
        rng: &mut impl Rng,
    ) -> Result<TrackerSimulation, WorldError> {
        let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let t_base_tracker = Isometry3::from_parts(
            Translation3::new(2.0 * yaw.cos(), 2.0 * yaw.sin(), rng.random_range(0.3..1.0)),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random_range(-3.0..3.0)),
        );
        let t_tracker_base = t_base_tracker.inverse();
        let marker = Vector3::new(
            rng.random_range(-0.05..0.05),
            rng.random_range(-0.05..0.05),
            rng.random_range(0.02..0.08),
        );
        let std_normal = Normal::new(0.0, 1.0).map_err(|e| WorldError::Options(e.to_string()))?;
        let mut measurements = Vec::with_capacity(count);
        let mut attempts = 0;
        while measurements.len() < count {
            attempts += 1;
            if attempts > count * 1000 + 1000 {
                return Err(WorldError::Options(
                    "could not sample laser-tracker poses above the table".into(),
                ));
            }
            let q: Vec<f64> = self
                .model
                .limits
                .iter()
                .map(|l| rng.random_range(l.lower + 0.1..l.upper - 0.1))
                .collect();
            let t = fk(&self.true_mdh, &q)?;
            if t.translation.z < self.table_z + 0.2 {
                continue;
            }
            let p = t_tracker_base * (t * Point3::from(marker));
            let sigma = 0.5 * (15e-6 + 6e-6 * p.coords.norm());
            let noise = Vector3::from_fn(|_, _| sigma * std_normal.sample(rng));
            measurements.push((q, p.coords + noise));
        }
        Ok(TrackerSimulation {
            t_tracker_base,
            marker_in_ee: marker,
            measurements,
        })
    }
}

/// Projects board points through a camera, `None` if any is behind it.
pub(crate) fn project_points(
    k: &Intrinsics,
    t_cam_board: &Pose,
    pts: &[Point3<f64>],
) -> Option<Vec<[f64; 2]>> {
    pts.iter()
        .map(|p| {
            let pc = t_cam_board * p;
            k.project(&pc.coords).ok().map(|v: Vector2<f64>| [v.x, v.y])
        })
        .collect()
}

/// Rough horizontal reach of the arm: flange distance from the base at full stretch.
fn reach_radius(model: &RobotModel) -> f64 {
    let total: f64 = model
        .nominal
        .rows
        .iter()
        .map(|r| r.a.abs() + r.d.abs())
        .sum();
    (total * 0.75).clamp(0.5, 1.5)
}

/// A unit vector within `max_angle` of `axis`, uniform over the spherical cap.
fn random_in_cone(axis: &Vector3<f64>, max_angle: f64, rng: &mut impl Rng) -> Vector3<f64> {
    let cos_min = max_angle.cos();
    let z = rng.random_range(cos_min..1.0);
    let phi = rng.random_range(0.0..std::f64::consts::TAU);
    let r = (1.0 - z * z).max(0.0).sqrt();
    let local = Vector3::new(r * phi.cos(), r * phi.sin(), z);
    let rot = UnitQuaternion::rotation_between(&Vector3::z(), axis).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    rot * local
}

/// Camera pose at `eye` with its optical axis (z) toward `target` and a roll about it.
fn look_at_pose(eye: &Point3<f64>, target: &Point3<f64>, roll: f64) -> Option<Pose> {
    let z = (target - eye).try_normalize(1e-9)?;
    let helper = if z.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let x = helper.cross(&z).normalize();
    let y = z.cross(&x);
    let r = Rotation3::from_basis_unchecked(&[x, y, z])
        * Rotation3::from_axis_angle(&Vector3::z_axis(), roll);
    Some(Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&r),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn nominal_errs_by_millimetres_and_views_are_valid() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let w = World::new(&WorldOptions::default(), &mut rng).unwrap();
        let mut worst: f64 = 0.0;
        for p in 0..w.boards.len() {
            let q = w.sample_view(p, None, &mut rng).unwrap();
            assert!(w.model.within_limits(&q, 0.049));
            assert!(w.view_ok(&q, p).unwrap());
            let t_true = fk(&w.true_mdh, &q).unwrap();
            let t_nom = fk(&w.model.nominal, &q).unwrap();
            worst = worst.max((t_true.translation.vector - t_nom.translation.vector).norm());
            let cam = w.t_base_cam(&q).unwrap();
            let d = (cam.translation.vector - w.boards[p].translation.vector).norm();
            assert!(d < 1.3, "camera {d} m from board corner 0");
        }
        assert!(
            worst > 1e-3,
            "nominal kinematics should err by millimetres, worst {worst}"
        );
    }

    #[test]
    fn same_seed_same_world() {
        let a = World::new(
            &WorldOptions::default(),
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(9),
        )
        .unwrap();
        let b = World::new(
            &WorldOptions::default(),
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(9),
        )
        .unwrap();
        assert_eq!(a.true_mdh, b.true_mdh);
        assert_eq!(a.boards, b.boards);
    }

    #[test]
    fn ur_world_has_views() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let opts = WorldOptions {
            robot: "ur5e".into(),
            placements: 3,
            ..Default::default()
        };
        let w = World::new(&opts, &mut rng).unwrap();
        for p in 0..3 {
            w.sample_view(p, None, &mut rng).unwrap();
        }
    }
}
