//! How well `gpr` estimates the sensor noise it bounds its GP's noise by, and what the
//! bound does held out. For each cubic error K3 and seeds 1–N (the Table 1 sensor, σ =
//! 1 nT, the first 5/6 of the rows train and the rest are held out), it prints medians:
//!
//! - three estimates of σ: the default (the ellipsoid's residual less its part by
//!   direction), the ellipsoid's residual (the default before), and the noise the
//!   hybrid's GP fits on the same rows;
//! - the held-out RMSE of `gpr` bounded by the default, by the ellipsoid's residual and
//!   by the true σ, and that of `hybrid`;
//! - how much of each held-out row's noise the default `gpr` and `hybrid` leave in their
//!   error: the slope of the error on the reading's radial noise, pooled over the seeds.
//!   A real correction cannot remove noise and keeps about 1; a model in the trap of the
//!   paper's formulation, which maps every reading to the training field, keeps about 0;
//! - both models' RMSE on the same attitudes of the same sensor in a field of 45 000 nT.
//!
//! `cargo run --release --example noise_estimate [-- ROWS SEEDS]` (default 96 30)

use tamcal::calibrate::{
    magnitudes, Correction, HybridBase, Method, Model, SensorNoiseSource, TrainingData,
};
use tamcal::metrics::Metrics;
use tamcal::ops::FitSpec;
use tamcal::paper::{median, noise_kept, noise_sums, radial_noise, FIELD};
use tamcal::simulate::{simulate, Field, Sample, Sensor};

/// The rows' readings and references.
fn split(rows: &[Sample]) -> (Vec<[f64; 3]>, Vec<f64>) {
    rows.iter().map(|p| (p.measured, p.reference)).unzip()
}

/// Adds a set of rows' [`noise_sums`] to the pooled ones.
fn pool(total: &mut (f64, f64), (en, nn): (f64, f64)) {
    total.0 += en;
    total.1 += nn;
}

fn main() -> Result<(), tamcal::Error> {
    let mut args = std::env::args().skip(1);
    let rows: usize = args.next().map_or(96, |s| s.parse().expect("ROWS"));
    let seeds: u64 = args.next().map_or(30, |s| s.parse().expect("SEEDS"));
    let train = rows * 5 / 6;
    println!(
        "{train} training rows, {} held out, seeds 1–{seeds}, σ = 1 nT; medians, but for the noise kept",
        rows - train
    );
    println!(
        "{:>6} | {:>7} {:>9} {:>6} | {:>7} {:>9} {:>6} {:>6} | {:>10} {:>11} | {:>7} {:>10}",
        "",
        "σ: gpr",
        "ellipsoid",
        "GP's",
        "RMSE:",
        "gpr bound",
        "gpr,",
        "",
        "noise kept",
        "noise kept",
        "45 000:",
        "",
    );
    println!(
        "{:>6} | {:>7} {:>9} {:>6} | {:>7} {:>9} {:>6} {:>6} | {:>10} {:>11} | {:>7} {:>10}",
        "K3",
        "default",
        "residual",
        "σ",
        "gpr",
        "ellipsoid",
        "true σ",
        "hybrid",
        "by gpr",
        "by hybrid",
        "gpr",
        "hybrid",
    );
    for k3 in [0.0, 2e-4, 1e-3, 5e-3] {
        let sensor = Sensor {
            k3,
            ..Sensor::default()
        };
        let mut columns: [Vec<f64>; 9] = Default::default();
        let (mut kept_gpr, mut kept_hybrid) = ((0.0, 0.0), (0.0, 0.0));
        let mut fallbacks = 0;
        for seed in 1..=seeds {
            let rows_here = simulate(&sensor, Field::Constant(FIELD), rows, seed);
            let (x, r) = split(&rows_here);
            let (x45, r45) = split(&simulate(&sensor, Field::Constant(45_000.0), rows, seed));
            let held_out_noise = radial_noise(&sensor, &rows_here, seed, train..rows);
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
            pool(
                &mut kept_gpr,
                noise_sums(&model, &x[train..], &r[train..], &held_out_noise)?,
            );

            let mut hybrid = FitSpec::with_method(Method::Hybrid);
            hybrid.gp.seed = seed;
            // The GP on the ellipsoid's residual, which these numbers are about.
            hybrid.base = HybridBase::Given(Method::Ellipsoid);
            let model = hybrid.fit(&data, &|_, _| {})?.model;
            columns[6].push(held_out(&model)?);
            columns[8].push(at_45k(&model)?);
            pool(
                &mut kept_hybrid,
                noise_sums(&model, &x[train..], &r[train..], &held_out_noise)?,
            );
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
            "{k3:>6} | {a:>7.3} {b:>9.3} {c:>6.3} | {d:>7.3} {e:>9.3} {f:>6.3} {g:>6.3} | {:>10.2} {:>11.2} | {h:>7.2} {i:>10.2}{}",
            noise_kept(kept_gpr),
            noise_kept(kept_hybrid),
            if fallbacks > 0 {
                format!("  ({fallbacks} seeds fell back to the ellipsoid residual)")
            } else {
                String::new()
            }
        );
    }
    Ok(())
}
