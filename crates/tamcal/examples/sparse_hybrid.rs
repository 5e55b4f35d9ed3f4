//! Whether a hybrid's GP can be sparse from 1 000 rows on: the exact fit against the
//! sparse one with 256 inducing points, the default above
//! `HYBRID_DIRECTION_EXACT_LIMIT` rows where the GP reads the direction alone. For
//! seven sensors (the Table 1 sensor, σ = 1 nT, linear or with one distortion of
//! `common/distortion.rs`) and seeds 1–S: N training rows, 2 000 held-out rows of another
//! seed; held-out RMSE and fit time of each, and the sparse fit's RMSE relative to the
//! exact one's. With `survey` every row has its own field strength in 45 000–55 000 nT
//! (the GP then reads the field strength too) and the sensor is a cubic one of
//! K3 = 0.02, the case where the sparse fit falls behind.
//!
//! `cargo run --release --example sparse_hybrid [-- N SEEDS [survey]]` (default 1800 3)

use std::time::Instant;

use tamcal::calibrate::{Correction, HybridBase, Method, Model, TrainingData};
use tamcal::metrics::Metrics;
use tamcal::ops::FitSpec;
use tamcal::simulate::{simulate, Field, Sensor};

#[path = "common/distortion.rs"]
mod distortion;
use distortion::distorted_readings;

const STEADY: [(&str, f64); 7] = [
    ("none", 0.0),
    ("cubic", 1e-3),
    ("cubic", 5e-3),
    ("quint", 1e-3),
    ("cross", 1e-3),
    ("tanh", 1e-3),
    ("bump", 1e-3),
];

fn main() -> Result<(), tamcal::Error> {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().map_or(1800, |s| s.parse().expect("N"));
    let seeds: u64 = args.next().map_or(3, |s| s.parse().expect("SEEDS"));
    let survey = args.next().is_some_and(|s| s == "survey");
    let (field, sensors): (Field, &[(&str, f64)]) = if survey {
        (Field::Uniform(45_000.0, 55_000.0), &[("cubic", 0.02)])
    } else {
        (Field::Constant(50_000.0), &STEADY)
    };
    let sensor = Sensor::default();
    println!("{n} training rows, 2 000 held out; held-out RMSE (nT) and fit time");
    println!(
        "{:>14} {:>4} | {:>9} {:>8} | {:>9} {:>8} | {:>16} | GP reads",
        "sensor", "seed", "exact", "s", "sparse", "s", "sparse/exact − 1"
    );
    let (mut ratios, mut speedups) = (Vec::new(), Vec::new());
    for &(kind, a) in sensors {
        for seed in 1..=seeds {
            let train = simulate(&sensor, field, n, seed);
            let test = simulate(&sensor, field, 2000, seed + 1000);
            let x = distorted_readings(&sensor, kind, a, &train);
            let xt = distorted_readings(&sensor, kind, a, &test);
            let r: Vec<f64> = train.iter().map(|p| p.reference).collect();
            let rt: Vec<f64> = test.iter().map(|p| p.reference).collect();
            let data = TrainingData {
                readings: &x,
                reference: Some(&r),
            };
            // Inducing points as many as the rows: the exact fit.
            let mut scores = Vec::new();
            let mut inputs = String::new();
            for inducing in [n, 256] {
                let mut spec = FitSpec::with_method(Method::Hybrid);
                spec.gp.seed = seed;
                spec.gp.inducing = Some(inducing);
                // The GP on the ellipsoid's residual, which these numbers are about.
                spec.base = HybridBase::Given(Method::Ellipsoid);
                let t = Instant::now();
                let model = spec.fit(&data, &|_, _| {})?.model;
                let seconds = t.elapsed().as_secs_f64();
                assert_eq!(model.inducing(), (inducing < n).then_some(inducing));
                if let Model::Hybrid(h) = &model {
                    inputs = format!("{:?}", h.gp_inputs);
                }
                let rmse = Metrics::of(&model.correct(&xt)?.magnitude, &rt).rmse;
                scores.push((rmse, seconds));
            }
            let [(exact, te), (sparse, ts)] = [scores[0], scores[1]];
            ratios.push(sparse / exact - 1.0);
            speedups.push(te / ts);
            println!(
                "{:>14} {seed:>4} | {exact:9.5} {te:8.2} | {sparse:9.5} {ts:8.2} | {:+14.3} % | {inputs}",
                format!("{kind} {a:e}"),
                100.0 * (sparse / exact - 1.0)
            );
        }
    }
    let range = |v: &[f64]| {
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (lo, hi)
    };
    let (lo, hi) = range(&ratios);
    let (slow, fast) = range(&speedups);
    println!(
        "sparse/exact − 1 from {:+.3} % to {:+.3} %; the sparse fit {slow:.1}–{fast:.1} times faster",
        100.0 * lo,
        100.0 * hi
    );
    Ok(())
}
