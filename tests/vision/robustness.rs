//! No panic on any input: typed errors or "not found".
use armcal::vision::{
    BoardSize, DetectOptions, SubpixOptions, VisionError, decode_image, detect_chessboard,
    detect_chessboard_dynamic, refine_corners_subpixel,
};
use image::{DynamicImage, GrayImage};

const B: BoardSize = BoardSize { cols: 9, rows: 6 };
const PHOTO: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/opencv_left/left01.jpg"
);

#[test]
fn empty_images_are_errors() {
    for (w, h) in [(0, 0), (0, 10), (10, 0)] {
        let e = detect_chessboard(&GrayImage::new(w, h), B, &DetectOptions::default()).unwrap_err();
        assert!(matches!(e, VisionError::EmptyImage { .. }), "{e}");
        assert!(e.to_string().contains("empty"));
        let e =
            detect_chessboard_dynamic(&DynamicImage::new_rgb8(w, h), B, &DetectOptions::default())
                .unwrap_err();
        assert!(matches!(e, VisionError::EmptyImage { .. }));
    }
}

#[test]
fn tiny_and_degenerate_images_not_found() {
    for (w, h) in [
        (1, 1),
        (2, 2),
        (1, 5000),
        (5000, 1),
        (11, 11),
        (23, 40),
        (40, 23),
        (64, 64),
    ] {
        for v in [0u8, 128, 255] {
            let d = detect_chessboard(
                &GrayImage::from_pixel(w, h, image::Luma([v])),
                B,
                &DetectOptions::default(),
            )
            .expect("no error");
            assert!(!d.found, "{w}x{h}");
        }
    }
    // Pixel-level checkerboard and stripes: many X-like junctions, no board.
    let pix = GrayImage::from_fn(640, 480, |x, y| {
        image::Luma([if (x + y) % 2 == 0 { 0 } else { 255 }])
    });
    let d = detect_chessboard(&pix, B, &DetectOptions::default()).expect("ok");
    assert!(!d.found);
    let cb = GrayImage::from_fn(640, 480, |x, y| {
        image::Luma([if (x / 3 + y / 3) % 2 == 0 { 0 } else { 255 }])
    });
    let d = detect_chessboard(&cb, B, &DetectOptions::default()).expect("ok");
    assert!(
        !d.found,
        "a 3-px checkerboard filling the frame is not a complete 9x6 board"
    );
}

