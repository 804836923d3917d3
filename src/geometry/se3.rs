//! SE(3) helpers on nalgebra: conversions, the paper's Z-Y-X angles, perturbations.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// A rigid transform `T_to_from` (see the module conventions).
pub type Pose = Isometry3<f64>;

/// Errors from geometric conversions and registrations.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeometryError {
    /// A 4x4 matrix that is not a rigid transform.
    #[error(
        "not a rigid transform: {what}; expected a row-major 4x4 matrix [[R, t], [0 0 0 1]] with R orthonormal (det +1)"
    )]
    NotRigid {
        /// What failed (orthonormality error, last row, non-finite value).
        what: String,
    },
    /// Point sets of different size.
    #[error("point sets differ in size: {a} vs {b} points")]
    SizeMismatch {
        /// Size of the first set.
        a: usize,
        /// Size of the second set.
        b: usize,
    },
    /// Too few points for a registration.
    #[error("registration needs at least {required} points, got {actual}")]
    TooFewPoints {
        /// Minimum number of points.
        required: usize,
        /// Number supplied.
        actual: usize,
    },
    /// Points (nearly) collinear or coincident: the rotation is not determined.
    #[error(
        "degenerate point set: the points are (nearly) collinear or coincident (singular values {singular_values:?}); use points that span a plane"
    )]
    Degenerate {
        /// Singular values of the cross-covariance, largest first.
        singular_values: [f64; 3],
    },
}

/// The paper's rotation `R = Rz(gamma) * Ry(beta) * Rx(alpha)` (radians).
pub fn rot_zyx(alpha: f64, beta: f64, gamma: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), gamma)
        * Rotation3::from_axis_angle(&Vector3::y_axis(), beta)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), alpha)
}

/// Inverse of [`rot_zyx`]: `(alpha, beta, gamma)` with `beta` in `[-pi/2, pi/2]`.
pub fn zyx_angles(r: &Rotation3<f64>) -> (f64, f64, f64) {
    let m = r.matrix();
    let beta = (-m[(2, 0)]).clamp(-1.0, 1.0).asin();
    let alpha = m[(2, 1)].atan2(m[(2, 2)]);
    let gamma = m[(1, 0)].atan2(m[(0, 0)]);
    (alpha, beta, gamma)
}

/// Skew-symmetric cross-product matrix: `skew(a) * b == a.cross(&b)`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Rotation angle of a pose's rotation part, radians in `[0, pi]`.
pub fn rotation_angle(p: &Pose) -> f64 {
    p.rotation.angle()
}

/// Box-plus perturbation: `R' = Exp(omega) R`, `t' = t + v` (both in the "to" frame).
pub fn perturb(p: &Pose, omega: &Vector3<f64>, v: &Vector3<f64>) -> Pose {
    let dr = UnitQuaternion::from_scaled_axis(*omega);
    Isometry3::from_parts(
        Translation3::from(p.translation.vector + v),
        dr * p.rotation,
    )
}

/// Tolerance on `R^T R - I` accepted when reading a pose from a file.
const RIGID_TOLERANCE: f64 = 1e-6;

/// Reads a row-major 4x4 rigid transform. The rotation is re-orthonormalised after
/// the check so that small rounding in files does not accumulate.
pub fn pose_from_rows(m: &[[f64; 4]; 4]) -> Result<Pose, GeometryError> {
    if m.iter().flatten().any(|x| !x.is_finite()) {
        return Err(GeometryError::NotRigid {
            what: "non-finite value".into(),
        });
    }
    let last = m[3];
    if last[0].abs() > RIGID_TOLERANCE
        || last[1].abs() > RIGID_TOLERANCE
        || last[2].abs() > RIGID_TOLERANCE
        || (last[3] - 1.0).abs() > RIGID_TOLERANCE
    {
        return Err(GeometryError::NotRigid {
            what: format!("last row is {last:?}, not [0, 0, 0, 1]"),
        });
    }
    let r = Matrix3::new(
        m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
    );
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if err > RIGID_TOLERANCE * 10.0 || r.determinant() < 0.0 {
        return Err(GeometryError::NotRigid {
            what: format!(
                "rotation block is not orthonormal (|R^T R - I| = {err:.2e}, det = {:.4})",
                r.determinant()
            ),
        });
    }
    let rot = Rotation3::from_matrix_eps(&r, 1e-12, 100, Rotation3::identity());
    Ok(Isometry3::from_parts(
        Translation3::new(m[0][3], m[1][3], m[2][3]),
        UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

/// Writes a pose as a row-major 4x4 matrix.
pub fn pose_to_rows(p: &Pose) -> [[f64; 4]; 4] {
    let h = p.to_homogeneous();
    let mut out = [[0.0; 4]; 4];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = h[(i, j)];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zyx_round_trip_and_order() {
        let (a, b, g) = (0.3, -0.7, 2.1);
        let r = rot_zyx(a, b, g);
        let (a2, b2, g2) = zyx_angles(&r);
        assert!((a - a2).abs() < 1e-12 && (b - b2).abs() < 1e-12 && (g - g2).abs() < 1e-12);
        // Order matters: Rz * Ry * Rx applied to x-axis with only gamma set rotates about z.
        let v = rot_zyx(0.0, 0.0, std::f64::consts::FRAC_PI_2) * Vector3::x();
        assert!((v - Vector3::y()).norm() < 1e-12);
        let v = rot_zyx(std::f64::consts::FRAC_PI_2, 0.0, 0.0) * Vector3::y();
        assert!((v - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn rows_round_trip_and_reject_bad() {
        let p = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.3),
            UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
        );
        let q = pose_from_rows(&pose_to_rows(&p)).unwrap();
        assert!((p.to_homogeneous() - q.to_homogeneous()).abs().max() < 1e-12);
        let mut bad = pose_to_rows(&p);
        bad[0][0] *= 1.1;
        assert!(matches!(
            pose_from_rows(&bad),
            Err(GeometryError::NotRigid { .. })
        ));
        let mut bad = pose_to_rows(&p);
        bad[3][0] = 1.0;
        assert!(pose_from_rows(&bad).is_err());
        let mut bad = pose_to_rows(&p);
        bad[1][3] = f64::NAN;
        assert!(pose_from_rows(&bad).is_err());
    }

    #[test]
    fn skew_is_cross() {
        let a = Vector3::new(1.0, 2.0, 3.0);
        let b = Vector3::new(-0.5, 0.4, 2.0);
        assert!((skew(&a) * b - a.cross(&b)).norm() < 1e-15);
    }
}
