//! Synthetic camera images of a chessboard through the full camera model.
//!
//! Each pixel is the area average of the scene over its footprint: the board-plane
//! coordinates of every pixel corner are found exactly (undistort the pixel corner by
//! Newton's method, intersect the ray with the board plane); a pixel whose four
//! corners fall in one square takes that square's albedo, any other pixel is
//! supersampled on an N x N grid inside its footprint (bilinear in the exact corner
//! coordinates; over one pixel the projective map is linear to about 1e-4 px).
//! Then: smooth uneven lighting and vignetting, Gaussian optical blur, sensor noise
//! (Gaussian read noise plus signal-dependent shot noise, optionally spatially
//! correlated as a colour camera's demosaicing and denoising leave it), 8-bit
//! quantisation. Pixel centres sit at integer coordinates, so a rendered inner corner
//! lies exactly where the camera model projects it.

use crate::camera_model::Intrinsics;
use crate::geometry::Pose;
use crate::target::{BoardSpec, ImageSize};
use image::{GrayImage, ImageBuffer, Luma};
use nalgebra::{Matrix3, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;

/// Look of a rendered image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Supersampling grid per edge pixel (N x N samples).
    pub supersample: usize,
    /// Gaussian optical blur, pixels (0 = none).
    pub blur_sigma: f64,
    /// Sensor noise, standard deviation in 8-bit grey levels.
    pub noise_sigma: f64,
    /// Albedo of black squares (0..1).
    pub black: f64,
    /// Albedo of white squares and the board's margin (0..1).
    pub white: f64,
    /// Albedo of the table around the board (0..1).
    pub background: f64,
    /// Brightness falloff at the image corners (0 = none).
    pub vignetting: f64,
    /// Strength of a linear lighting gradient across the image (0 = none).
    pub light_gradient: f64,
    /// White margin around the squares, in squares.
    pub margin_squares: f64,
    /// Shot noise: the noise variance grows by this many grey levels² per grey level of
    /// signal (0 = none).
    pub shot_noise: f64,
    /// Spatial correlation of the noise: standard deviation, pixels, of the Gaussian the
    /// noise field is smoothed with before it is scaled back to its level (0 = white).
    pub noise_correlation_px: f64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            supersample: 16,
            blur_sigma: 0.8,
            noise_sigma: 2.0,
            black: 0.08,
            white: 0.85,
            background: 0.35,
            vignetting: 0.3,
            light_gradient: 0.25,
            margin_squares: 1.0,
            shot_noise: 0.0,
            noise_correlation_px: 0.0,
        }
    }
}

impl RenderOptions {
    /// The look of a RealSense D435 colour frame at 1920x1080 converted to grey, whose
    /// detected chessboard corners err by about 0.1 px RMS (0.094 px over the 36 views of
    /// `examples/corner_noise`, 0.07-0.11 px per image; the default renders 0.016 px).
    /// The lens and the Bayer demosaicing soften edges (blur 1.4 px); the noise is the
    /// OV2740 sensor's read and shot noise after the ISP's demosaicing and denoising,
    /// which leave it correlated over about a pixel: white read noise of 3 grey levels
    /// and 0.06 levels² per level of signal (about 4 levels RMS on a mid-grey, a typical
    /// small-pixel CMOS at indoor light).
    pub fn d435() -> Self {
        Self {
            blur_sigma: 1.4,
            noise_sigma: 3.0,
            shot_noise: 0.06,
            noise_correlation_px: 1.0,
            ..Self::default()
        }
    }
}

/// Region classification of a board-plane point: a square index, the white margin or
/// the background.
#[derive(Clone, Copy, PartialEq)]
enum Region {
    Square(i32, i32),
    Margin,
    Background,
}

struct Scene<'a> {
    board: &'a BoardSpec,
    opts: &'a RenderOptions,
    square: f64,
}

