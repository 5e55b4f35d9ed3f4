//! Looks for the collapsed `gpr` fit that the paper's formulation allows (see the README's
//! "trap" section). For each seed it fits the GP without a noise bound three ways: the
//! noise held at 1e-6 nT², tamcal's default starts (2 restarts), and 20 restarts. All
//! three use an amplitude bound widened to 1e9. It prints the likelihood reached and
//! the held-out RMSE. A held-out RMSE far below the 1 nT noise means the model has learnt
//! `|Bs| − 50 000` itself.
//!
//! `cargo run --release --example collapse`

use gp::{GaussianProcess, GpSettings, Inputs, Kernel, NoiseVariance};
use tamcal::linalg::norm;
use tamcal::simulate::{simulate, Field, Sensor};

fn main() -> Result<(), gp::GpError> {
    for seed in 1..=10 {
        let s = simulate(&Sensor::default(), Field::Constant(50_000.0), 96, seed);
        let inputs = |r: &[tamcal::simulate::Sample]| {
            Inputs::new(r.iter().flat_map(|p| p.measured).collect(), 3)
        };
        let err = |r: &[tamcal::simulate::Sample]| {
            r.iter()
                .map(|p| norm(&p.measured) - 50_000.0)
                .collect::<Vec<_>>()
        };
        let (x, e, xt, et) = (
            inputs(&s[..80])?,
            err(&s[..80]),
            inputs(&s[80..])?,
            err(&s[80..]),
        );
        let mut line = format!("seed {seed:>2}");
        for (label, noise, restarts) in [
            ("noise 1e-6", NoiseVariance::Fixed(1e-6), 5),
            (
                "free, 2 restarts",
                NoiseVariance::Fit {
                    initial: None,
                    bounds: None,
                },
                2,
            ),
            (
                "free, 20 restarts",
                NoiseVariance::Fit {
                    initial: None,
                    bounds: None,
                },
                20,
            ),
        ] {
            let mut kernel = Kernel::from_spec("rbf")?;
            kernel.set_bounds("const", (1e-5, 1e9));
            let settings = GpSettings {
                kernel,
                noise,
                restarts,
                ..GpSettings::default()
            };
            let g = GaussianProcess::fit(&x, &e, &settings)?;
            let p = g.predict(&xt, false)?;
            let rmse = (p
                .mean
                .iter()
                .zip(&et)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                / et.len() as f64)
                .sqrt();
            line += &format!(
                " | {label}: LML {:7.2} RMSE {rmse:6.3}",
                g.log_marginal_likelihood()
            );
        }
        println!("{line}");
    }
    Ok(())
}
