//! Release benchmark: time to plan 10 poses.
use armcal::geometry::rot_zyx;
use armcal::planner::{PlanRequest, plan};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;

fn main() {
    for robot in ["panda", "ur5e", "ur10e"] {
        let mut times = Vec::new();
        for seed in 0..10u64 {
            let r = UnitQuaternion::from_rotation_matrix(&rot_zyx(std::f64::consts::PI, 0.0, 0.3));
            let centre = Vector3::new(0.5, 0.1, 0.02);
            let t = Isometry3::from_parts(
                Translation3::from(centre - r * Vector3::new(0.09, 0.06, 0.0)),
                r,
            );
            let req = PlanRequest::nominal(robot, t, 10).unwrap();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let t0 = std::time::Instant::now();
            match plan(&req, &mut rng) {
                Ok(p) => {
                    let ms = t0.elapsed().as_secs_f64() * 1e3;
                    times.push(ms);
                    if seed == 0 {
                        println!(
                            "{robot}: samples {} candidates {} rejections {:?} travel {:.1} s gain {:.1}",
                            p.stats.samples,
                            p.stats.candidates,
                            p.stats.rejections,
                            p.stats.travel_s,
                            p.stats.information_gain
                        );
                    }
                }
                Err(e) => println!("{robot} seed {seed}: {e}"),
            }
        }
        times.sort_by(f64::total_cmp);
        if !times.is_empty() {
            println!(
                "{robot}: 10 poses in median {:.0} ms, max {:.0} ms over {} runs",
                times[times.len() / 2],
                times[times.len() - 1],
                times.len()
            );
        }
    }
}
