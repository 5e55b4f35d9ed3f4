//! Standard errors and the cubic terms' F where neighbouring rows share their noise.
//!
//! The Table 1 sensor (σ = 1 nT, optionally with a cubic error K3) is turned along a slow
//! spiral over the sphere, N rows in T turns, as a logger records a hand-turned sensor;
//! its noise is AR(1) on each axis, eᵢ = ρeᵢ₋₁ + √(1 − ρ²)zᵢ. Over S seeds: the spread
//! of `linear9`'s fitted offsets and of `cubic`'s cubic terms against the RMS of the
//! standard errors the fits report (a ratio of 1 is right), and how often the cubic
//! terms' F reaches the points of its notes. The same rows shuffled give the same fit
//! but no correlation in row order, so the fits take them as independent: those
//! numbers are what tamcal reported before it allowed for correlated rows. Each also
//! counts the fits that found the sensor's cubic error (`CubicModel::cubic_error`), on
//! which the hybrid takes the cubic base.
//!
//! With a sixth argument `hybrid`, it also fits `ellipsoid` and `hybrid` on the rows as
//! recorded and scores both on 2 000 rows of the same sensor at independent attitudes
//! with independent noise (`simulate`, seed + 100): whether the hybrid's GP, which takes
//! the rows as independent, learnt their shared noise. Each line also gives the noise
//! the hybrid chose on held-out blocks (`BlockValidation`): the factor over the
//! likelihood's, then factor:held-out RMS residual over the base's for each one tried;
//! for both, the share of the test rows' errors within ±2 `b_std`; and the ellipsoid's
//! noise in its `b_std`: its residual RMS, and what refits missed on held-out blocks.
//!
//! `cargo run --release --example correlated_rows -- N RHO S [T] [K3] [hybrid]`, e.g.
//! `-- 2000 0.9 200` or `-- 1500 0.9 6 20 0 hybrid`

use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use tamcal::calibrate::{
    Calibrator, Correction, CubicCalibrator, EllipsoidCalibrator, HybridBase, HybridCalibrator,
    Linear9Calibrator, Method, Model, TrainingData,
};
use tamcal::metrics::Metrics;
use tamcal::simulate::{along_spiral, simulate, Field, Sensor};

fn arg<T: std::str::FromStr>(args: &[String], i: usize, default: Option<T>) -> T {
    args.get(i)
        .and_then(|v| v.parse().ok())
        .or(default)
        .unwrap_or_else(|| {
            eprintln!("usage: correlated_rows N RHO SEEDS [TURNS] [K3] [hybrid]");
            std::process::exit(2)
        })
}

