//! Real photos: OpenCV's `samples/data/left*.jpg` (9x6 inner corners) and negatives.

use crate::common::vision::dist;
use armcal::vision::{BoardSize, DetectOptions, decode_image, detect_chessboard_dynamic};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data");
const BOARD: BoardSize = BoardSize { cols: 9, rows: 6 };

fn load(path: &str) -> image::DynamicImage {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("read {path}: {e}"));
    decode_image(&bytes, 1 << 26).unwrap_or_else(|e| panic!("decode {path}: {e}"))
}

fn reference(file: &str) -> Vec<(String, Vec<[f64; 2]>)> {
    let path = format!("{DATA}/opencv_left/{file}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("read json")).expect("json");
    assert_eq!(v["pattern"], serde_json::json!([9, 6]));
    let mut out: Vec<(String, Vec<[f64; 2]>)> = v["images"]
        .as_object()
        .expect("images")
        .iter()
        .map(|(name, img)| {
            assert_eq!(img["found"], serde_json::json!(true), "{name}");
            let c = img["corners"]
                .as_array()
                .expect("corners")
                .iter()
                .map(|p| [p[0].as_f64().expect("x"), p[1].as_f64().expect("y")])
                .collect();
            (name.clone(), c)
        })
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

/// All 13 photos are found, in OpenCV's corner order, close to OpenCV's 5x5-window corners.
#[test]
fn opencv_samples_found_in_opencv_order() {
    let refs = reference("opencv_corners_win5.json");
    assert_eq!(refs.len(), 13);
    let opts = DetectOptions::default();
    let mut worst_median: f64 = 0.0;
    for (name, truth) in &refs {
        let img = load(&format!("{DATA}/opencv_left/{name}"));
        let d = detect_chessboard_dynamic(&img, BOARD, &opts).expect("detect");
        assert!(d.found, "{name}: not found");
        assert!(!d.symmetric_180, "9x6 is not 180-degree symmetric");
        assert_eq!(d.corners.len(), 54);
        assert_eq!(d.quality.len(), 54);
        let mut ds: Vec<f64> = d
            .corners
            .iter()
            .zip(truth)
            .map(|(a, b)| dist(*a, *b))
            .collect();
        ds.sort_by(f64::total_cmp);
        let median = ds[ds.len() / 2];
        let max = ds[ds.len() - 1];
        // Same order as OpenCV: a wrong order would put corners a square (> 20 px) apart.
        assert!(
            max < 1.0,
            "{name}: max distance to OpenCV win5 corners {max:.3} px"
        );
        // Measured: per-image medians 0.07..0.15 px (we use larger, spacing-adaptive windows).
        assert!(
            median < 0.16,
            "{name}: median distance to OpenCV win5 corners {median:.3} px"
        );
        assert!(
            // Measured: 0.15..0.25 px.
            d.quality.iter().all(|q| q.is_finite() && *q < 0.4),
            "{name}: quality {:?}",
            d.quality
        );
        worst_median = worst_median.max(median);
    }
    eprintln!("worst per-image median distance to win5: {worst_median:.3} px");
}

/// The quality gate: photos pass a 0.5 px gate, none passes an absurdly strict one.
#[test]
fn quality_gate() {
    let strict = DetectOptions {
        max_corner_quality_px: 1e-6,
        ..DetectOptions::default()
    };
    let gate = DetectOptions {
        max_corner_quality_px: 0.5,
        ..DetectOptions::default()
    };
    for name in ["left01.jpg", "left05.jpg", "left13.jpg"] {
        let img = load(&format!("{DATA}/opencv_left/{name}"));
        assert!(
            detect_chessboard_dynamic(&img, BOARD, &gate)
                .expect("detect")
                .found,
            "{name}"
        );
        assert!(
            !detect_chessboard_dynamic(&img, BOARD, &strict)
                .expect("detect")
                .found,
            "{name}"
        );
    }
}

/// The first corner follows OpenCV's rule: dark square diagonally inside, clockwise order.
#[test]
fn opencv_order_matches_11x11_reference_too() {
    let refs = reference("opencv_corners.json");
    for (name, truth) in refs.iter().take(4) {
        let img = load(&format!("{DATA}/opencv_left/{name}"));
        let d = detect_chessboard_dynamic(&img, BOARD, &DetectOptions::default()).expect("detect");
        assert!(d.found, "{name}");
        assert!(
            dist(d.corners[0], truth[0]) < 8.0,
            "{name}: first corner differs from OpenCV's"
        );
        assert!(
            dist(d.corners[53], truth[53]) < 8.0,
            "{name}: last corner differs from OpenCV's"
        );
    }
}

/// Nothing is found on the negatives (photos, sudoku, blank, noise, cut or occluded board).
#[test]
fn negatives_not_found_in_bounded_time() {
    let dir = format!("{DATA}/negatives");
    let mut n = 0;
    let mut names: Vec<_> = std::fs::read_dir(&dir)
        .expect("negatives dir")
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .collect();
    names.sort();
    for p in names {
        let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
        if ext != "png" && ext != "jpg" {
            continue;
        }
        let img = load(p.to_str().expect("utf8 path"));
        let d = detect_chessboard_dynamic(&img, BOARD, &DetectOptions::default()).expect("detect");
        assert!(!d.found, "{}: false positive", p.display());
        assert!(d.corners.is_empty());
        // Release takes < 10 ms; this bound only catches unbounded searches in test builds.
        assert!(
            d.elapsed_ms < 1000.0,
            "{}: {} ms",
            p.display(),
            d.elapsed_ms
        );
        n += 1;
    }
    assert_eq!(n, 8);
}

/// Maps a reference corner into a flipped image of size (w, h).
type PointMap = fn([f64; 2], f64, f64) -> [f64; 2];

/// OpenCV's rule also holds on mirrored and upside-down photos (checked offline with
/// opencv-python on the flipped photos: clockwise order and a dark first square in all 13):
/// the corners are the transformed reference corners, in an order with positive handedness.
#[test]
fn order_rule_on_flipped_photos() {
    let refs = reference("opencv_corners_win5.json");
    for (name, truth) in refs.iter().take(5) {
        let g = load(&format!("{DATA}/opencv_left/{name}")).to_luma8();
        let (w, h) = (g.width() as f64, g.height() as f64);
        let variants: [(image::GrayImage, PointMap); 2] = [
            (image::imageops::flip_horizontal(&g), |p, w, _| {
                [w - 1.0 - p[0], p[1]]
            }),
            (image::imageops::rotate180(&g), |p, w, h| {
                [w - 1.0 - p[0], h - 1.0 - p[1]]
            }),
        ];
        for (k, (img, map)) in variants.iter().enumerate() {
            let d = armcal::vision::detect_chessboard(img, BOARD, &DetectOptions::default())
                .expect("detect");
            assert!(d.found, "{name} variant {k}");
            let c = &d.corners;
            let a = [c[8][0] - c[0][0], c[8][1] - c[0][1]];
            let b = [c[45][0] - c[0][0], c[45][1] - c[0][1]];
            assert!(
                a[0] * b[1] - a[1] * b[0] > 0.0,
                "{name} variant {k}: handedness"
            );
            for t in truth {
                let m = map(*t, w, h);
                let best = c.iter().map(|p| dist(*p, m)).fold(f64::INFINITY, f64::min);
                assert!(best < 1.0, "{name} variant {k}: corner {m:?} missing");
            }
            // 9x6 has one dark-first-square, clockwise order: rotating the image keeps the
            // same physical first corner; mirroring makes it the first corner of the last row.
            let first = if k == 1 { truth[0] } else { truth[45] };
            assert!(
                dist(c[0], map(first, w, h)) < 1.0,
                "{name} variant {k}: first corner"
            );
        }
    }
}
