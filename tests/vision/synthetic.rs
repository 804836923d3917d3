//! Synthetic renders with exact truth: accuracy, order, completeness, board-size checks.

use crate::common::vision::render::{self, Scene};
use crate::common::vision::{gray, rms};
use armcal::vision::{
    BoardSize, DetectOptions, SubpixOptions, detect_chessboard, detect_chessboard_dynamic,
    refine_corners_subpixel,
};

/// OpenCV 5.1 on the same renders, measured offline (findChessboardCorners with
/// ADAPTIVE_THRESH + NORMALIZE_IMAGE, then cornerSubPix 30 iterations, eps 1e-3): the better
/// of winSize 11x11 and 5x5, RMS px vs truth.
const OPENCV_BEST_RMS: [(&str, f64); 15] = [
    ("clean_frontal", 0.0567),
    ("clean_tilt30", 0.0638),
    ("clean_tilt45", 0.0364),
    ("tilt60", 0.0710),
    ("tilt60x", 0.0687),
    ("blur1", 0.0208),
    ("blur2", 0.0158),
    ("blur2_tilt50", 0.0163),
    ("uneven", 0.0763),
    ("noise3", 0.0399),
    ("noise6_blur1", 0.0528),
    ("all", 0.0604),
    ("small_squares", 0.0772),
    ("roll90", 0.0430),
    ("roll180", 0.0686),
];

fn size(s: &Scene) -> BoardSize {
    BoardSize {
        cols: s.cols,
        rows: s.rows,
    }
}

/// Every case is found in truth order (9x6 is unambiguous) with RMS no worse than OpenCV's.
#[test]
fn renders_accuracy_vs_truth_and_opencv() {
    let opts = DetectOptions::default();
    let cases = render::cases();
    assert_eq!(cases.len(), OPENCV_BEST_RMS.len());
    for (name, scene) in &cases {
        let img = gray(scene);
        let d = detect_chessboard(&img, size(scene), &opts).expect("detect");
        assert!(d.found, "{name}: not found");
        let truth = render::truth(scene);
        let e = rms(&d.corners, &truth);
        let cv = OPENCV_BEST_RMS
            .iter()
            .find(|c| c.0 == *name)
            .map(|c| c.1)
            .expect("opencv figure");
        eprintln!("{name:16} ours {e:.4} px   opencv {cv:.4} px");
        // Measured: 0.015..0.062 px; clean sharp renders 0.015..0.043 px.
        assert!(e < 0.08, "{name}: RMS {e:.4} px");
        assert!(
            e <= 1.1 * cv + 0.003,
            "{name}: RMS {e:.4} px worse than OpenCV's {cv:.4}"
        );
        if name.starts_with("clean") {
            assert!(e < 0.05, "{name}: clean render RMS {e:.4} px");
        }
    }
}

/// Boards with a 180-degree symmetry: found, flagged, either of the two orders.
#[test]
fn symmetric_boards_flagged() {
    for (cols, rows) in [(7, 5), (8, 6)] {
        let s = Scene {
            cols,
            rows,
            tilt_y_deg: 20.0,
            roll_deg: 7.0,
            ..Scene::default()
        };
        let d = detect_chessboard(&gray(&s), size(&s), &DetectOptions::default()).expect("detect");
        assert!(d.found, "{cols}x{rows}");
        assert!(d.symmetric_180, "{cols}x{rows}");
        let truth = render::truth(&s);
        let rev: Vec<[f64; 2]> = truth.iter().rev().copied().collect();
        let e = rms(&d.corners, &truth).min(rms(&d.corners, &rev));
        assert!(e < 0.1, "{cols}x{rows}: RMS {e}");
    }
    // Different parity: never symmetric.
    let s = Scene {
        cols: 8,
        rows: 5,
        ..Scene::default()
    };
    let d = detect_chessboard(&gray(&s), size(&s), &DetectOptions::default()).expect("detect");
    assert!(d.found && !d.symmetric_180);
    assert!(
        rms(&d.corners, &render::truth(&s)) < 0.1,
        "8x5 must be in truth order"
    );
}

/// Asking for the transposed size gives rows of the requested length (like OpenCV).
#[test]
fn transposed_request() {
    let s = Scene::default();
    let d = detect_chessboard(
        &gray(&s),
        BoardSize { cols: 6, rows: 9 },
        &DetectOptions::default(),
    )
    .expect("detect");
    assert!(d.found);
    assert_eq!(d.corners.len(), 54);
    let p = &d.corners;
    // Six corners per row: corner 6 starts the second row, one square away from corner 0.
    let step = crate::common::vision::dist(p[0], p[6]);
    assert!((step - 40.0).abs() < 3.0, "row step {step}");
}

