//! Drawing detected corners over an image (overlays of `armcal detect`, capture
//! thumbnails of the API).

use image::{Rgb, RgbImage};

/// The image with the corners drawn: a line through them in order (green), each
/// corner a cross (red; blue at the start of each row of `cols`), the first corner a
/// larger yellow square. Corners are in `img`'s pixels.
pub fn draw_corners(img: &image::DynamicImage, corners: &[[f64; 2]], cols: usize) -> RgbImage {
    let mut out = img.to_rgb8();
    let (w, h) = (out.width() as i64, out.height() as i64);
    let put = |x: i64, y: i64, c: Rgb<u8>, out: &mut RgbImage| {
        if x >= 0 && y >= 0 && x < w && y < h {
            out.put_pixel(x as u32, y as u32, c);
        }
    };
    for pair in corners.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        let steps = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).max(1);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            put(
                (a[0] + t * (b[0] - a[0])).round() as i64,
                (a[1] + t * (b[1] - a[1])).round() as i64,
                Rgb([0, 200, 0]),
                &mut out,
            );
        }
    }
    for (k, c) in corners.iter().enumerate() {
        let (x, y) = (c[0].round() as i64, c[1].round() as i64);
        let r = if k == 0 { 6 } else { 3 };
        let colour = if k == 0 {
            Rgb([255, 220, 0])
        } else if cols > 0 && k % cols == 0 {
            Rgb([0, 120, 255])
        } else {
            Rgb([255, 0, 0])
        };
        for d in -r..=r {
            put(x + d, y, colour, &mut out);
            put(x, y + d, colour, &mut out);
            if k == 0 {
                put(x + d, y - r, colour, &mut out);
                put(x + d, y + r, colour, &mut out);
                put(x - r, y + d, colour, &mut out);
                put(x + r, y + d, colour, &mut out);
            }
        }
    }
    out
}
