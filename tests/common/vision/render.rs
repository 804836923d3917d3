//! Test renderer: a chessboard seen through a pinhole camera, with exact corner truth.
//!
//! Board frame: inner corner (c, r) is at board point (c, r) (units: squares); squares cover
//! [-1, cols] x [-1, rows]; the square [0,1] x [0,1] is black (OpenCV's first-corner rule);
//! a white margin of `margin` squares surrounds the squares, and the rest is a grey
//! background. Pixels are rendered by `ss x ss` supersampling (box pixel, centres at integer
//! coordinates; N-rooks pattern), then optionally Gaussian-blurred, lit unevenly and given Gaussian noise.
#![allow(dead_code)]

/// Scene description.
#[derive(Clone, Debug)]
pub struct Scene {
    pub width: usize,
    pub height: usize,
    pub cols: usize,
    pub rows: usize,
    /// Square size in pixels at the board centre when seen frontally.
    pub square_px: f64,
    /// Rotation of the board about the image-vertical axis (deg), then about horizontal (deg).
    pub tilt_y_deg: f64,
    pub tilt_x_deg: f64,
    /// In-plane rotation (deg).
    pub roll_deg: f64,
    /// Board centre shift from the image centre (pixels).
    pub shift: [f64; 2],
    /// Focal length in pixels.
    pub focal: f64,
    pub margin: f64,
    pub blur_sigma: f64,
    /// Lighting: gain varies linearly from 1 - uneven to 1 + uneven across the image.
    pub uneven: f64,
    pub noise_sigma: f64,
    pub ss: usize,
    pub seed: u64,
    pub black: f64,
    pub white: f64,
    pub background: f64,
}

impl Default for Scene {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            cols: 9,
            rows: 6,
            square_px: 40.0,
            tilt_y_deg: 0.0,
            tilt_x_deg: 0.0,
            roll_deg: 0.0,
            shift: [0.0, 0.0],
            focal: 800.0,
            margin: 0.6,
            blur_sigma: 0.0,
            uneven: 0.0,
            noise_sigma: 0.0,
            ss: 5,
            seed: 1,
            black: 30.0,
            white: 220.0,
            background: 120.0,
        }
    }
}

/// 3x3 homography board -> image (row-major).
pub fn homography(s: &Scene) -> [[f64; 3]; 3] {
    let (ay, ax, az) = (
        s.tilt_y_deg.to_radians(),
        s.tilt_x_deg.to_radians(),
        s.roll_deg.to_radians(),
    );
    let ry = [
        [ay.cos(), 0.0, ay.sin()],
        [0.0, 1.0, 0.0],
        [-ay.sin(), 0.0, ay.cos()],
    ];
    let rx = [
        [1.0, 0.0, 0.0],
        [0.0, ax.cos(), -ax.sin()],
        [0.0, ax.sin(), ax.cos()],
    ];
    let rz = [
        [az.cos(), -az.sin(), 0.0],
        [az.sin(), az.cos(), 0.0],
        [0.0, 0.0, 1.0],
    ];
    let r = mul(&mul(&ry, &rx), &rz);
    // Board point (X, Y) in squares; metric scale so that square = square_px at distance f.
    let d = s.focal; // distance such that 1 unit = square_px px frontally
    let sc = s.square_px;
    let cx = (s.cols as f64 - 1.0) / 2.0;
    let cy = (s.rows as f64 - 1.0) / 2.0;
    // Camera point = R * [sc (X - cx), sc (Y - cy), 0] + [0, 0, d]
    let k = [
        [s.focal, 0.0, (s.width as f64 - 1.0) / 2.0 + s.shift[0]],
        [0.0, s.focal, (s.height as f64 - 1.0) / 2.0 + s.shift[1]],
        [0.0, 0.0, 1.0],
    ];
    let m = [
        [
            r[0][0] * sc,
            r[0][1] * sc,
            -(r[0][0] * cx + r[0][1] * cy) * sc,
        ],
        [
            r[1][0] * sc,
            r[1][1] * sc,
            -(r[1][0] * cx + r[1][1] * cy) * sc,
        ],
        [
            r[2][0] * sc,
            r[2][1] * sc,
            -(r[2][0] * cx + r[2][1] * cy) * sc + d,
        ],
    ];
    mul(&k, &m)
}

