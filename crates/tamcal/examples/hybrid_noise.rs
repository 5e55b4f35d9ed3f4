//! When the hybrid's GP fits the training noise, and what that costs held out. For each
//! cubic error K3 and seeds 1–N (80 training rows, 16 held out, the Table 1 sensor), it
//! fits `ellipsoid` and `hybrid` and prints the median held-out RMSE of each, and the
//! GP's in-sample / leave-one-out residual ratio: how many fits fall below the 10 % at
//! which `fit` warns, and the range of the others.
//!
//! `cargo run --release --example hybrid_noise [-- SEEDS [KERNEL]]` (KERNEL: the hybrid's,
//! `auto` by default, which is rbf+poly3+poly4 on these rows; `rbf` for the one it had
//! before)

use tamcal::calibrate::{Correction, HybridBase, Method, Model, TrainingData};
use tamcal::metrics::Metrics;
use tamcal::ops::FitSpec;
use tamcal::paper::median;
use tamcal::simulate::{simulate, Field, Sensor};

fn main() -> Result<(), tamcal::Error> {
    let seeds: u64 = std::env::args()
        .nth(1)
        .map_or(100, |s| s.parse().expect("SEEDS"));
    let kernel = std::env::args()
        .nth(2)
        .unwrap_or(tamcal::calibrate::HYBRID_AUTO_KERNEL.into());
    for k3 in [0.0, 2e-4, 1e-3] {
        let sensor = Sensor {
            k3,
            ..Sensor::default()
        };
        let (mut hybrid, mut ellipsoid, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
        for seed in 1..=seeds {
            let s = simulate(&sensor, Field::Constant(50_000.0), 96, seed);
            let x: Vec<[f64; 3]> = s.iter().map(|p| p.measured).collect();
            let r: Vec<f64> = s.iter().map(|p| p.reference).collect();
            let train = TrainingData {
                readings: &x[..80],
                reference: Some(&r[..80]),
            };
            for (method, out) in [
                (Method::Ellipsoid, &mut ellipsoid),
                (Method::Hybrid, &mut hybrid),
            ] {
                let mut spec = FitSpec::with_method(method);
                if method == Method::Hybrid {
                    // The GP on the ellipsoid's residual, which these numbers are about.
                    spec = spec.with_kernel(&kernel);
                    spec.base = HybridBase::Given(Method::Ellipsoid);
                }
                let fitted = spec.fit(&train, &|_, _| {})?;
                out.push(Metrics::of(&fitted.model.correct(&x[80..])?.magnitude, &r[80..]).rmse);
                if let Model::Hybrid(h) = &fitted.model {
                    ratios.extend(h.in_sample_over_leave_one_out);
                }
            }
        }
        let (below, above): (Vec<f64>, Vec<f64>) = ratios.iter().partition(|&&q| q < 0.1);
        println!(
            "K3 = {k3:e}: median held-out RMSE hybrid {:.4}, ellipsoid {:.4}; \
             in-sample / leave-one-out below 0.1 on {} of {} fits ({}), the others {}",
            median(&hybrid),
            median(&ellipsoid),
            below.len(),
            ratios.len(),
            range(&below),
            range(&above),
        );
    }
    Ok(())
}

fn range(v: &[f64]) -> String {
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if v.is_empty() {
        "none".into()
    } else {
        format!("{lo:.3}–{hi:.3}")
    }
}
