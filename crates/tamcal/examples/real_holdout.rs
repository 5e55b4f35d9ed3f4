//! What ellipsoid, cubic and the hybrid on either do on the real recordings, on held-out
//! blocks of consecutive rows (neighbouring rows are near-duplicates, so single held-out
//! rows would flatter the GP). None of the files has a reference: the score is the relative
//! standard deviation of the corrected magnitude over the held-out block.
//!
//! `cargo run --release --example real_holdout`

use tamcal::calibrate::{magnitudes, Correction, TrainingData};
use tamcal::dataset::{Dataset, VectorColumns};

#[path = "common/specs.rs"]
mod specs;

fn rel_std(v: &[f64]) -> f64 {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt() / m
}

fn main() -> Result<(), tamcal::Error> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/real");
    let specs = specs::ellipsoid_cubic_and_their_hybrids();
    print!(
        "{:<34} {:>6} {:>10}",
        "file (4 held-out blocks)", "rows", "raw %"
    );
    for (name, _) in &specs {
        print!(" {:>16}", format!("{name} %"));
    }
    println!();
    for name in [
        "hmc5883l-full-sphere.csv",
        "hmc5883l-tilt-sphere.csv",
        "ellipsoid-fit-python-counts.csv",
        "sap6-hc.csv",
        "sap6-jg.csv",
    ] {
        let ds = Dataset::load(&format!("{dir}/{name}"), &VectorColumns::default())?;
        let n = ds.len();
        let mut sums = vec![0.0; specs.len() + 1];
        for b in 0..4 {
            let (lo, hi) = (b * n / 4, (b + 1) * n / 4);
            // Thin the long recordings to ~600 training rows to keep the GP small.
            let step = (n / 600).max(1);
            let train: Vec<[f64; 3]> = (0..n)
                .filter(|i| (*i < lo || *i >= hi) && i % step == 0)
                .map(|i| ds.readings[i])
                .collect();
            let test = &ds.readings[lo..hi];
            sums[0] += rel_std(&magnitudes(test)) / 4.0;
            for (k, (what, spec)) in specs.iter().enumerate() {
                let mut spec = spec.clone();
                spec.allow_low_coverage = true;
                match spec.fit(
                    &TrainingData {
                        readings: &train,
                        reference: None,
                    },
                    &|_, _| {},
                ) {
                    Ok(f) => sums[k + 1] += rel_std(&f.model.correct(test)?.magnitude) / 4.0,
                    Err(e) => {
                        eprintln!("{name} block {b} {what}: {e}");
                        sums[k + 1] = f64::NAN;
                    }
                }
            }
        }
        print!("{name:<34} {n:>6} {:>10.3}", 100.0 * sums[0]);
        for s in &sums[1..] {
            print!(" {:>16.3}", 100.0 * s);
        }
        println!();
    }
    Ok(())
}