fn mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut o = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            o[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    o
}

fn inv(m: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    let c = |a: usize, b: usize, c: usize, d: usize| m[a][b] * m[c][d];
    [
        [
            (c(1, 1, 2, 2) - c(1, 2, 2, 1)) / det,
            (c(0, 2, 2, 1) - c(0, 1, 2, 2)) / det,
            (c(0, 1, 1, 2) - c(0, 2, 1, 1)) / det,
        ],
        [
            (c(1, 2, 2, 0) - c(1, 0, 2, 2)) / det,
            (c(0, 0, 2, 2) - c(0, 2, 2, 0)) / det,
            (c(0, 2, 1, 0) - c(0, 0, 1, 2)) / det,
        ],
        [
            (c(1, 0, 2, 1) - c(1, 1, 2, 0)) / det,
            (c(0, 1, 2, 0) - c(0, 0, 2, 1)) / det,
            (c(0, 0, 1, 1) - c(0, 1, 1, 0)) / det,
        ],
    ]
}

fn apply(h: &[[f64; 3]; 3], x: f64, y: f64) -> [f64; 2] {
    let w = h[2][0] * x + h[2][1] * y + h[2][2];
    [
        (h[0][0] * x + h[0][1] * y + h[0][2]) / w,
        (h[1][0] * x + h[1][1] * y + h[1][2]) / w,
    ]
}

/// Truth corners in OpenCV order (row by row from board corner (0, 0)).
pub fn truth(s: &Scene) -> Vec<[f64; 2]> {
    let h = homography(s);
    let mut v = Vec::new();
    for r in 0..s.rows {
        for c in 0..s.cols {
            v.push(apply(&h, c as f64, r as f64));
        }
    }
    v
}

/// Renders the scene to 8-bit grey (row-major, width x height).
pub fn render(s: &Scene) -> Vec<u8> {
    let h = homography(s);
    let hi = inv(&h);
    let (w, ht) = (s.width, s.height);
    let mut img = vec![0.0f64; w * ht];
    let n = s.ss.max(1);
    let nn = n * n;
    let (x0, x1) = (-1.0 - s.margin, s.cols as f64 + s.margin);
    let (y0, y1) = (-1.0 - s.margin, s.rows as f64 + s.margin);
    for y in 0..ht {
        for x in 0..w {
            let mut acc = 0.0;
            for k in 0..nn {
                {
                    // N-rooks pattern: all sample x (and y) offsets distinct, so axis-aligned
                    // edges are resolved to 1/(ss*ss) px instead of 1/ss px.
                    let u = x as f64 - 0.5 + (k as f64 + 0.5) / nn as f64;
                    let v =
                        y as f64 - 0.5 + ((k * (n + 1)) % nn) as f64 / nn as f64 + 0.5 / nn as f64;
                    let den = hi[2][0] * u + hi[2][1] * v + hi[2][2];
                    let val = if den <= 0.0 {
                        s.background
                    } else {
                        let p = apply(&hi, u, v);
                        if p[0] < x0 || p[0] > x1 || p[1] < y0 || p[1] > y1 {
                            s.background
                        } else if p[0] < -1.0
                            || p[0] > s.cols as f64
                            || p[1] < -1.0
                            || p[1] > s.rows as f64
                        {
                            s.white
                        } else if (p[0].floor() as i64 + p[1].floor() as i64).rem_euclid(2) == 0 {
                            s.black
                        } else {
                            s.white
                        }
                    };
                    acc += val;
                }
            }
            img[y * w + x] = acc / nn as f64;
        }
    }
    if s.blur_sigma > 0.0 {
        img = gauss(&img, w, ht, s.blur_sigma);
    }
    let mut rng = s
        .seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut next = || {
        rng = rng
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((rng >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    img.iter()
        .enumerate()
        .map(|(k, &v)| {
            let gx = (k % w) as f64 / w as f64;
            let gy = (k / w) as f64 / ht as f64;
            let gain = 1.0 - s.uneven + 2.0 * s.uneven * (0.7 * gx + 0.3 * gy);
            let mut v = v * gain;
            if s.noise_sigma > 0.0 {
                let (a, b) = (next(), next());
                v += s.noise_sigma * (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos();
            }
            v.round().clamp(0.0, 255.0) as u8
        })
        .collect()
}

fn gauss(src: &[f64], w: usize, h: usize, sigma: f64) -> Vec<f64> {
    let r = (3.5 * sigma).ceil() as i64;
    let k: Vec<f64> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let ks: f64 = k.iter().sum();
    let k: Vec<f64> = k.iter().map(|v| v / ks).collect();
    let mut tmp = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut a = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let xx = (x as i64 + i as i64 - r).clamp(0, w as i64 - 1) as usize;
                a += kv * src[y * w + xx];
            }
            tmp[y * w + x] = a;
        }
    }
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut a = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let yy = (y as i64 + i as i64 - r).clamp(0, h as i64 - 1) as usize;
                a += kv * tmp[yy * w + x];
            }
            out[y * w + x] = a;
        }
    }
    out
}

