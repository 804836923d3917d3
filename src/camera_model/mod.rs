//! OpenCV's pinhole camera with the 5-coefficient Brown-Conrady distortion.
//!
//! For a point `(X, Y, Z)` in the camera's optical frame, `x = X/Z`, `y = Y/Z`,
//! `r² = x² + y²`, radial `k = 1 + k1 r² + k2 r⁴ + k3 r⁶`:
//! `x_d = x k + 2 p1 x y + p2 (r² + 2x²)`, `y_d = y k + p1 (r² + 2y²) + 2 p2 x y`,
//! `u = fx x_d + cx`, `v = fy y_d + cy` (pixels, centres at integer coordinates).
//! This is exactly `cv::projectPoints` with `distCoeffs = (k1, k2, p1, p2, k3)`.
//! Undistortion inverts the distortion by Newton's method with the exact 2x2 Jacobian
//! and a convergence check (OpenCV's default `undistortPoints` is a fixed-point
//! iteration that stops early and is only approximate far from the centre).

use nalgebra::{Matrix2, Matrix2x3, SMatrix, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Camera intrinsics in OpenCV's order of distortion coefficients.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length in x, pixels.
    pub fx: f64,
    /// Focal length in y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Radial coefficient r².
    pub k1: f64,
    /// Radial coefficient r⁴.
    pub k2: f64,
    /// Tangential coefficient.
    pub p1: f64,
    /// Tangential coefficient.
    pub p2: f64,
    /// Radial coefficient r⁶.
    pub k3: f64,
}

/// Names of the intrinsic parameters in [`Intrinsics::to_array`] order.
pub const INTRINSIC_NAMES: [&str; 9] = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"];

/// Errors of the camera model.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CameraModelError {
    /// The point is at or behind the camera.
    #[error("point is not in front of the camera (z = {z})")]
    BehindCamera {
        /// Its depth, metres.
        z: f64,
    },
    /// Undistortion did not converge (the pixel lies where the distortion folds over).
    #[error("undistortion of pixel ({u:.2}, {v:.2}) did not converge (residual {residual:.2e} px)")]
    NoConvergence {
        /// Pixel.
        u: f64,
        /// Pixel.
        v: f64,
        /// Final residual, pixels.
        residual: f64,
    },
    /// Intrinsics that cannot describe a camera.
    #[error("invalid intrinsics: {0}")]
    Invalid(String),
}

/// Projection of a point with its Jacobians.
#[derive(Debug, Clone, Copy)]
pub struct Projection {
    /// Pixel `(u, v)`.
    pub pixel: Vector2<f64>,
    /// `d pixel / d point` (camera frame).
    pub d_point: Matrix2x3<f64>,
    /// `d pixel / d intrinsics` in [`INTRINSIC_NAMES`] order.
    pub d_intrinsics: SMatrix<f64, 2, 9>,
}

impl Intrinsics {
    /// A distortion-free camera.
    pub fn pinhole(fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self {
            fx,
            fy,
            cx,
            cy,
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        }
    }

    /// Parameters in [`INTRINSIC_NAMES`] order.
    pub fn to_array(&self) -> [f64; 9] {
        [
            self.fx, self.fy, self.cx, self.cy, self.k1, self.k2, self.p1, self.p2, self.k3,
        ]
    }

    /// Inverse of [`Intrinsics::to_array`].
    pub fn from_array(a: &[f64; 9]) -> Self {
        Self {
            fx: a[0],
            fy: a[1],
            cx: a[2],
            cy: a[3],
            k1: a[4],
            k2: a[5],
            p1: a[6],
            p2: a[7],
            k3: a[8],
        }
    }

    /// Checks the values are finite with positive focal lengths.
    pub fn validate(&self) -> Result<(), CameraModelError> {
        if self.to_array().iter().any(|v| !v.is_finite()) {
            return Err(CameraModelError::Invalid("non-finite value".into()));
        }
        if !(self.fx > 0.0 && self.fy > 0.0) {
            return Err(CameraModelError::Invalid(format!(
                "focal lengths must be positive (fx = {}, fy = {})",
                self.fx, self.fy
            )));
        }
        Ok(())
    }

