//! Data shared by the tests and the benchmarks (`benches/gp.rs` includes this file), so
//! that what is timed is what is tested.

use gp::Inputs;
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

/// 3-D inputs in the unit cube and a smooth target with 5 % noise.
pub fn data(n: usize, seed: u64) -> (Inputs, Vec<f64>) {
    let mut rng = StdRng::seed_from_u64(seed);
    let rows: Vec<[f64; 3]> = (0..n)
        .map(|_| {
            [
                rng.random_range(0.0..1.0),
                rng.random_range(0.0..1.0),
                rng.random_range(0.0..1.0),
            ]
        })
        .collect();
    let y = rows
        .iter()
        .map(|r| truth(r) + 0.05 * rng.random_range(-1.0..1.0))
        .collect();
    (Inputs::from_rows(&rows), y)
}

/// The noiseless target of [`data`] at a point.
pub fn truth(r: &[f64]) -> f64 {
    (3.0 * r[0]).sin() + (2.0 * r[1]).cos() * r[2]
}
