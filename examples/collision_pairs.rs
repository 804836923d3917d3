//! Which capsule pairs of each built-in robot's collision model touch in random joint
//! configurations (2,000 per robot, uniform inside the limits, seeded): a look at what
//! the self-collision check of the planner (`armcal::planner::collision`) catches.
//!
//! `cargo run --release --example collision_pairs`

use armcal::kinematics::{RobotModel, fk_all};
use armcal::planner::{Checker, CollisionModel, Contact, Environment};
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    for name in ["panda", "ur5e", "ur10e"] {
        let m = RobotModel::load(name)?;
        let chk = Checker::new(
            CollisionModel::for_robot(&m, None)?,
            Environment::default(),
            0.0,
            0.0,
        );
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let mut pairs = BTreeMap::new();
        for _ in 0..2000 {
            let q: Vec<f64> = m
                .limits
                .iter()
                .map(|l| rng.random_range(l.lower..l.upper))
                .collect();
            if let Some(Contact::SelfCollision { a, b, .. }) = chk.check(&fk_all(&m.nominal, &q)?) {
                *pairs.entry(format!("{a}-{b}")).or_insert(0) += 1;
            }
        }
        println!("{name}: {pairs:?}");
    }
    Ok(())
}