    /// Distorts normalised coordinates.
    pub fn distort(&self, x: f64, y: f64) -> Vector2<f64> {
        let r2 = x * x + y * y;
        let k = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        Vector2::new(
            x * k + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * k + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// Jacobian of [`Intrinsics::distort`] with respect to `(x, y)`.
    pub fn distort_jacobian(&self, x: f64, y: f64) -> Matrix2<f64> {
        let r2 = x * x + y * y;
        let k = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let dk = self.k1 + r2 * (2.0 * self.k2 + 3.0 * self.k3 * r2); // dk/d(r²)
        Matrix2::new(
            k + 2.0 * x * x * dk + 2.0 * self.p1 * y + 6.0 * self.p2 * x,
            2.0 * x * y * dk + 2.0 * self.p1 * x + 2.0 * self.p2 * y,
            2.0 * x * y * dk + 2.0 * self.p1 * x + 2.0 * self.p2 * y,
            k + 2.0 * y * y * dk + 6.0 * self.p1 * y + 2.0 * self.p2 * x,
        )
    }

    /// Projects normalised, undistorted coordinates to pixels.
    pub fn project_normalised(&self, x: f64, y: f64) -> Vector2<f64> {
        let d = self.distort(x, y);
        Vector2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy)
    }

    /// Projects a camera-frame point to pixels.
    pub fn project(&self, p: &Vector3<f64>) -> Result<Vector2<f64>, CameraModelError> {
        if !(p.z > 0.0) {
            return Err(CameraModelError::BehindCamera { z: p.z });
        }
        Ok(self.project_normalised(p.x / p.z, p.y / p.z))
    }

    /// Projects a camera-frame point with exact Jacobians.
    pub fn project_with_jacobians(&self, p: &Vector3<f64>) -> Result<Projection, CameraModelError> {
        if !(p.z > 0.0) {
            return Err(CameraModelError::BehindCamera { z: p.z });
        }
        let iz = 1.0 / p.z;
        let (x, y) = (p.x * iz, p.y * iz);
        let d = self.distort(x, y);
        let jd = self.distort_jacobian(x, y);
        // d(x, y)/d(X, Y, Z)
        let jn = Matrix2x3::new(iz, 0.0, -x * iz, 0.0, iz, -y * iz);
        let f = Matrix2::new(self.fx, 0.0, 0.0, self.fy);
        let d_point = f * jd * jn;
        let r2 = x * x + y * y;
        let mut di = SMatrix::<f64, 2, 9>::zeros();
        di[(0, 0)] = d.x;
        di[(1, 1)] = d.y;
        di[(0, 2)] = 1.0;
        di[(1, 3)] = 1.0;
        // Radial terms.
        for (col, pow) in [(4, r2), (5, r2 * r2), (8, r2 * r2 * r2)] {
            di[(0, col)] = self.fx * x * pow;
            di[(1, col)] = self.fy * y * pow;
        }
        di[(0, 6)] = self.fx * 2.0 * x * y;
        di[(1, 6)] = self.fy * (r2 + 2.0 * y * y);
        di[(0, 7)] = self.fx * (r2 + 2.0 * x * x);
        di[(1, 7)] = self.fy * 2.0 * x * y;
        Ok(Projection {
            pixel: Vector2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy),
            d_point,
            d_intrinsics: di,
        })
    }