#[test]
fn too_large_images_are_errors() {
    let opts = DetectOptions {
        max_pixels: 10_000,
        ..DetectOptions::default()
    };
    let e = detect_chessboard(&GrayImage::new(200, 100), B, &opts).unwrap_err();
    assert!(
        matches!(
            e,
            VisionError::ImageTooLarge {
                width: 200,
                height: 100,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("max_pixels"));
    // A PNG header announcing 100000 x 100000 pixels is refused before any allocation.
    let mut png = Vec::new();
    GrayImage::new(4, 4)
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .expect("encode");
    png[16..20].copy_from_slice(&100_000u32.to_be_bytes());
    png[20..24].copy_from_slice(&100_000u32.to_be_bytes());
    let crc = crc32(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    let e = decode_image(&png, 100_000_000).unwrap_err();
    assert!(
        matches!(
            e,
            VisionError::ImageTooLarge {
                width: 100_000,
                height: 100_000,
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn corrupt_and_truncated_files() {
    let bytes = std::fs::read(PHOTO).expect("read photo");
    assert!(matches!(
        decode_image(&[], 1 << 26),
        Err(VisionError::Decode { .. })
    ));
    assert!(matches!(
        decode_image(b"not an image at all", 1 << 26),
        Err(VisionError::Decode { .. })
    ));
    for cut in [
        2usize,
        16,
        100,
        600,
        2000,
        bytes.len() / 2,
        bytes.len() - 10,
    ] {
        // Either a typed error or a (partial) image on which detection does not panic.
        match decode_image(&bytes[..cut], 1 << 26) {
            Err(e) => assert!(matches!(e, VisionError::Decode { .. }), "{e}"),
            Ok(img) => {
                let _ =
                    detect_chessboard_dynamic(&img, B, &DetectOptions::default()).expect("detect");
            }
        }
    }
    let mut rng = 12345u64;
    let junk: Vec<u8> = (0..5000)
        .map(|_| {
            rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1);
            (rng >> 33) as u8
        })
        .collect();
    assert!(decode_image(&junk, 1 << 26).is_err());
    let full = decode_image(&bytes, 1 << 26).expect("whole file decodes");
    assert!(
        detect_chessboard_dynamic(&full, B, &DetectOptions::default())
            .expect("ok")
            .found
    );
}

#[test]
fn all_pixel_formats() {
    let g = decode_image(&std::fs::read(PHOTO).expect("read"), 1 << 26)
        .expect("decode")
        .to_luma8();
    let dynamic = DynamicImage::ImageLuma8(g);
    let variants = [
        dynamic.clone(),
        DynamicImage::ImageLumaA8(dynamic.to_luma_alpha8()),
        DynamicImage::ImageRgb8(dynamic.to_rgb8()),
        DynamicImage::ImageRgba8(dynamic.to_rgba8()),
        DynamicImage::ImageLuma16(dynamic.to_luma16()),
        DynamicImage::ImageLumaA16(dynamic.to_luma_alpha16()),
        DynamicImage::ImageRgb16(dynamic.to_rgb16()),
        DynamicImage::ImageRgba16(dynamic.to_rgba16()),
        DynamicImage::ImageRgb32F(dynamic.to_rgb32f()),
        DynamicImage::ImageRgba32F(dynamic.to_rgba32f()),
    ];
    for v in &variants {
        let d = detect_chessboard_dynamic(v, B, &DetectOptions::default()).expect("detect");
        assert!(d.found, "{:?}", v.color());
    }
    // Constant 16-bit and NaN float images: no panic, not found.
    let flat = DynamicImage::ImageLuma16(image::ImageBuffer::from_pixel(
        64,
        64,
        image::Luma([777u16]),
    ));
    assert!(
        !detect_chessboard_dynamic(&flat, B, &DetectOptions::default())
            .expect("ok")
            .found
    );
    let nan = DynamicImage::ImageRgb32F(image::ImageBuffer::from_pixel(
        64,
        64,
        image::Rgb([f32::NAN; 3]),
    ));
    assert!(
        !detect_chessboard_dynamic(&nan, B, &DetectOptions::default())
            .expect("ok")
            .found
    );
}

#[test]
fn bad_board_sizes_and_options() {
    let img = GrayImage::new(64, 64);
    for (cols, rows) in [
        (0, 0),
        (2, 5),
        (5, 2),
        (1, 1),
        (1001, 3),
        (usize::MAX, usize::MAX),
    ] {
        let e = detect_chessboard(&img, BoardSize { cols, rows }, &DetectOptions::default())
            .unwrap_err();
        assert!(
            matches!(e, VisionError::BadBoardSize { .. }),
            "{cols}x{rows}: {e}"
        );
        assert!(e.to_string().contains("INNER"));
    }
    let bad = [
        DetectOptions {
            detect_max_dim: 10,
            ..DetectOptions::default()
        },
        DetectOptions {
            time_budget_ms: f64::NAN,
            ..DetectOptions::default()
        },
        DetectOptions {
            subpix_window_fraction: 0.0,
            ..DetectOptions::default()
        },
        DetectOptions {
            subpix_min_half_window: 0,
            ..DetectOptions::default()
        },
        DetectOptions {
            subpix_max_half_window: 100,
            ..DetectOptions::default()
        },
        DetectOptions {
            min_cell_contrast: f32::INFINITY,
            ..DetectOptions::default()
        },
        DetectOptions {
            max_candidates: 0,
            ..DetectOptions::default()
        },
    ];
    for o in &bad {
        let e = detect_chessboard(&img, B, o).unwrap_err();
        assert!(matches!(e, VisionError::InvalidOption { .. }), "{o:?}: {e}");
    }
    // Huge budgets are valid (capped internally).
    for ms in [1e300, f64::MAX] {
        let o = DetectOptions {
            time_budget_ms: ms,
            ..DetectOptions::default()
        };
        assert!(!detect_chessboard(&img, B, &o).expect("ok").found);
    }
    // A zero time budget is valid and returns quickly with "not found".
    let photo = decode_image(&std::fs::read(PHOTO).expect("read"), 1 << 26).expect("decode");
    let o = DetectOptions {
        time_budget_ms: 0.0,
        ..DetectOptions::default()
    };
    assert!(!detect_chessboard_dynamic(&photo, B, &o).expect("ok").found);
}

#[test]
fn refine_handles_any_coordinates() {
    let img = GrayImage::from_fn(50, 40, |x, y| image::Luma([((x * 7 + y * 3) % 256) as u8]));
    let mut c = vec![
        [f64::NAN, 3.0],
        [f64::INFINITY, -1.0],
        [-100.0, 1e9],
        [0.0, 0.0],
        [49.0, 39.0],
        [25.3, 19.7],
    ];
    let q = refine_corners_subpixel(&img, &mut c, &SubpixOptions::default()).expect("ok");
    assert_eq!(q.len(), 6);
    assert!(q[0].is_infinite() && q[1].is_infinite());
    let flat = GrayImage::new(20, 20);
    let mut c = vec![[10.0, 10.0]];
    let q = refine_corners_subpixel(&flat, &mut c, &SubpixOptions::default()).expect("ok");
    assert_eq!(c[0], [10.0, 10.0], "flat window keeps its input");
    assert!(q[0].is_infinite());
    let bad = SubpixOptions {
        half_window: 0,
        ..SubpixOptions::default()
    };
    assert!(matches!(
        refine_corners_subpixel(&flat, &mut c, &bad),
        Err(VisionError::InvalidOption { .. })
    ));
    assert!(matches!(
        refine_corners_subpixel(&GrayImage::new(0, 0), &mut c, &SubpixOptions::default()),
        Err(VisionError::EmptyImage { .. })
    ));
}

fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// Random images, board sizes and options: never a panic, found only with the right count.
#[test]
fn random_inputs_never_panic() {
    let mut s = 0x9E37_79B9_7F4A_7C15u64;
    let mut rnd = move |n: u64| {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 33) % n.max(1)
    };
    for _ in 0..120 {
        let (w, h) = (rnd(300) as u32 + 1, rnd(300) as u32 + 1);
        let kind = rnd(4);
        let (bw, bh) = (rnd(30) as u32 + 2, rnd(30) as u32 + 2);
        let img = GrayImage::from_fn(w, h, |x, y| {
            image::Luma([match kind {
                0 => rnd(256) as u8,
                1 => (((x / bw) + (y / bh)) % 2 * 200 + 20) as u8,
                2 => (((x * 7 + y * 13) / bw) % 256) as u8,
                _ => (((x / bw) * 31 + (y / bh) * 17) % 256) as u8,
            }])
        });
        let size = BoardSize {
            cols: rnd(12) as usize + 1,
            rows: rnd(12) as usize + 1,
        };
        let opts = DetectOptions {
            detect_max_dim: 64 + rnd(512) as usize,
            max_candidates: 4 + rnd(3000) as usize,
            min_cell_contrast: rnd(30) as f32,
            subpix_max_half_window: 2 + rnd(12) as usize,
            ..DetectOptions::default()
        };
        match detect_chessboard(&img, size, &opts) {
            Ok(d) => {
                if d.found {
                    assert_eq!(d.corners.len(), size.cols * size.rows);
                    assert!(
                        d.corners
                            .iter()
                            .all(|c| c[0].is_finite() && c[1].is_finite())
                    );
                }
            }
            Err(e) => assert!(matches!(e, VisionError::BadBoardSize { .. }), "{e}"),
        }
    }
}
