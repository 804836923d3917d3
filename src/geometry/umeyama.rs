//! Point-set registration: Kabsch (rigid) and Umeyama (rigid or similarity).
//!
//! Finds `dst ≈ s R src + t` in the least-squares sense (Umeyama 1991): centre both
//! sets, take the SVD of the cross-covariance `Σ = (1/n) Σ (dst_i - μd)(src_i - μs)^T
//! = U D V^T`, then `R = U S V^T` with `S = diag(1, 1, det(U V^T))` to exclude
//! reflections, `s = tr(D S) / σ_src²`, `t = μd - s R μs`.

use super::se3::{GeometryError, Pose};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// A similarity transform `x ↦ scale * rotation * x + translation`.
#[derive(Debug, Clone, Copy)]
pub struct Similarity {
    /// Rigid part.
    pub pose: Pose,
    /// Scale factor (1 for a rigid registration).
    pub scale: f64,
}

/// Relative size of the second singular value below which the points count as collinear.
const COLLINEAR_RATIO: f64 = 1e-9;

/// Umeyama registration `dst ≈ s R src + t`; `with_scale = false` gives Kabsch.
pub fn umeyama(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    with_scale: bool,
) -> Result<Similarity, GeometryError> {
    if src.len() != dst.len() {
        return Err(GeometryError::SizeMismatch {
            a: src.len(),
            b: dst.len(),
        });
    }
    if src.len() < 3 {
        return Err(GeometryError::TooFewPoints {
            required: 3,
            actual: src.len(),
        });
    }
    let n = src.len() as f64;
    let mu_s = src.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let mu_d = dst.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    let mut var_s = 0.0;
    for (s, d) in src.iter().zip(dst) {
        let ds = s.coords - mu_s;
        let dd = d.coords - mu_d;
        cov += dd * ds.transpose();
        var_s += ds.norm_squared();
    }
    cov /= n;
    var_s /= n;
    let svd = cov.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(GeometryError::Degenerate {
            singular_values: [0.0; 3],
        });
    };
    let mut sv = [
        svd.singular_values[0],
        svd.singular_values[1],
        svd.singular_values[2],
    ];
    sv.sort_by(|a, b| b.total_cmp(a));
    if !(sv[0] > 0.0) || sv[1] <= COLLINEAR_RATIO * sv[0] {
        return Err(GeometryError::Degenerate {
            singular_values: sv,
        });
    }
    let mut s_diag = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        s_diag[(2, 2)] = -1.0;
    }
    let r = u * s_diag * v_t;
    let scale = if with_scale {
        (Matrix3::from_diagonal(&svd.singular_values) * s_diag).trace() / var_s
    } else {
        1.0
    };
    let t = mu_d - scale * r * mu_s;
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok(Similarity {
        pose: Isometry3::from_parts(Translation3::from(t), rot),
        scale,
    })
}

/// Rigid least-squares registration `dst ≈ T src` (Kabsch).
pub fn kabsch(src: &[Point3<f64>], dst: &[Point3<f64>]) -> Result<Pose, GeometryError> {
    umeyama(src, dst, false).map(|s| s.pose)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud() -> Vec<Point3<f64>> {
        (0..20)
            .map(|i| {
                let f = i as f64;
                Point3::new((f * 0.37).sin(), (f * 0.91).cos(), (f * 0.13).sin() * 0.5)
            })
            .collect()
    }

    #[test]
    fn recovers_similarity() {
        let truth = Isometry3::from_parts(
            Translation3::new(0.3, -1.0, 2.0),
            UnitQuaternion::from_euler_angles(0.4, -0.2, 1.3),
        );
        let src = cloud();
        let dst: Vec<_> = src
            .iter()
            .map(|p| Point3::from(2.5 * (truth.rotation * p.coords) + truth.translation.vector))
            .collect();
        let s = umeyama(&src, &dst, true).unwrap();
        assert!((s.scale - 2.5).abs() < 1e-12);
        assert!(
            (s.pose.to_homogeneous() - truth.to_homogeneous())
                .abs()
                .max()
                < 1e-12
        );
        let dst_rigid: Vec<_> = src.iter().map(|p| truth * p).collect();
        let k = kabsch(&src, &dst_rigid).unwrap();
        assert!((k.to_homogeneous() - truth.to_homogeneous()).abs().max() < 1e-12);
    }

    #[test]
    fn rejects_degenerate_inputs() {
        let line: Vec<_> = (0..5).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        assert!(matches!(
            kabsch(&line, &line),
            Err(GeometryError::Degenerate { .. })
        ));
        let two = vec![Point3::origin(), Point3::new(1.0, 0.0, 0.0)];
        assert!(matches!(
            kabsch(&two, &two),
            Err(GeometryError::TooFewPoints { .. })
        ));
        assert!(matches!(
            kabsch(&cloud(), &cloud()[..5]),
            Err(GeometryError::SizeMismatch { .. })
        ));
    }

    #[test]
    fn planar_points_do_not_reflect() {
        let src: Vec<_> = (0..12)
            .map(|i| Point3::new((i % 4) as f64, (i / 4) as f64, 0.0))
            .collect();
        let truth = Isometry3::from_parts(
            Translation3::new(0.1, 0.2, 0.3),
            UnitQuaternion::from_euler_angles(3.0, 0.1, -0.5),
        );
        let dst: Vec<_> = src.iter().map(|p| truth * p).collect();
        let k = kabsch(&src, &dst).unwrap();
        assert!((k.to_homogeneous() - truth.to_homogeneous()).abs().max() < 1e-12);
    }
}