    /// Undistorts a pixel to normalised coordinates `(x, y)` (a ray `(x, y, 1)`), by
    /// Newton's method to 1e-12 in normalised units.
    pub fn undistort_point(&self, u: f64, v: f64) -> Result<Vector2<f64>, CameraModelError> {
        let target = Vector2::new((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        let mut p = target;
        for _ in 0..50 {
            let r = self.distort(p.x, p.y) - target;
            if r.norm() < 1e-15 {
                return Ok(p);
            }
            let j = self.distort_jacobian(p.x, p.y);
            let Some(step) = j.try_inverse().map(|ji| ji * r) else {
                break;
            };
            p -= step;
            if !p.x.is_finite() || !p.y.is_finite() {
                break;
            }
        }
        let r = self.distort(p.x, p.y) - target;
        let residual_px = (r.x * self.fx).hypot(r.y * self.fy);
        if p.x.is_finite() && residual_px < 1e-9 {
            Ok(p)
        } else {
            Err(CameraModelError::NoConvergence {
                u,
                v,
                residual: residual_px,
            })
        }
    }

    /// An undistortion map for a `width x height` output image with camera matrix
    /// `new_k` = (fx, fy, cx, cy) and no distortion: for every output pixel the source
    /// pixel `(u, v)` in the distorted image (like `cv::initUndistortRectifyMap`).
    /// Row-major, `width * height` entries.
    pub fn undistort_map(&self, width: usize, height: usize, new_k: [f64; 4]) -> Vec<[f32; 2]> {
        let mut out = Vec::with_capacity(width * height);
        for row in 0..height {
            for col in 0..width {
                let x = (col as f64 - new_k[2]) / new_k[0];
                let y = (row as f64 - new_k[3]) / new_k[1];
                let p = self.project_normalised(x, y);
                out.push([p.x as f32, p.y as f32]);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> Intrinsics {
        Intrinsics {
            fx: 1385.2,
            fy: 1383.9,
            cx: 961.7,
            cy: 539.4,
            k1: 0.11,
            k2: -0.24,
            p1: 0.0012,
            p2: -0.0007,
            k3: 0.09,
        }
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let c = cam();
        let p = Vector3::new(0.21, -0.13, 0.8);
        let j = c.project_with_jacobians(&p).unwrap();
        let h = 1e-7;
        for k in 0..3 {
            let mut pp = p;
            pp[k] += h;
            let mut pm = p;
            pm[k] -= h;
            let fd = (c.project(&pp).unwrap() - c.project(&pm).unwrap()) / (2.0 * h);
            assert!((fd - j.d_point.column(k)).norm() < 1e-4, "point {k}");
        }
        for k in 0..9 {
            let mut a = c.to_array();
            a[k] += h;
            let cp = Intrinsics::from_array(&a);
            a[k] -= 2.0 * h;
            let cm = Intrinsics::from_array(&a);
            let fd = (cp.project(&p).unwrap() - cm.project(&p).unwrap()) / (2.0 * h);
            assert!(
                (fd - j.d_intrinsics.column(k)).norm() < 1e-4,
                "{}",
                INTRINSIC_NAMES[k]
            );
        }
    }

    #[test]
    fn undistort_inverts_distort() {
        let c = cam();
        for (x, y) in [(0.0, 0.0), (0.3, -0.2), (-0.6, 0.4), (0.1, 1.0)] {
            let px = c.project_normalised(x, y);
            let n = c.undistort_point(px.x, px.y).unwrap();
            assert!((n - Vector2::new(x, y)).norm() < 1e-12);
        }
        assert!(c.project(&Vector3::new(0.0, 0.0, -1.0)).is_err());
    }

    #[test]
    fn undistort_map_points_at_distorted_source() {
        let c = cam();
        let map = c.undistort_map(64, 48, [c.fx, c.fy, 32.0, 24.0]);
        assert_eq!(map.len(), 64 * 48);
        let m = map[10 * 64 + 20];
        let p = c.project_normalised((20.0 - 32.0) / c.fx, (10.0 - 24.0) / c.fy);
        assert!((m[0] as f64 - p.x).abs() < 1e-3 && (m[1] as f64 - p.y).abs() < 1e-3);
    }

    #[test]
    fn validate_rejects_bad_focal() {
        let mut c = cam();
        c.fx = -1.0;
        assert!(c.validate().is_err());
    }
}