/// The named synthetic cases used by the accuracy test and the offline OpenCV comparison.
pub fn cases() -> Vec<(&'static str, Scene)> {
    let base = Scene::default();
    vec![
        (
            "clean_frontal",
            Scene {
                roll_deg: 3.0,
                ..base.clone()
            },
        ),
        (
            "clean_tilt30",
            Scene {
                tilt_y_deg: 30.0,
                tilt_x_deg: 10.0,
                roll_deg: -5.0,
                ..base.clone()
            },
        ),
        (
            "clean_tilt45",
            Scene {
                tilt_y_deg: -45.0,
                tilt_x_deg: 12.0,
                roll_deg: 8.0,
                square_px: 36.0,
                ..base.clone()
            },
        ),
        (
            "tilt60",
            Scene {
                tilt_y_deg: 60.0,
                roll_deg: 4.0,
                square_px: 34.0,
                seed: 2,
                ..base.clone()
            },
        ),
        (
            "tilt60x",
            Scene {
                tilt_x_deg: -55.0,
                tilt_y_deg: 20.0,
                square_px: 34.0,
                seed: 3,
                ..base.clone()
            },
        ),
        (
            "blur1",
            Scene {
                tilt_y_deg: 20.0,
                roll_deg: 10.0,
                blur_sigma: 1.0,
                ..base.clone()
            },
        ),
        (
            "blur2",
            Scene {
                tilt_x_deg: 25.0,
                roll_deg: -12.0,
                blur_sigma: 2.0,
                ..base.clone()
            },
        ),
        (
            "blur2_tilt50",
            Scene {
                tilt_y_deg: 50.0,
                blur_sigma: 2.0,
                square_px: 38.0,
                ..base.clone()
            },
        ),
        (
            "uneven",
            Scene {
                tilt_y_deg: 25.0,
                uneven: 0.6,
                ..base.clone()
            },
        ),
        (
            "noise3",
            Scene {
                tilt_y_deg: -20.0,
                roll_deg: 30.0,
                noise_sigma: 3.0,
                seed: 4,
                ..base.clone()
            },
        ),
        (
            "noise6_blur1",
            Scene {
                tilt_x_deg: 30.0,
                noise_sigma: 6.0,
                blur_sigma: 1.0,
                seed: 5,
                ..base.clone()
            },
        ),
        (
            "all",
            Scene {
                tilt_y_deg: 40.0,
                tilt_x_deg: 15.0,
                roll_deg: 20.0,
                blur_sigma: 1.5,
                uneven: 0.5,
                noise_sigma: 4.0,
                seed: 6,
                ..base.clone()
            },
        ),
        (
            "small_squares",
            Scene {
                square_px: 22.0,
                tilt_y_deg: 15.0,
                ..base.clone()
            },
        ),
        (
            "roll90",
            Scene {
                roll_deg: 95.0,
                tilt_y_deg: 15.0,
                square_px: 34.0,
                ..base.clone()
            },
        ),
        (
            "roll180",
            Scene {
                roll_deg: 178.0,
                tilt_x_deg: 15.0,
                ..base.clone()
            },
        ),
    ]
}