impl Scene<'_> {
    fn region(&self, p: Option<(f64, f64)>) -> Region {
        let Some((x, y)) = p else {
            return Region::Background;
        };
        let s = self.square;
        // Squares: one more than the inner corners along each axis, corner 0 at origin.
        let (ix, iy) = ((x / s).floor(), (y / s).floor());
        let (nx, ny) = (self.board.cols as f64, self.board.rows as f64);
        if ix >= -1.0 && ix < nx && iy >= -1.0 && iy < ny {
            return Region::Square(ix as i32, iy as i32);
        }
        let m = self.opts.margin_squares * s;
        if x >= -s - m && x < nx * s + m && y >= -s - m && y < ny * s + m {
            Region::Margin
        } else {
            Region::Background
        }
    }

    fn albedo(&self, r: Region) -> f64 {
        match r {
            // The square touching corner 0 from the top-left is black.
            Region::Square(ix, iy) => {
                if (ix + iy).rem_euclid(2) == 0 {
                    self.opts.black
                } else {
                    self.opts.white
                }
            }
            Region::Margin => self.opts.white,
            Region::Background => self.opts.background,
        }
    }
}

/// Homography from normalised image coordinates `(x, y, 1)` to board-plane `(X, Y, w)`.
fn ray_to_board(t_cam_board: &Pose) -> Option<Matrix3<f64>> {
    let r = t_cam_board.rotation.to_rotation_matrix();
    let t = t_cam_board.translation.vector;
    let h = Matrix3::from_columns(&[r.matrix().column(0).into(), r.matrix().column(1).into(), t]);
    h.try_inverse()
}

fn to_board(hinv: &Matrix3<f64>, x: f64, y: f64) -> Option<(f64, f64)> {
    let b = hinv * Vector3::new(x, y, 1.0);
    // Rays must hit the plane in front of the camera: w > 0 for points with z > 0.
    if b.z <= 1e-12 {
        return None;
    }
    Some((b.x / b.z, b.y / b.z))
}

