//! The hybrid's kernel against kinds of sensor non-linearity the simulator does not
//! have. Each reading is the Table 1 sensor's, with σ = 1 nT, plus the distortion
//! `kind` of strength `a` (see `common/distortion.rs`) applied to the true field before
//! the sensor's gain. For seeds 1–30: N training rows, max(16, N/5) held out; median
//! held-out RMSE of `ellipsoid`, `gpr` and `hybrid` with each kernel given.
//!
//! `cargo run --release --example hybrid_kernels -- KIND A N KERNEL...`, e.g.
//! `-- cubic 1e-3 80 rbf rbf+poly3+poly4`

use tamcal::calibrate::{Correction, HybridBase, Method, TrainingData};
use tamcal::metrics::Metrics;
use tamcal::ops::FitSpec;
use tamcal::paper::median;
use tamcal::simulate::{simulate, Field, Sensor};

#[path = "common/distortion.rs"]
mod distortion;
use distortion::{distorted_readings, F};

fn main() -> Result<(), tamcal::Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 3 {
        panic!("usage: hybrid_kernels KIND A N KERNEL...");
    }
    let (kind, a, n) = (
        args[0].as_str(),
        args[1].parse::<f64>().expect("A"),
        args[2].parse::<usize>().expect("N"),
    );
    let kernels = &args[3..];
    let sensor = Sensor::default();
    let held_out = 16.max(n / 5);
    let mut scores = vec![Vec::new(); kernels.len() + 2];
    for seed in 1..=30 {
        let rows = simulate(&sensor, Field::Constant(F), n + held_out, seed);
        let x = distorted_readings(&sensor, kind, a, &rows);
        let r: Vec<f64> = rows.iter().map(|p| p.reference).collect();
        let train = TrainingData {
            readings: &x[..n],
            reference: Some(&r[..n]),
        };
        let score = |mut spec: FitSpec| -> Result<f64, tamcal::Error> {
            spec.gp.seed = seed;
            let model = spec.fit(&train, &|_, _| {})?.model;
            Ok(Metrics::of(&model.correct(&x[n..])?.magnitude, &r[n..]).rmse)
        };
        scores[0].push(score(FitSpec::with_method(Method::Ellipsoid))?);
        scores[1].push(score(FitSpec::with_method(Method::Gpr))?);
        for (i, k) in kernels.iter().enumerate() {
            // The GP on the ellipsoid's residual, which these numbers are about.
            scores[i + 2].push(score(FitSpec {
                base: HybridBase::Given(Method::Ellipsoid),
                ..FitSpec::with_method(Method::Hybrid).with_kernel(k)
            })?);
        }
    }
    let mut line = format!(
        "{kind} {a:e}, {n} rows: ellipsoid {:.3}, gpr {:.3}",
        median(&scores[0]),
        median(&scores[1])
    );
    for (k, s) in kernels.iter().zip(&scores[2..]) {
        line += &format!(", hybrid {k} {:.3}", median(s));
    }
    println!("{line}");
    Ok(())
}