/// A board of another size is not reported, neither bigger nor smaller than requested.
#[test]
fn wrong_board_size_not_found() {
    let img = gray(&Scene {
        tilt_y_deg: 15.0,
        ..Scene::default()
    });
    for (cols, rows) in [(8, 6), (9, 5), (10, 6), (9, 7), (7, 4)] {
        let d = detect_chessboard(&img, BoardSize { cols, rows }, &DetectOptions::default())
            .expect("detect");
        assert!(!d.found, "a 9x6 board was reported as {cols}x{rows}");
    }
}

/// Boards cut by the image border or occluded are never reported.
#[test]
fn partial_and_occluded_boards_not_found() {
    let opts = DetectOptions::default();
    // Shift the board so that one corner column (or row) is out of frame.
    for shift in [[-172.0, 0.0], [172.0, 0.0], [0.0, -150.0], [0.0, 150.0]] {
        let s = Scene {
            shift,
            ..Scene::default()
        };
        let d = detect_chessboard(&gray(&s), size(&s), &opts).expect("detect");
        assert!(
            !d.found,
            "board shifted by {shift:?} (partly out of frame) reported"
        );
    }
    // Bars over the board: vertical, horizontal, a blob over one corner.
    let s = Scene {
        tilt_y_deg: 10.0,
        ..Scene::default()
    };
    let truth = render::truth(&s);
    let base = gray(&s);
    let corner = |i: usize| truth[i];
    let rects: Vec<(f64, f64, f64, f64)> = vec![
        (corner(4)[0] - 8.0, 0.0, corner(4)[0] + 8.0, 480.0),
        (0.0, corner(27)[1] - 8.0, 640.0, corner(27)[1] + 8.0),
        (
            corner(40)[0] - 6.0,
            corner(40)[1] - 6.0,
            corner(40)[0] + 6.0,
            corner(40)[1] + 6.0,
        ),
        (
            corner(53)[0] - 6.0,
            corner(53)[1] - 6.0,
            corner(53)[0] + 6.0,
            corner(53)[1] + 6.0,
        ),
    ];
    for (x0, y0, x1, y1) in rects {
        for value in [0u8, 200] {
            let mut img = base.clone();
            for (x, y, p) in img.enumerate_pixels_mut() {
                let (x, y) = (x as f64, y as f64);
                if x >= x0 && x <= x1 && y >= y0 && y <= y1 {
                    p.0[0] = value;
                }
            }
            let d = detect_chessboard(&img, size(&s), &opts).expect("detect");
            assert!(
                !d.found,
                "occluder {x0:.0},{y0:.0}-{x1:.0},{y1:.0} value {value}: reported"
            );
        }
    }
}

/// Colour and 16-bit inputs give the same corners as 8-bit grey.
#[test]
fn colour_and_16bit_inputs() {
    let s = Scene {
        tilt_x_deg: 20.0,
        blur_sigma: 0.7,
        ..Scene::default()
    };
    let g = gray(&s);
    let opts = DetectOptions::default();
    let d8 = detect_chessboard(&g, size(&s), &opts).expect("detect");
    assert!(d8.found);
    let rgb = image::DynamicImage::ImageLuma8(g.clone()).to_rgb8();
    let dc = detect_chessboard_dynamic(&image::DynamicImage::ImageRgb8(rgb), size(&s), &opts)
        .expect("rgb");
    assert!(dc.found);
    assert!(rms(&dc.corners, &d8.corners) < 0.02);
    // 12-bit data in a 16-bit container (values 0..4095): stretched, still found.
    let g16 =
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(g.width(), g.height(), |x, y| {
            image::Luma([g.get_pixel(x, y).0[0] as u16 * 16])
        });
    let d16 = detect_chessboard_dynamic(&image::DynamicImage::ImageLuma16(g16), size(&s), &opts)
        .expect("16-bit");
    assert!(d16.found);
    assert!(rms(&d16.corners, &render::truth(&s)) < 0.1);
}

/// The refiner on its own pulls perturbed truth back to truth.
#[test]
fn standalone_subpixel_refinement() {
    let s = Scene {
        tilt_y_deg: 25.0,
        blur_sigma: 1.0,
        ..Scene::default()
    };
    let img = gray(&s);
    let truth = render::truth(&s);
    let mut c: Vec<[f64; 2]> = truth
        .iter()
        .enumerate()
        .map(|(i, p)| {
            [
                p[0] + 1.2 * ((i % 3) as f64 - 1.0),
                p[1] - 0.9 * ((i % 2) as f64 * 2.0 - 1.0),
            ]
        })
        .collect();
    let q = refine_corners_subpixel(
        &img,
        &mut c,
        &SubpixOptions {
            half_window: 7,
            ..SubpixOptions::default()
        },
    )
    .expect("refine");
    assert_eq!(q.len(), c.len());
    let e = rms(&c, &truth);
    assert!(e < 0.04, "refined RMS {e}");
    assert!(q.iter().all(|v| v.is_finite()));
}