/// Renders the camera's view of a board at `t_cam_board` (8-bit grey).
pub fn render_board(
    k: &Intrinsics,
    size: ImageSize,
    board: &BoardSpec,
    t_cam_board: &Pose,
    opts: &RenderOptions,
    rng: &mut impl Rng,
) -> GrayImage {
    let (w, h) = (size.width as usize, size.height as usize);
    let scene = Scene {
        board,
        opts,
        square: board.square_mm * 1e-3,
    };
    let hinv = ray_to_board(t_cam_board);
    // Board coordinates at the (w+1) x (h+1) pixel corners.
    let corners: Vec<Option<(f64, f64)>> = (0..=h)
        .into_par_iter()
        .flat_map_iter(|row| {
            (0..=w).map(move |col| {
                let hinv = hinv?;
                let n = k.undistort_point(col as f64 - 0.5, row as f64 - 0.5).ok()?;
                to_board(&hinv, n.x, n.y)
            })
        })
        .collect();
    let n = opts.supersample.max(1);
    let mut radiance: Vec<f32> = vec![0.0; w * h];
    radiance
        .par_chunks_mut(w)
        .enumerate()
        .for_each(|(row, out)| {
            for (col, px) in out.iter_mut().enumerate() {
                let c00 = corners[row * (w + 1) + col];
                let c10 = corners[row * (w + 1) + col + 1];
                let c01 = corners[(row + 1) * (w + 1) + col];
                let c11 = corners[(row + 1) * (w + 1) + col + 1];
                let r00 = scene.region(c00);
                let uniform = [c10, c01, c11].iter().all(|c| scene.region(*c) == r00);
                let value = if uniform {
                    scene.albedo(r00)
                } else if let (Some(a), Some(b), Some(c), Some(d)) = (c00, c10, c01, c11) {
                    let mut sum = 0.0;
                    for sy in 0..n {
                        let fy = (sy as f64 + 0.5) / n as f64;
                        for sx in 0..n {
                            let fx = (sx as f64 + 0.5) / n as f64;
                            let x = (1.0 - fy) * ((1.0 - fx) * a.0 + fx * b.0)
                                + fy * ((1.0 - fx) * c.0 + fx * d.0);
                            let y = (1.0 - fy) * ((1.0 - fx) * a.1 + fx * b.1)
                                + fy * ((1.0 - fx) * c.1 + fx * d.1);
                            sum += scene.albedo(scene.region(Some((x, y))));
                        }
                    }
                    sum / (n * n) as f64
                } else {
                    // Pixel at the horizon of the plane: average what is known.
                    let known: Vec<f64> = [c00, c10, c01, c11]
                        .iter()
                        .map(|c| scene.albedo(scene.region(*c)))
                        .collect();
                    known.iter().sum::<f64>() / 4.0
                };
                *px = value as f32;
            }
        });
    // Uneven lighting: a linear gradient in a random direction and radial vignetting.
    let dir = rng.random_range(0.0..std::f64::consts::TAU);
    let (gx, gy) = (
        dir.cos() * opts.light_gradient,
        dir.sin() * opts.light_gradient,
    );
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let half_diag2 = cx * cx + cy * cy;
    radiance
        .par_chunks_mut(w)
        .enumerate()
        .for_each(|(row, out)| {
            let v = (row as f64 - cy) / cy.max(1.0);
            for (col, px) in out.iter_mut().enumerate() {
                let u = (col as f64 - cx) / cx.max(1.0);
                let r2 = ((col as f64 - cx).powi(2) + (row as f64 - cy).powi(2)) / half_diag2;
                let light = (1.0 + 0.5 * (gx * u + gy * v)) * (1.0 - opts.vignetting * r2);
                *px = (*px as f64 * light * 255.0) as f32;
            }
        });
    let blurred = if opts.blur_sigma > 0.0 {
        gaussian_blur(&radiance, w, h, opts.blur_sigma)
    } else {
        radiance
    };
    let mut img: GrayImage = ImageBuffer::new(size.width, size.height);
    if opts.shot_noise > 0.0 || opts.noise_correlation_px > 0.0 {
        let field = noise_field(w, h, opts.noise_correlation_px, rng);
        for (i, p) in img.pixels_mut().enumerate() {
            let signal = blurred[i] as f64;
            let sigma =
                (opts.noise_sigma.max(0.0).powi(2) + opts.shot_noise * signal.max(0.0)).sqrt();
            let v = signal + sigma * field[i] as f64;
            *p = Luma([v.round().clamp(0.0, 255.0) as u8]);
        }
        return img;
    }
    let noise = Normal::new(0.0, opts.noise_sigma.max(0.0))
        .unwrap_or_else(|_| Normal::new(0.0, 0.0).expect("zero sigma"));
    for (i, p) in img.pixels_mut().enumerate() {
        let v = blurred[i] as f64
            + if opts.noise_sigma > 0.0 {
                noise.sample(rng)
            } else {
                0.0
            };
        *p = Luma([v.round().clamp(0.0, 255.0) as u8]);
    }
    img
}

/// A unit-variance noise field: white Gaussian noise smoothed by a Gaussian of `sigma`
/// pixels (none for 0) and scaled back to unit variance.
fn noise_field(w: usize, h: usize, sigma: f64, rng: &mut impl Rng) -> Vec<f32> {
    let n = Normal::new(0.0f32, 1.0).expect("unit normal");
    let white: Vec<f32> = (0..w * h).map(|_| n.sample(rng)).collect();
    if !(sigma > 0.0) {
        return white;
    }
    let smooth = gaussian_blur(&white, w, h, sigma);
    // The separable kernel k leaves variance (Σ k_i²)² of unit white noise.
    let radius = (3.0 * sigma).ceil() as i64;
    let k: Vec<f64> = (-radius..=radius)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f64 = k.iter().sum();
    let sq: f64 = k.iter().map(|v| (v / sum).powi(2)).sum();
    let scale = (1.0 / sq) as f32;
    smooth.into_iter().map(|v| v * scale).collect()
}

