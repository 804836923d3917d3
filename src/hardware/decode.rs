//! Pure decoders of raw camera frames into RGB8: packed YUYV 4:2:2 and MJPG.

use super::camera::{CameraError, Frame, PixelFormat};

fn bad(reason: String) -> CameraError {
    CameraError::BadFrame { reason }
}

#[inline]
fn clamp_u8(x: i32) -> u8 {
    x.clamp(0, 255) as u8
}

/// YUYV (Y0 U Y1 V, BT.601 limited range, as UVC cameras deliver it) → RGB8.
///
/// `bytes_per_line` is the row stride (V4L2 `bytesperline`); None means `2 · width`.
pub fn yuyv_to_rgb(
    data: &[u8],
    width: u32,
    height: u32,
    bytes_per_line: Option<usize>,
) -> Result<Vec<u8>, CameraError> {
    if width == 0 || height == 0 || !width.is_multiple_of(2) {
        return Err(bad(format!(
            "YUYV frame size {width}x{height}: width must be even and non-zero"
        )));
    }
    let (w, h) = (width as usize, height as usize);
    let stride = bytes_per_line.unwrap_or(2 * w);
    if stride < 2 * w {
        return Err(bad(format!(
            "YUYV stride {stride} below 2·width = {}",
            2 * w
        )));
    }
    let need = stride * (h - 1) + 2 * w;
    if data.len() < need {
        return Err(bad(format!(
            "YUYV frame has {} bytes, {width}x{height} needs {need}; the frame was truncated",
            data.len()
        )));
    }
    let mut out = vec![0u8; w * h * 3];
    for y in 0..h {
        let row = &data[y * stride..y * stride + 2 * w];
        let orow = &mut out[y * w * 3..(y + 1) * w * 3];
        for (px, (src, dst)) in row
            .chunks_exact(4)
            .zip(orow.chunks_exact_mut(6))
            .enumerate()
        {
            let _ = px;
            let (u, v) = (src[1] as i32 - 128, src[3] as i32 - 128);
            // Fixed point (×256) of R = 1.164(Y-16) + 1.596V, G = 1.164(Y-16) - 0.392U - 0.813V, B = 1.164(Y-16) + 2.017U.
            let ruv = 409 * v;
            let guv = -100 * u - 208 * v;
            let buv = 516 * u;
            for k in 0..2 {
                let c = 298 * (src[2 * k] as i32 - 16) + 128;
                dst[3 * k] = clamp_u8((c + ruv) >> 8);
                dst[3 * k + 1] = clamp_u8((c + guv) >> 8);
                dst[3 * k + 2] = clamp_u8((c + buv) >> 8);
            }
        }
    }
    Ok(out)
}

