//! Measures the detector's corner error on simulated frames:
//! `cargo run --release --example corner_noise [renders] [ideal]` renders views of the
//! default simulated cell (1920x1080, seed 1) with the D435-like look
//! (`RenderOptions::d435`, or the default look with `ideal`), detects the chessboard and
//! prints the RMS distance of the detected corners from their true projections.

use armcal::sim::{RenderOptions, World, WorldOptions, render_board};
use armcal::vision::{BoardSize, DetectOptions, detect_chessboard};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let renders: usize = args.iter().find_map(|a| a.parse().ok()).unwrap_or(36);
    let ideal = args.iter().any(|a| a == "ideal");
    let look = if ideal {
        RenderOptions::default()
    } else {
        RenderOptions::d435()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let world = World::new(&WorldOptions::default(), &mut rng)?;
    let size = BoardSize {
        cols: world.board.cols,
        rows: world.board.rows,
    };
    let (mut sum, mut count, mut missed) = (0.0, 0usize, 0usize);
    let mut per_image = Vec::new();
    for i in 0..renders {
        let p = i % world.boards.len();
        let q = world.sample_view(p, None, &mut rng)?;
        let truth = world
            .project_corners(&q, p)?
            .ok_or("a corner behind the camera")?;
        let t_cam_board = world.t_base_cam(&q)?.inverse() * world.boards[p];
        let mut img_rng = ChaCha8Rng::seed_from_u64(1000 + i as u64);
        let img = render_board(
            &world.intrinsics,
            world.image,
            &world.board,
            &t_cam_board,
            &look,
            &mut img_rng,
        );
        let d = detect_chessboard(&img, size, &DetectOptions::default())?;
        if !d.found {
            missed += 1;
            continue;
        }
        // A 7x5 board looks the same turned by 180°: compare in the nearer order.
        let sq = |c: &[[f64; 2]]| -> f64 {
            c.iter()
                .zip(&truth)
                .map(|(a, b)| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2))
                .sum()
        };
        let mut rev = d.corners.clone();
        rev.reverse();
        let e = sq(&d.corners).min(sq(&rev));
        sum += e;
        count += truth.len();
        per_image.push((e / truth.len() as f64).sqrt());
    }
    per_image.sort_by(f64::total_cmp);
    let rms = (sum / count.max(1) as f64).sqrt();
    println!(
        "{} look: {renders} renders, {missed} not found; corner error RMS {rms:.4} px \
         (per image: min {:.4}, median {:.4}, max {:.4})",
        if ideal { "default" } else { "D435" },
        per_image.first().copied().unwrap_or(f64::NAN),
        per_image
            .get(per_image.len() / 2)
            .copied()
            .unwrap_or(f64::NAN),
        per_image.last().copied().unwrap_or(f64::NAN),
    );
    Ok(())
}
