//! What tamcal's data-driven start costs in the benchmark fits. `tamcal fit` starts from
//! the data-driven values and from the kernel's own values, in parallel on two cores;
//! `tamcal bench` makes only scikit-learn's start, the kernel's own values. This times the
//! fit both ways, alternated, with the LML each reaches.
//!
//! `cargo run --release --example starts96 [-- N REPEATS]`

use gp::{GaussianProcess, Inputs};

fn main() -> Result<(), gp::GpError> {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().map_or(96, |s| s.parse().expect("N"));
    let repeats: usize = args.next().map_or(500, |s| s.parse().expect("REPEATS"));
    let (x, e) = tamcal::bench::fit_data(n);
    let inputs = Inputs::new(x.iter().flatten().copied().collect(), 3)?;
    let mean = e.iter().sum::<f64>() / n as f64;
    let var = e.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
    // Alternated, so that a slow spell of this shared machine does not fall on one side.
    for data_driven_start in [true, false, true, false] {
        let mut settings = tamcal::bench::sklearn_like(0, var);
        settings.data_driven_start = data_driven_start;
        let mut times = Vec::with_capacity(repeats);
        let mut fitted = None;
        for _ in 0..repeats {
            let t = std::time::Instant::now();
            fitted = Some(GaussianProcess::fit(&inputs, &e, &settings)?);
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        times.sort_by(f64::total_cmp);
        let g = fitted.expect("at least one fit");
        let report = g.optimization().expect("optimised");
        println!(
            "{} start(s): median {:.3} ms, fastest {:.3} ms, {} evaluations, LML {:.7}",
            report.starts,
            times[repeats / 2],
            times[0],
            report.evaluations,
            g.log_marginal_likelihood()
        );
    }
    Ok(())
}