/// Standard Huffman tables of the JPEG specification (ITU-T T.81, Annex K.3), as one
/// DHT segment: (class << 4 | id, 16 code-length counts, values) for luma DC, luma AC,
/// chroma DC, chroma AC.
fn standard_dht_segment() -> Vec<u8> {
    const LUMA_DC_BITS: [u8; 16] = [0, 1, 5, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0];
    const CHROMA_DC_BITS: [u8; 16] = [0, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0];
    const DC_VALUES: [u8; 12] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11];
    const LUMA_AC_BITS: [u8; 16] = [0, 2, 1, 3, 3, 2, 4, 3, 5, 5, 4, 4, 0, 0, 1, 0x7d];
    const LUMA_AC_VALUES: [u8; 162] = [
        0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12, 0x21, 0x31, 0x41, 0x06, 0x13, 0x51, 0x61,
        0x07, 0x22, 0x71, 0x14, 0x32, 0x81, 0x91, 0xa1, 0x08, 0x23, 0x42, 0xb1, 0xc1, 0x15, 0x52,
        0xd1, 0xf0, 0x24, 0x33, 0x62, 0x72, 0x82, 0x09, 0x0a, 0x16, 0x17, 0x18, 0x19, 0x1a, 0x25,
        0x26, 0x27, 0x28, 0x29, 0x2a, 0x34, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3a, 0x43, 0x44, 0x45,
        0x46, 0x47, 0x48, 0x49, 0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5a, 0x63, 0x64,
        0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x83,
        0x84, 0x85, 0x86, 0x87, 0x88, 0x89, 0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99,
        0x9a, 0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6,
        0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3, 0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3,
        0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda, 0xe1, 0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8,
        0xe9, 0xea, 0xf1, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8, 0xf9, 0xfa,
    ];
    const CHROMA_AC_BITS: [u8; 16] = [0, 2, 1, 2, 4, 4, 3, 4, 7, 5, 4, 4, 0, 1, 2, 0x77];
    const CHROMA_AC_VALUES: [u8; 162] = [
        0x00, 0x01, 0x02, 0x03, 0x11, 0x04, 0x05, 0x21, 0x31, 0x06, 0x12, 0x41, 0x51, 0x07, 0x61,
        0x71, 0x13, 0x22, 0x32, 0x81, 0x08, 0x14, 0x42, 0x91, 0xa1, 0xb1, 0xc1, 0x09, 0x23, 0x33,
        0x52, 0xf0, 0x15, 0x62, 0x72, 0xd1, 0x0a, 0x16, 0x24, 0x34, 0xe1, 0x25, 0xf1, 0x17, 0x18,
        0x19, 0x1a, 0x26, 0x27, 0x28, 0x29, 0x2a, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3a, 0x43, 0x44,
        0x45, 0x46, 0x47, 0x48, 0x49, 0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5a, 0x63,
        0x64, 0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a,
        0x82, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89, 0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97,
        0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4,
        0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3, 0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca,
        0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda, 0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7,
        0xe8, 0xe9, 0xea, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8, 0xf9, 0xfa,
    ];
    let tables: [(u8, &[u8; 16], &[u8]); 4] = [
        (0x00, &LUMA_DC_BITS, &DC_VALUES),
        (0x10, &LUMA_AC_BITS, &LUMA_AC_VALUES),
        (0x01, &CHROMA_DC_BITS, &DC_VALUES),
        (0x11, &CHROMA_AC_BITS, &CHROMA_AC_VALUES),
    ];
    let body_len: usize = tables.iter().map(|t| 1 + 16 + t.2.len()).sum();
    let mut seg = vec![0xFF, 0xC4];
    seg.extend_from_slice(&((body_len + 2) as u16).to_be_bytes());
    for (tc_th, bits, values) in tables {
        seg.push(tc_th);
        seg.extend_from_slice(bits);
        seg.extend_from_slice(values);
    }
    seg
}

/// If a JPEG has no DHT (Huffman table) segment before its first SOS — as many UVC
/// cameras' MJPG frames — insert the standard tables after SOI. Otherwise borrow as is.
pub fn with_default_huffman_tables(jpeg: &[u8]) -> Result<std::borrow::Cow<'_, [u8]>, CameraError> {
    if jpeg.len() < 4 || jpeg[0] != 0xFF || jpeg[1] != 0xD8 {
        return Err(bad(
            "MJPG frame does not start with a JPEG SOI marker (FF D8)".into(),
        ));
    }
    let mut i = 2;
    loop {
        // Skip fill bytes.
        while i < jpeg.len() && jpeg[i] == 0xFF && i + 1 < jpeg.len() && jpeg[i + 1] == 0xFF {
            i += 1;
        }
        if i + 4 > jpeg.len() || jpeg[i] != 0xFF {
            return Err(bad(format!(
                "MJPG frame: malformed or truncated marker at byte {i}"
            )));
        }
        let marker = jpeg[i + 1];
        match marker {
            0xC4 => return Ok(std::borrow::Cow::Borrowed(jpeg)),
            0xDA => break,
            0xD9 => return Err(bad("MJPG frame ends (EOI) before any scan".into())),
            _ => {}
        }
        let len = u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]) as usize;
        if len < 2 {
            return Err(bad(format!("MJPG frame: segment length {len} at byte {i}")));
        }
        i += 2 + len;
    }
    let dht = standard_dht_segment();
    let mut out = Vec::with_capacity(jpeg.len() + dht.len());
    out.extend_from_slice(&jpeg[..2]);
    out.extend_from_slice(&dht);
    out.extend_from_slice(&jpeg[2..]);
    Ok(std::borrow::Cow::Owned(out))
}