fn main() -> Result<(), tamcal::Error> {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = arg(&args, 1, None);
    let rho: f64 = arg(&args, 2, None);
    let seeds: u64 = arg(&args, 3, None);
    let turns: f64 = arg(&args, 4, Some(20.0));
    let k3: f64 = arg(&args, 5, Some(0.0));
    let hybrid = args.get(6).is_some_and(|a| a == "hybrid");
    let sensor = Sensor {
        k3,
        ..Sensor::default()
    };
    let field = 50_000.0;
    let reference = vec![field; n];
    // Per row order (as recorded, shuffled): six series, linear9's offsets then cubic's
    // c on each axis, of estimates and of standard errors; and the F values.
    let mut estimates = vec![vec![vec![]; 6]; 2];
    let mut stderrs = vec![vec![vec![]; 6]; 2];
    let mut f_values = vec![vec![]; 2];
    let mut blocked = 0;
    // Fits that found the sensor's cubic error: where the hybrid takes the cubic base.
    let mut cubic_errors = [0usize; 2];
    for seed in 0..seeds {
        let mut rng = StdRng::seed_from_u64(seed);
        let recorded: Vec<[f64; 3]> = along_spiral(&sensor, field, n, turns, rho, &mut rng)
            .iter()
            .map(|s| s.measured)
            .collect();
        if hybrid {
            let data = TrainingData {
                readings: &recorded,
                reference: Some(&reference),
            };
            let test = simulate(&sensor, Field::Constant(field), 2000, seed + 100);
            let x: Vec<[f64; 3]> = test.iter().map(|s| s.measured).collect();
            let score = |model: &Model| -> Result<f64, tamcal::Error> {
                Ok(Metrics::of(&model.correct(&x)?.magnitude, &vec![field; x.len()]).rmse)
            };
            // Of the test rows' errors, the share within ±2 b_std (95 % where it is right).
            let within = |model: &Model| -> Result<f64, tamcal::Error> {
                let c = model.correct(&x)?;
                let std = c.std.expect("the model has a b_std");
                let inside = c
                    .magnitude
                    .iter()
                    .zip(&std)
                    .filter(|(m, s)| (*m - field).abs() <= 2.0 * *s)
                    .count();
                Ok(inside as f64 / x.len() as f64)
            };
            let ellipsoid_model = EllipsoidCalibrator::default().fit(&data)?.model;
            let ellipsoid = score(&ellipsoid_model)?;
            let ellipsoid_within = within(&ellipsoid_model)?;
            let Model::Ellipsoid(e) = &ellipsoid_model else {
                unreachable!()
            };
            let ellipsoid_noise = format!(
                "residual {:.3}, held-out blocks {}",
                e.residual_rms,
                e.held_out_rms.map_or("-".into(), |h| format!("{h:.3}"))
            );
            // The GP on the ellipsoid's residual, which these numbers are about.
            let fitted = HybridCalibrator {
                base: HybridBase::Given(Method::Ellipsoid),
                ..HybridCalibrator::default()
            }
            .fit(&data)?
            .model;
            let hybrid = score(&fitted)?;
            let hybrid_within = within(&fitted)?;
            let chosen = match &fitted {
                Model::Hybrid(h) => h.block_validation.as_ref().map_or("none".into(), |v| {
                    let held: Vec<String> = v
                        .rms_by_factor
                        .iter()
                        .map(|(f, r)| format!("{f}:{:.3}", r / v.rms_base))
                        .collect();
                    format!("noise x{} ({})", v.noise_factor, held.join(" "))
                }),
                _ => unreachable!(),
            };
            println!(
                "seed {seed}: held-out RMSE ellipsoid {ellipsoid:.4}, hybrid {hybrid:.4} ({:+.1} %); within ±2 b_std: ellipsoid {:.0} % (noise: {ellipsoid_noise}), hybrid {:.0} %; {chosen}",
                100.0 * (hybrid / ellipsoid - 1.0),
                100.0 * ellipsoid_within,
                100.0 * hybrid_within
            );
        }
        let mut shuffled = recorded.clone();
        shuffled.shuffle(&mut rng);
        for (order, readings) in [recorded, shuffled].iter().enumerate() {
            let data = TrainingData {
                readings,
                reference: Some(&reference),
            };
            if let Model::Linear9(m) = Linear9Calibrator::default().fit(&data)?.model {
                let se = m.stderr.expect("a determined fit");
                for a in 0..3 {
                    estimates[order][a].push(m.offset[a]);
                    stderrs[order][a].push(se.offset[a]);
                }
            }
            if let Model::Cubic(m) = CubicCalibrator::default().fit(&data)?.model {
                let se = m.stderr.clone().expect("a determined fit");
                if order == 0 {
                    blocked += usize::from(se.correlated_rows.is_some_and(|c| c.blocks.is_some()));
                }
                for a in 0..3 {
                    estimates[order][3 + a].push(m.cubic[a]);
                    stderrs[order][3 + a].push(se.cubic[a]);
                }
                let (significant, strong) = m.f_points();
                f_values[order].push((m.f_statistic.unwrap_or(f64::NAN), significant, strong));
                cubic_errors[order] += usize::from(m.cubic_error().is_some());
            }
        }
    }
    println!("{n} rows, rho {rho}, {seeds} seeds; standard errors from blocks on {blocked}");
    for (order, name) in ["as recorded", "shuffled (taken as independent)"]
        .iter()
        .enumerate()
    {
        let f = &f_values[order];
        let share = |hit: &dyn Fn(&(f64, f64, f64)) -> bool| {
            f.iter().filter(|v| hit(v)).count() as f64 / f.len() as f64
        };
        println!(
            "{name}: F at or above its significant point on {:.3} of seeds, its strong point on {:.3}, 6 on {:.3}; the sensor's cubic error (the hybrid's cubic base) found on {}",
            share(&|(f, s, _)| f >= s),
            share(&|(f, _, s)| f >= s),
            share(&|(f, _, _)| *f >= 6.0),
            cubic_errors[order]
        );
        for (k, (est, se)) in estimates[order].iter().zip(&stderrs[order]).enumerate() {
            let mean = est.iter().sum::<f64>() / est.len() as f64;
            let spread = (est.iter().map(|v| (v - mean).powi(2)).sum::<f64>()
                / (est.len() - 1) as f64)
                .sqrt();
            let rms = (se.iter().map(|v| v * v).sum::<f64>() / se.len() as f64).sqrt();
            let what = if k < 3 { "linear9 offset" } else { "cubic c" };
            println!(
                "  {what} {}: spread {spread:.4e}, RMS standard error {rms:.4e}, ratio {:.3}",
                k % 3,
                rms / spread
            );
        }
    }
    Ok(())
}