/// Separable Gaussian blur with clamped borders.
fn gaussian_blur(src: &[f32], w: usize, h: usize, sigma: f64) -> Vec<f32> {
    let radius = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f32> = {
        let k: Vec<f64> = (-radius..=radius)
            .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
            .collect();
        let s: f64 = k.iter().sum();
        k.iter().map(|v| (v / s) as f32).collect()
    };
    let mut tmp = vec![0.0f32; w * h];
    tmp.par_chunks_mut(w).enumerate().for_each(|(row, out)| {
        let line = &src[row * w..(row + 1) * w];
        for (col, o) in out.iter_mut().enumerate() {
            let mut acc = 0.0;
            for (ki, kv) in kernel.iter().enumerate() {
                let c = (col as isize + ki as isize - radius).clamp(0, w as isize - 1) as usize;
                acc += kv * line[c];
            }
            *o = acc;
        }
    });
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(row, o)| {
        for (ki, kv) in kernel.iter().enumerate() {
            let r = (row as isize + ki as isize - radius).clamp(0, h as isize - 1) as usize;
            let line = &tmp[r * w..(r + 1) * w];
            for (dst, s) in o.iter_mut().zip(line) {
                *dst += kv * s;
            }
        }
    });
    out
}

/// Stereo depth sensor model: RMS error `z² · subpixel / (focal · baseline)`.
#[derive(Debug, Clone, Copy)]
pub struct DepthModel {
    /// Disparity accuracy, pixels (D435: 0.08).
    pub subpixel: f64,
    /// Focal length of the depth imager, pixels (D435 at 1280x720: about 640).
    pub focal_px: f64,
    /// Stereo baseline, metres (D435: 0.05).
    pub baseline_m: f64,
}

impl Default for DepthModel {
    fn default() -> Self {
        Self {
            subpixel: 0.08,
            focal_px: 640.0,
            baseline_m: 0.05,
        }
    }
}

impl DepthModel {
    /// RMS depth error at depth `z` (metres).
    pub fn sigma(&self, z: f64) -> f64 {
        z * z * self.subpixel / (self.focal_px * self.baseline_m)
    }
}

