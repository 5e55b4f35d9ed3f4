//! How well `gpr` estimates the sensor noise it bounds its GP's noise by, and what the
//! bound does held out. For each cubic error K3 and seeds 1–N (the Table 1 sensor, σ =
//! 1 nT, the first 5/6 of the rows train and the rest are held out), it prints the median
//! of three estimates of σ: the default (the ellipsoid's residual less its part by
//! direction), the ellipsoid's residual (the default before), and the noise the hybrid's
//! GP fits on the same rows. Then the median held-out RMSE of `gpr` bounded by each of:
//! the default, the ellipsoid's residual, and the true σ; and beside them `hybrid`'s,
//! and both models' on the same attitudes of the same sensor in a field of 45 000 nT.
//!
//! `cargo run --release --example noise_estimate [-- ROWS SEEDS]` (default 96 30)

use tamcal::calibrate::{magnitudes, Correction, Method, Model, SensorNoiseSource, TrainingData};
use tamcal::metrics::Metrics;
use tamcal::ops::FitSpec;
use tamcal::paper::median;
use tamcal::simulate::{simulate, Field, Sensor};

fn main() -> Result<(), tamcal::Error> {
    let mut args = std::env::args().skip(1);
    let rows: usize = args.next().map_or(96, |s| s.parse().expect("ROWS"));
    let seeds: u64 = args.next().map_or(30, |s| s.parse().expect("SEEDS"));
    let train = rows * 5 / 6;
    println!(
        "{train} training rows, {} held out, seeds 1–{seeds}, σ = 1 nT; medians",
        rows - train
    );
    println!(
        "{:>6} | {:>8} {:>10} {:>8} | {:>13} {:>15} {:>11} {:>7} | {:>9} {:>9}",
        "K3",
        "default",
        "ellipsoid",
        "GP's σ",
        "gpr, default",
        "gpr, ellipsoid",
        "gpr, true σ",
        "hybrid",
        "gpr 45k",
        "hybrid 45k"
    );
    for k3 in [0.0, 2e-4, 1e-3, 5e-3] {
        let sensor = Sensor {
            k3,
            ..Sensor::default()
        };
        let mut columns: [Vec<f64>; 9] = Default::default();
        let mut fallbacks = 0;
        for seed in 1..=seeds {
            let s = simulate(&sensor, Field::Constant(50_000.0), rows, seed);
            let x: Vec<[f64; 3]> = s.iter().map(|p| p.measured).collect();
            let r: Vec<f64> = s.iter().map(|p| p.reference).collect();
            let elsewhere = simulate(&sensor, Field::Constant(45_000.0), rows, seed);
            let x45: Vec<[f64; 3]> = elsewhere.iter().map(|p| p.measured).collect();
            let r45: Vec<f64> = elsewhere.iter().map(|p| p.reference).collect();
            let data = TrainingData {
                readings: &x[..train],
                reference: Some(&r[..train]),
            };
            let held_out = |m: &Model| -> Result<f64, tamcal::Error> {
                Ok(Metrics::of(&m.correct(&x[train..])?.magnitude, &r[train..]).rmse)
            };
            let at_45k = |m: &Model| -> Result<f64, tamcal::Error> {
                Ok(Metrics::of(&m.correct(&x45[train..])?.magnitude, &r45[train..]).rmse)
            };
            let mut gpr = FitSpec::with_method(Method::Gpr);
            gpr.gp.seed = seed;
            let model = gpr.fit(&data, &|_, _| {})?.model;
            let Model::Gpr(g) = &model else {
                unreachable!("a gpr fit gives a gpr model")
            };
            let noise = g.sensor_noise.clone();
            if noise.estimate_source != SensorNoiseSource::ResidualByDirection {
                fallbacks += 1;
            }
            let ellipsoid = noise.ellipsoid_residual.unwrap_or(f64::NAN);
            columns[0].push(noise.estimate.unwrap_or(f64::NAN));
            columns[1].push(ellipsoid);
            columns[3].push(held_out(&model)?);
            columns[7].push(at_45k(&model)?);

            let mut hybrid = FitSpec::with_method(Method::Hybrid);
            hybrid.gp.seed = seed;
            let model = hybrid.fit(&data, &|_, _| {})?.model;
            columns[6].push(held_out(&model)?);
            columns[8].push(at_45k(&model)?);
            if let Model::Hybrid(h) = &model {
                let mags = magnitudes(&x[..train]);
                columns[2].push(h.noise_std * mags.iter().sum::<f64>() / mags.len() as f64);
            }
            for (column, sigma) in [(4, ellipsoid), (5, 1.0)] {
                gpr.gp.sensor_noise = Some(sigma);
                columns[column].push(held_out(&gpr.fit(&data, &|_, _| {})?.model)?);
            }
        }
        let [a, b, c, d, e, f, g, h, i] = columns.map(|c| median(&c));
        println!(
            "{k3:>6} | {a:>8.3} {b:>10.3} {c:>8.3} | {d:>13.3} {e:>15.3} {f:>11.3} {g:>7.3} | {h:>9.3} {i:>9.3}{}",
            if fallbacks > 0 {
                format!("  ({fallbacks} seeds fell back to the ellipsoid residual)")
            } else {
                String::new()
            }
        );
    }
    Ok(())
}