/// MJPG frame (one JPEG, Huffman tables optional) → (width, height, RGB8).
///
/// The size in the JPEG header is checked against `max_pixels` before anything is
/// decoded: a few corrupt header bytes can announce 65535x65535 pixels, which would take
/// gigabytes and most of a minute to decode from a frame of a few kilobytes.
pub fn mjpg_to_rgb(jpeg: &[u8], max_pixels: u64) -> Result<(u32, u32, Vec<u8>), CameraError> {
    let fixed = with_default_huffman_tables(jpeg)?;
    let reader = || {
        image::ImageReader::with_format(std::io::Cursor::new(&fixed[..]), image::ImageFormat::Jpeg)
    };
    let (w, h) = reader()
        .into_dimensions()
        .map_err(|e| bad(format!("MJPG frame does not decode: {e}")))?;
    let pixels = w as u64 * h as u64;
    if pixels > max_pixels {
        return Err(bad(format!(
            "MJPG frame header announces {w}x{h} = {pixels} pixels, above the limit of {max_pixels}"
        )));
    }
    let img = reader()
        .decode()
        .map_err(|e| bad(format!("MJPG frame does not decode: {e}")))?;
    let rgb = img.to_rgb8();
    Ok((rgb.width(), rgb.height(), rgb.into_raw()))
}

