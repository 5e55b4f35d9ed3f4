//! Whether a correction learnt in one field holds in another, for kinds of sensor
//! non-linearity (see `common/distortion.rs`; the distortion is the sensor's, defined at
//! 50 000 nT whatever the field). Each reading is the Table 1 sensor's with σ = 1 nT and
//! the distortion `kind` of strength `a`. For seeds 1–30: N training rows at 50 000 nT,
//! then max(16, N/5) held-out attitudes of the same sensor in fields of 45 000, 50 000
//! and 55 000 nT (the same attitudes and noise in each); median held-out RMSE of
//! `ellipsoid`, `cubic`, and `hybrid` on the ellipsoid, on `cubic` and on the base it
//! chooses, and the noise floor (each row's noise along its field: what a perfect
//! correction leaves); and the F statistic of the cubic terms against linear9.
//!
//! `cargo run --release --example nonlinear_transfer -- KIND A N`, e.g.
//! `-- cubic 1e-3 80`

use tamcal::calibrate::{Correction, CubicModel, Model, TrainingData, CUBIC_SHARE};
use tamcal::linalg::norm;
use tamcal::metrics::Metrics;
use tamcal::paper::median;
use tamcal::simulate::{simulate, Field, Sensor};

#[path = "common/distortion.rs"]
mod distortion;
#[path = "common/specs.rs"]
mod specs;
use distortion::distorted_readings;

const FIELDS: [f64; 3] = [45_000.0, 50_000.0, 55_000.0];

/// A cubic fit's F, its 5 % and 0.1 % points, and whether it found the sensor's cubic error.
type Verdict = (f64, (f64, f64), bool);

fn main() -> Result<(), tamcal::Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() != 3 {
        panic!("usage: nonlinear_transfer KIND A N");
    }
    let (kind, a, n) = (
        args[0].as_str(),
        args[1].parse::<f64>().expect("A"),
        args[2].parse::<usize>().expect("N"),
    );
    let sensor = Sensor::default();
    let held_out = 16.max(n / 5);
    let specs = specs::ellipsoid_cubic_and_their_hybrids();
    // [spec or floor][field] → a score per seed.
    let mut scores = vec![vec![Vec::new(); FIELDS.len()]; specs.len() + 1];
    let mut f_stats = Vec::new();
    for seed in 1..=30 {
        let mut readings = Vec::new();
        let mut references = Vec::new();
        for field in FIELDS {
            let rows = simulate(&sensor, Field::Constant(field), n + held_out, seed);
            let x = distorted_readings(&sensor, kind, a, &rows);
            let floor: Vec<f64> = rows[n..]
                .iter()
                .zip(&x[n..])
                .map(|(p, x)| {
                    let clean = sensor.read(&p.truth);
                    let noise: [f64; 3] = std::array::from_fn(|i| p.measured[i] - clean[i]);
                    norm(x) - norm(&std::array::from_fn(|i| x[i] - noise[i]))
                })
                .collect();
            let k = references.len();
            scores[specs.len()][k]
                .push((floor.iter().map(|e| e * e).sum::<f64>() / floor.len() as f64).sqrt());
            references.push(rows.iter().map(|p| p.reference).collect::<Vec<f64>>());
            readings.push(x);
        }
        let trained = 1; // 50 000 nT
        let train = TrainingData {
            readings: &readings[trained][..n],
            reference: Some(&references[trained][..n]),
        };
        for (s, (_, spec)) in specs.iter().enumerate() {
            let mut spec = spec.clone();
            spec.gp.seed = seed;
            let model = spec.fit(&train, &|_, _| {})?.model;
            // The F statistic of the cubic terms against linear9, as the fit found it.
            if let Model::Cubic(
                cubic @ CubicModel {
                    f_statistic: Some(f),
                    ..
                },
            ) = &model
            {
                f_stats.push((*f, cubic.f_points(), cubic.cubic_error().is_some()));
            }
            for k in 0..FIELDS.len() {
                let c = model.correct(&readings[k][n..])?;
                scores[s][k].push(Metrics::of(&c.magnitude, &references[k][n..]).rmse);
            }
        }
    }
    println!("{kind} {a:e}, {n} rows at 50 000 nT; median held-out RMSE (nT) at 45 000 / 50 000 / 55 000");
    let names = specs.iter().map(|s| s.0).chain(["noise floor"]);
    for (name, per_field) in names.zip(&scores) {
        let m: Vec<String> = per_field
            .iter()
            .map(|s| format!("{:8.3}", median(s)))
            .collect();
        println!("{name:>16} {}", m.join(" "));
    }
    if f_stats.is_empty() {
        println!("F of the cubic terms: none (a fit gives it from 20 rows on)");
        return Ok(());
    }
    f_stats.sort_by(|a, b| a.0.total_cmp(&b.0));
    let count = |keep: &dyn Fn(&Verdict) -> bool| f_stats.iter().filter(|f| keep(f)).count();
    let (significant, strong) = f_stats[0].1;
    println!(
        "F of the cubic terms: median {:.2}, range {:.2}–{:.2}; below its 5 % point ({significant:.2}; `fit` notes the terms are not told from noise) on {}, from its 0.1 % point ({strong:.2}) on {}, and taking {:.0} % of linear9's residual besides (the hybrid's cubic error: its note, or its base) on {} of {}",
        median(&f_stats.iter().map(|f| f.0).collect::<Vec<_>>()),
        f_stats[0].0,
        f_stats[f_stats.len() - 1].0,
        count(&|f| f.0 < f.1 .0),
        count(&|f| f.0 >= f.1 .1),
        100.0 * CUBIC_SHARE,
        count(&|f| f.2),
        f_stats.len()
    );
    Ok(())
}
