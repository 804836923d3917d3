//! Shared helpers of the vision integration tests.
#![allow(dead_code)]
pub mod render;

/// Euclidean distance between two points (pixels).
pub fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// RMS distance between two equally long corner lists.
pub fn rms(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    assert_eq!(a.len(), b.len());
    (a.iter()
        .zip(b)
        .map(|(p, q)| dist(*p, *q).powi(2))
        .sum::<f64>()
        / a.len() as f64)
        .sqrt()
}

/// Renders a scene into a GrayImage.
pub fn gray(s: &render::Scene) -> image::GrayImage {
    image::GrayImage::from_raw(s.width as u32, s.height as u32, render::render(s))
        .expect("render size")
}