/// Renders an aligned depth image (16-bit, millimetres, 0 = no data) of the board and
/// its margin. Each pixel gets independent noise of the model's RMS at its depth, and
/// the whole image a common offset of the same RMS at the board's depth: real stereo
/// errors are spatially correlated, and a purely independent model would average away.
pub fn render_depth(
    k: &Intrinsics,
    size: ImageSize,
    board: &BoardSpec,
    t_cam_board: &Pose,
    model: &DepthModel,
    rng: &mut impl Rng,
) -> ImageBuffer<Luma<u16>, Vec<u16>> {
    let opts = RenderOptions::default();
    let scene = Scene {
        board,
        opts: &opts,
        square: board.square_mm * 1e-3,
    };
    let hinv = ray_to_board(t_cam_board);
    let r = t_cam_board.rotation.to_rotation_matrix();
    let normal = r.matrix().column(2).into_owned();
    let plane_d = normal.dot(&t_cam_board.translation.vector);
    let mut img = ImageBuffer::new(size.width, size.height);
    let z_board = t_cam_board.translation.vector.z.max(0.0);
    let bias = Normal::new(0.0, model.sigma(z_board))
        .map(|d| d.sample(rng))
        .unwrap_or(0.0);
    for (col, row, p) in img.enumerate_pixels_mut() {
        let Ok(n) = k.undistort_point(col as f64, row as f64) else {
            continue;
        };
        let Some(hinv) = hinv else { continue };
        let bp = to_board(&hinv, n.x, n.y);
        if scene.region(bp) == Region::Background {
            continue;
        }
        let ray = Vector3::new(n.x, n.y, 1.0);
        let denom = normal.dot(&ray);
        if denom.abs() < 1e-12 {
            continue;
        }
        let z = plane_d / denom; // depth along the optical axis, metres
        let noisy = z
            + bias
            + Normal::new(0.0, model.sigma(z))
                .map(|d| d.sample(rng))
                .unwrap_or(0.0);
        *p = Luma([(noisy * 1e3).round().clamp(0.0, 65535.0) as u16]);
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use rand::SeedableRng;

    #[test]
    fn corner_pixels_are_point_symmetric_and_squares_have_albedo() {
        // A fronto-parallel board without noise, blur or lighting: around a corner the
        // image is point-antisymmetric (black/white swap) at the projected location.
        let k = Intrinsics::pinhole(800.0, 800.0, 319.5, 239.5);
        let board = BoardSpec {
            cols: 7,
            rows: 5,
            square_mm: 30.0,
        };
        let t = Isometry3::from_parts(
            Translation3::new(-0.09, -0.06, 0.6),
            UnitQuaternion::identity(),
        );
        let opts = RenderOptions {
            blur_sigma: 0.0,
            noise_sigma: 0.0,
            vignetting: 0.0,
            light_gradient: 0.0,
            ..Default::default()
        };
        let img = render_board(
            &k,
            ImageSize {
                width: 640,
                height: 480,
            },
            &board,
            &t,
            &opts,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(0),
        );
        // Corner 0 projects to (319.5 - 120, 239.5 - 80) = (199.5, 159.5): a pixel edge.
        let at = |x: u32, y: u32| img.get_pixel(x, y)[0] as i32;
        // The 2x2 pixels around it: diagonal pairs equal, neighbours opposite.
        assert_eq!(at(199, 159), at(200, 160));
        assert_eq!(at(200, 159), at(199, 160));
        assert!((at(199, 159) - at(200, 159)).abs() > 150);
        // Top-left square of corner 0 is black.
        assert!(at(190, 150) < 40);
    }

    #[test]
    fn correlated_noise_has_its_level_and_the_ideal_look_is_unchanged() {
        let field = noise_field(
            400,
            300,
            1.0,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(1),
        );
        let n = field.len() as f64;
        let var = field.iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / n;
        assert!((var - 1.0).abs() < 0.05, "variance {var}");
        // Neighbours correlate (white noise would give about 0).
        let corr = field
            .windows(2)
            .map(|p| p[0] as f64 * p[1] as f64)
            .sum::<f64>()
            / n;
        assert!(corr > 0.5, "neighbour correlation {corr}");
        // A D435 frame is noisier than the default look.
        let k = Intrinsics::pinhole(300.0, 300.0, 79.5, 59.5);
        let board = BoardSpec {
            cols: 4,
            rows: 3,
            square_mm: 30.0,
        };
        let t = Isometry3::from_parts(
            Translation3::new(-0.05, -0.03, 0.5),
            UnitQuaternion::identity(),
        );
        let size = ImageSize {
            width: 160,
            height: 120,
        };
        let render = |o: &RenderOptions| {
            render_board(
                &k,
                size,
                &board,
                &t,
                o,
                &mut rand_chacha::ChaCha8Rng::seed_from_u64(2),
            )
        };
        let clean = render(&RenderOptions {
            noise_sigma: 0.0,
            shot_noise: 0.0,
            noise_correlation_px: 0.0,
            ..RenderOptions::d435()
        });
        let spread = |img: &GrayImage| {
            let d: Vec<f64> = img
                .pixels()
                .zip(clean.pixels())
                .map(|(a, b)| a[0] as f64 - b[0] as f64)
                .collect();
            (d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt()
        };
        let default_noise = spread(&render(&RenderOptions {
            blur_sigma: RenderOptions::d435().blur_sigma,
            ..RenderOptions::default()
        }));
        let d435_noise = spread(&render(&RenderOptions::d435()));
        assert!(
            d435_noise > 1.4 * default_noise,
            "{d435_noise} vs {default_noise}"
        );
    }

    #[test]
    fn depth_is_board_distance() {
        let k = Intrinsics::pinhole(800.0, 800.0, 319.5, 239.5);
        let board = BoardSpec {
            cols: 7,
            rows: 5,
            square_mm: 30.0,
        };
        let t = Isometry3::from_parts(
            Translation3::new(-0.09, -0.06, 0.6),
            UnitQuaternion::identity(),
        );
        let d = render_depth(
            &k,
            ImageSize {
                width: 640,
                height: 480,
            },
            &board,
            &t,
            &DepthModel::default(),
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(0),
        );
        let v = d.get_pixel(320, 240)[0] as f64;
        assert!((v - 600.0).abs() < 5.0, "{v}");
        assert_eq!(d.get_pixel(0, 0)[0], 0);
    }
}