/// Convert any [`Frame`] into an RGB8 frame (same timestamp, sequence and depth).
pub fn frame_to_rgb(frame: &Frame) -> Result<Frame, CameraError> {
    let data = match frame.format {
        PixelFormat::Rgb8 => {
            let need = frame.width as usize * frame.height as usize * 3;
            if frame.data.len() != need {
                return Err(bad(format!(
                    "RGB8 frame has {} bytes, expected {need}",
                    frame.data.len()
                )));
            }
            frame.data.clone()
        }
        PixelFormat::Gray8 => {
            let need = frame.width as usize * frame.height as usize;
            if frame.data.len() != need {
                return Err(bad(format!(
                    "Gray8 frame has {} bytes, expected {need}",
                    frame.data.len()
                )));
            }
            frame.data.iter().flat_map(|&g| [g, g, g]).collect()
        }
        PixelFormat::Yuyv => yuyv_to_rgb(&frame.data, frame.width, frame.height, None)?,
        PixelFormat::Mjpeg => {
            let announced = frame.width as u64 * frame.height as u64;
            let (w, h, d) = mjpg_to_rgb(&frame.data, announced)?;
            if (w, h) != (frame.width, frame.height) {
                return Err(bad(format!(
                    "MJPG frame is {w}x{h}, stream announced {}x{}",
                    frame.width, frame.height
                )));
            }
            d
        }
    };
    Ok(Frame {
        format: PixelFormat::Rgb8,
        data,
        ..frame.clone()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yuyv_known_colours() {
        // Black, white (limited range), pure red-ish and blue-ish pairs.
        let data = [16, 128, 235, 128, 81, 90, 81, 240, 41, 240, 41, 110];
        let rgb = yuyv_to_rgb(&data, 6, 1, None).unwrap();
        assert_eq!(&rgb[0..3], &[0, 0, 0]);
        assert_eq!(&rgb[3..6], &[255, 255, 255]);
        // BT.601: red (255,0,0) is Y=81 U=90 V=240; blue (0,0,255) is Y=41 U=240 V=110.
        for (px, want) in [
            (2, [255, 0, 0]),
            (3, [255, 0, 0]),
            (4, [0, 0, 255]),
            (5, [0, 0, 255]),
        ] {
            let got = &rgb[px * 3..px * 3 + 3];
            for c in 0..3 {
                assert!(
                    (got[c] as i32 - want[c]).abs() <= 2,
                    "px {px}: {got:?} vs {want:?}"
                );
            }
        }
    }

    #[test]
    fn yuyv_stride_and_errors() {
        // 2x2 with a stride of 6 (2 padding bytes a row).
        let data = [16, 128, 16, 128, 9, 9, 235, 128, 235, 128];
        let rgb = yuyv_to_rgb(&data, 2, 2, Some(6)).unwrap();
        assert_eq!(rgb, vec![0, 0, 0, 0, 0, 0, 255, 255, 255, 255, 255, 255]);
        assert!(yuyv_to_rgb(&data, 3, 1, None).is_err());
        assert!(yuyv_to_rgb(&data[..9], 2, 2, Some(6)).is_err());
        assert!(yuyv_to_rgb(&data, 2, 2, Some(3)).is_err());
        assert!(yuyv_to_rgb(&[], 0, 0, None).is_err());
    }

    #[test]
    fn standard_tables_have_162_ac_codes() {
        let seg = standard_dht_segment();
        assert_eq!(seg.len(), 2 + 2 + 4 * 17 + 12 + 162 + 12 + 162);
        assert_eq!(u16::from_be_bytes([seg[2], seg[3]]) as usize, seg.len() - 2);
    }

    #[test]
    fn mjpg_rejects_garbage_without_panicking() {
        let max = u64::MAX;
        assert!(mjpg_to_rgb(&[], max).is_err());
        assert!(mjpg_to_rgb(&[0xFF, 0xD8, 0xFF], max).is_err());
        assert!(mjpg_to_rgb(&[0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x01], max).is_err());
        assert!(mjpg_to_rgb(&[0xFF, 0xD8, 0xFF, 0xE0, 0xFF, 0xFF, 0, 0], max).is_err());
        assert!(mjpg_to_rgb(b"not a jpeg at all", max).is_err());
    }

    /// A small JPEG whose header says `w x h` (the SOF0 size bytes patched).
    fn jpeg_announcing(w: u16, h: u16) -> Vec<u8> {
        let img = image::GrayImage::from_pixel(16, 16, image::Luma([128]));
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
        let mut jpeg = out.into_inner();
        let sof = jpeg.windows(2).position(|m| m == [0xFF, 0xC0]).unwrap();
        jpeg[sof + 5..sof + 7].copy_from_slice(&h.to_be_bytes());
        jpeg[sof + 7..sof + 9].copy_from_slice(&w.to_be_bytes());
        jpeg
    }

    /// Found while writing the `detect_image` fuzz target (reproducer in
    /// fuzz/regressions/detect_image): a 4 KB frame announcing 20000x20000 pixels took
    /// about 50 s and 1.6 GB to decode.
    #[test]
    fn mjpg_header_size_is_checked_before_decoding() {
        let (w, h, rgb) = mjpg_to_rgb(&jpeg_announcing(16, 16), 256).unwrap();
        assert_eq!((w, h, rgb.len()), (16, 16, 768));
        let t0 = std::time::Instant::now();
        let err = mjpg_to_rgb(&jpeg_announcing(20000, 20000), 1920 * 1080).unwrap_err();
        assert!(err.to_string().contains("20000x20000"), "{err}");
        assert!(t0.elapsed() < std::time::Duration::from_secs(1));
        // A frame larger than its stream announced is refused before decoding too.
        let frame = Frame {
            width: 640,
            height: 480,
            format: PixelFormat::Mjpeg,
            data: jpeg_announcing(20000, 20000),
            timestamp: std::time::SystemTime::UNIX_EPOCH,
            sequence: 1,
            depth: None,
        };
        assert!(
            frame_to_rgb(&frame)
                .unwrap_err()
                .to_string()
                .contains("above the limit")
        );
    }
}
