//! Fits, likelihoods and predictions against values computed independently: a 3-point
//! example worked by hand, a dense textbook implementation with an explicit inverse, and
//! hyperparameter recovery from data drawn from a known GP.

#[path = "common/predictions.rs"]
mod predictions;
use predictions::{assert_same_prediction, population_variance};

use gp::{GaussianProcess, GpSettings, InputScaling, Inputs, Kernel, NoiseVariance};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;

fn fixed(kernel: Kernel, noise: f64) -> GpSettings {
    GpSettings {
        kernel,
        noise: NoiseVariance::Fixed(noise),
        input_scaling: InputScaling::None,
        normalize_targets: false,
        optimize: false,
        data_driven_start: false,
        ..GpSettings::default()
    }
}

#[test]
fn three_point_example_worked_by_hand() {
    // x = 0, 1, 2; y = 1, 0, −1; k = exp(−r²/2); σn² = 0.1.
    // With a = e^(−1/2), b = e^(−2): K + σn²I = [[1.1, a, b], [a, 1.1, a], [b, a, 1.1]].
    // y is odd about the middle point, so α = (c, 0, −c): row 1 gives 1.1c − bc = 1,
    // c = 1/(1.1 − b); row 2 gives ac − ac = 0.
    // det = 1.1(1.21 − a²) − a(1.1a − ab) + b(a² − 1.1b) = 1.331 − 2.2a² + 2a²b − 1.1b².
    // LML = −½ yᵀα − ½ ln det − (3/2) ln 2π with yᵀα = 2c.
    let a = (-0.5f64).exp();
    let b = (-2.0f64).exp();
    let c = 1.0 / (1.1 - b);
    let det = 1.331 - 2.2 * a * a + 2.0 * a * a * b - 1.1 * b * b;
    let lml = -c - 0.5 * det.ln() - 1.5 * (2.0 * std::f64::consts::PI).ln();

    let x = Inputs::from_rows(&[[0.0], [1.0], [2.0]]);
    let y = [1.0, 0.0, -1.0];
    let settings = fixed(Kernel::constant(1.0).times(Kernel::rbf(1.0)), 0.1);
    let model = GaussianProcess::fit(&x, &y, &settings).unwrap();
    assert!((model.log_marginal_likelihood() - lml).abs() < 1e-12);

    // At x* = 1, k* = (a, 1, a): mean = ac − ac = 0. v = K⁻¹k* is symmetric, (p, q, p):
    // (1.1 + b)p + aq = a and 2ap + 1.1q = 1 give p = (0.1a/1.1)/(1.1 + b − 2a²/1.1),
    // q = (1 − 2ap)/1.1, and the variance is 1 − k*ᵀv = 1 − (2ap + q).
    let p = (0.1 * a / 1.1) / (1.1 + b - 2.0 * a * a / 1.1);
    let q = (1.0 - 2.0 * a * p) / 1.1;
    let var_mid = 1.0 - (2.0 * a * p + q);
    // At x* = 0.5, k* = (e^(−1/8), e^(−1/8), e^(−9/8)): mean = c(e^(−1/8) − e^(−9/8)).
    let mean_half = c * ((-0.125f64).exp() - (-1.125f64).exp());
    let pred = model
        .predict(&Inputs::from_rows(&[[1.0], [0.5]]), true)
        .unwrap();
    assert!(pred.mean[0].abs() < 1e-14);
    assert!((pred.mean[1] - mean_half).abs() < 1e-12);
    assert!((pred.variance.unwrap()[0] - var_mid).abs() < 1e-12);
}

/// Gauss–Jordan inverse and log-determinant, written out so as to share nothing with the
/// Cholesky path under test.
fn dense_inverse(m: &[Vec<f64>]) -> (Vec<Vec<f64>>, f64) {
    let n = m.len();
    let mut a: Vec<Vec<f64>> = m.to_vec();
    let mut inv: Vec<Vec<f64>> = (0..n)
        .map(|i| (0..n).map(|j| f64::from(u8::from(i == j))).collect())
        .collect();
    let mut log_det = 0.0;
    for col in 0..n {
        let piv = (col..n)
            .max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))
            .unwrap();
        a.swap(col, piv);
        inv.swap(col, piv);
        let d = a[col][col];
        log_det += d.abs().ln();
        for j in 0..n {
            a[col][j] /= d;
            inv[col][j] /= d;
        }
        for i in 0..n {
            if i != col {
                let f = a[i][col];
                for j in 0..n {
                    a[i][j] -= f * a[col][j];
                    inv[i][j] -= f * inv[col][j];
                }
            }
        }
    }
    (inv, log_det)
}

#[test]
fn matches_dense_textbook_formulas_on_random_data() {
    let mut rng = StdRng::seed_from_u64(3);
    let n = 30;
    let rows: Vec<[f64; 2]> = (0..n)
        .map(|_| [rng.random_range(0.0..3.0), rng.random_range(0.0..3.0)])
        .collect();
    let y: Vec<f64> = (0..n).map(|_| rng.random_range(-2.0..2.0)).collect();
    let x = Inputs::from_rows(&rows);
    let kernel = Kernel::constant(1.7)
        .times(Kernel::matern(gp::MaternNu::FiveHalves, 0.8))
        .plus(Kernel::constant(0.3).times(Kernel::linear(0.5)));
    let noise = 0.05;
    let model = GaussianProcess::fit(&x, &y, &fixed(kernel.clone(), noise)).unwrap();

    let k: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| kernel.eval(x.row(i), x.row(j), i == j) + if i == j { noise } else { 0.0 })
                .collect()
        })
        .collect();
    let (kinv, log_det) = dense_inverse(&k);
    let alpha: Vec<f64> = (0..n)
        .map(|i| (0..n).map(|j| kinv[i][j] * y[j]).sum())
        .collect();
    let fit: f64 = y.iter().zip(&alpha).map(|(a, b)| a * b).sum();
    let lml = -0.5 * fit - 0.5 * log_det - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();
    assert!((model.log_marginal_likelihood() - lml).abs() < 1e-9 * lml.abs().max(1.0));

    // Gradient: ½ tr((ααᵀ − K⁻¹) ∂K/∂θⱼ) with ∂K formed explicitly.
    let (_, dk) = kernel.matrix_with_gradient(&x);
    let (_, grad) = model.log_marginal_likelihood_at(&kernel.theta()).unwrap();
    for (j, d) in dk.iter().enumerate() {
        let mut g = 0.0;
        for a in 0..n {
            for b in 0..n {
                g += 0.5 * (alpha[a] * alpha[b] - kinv[a][b]) * d[(b, a)];
            }
        }
        assert!(
            (grad[j] - g).abs() < 1e-8 * g.abs().max(1.0),
            "θ{j}: {} vs {g}",
            grad[j]
        );
    }

    let queries: Vec<[f64; 2]> = (0..10)
        .map(|_| [rng.random_range(-0.5..3.5), rng.random_range(-0.5..3.5)])
        .collect();
    let q = Inputs::from_rows(&queries);
    let pred = model.predict(&q, true).unwrap();
    let (cov_mean, cov) = model.predict_covariance(&q).unwrap();
    let var = pred.variance.unwrap();
    for (c, qr) in queries.iter().enumerate() {
        let ks: Vec<f64> = (0..n).map(|i| kernel.eval(x.row(i), qr, false)).collect();
        let mean: f64 = ks.iter().zip(&alpha).map(|(a, b)| a * b).sum();
        let v: f64 = kernel.eval(qr, qr, false)
            - (0..n)
                .map(|i| (0..n).map(|j| ks[i] * kinv[i][j] * ks[j]).sum::<f64>())
                .sum::<f64>();
        assert!((pred.mean[c] - mean).abs() < 1e-9 * mean.abs().max(1.0));
        assert!((cov_mean[c] - mean).abs() < 1e-9 * mean.abs().max(1.0));
        assert!((var[c] - v).abs() < 1e-9, "variance {} vs {v}", var[c]);
        assert!((cov[(c, c)] - var[c]).abs() < 1e-9);
    }
}

#[test]
fn likelihood_gradient_with_fitted_noise_matches_finite_differences() {
    let mut rng = StdRng::seed_from_u64(11);
    let rows: Vec<[f64; 3]> = (0..40)
        .map(|_| {
            [
                rng.random_range(0.0..1.0),
                rng.random_range(0.0..1.0),
                rng.random_range(0.0..1.0),
            ]
        })
        .collect();
    let y: Vec<f64> = rows
        .iter()
        .map(|r| (3.0 * r[0]).sin() + r[1] * r[2])
        .collect();
    for spec in [
        "rbf",
        "rbf-ard",
        "matern32+linear",
        "gamma-exp",
        "rq*matern12",
    ] {
        let settings = GpSettings {
            kernel: Kernel::from_spec(spec).unwrap(),
            optimize: false,
            ..GpSettings::default()
        };
        let model = GaussianProcess::fit(&Inputs::from_rows(&rows), &y, &settings).unwrap();
        let theta: Vec<f64> = model.theta().iter().map(|t| t + 0.3).collect();
        let (_, grad) = model.log_marginal_likelihood_at(&theta).unwrap();
        let h = 1e-5;
        for j in 0..theta.len() {
            let mut t = theta.clone();
            t[j] += h;
            let up = model.log_marginal_likelihood_at(&t).unwrap().0;
            t[j] -= 2.0 * h;
            let down = model.log_marginal_likelihood_at(&t).unwrap().0;
            let fd = (up - down) / (2.0 * h);
            // LML is O(10–100) here, so rounding in the difference is ~1e-16·100/1e-5 = 1e-9.
            assert!(
                (grad[j] - fd).abs() < 1e-6 * grad[j].abs().max(1.0),
                "{spec} θ{j}: {} vs {fd}",
                grad[j]
            );
        }
    }
}

#[test]
fn recovers_hyperparameters_of_a_known_gp() {
    // Draw y ~ GP(0, k + σ²I) with ℓ = 0.5, amplitude 1, σ² = 0.01 on 400 points of
    // [0, 10], sampled through a Cholesky factor of the true covariance.
    let (n, length, amp, noise) = (400, 0.5, 1.0, 0.01);
    let mut rng = StdRng::seed_from_u64(2024);
    let rows: Vec<[f64; 1]> = (0..n).map(|_| [rng.random_range(0.0..10.0)]).collect();
    let x = Inputs::from_rows(&rows);
    let truth = Kernel::constant(amp).times(Kernel::rbf(length));
    let mut cov = truth.matrix(&x);
    for i in 0..n {
        cov[(i, i)] += noise;
    }
    let l = cov.llt(faer::Side::Lower).unwrap().L().to_owned();
    let z: Vec<f64> = (0..n).map(|_| rng.sample(StandardNormal)).collect();
    let y: Vec<f64> = (0..n)
        .map(|i| (0..=i).map(|j| l[(i, j)] * z[j]).sum())
        .collect();

    let settings = GpSettings {
        kernel: Kernel::from_spec("rbf").unwrap(),
        input_scaling: InputScaling::None,
        restarts: 3,
        seed: 1,
        ..GpSettings::default()
    };
    let model = GaussianProcess::fit(&x, &y, &settings).unwrap();
    let names = model.kernel().param_names();
    let values = model.kernel().param_values();
    let fitted_length = values[names
        .iter()
        .position(|n| n.ends_with("rbf.length"))
        .unwrap()];
    let fitted_noise = model.noise_variance_in_target_units();
    assert!(
        (fitted_length / length - 1.0).abs() < 0.2,
        "length {fitted_length}"
    );
    assert!(
        (fitted_noise / noise - 1.0).abs() < 0.2,
        "noise {fitted_noise}"
    );
    let report = model.optimization().unwrap();
    // The data-driven start, the kernel as given, and 3 restarts.
    assert_eq!(report.starts, 5);
    assert!(report.at_bounds.is_empty(), "{:?}", report.at_bounds);
}

#[test]
fn duplicate_points_fit_with_jitter_and_tiny_noise_interpolates() {
    let x = Inputs::from_rows(&[[0.0], [0.0], [1.0], [1.0], [2.0]]);
    let y = [0.0, 0.0, 1.0, 1.0, 0.5];
    let model = GaussianProcess::fit(&x, &y, &fixed(Kernel::rbf(1.0), 0.0)).unwrap();
    assert!(model.jitter() > 0.0);
    let p = model.predict(&x, false).unwrap();
    for (a, b) in p.mean.iter().zip(&y) {
        assert!((a - b).abs() < 1e-4);
    }

    let x = Inputs::from_rows(&[[0.0], [0.7], [1.3], [2.0], [3.1]]);
    let y = [0.3, -0.2, 1.0, 0.1, 0.4];
    let model = GaussianProcess::fit(&x, &y, &fixed(Kernel::rbf(1.0), 1e-10)).unwrap();
    let p = model.predict(&x, true).unwrap();
    for (a, b) in p.mean.iter().zip(&y) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
    assert!(p
        .variance
        .unwrap()
        .iter()
        .all(|&v| (0.0..1e-6).contains(&v)));
}

#[test]
fn saved_model_predicts_exactly_the_same() {
    let mut rng = StdRng::seed_from_u64(5);
    let rows: Vec<[f64; 3]> = (0..60)
        .map(|_| {
            [
                rng.random_range(-5.0..5.0),
                rng.random_range(0.0..1.0),
                rng.random_range(0.0..100.0),
            ]
        })
        .collect();
    let y: Vec<f64> = rows
        .iter()
        .map(|r| r[0].sin() * 10.0 + r[2] * 0.01)
        .collect();
    let settings = GpSettings {
        kernel: Kernel::from_spec("rbf-ard+linear").unwrap(),
        restarts: 2,
        ..GpSettings::default()
    };
    let model = GaussianProcess::fit(&Inputs::from_rows(&rows), &y, &settings).unwrap();
    let json = serde_json::to_string(&model).unwrap();
    let back: GaussianProcess = serde_json::from_str(&json).unwrap();
    let q = Inputs::from_rows(&rows[..20]);
    let (a, b) = (
        model.predict(&q, true).unwrap(),
        back.predict(&q, true).unwrap(),
    );
    assert_eq!(a, b);
    assert_eq!(
        model.log_marginal_likelihood(),
        back.log_marginal_likelihood()
    );
    assert_eq!(model.theta(), back.theta());
}

#[test]
fn optimisation_never_lowers_the_likelihood_of_its_start() {
    let mut rng = StdRng::seed_from_u64(9);
    let rows: Vec<[f64; 3]> = (0..80)
        .map(|_| {
            [
                rng.random_range(0.0..1.0),
                rng.random_range(0.0..1.0),
                rng.random_range(0.0..1.0),
            ]
        })
        .collect();
    let y: Vec<f64> = rows
        .iter()
        .map(|r| (4.0 * r[0]).cos() + 0.1 * rng.random_range(-1.0..1.0) + r[1])
        .collect();
    let x = Inputs::from_rows(&rows);
    for spec in ["rbf", "matern32", "rq", "gamma-exp", "rbf+linear"] {
        let base = GpSettings {
            kernel: Kernel::from_spec(spec).unwrap(),
            restarts: 2,
            ..GpSettings::default()
        };
        let start = GaussianProcess::fit(
            &x,
            &y,
            &GpSettings {
                optimize: false,
                ..base.clone()
            },
        )
        .unwrap();
        let fitted = GaussianProcess::fit(&x, &y, &base).unwrap();
        assert!(
            fitted.log_marginal_likelihood() >= start.log_marginal_likelihood(),
            "{spec}"
        );
        assert!(fitted.theta().iter().all(|t| t.is_finite()));
        let r = fitted.optimization().unwrap();
        assert_eq!(r.failed_starts, 0);
    }
}

#[test]
fn leave_one_out_matches_refitting_without_each_point() {
    // The closed form against its definition: a model fitted on the other n − 1 points
    // with the same hyperparameters, predicting the left-out one (latent variance plus
    // the noise, since the left-out target is noisy). Scaling and normalisation are off
    // so that both fits share them; the fitted model's targets are shifted and scaled to
    // check that leave_one_out reports in target units.
    let mut rng = StdRng::seed_from_u64(7);
    let rows: Vec<[f64; 2]> = (0..25)
        .map(|_| [rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0)])
        .collect();
    let y: Vec<f64> = rows
        .iter()
        .map(|r| {
            300.0 + 40.0 * (r[0].sin() + 0.5 * r[1]) + 4.0 * rng.sample::<f64, _>(StandardNormal)
        })
        .collect();
    let kernel = Kernel::constant(1.3).times(Kernel::rbf(0.8));
    let noise = 0.05;
    // normalize_targets fits z = (y − mean)/std, and a fixed noise is given in target
    // units: the refits use z and the noise on z's scale.
    let mean = y.iter().sum::<f64>() / y.len() as f64;
    let std = (y.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / y.len() as f64).sqrt();
    let mut settings = fixed(kernel, noise * std * std);
    settings.normalize_targets = true;
    let model = GaussianProcess::fit(&Inputs::from_rows(&rows), &y, &settings).unwrap();
    let loo = model.leave_one_out();
    let z: Vec<f64> = y.iter().map(|v| (v - mean) / std).collect();
    let plain = fixed(Kernel::constant(1.3).times(Kernel::rbf(0.8)), noise);
    for i in 0..rows.len() {
        let (others, zo): (Vec<[f64; 2]>, Vec<f64>) = rows
            .iter()
            .zip(&z)
            .enumerate()
            .filter(|(j, _)| *j != i)
            .map(|(_, (r, v))| (*r, *v))
            .unzip();
        let refit = GaussianProcess::fit(&Inputs::from_rows(&others), &zo, &plain).unwrap();
        let p = refit.predict(&Inputs::from_rows(&[rows[i]]), true).unwrap();
        let want_mean = p.mean[0] * std + mean;
        let want_var = (p.variance.unwrap()[0] + noise) * std * std;
        let got_mean = loo.mean[i];
        let got_var = loo.variance.as_ref().unwrap()[i];
        // Two exact routes through well-conditioned 24- and 25-point systems.
        assert!(
            (got_mean - want_mean).abs() < 1e-9 * want_mean.abs(),
            "{i}: {got_mean} vs {want_mean}"
        );
        assert!(
            (got_var - want_var).abs() < 1e-9 * want_var,
            "{i}: {got_var} vs {want_var}"
        );
    }
}

#[test]
fn leave_blocks_out_matches_refitting_without_each_block() {
    // As leave-one-out above, for blocks of consecutive rows of unequal length, at two
    // noise variances other than the model's own, on 230 rows: the factorisation and the
    // inverse then take faer's path (above 200), the refits of 207–213 rows the crate's
    // own. Rows are drawn in order along x so that each block is a stretch of the input.
    let mut rng = StdRng::seed_from_u64(17);
    let n = 230;
    let rows: Vec<[f64; 2]> = (0..n)
        .map(|i| [4.0 * i as f64 / n as f64 - 2.0, rng.random_range(-1.0..1.0)])
        .collect();
    let y: Vec<f64> = rows
        .iter()
        .map(|r| {
            30.0 * (r[0].sin() + 0.5 * r[1]) - 7.0 + 2.0 * rng.sample::<f64, _>(StandardNormal)
        })
        .collect();
    let kernel = || Kernel::constant(1.3).times(Kernel::rbf(0.8));
    let mean = y.iter().sum::<f64>() / n as f64;
    let std = (y.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
    let mut settings = fixed(kernel(), 0.05 * std * std);
    settings.normalize_targets = true;
    let model = GaussianProcess::fit(&Inputs::from_rows(&rows), &y, &settings).unwrap();
    let blocks = [0..23, 23..70, 70..71, 71..150, 150..230];
    let noises = [0.02, 0.4];
    let z: Vec<f64> = y.iter().map(|v| (v - mean) / std).collect();
    // With a margin the rows within 6 of a block are left out of its refit too (and the
    // first and last blocks' margins run off the ends).
    for margin in [0, 6] {
        let got = model.leave_blocks_out(&blocks, margin, &noises).unwrap();
        for (noise, got) in noises.iter().zip(&got) {
            for b in &blocks {
                let out = b.start.saturating_sub(margin)..b.end + margin;
                let (others, zo): (Vec<[f64; 2]>, Vec<f64>) = (0..n)
                    .filter(|j| !out.contains(j))
                    .map(|j| (rows[j], z[j]))
                    .unzip();
                let refit = GaussianProcess::fit(
                    &Inputs::from_rows(&others),
                    &zo,
                    &fixed(kernel(), *noise),
                )
                .unwrap();
                let p = refit
                    .predict(&Inputs::from_rows(&rows[b.clone()]), false)
                    .unwrap();
                for (i, pm) in b.clone().zip(&p.mean) {
                    let want = pm * std + mean;
                    // Two exact routes through systems of condition ≤ 1/σn² ≈ 1e3 times the
                    // kernel's spread.
                    assert!(
                        (got[i] - want).abs() < 1e-8 * std,
                        "margin {margin}, noise {noise}, row {i}: {} vs {want}",
                        got[i]
                    );
                }
            }
        }
    }
    // Blocks must cover the rows in order.
    // (a gap; ending short of the rows; an empty block)
    let short = std::iter::once(0..100).collect::<Vec<_>>();
    let bad: [&[std::ops::Range<usize>]; 3] = [&[0..100, 101..230], &short, &[0..0, 0..230]];
    for b in bad {
        assert!(model.leave_blocks_out(b, 0, &[0.1]).is_err(), "{b:?}");
    }
    assert!(model.leave_blocks_out(&blocks, 0, &[0.0]).is_err());
}

#[test]
fn a_model_given_another_noise_is_the_fit_with_that_noise_held() {
    let mut rng = StdRng::seed_from_u64(5);
    let rows: Vec<[f64; 1]> = (0..40).map(|_| [rng.random_range(-3.0..3.0)]).collect();
    let y: Vec<f64> = rows
        .iter()
        .map(|r| r[0].sin() + 0.1 * rng.sample::<f64, _>(StandardNormal))
        .collect();
    let x = Inputs::from_rows(&rows);
    let fitted = GaussianProcess::fit(&x, &y, &GpSettings::default()).unwrap();
    let noise = 4.0 * fitted.noise_variance();
    let renoised = fitted.with_noise_variance(noise).unwrap();
    // The same kernel with that noise fixed, on the same scaled inputs and normalised
    // targets (the fitted scaler and normaliser are the refit's too: same data).
    let held = GaussianProcess::fit(
        &x,
        &y,
        &GpSettings {
            kernel: fitted.kernel().clone(),
            noise: NoiseVariance::Fixed(noise * population_variance(&y)),
            optimize: false,
            data_driven_start: false,
            ..GpSettings::default()
        },
    )
    .unwrap();
    assert_eq!(renoised.noise_variance(), noise);
    let lml = held.log_marginal_likelihood();
    assert!((renoised.log_marginal_likelihood() - lml).abs() < 1e-10 * lml.abs());
    assert!(renoised.log_marginal_likelihood() < fitted.log_marginal_likelihood());
    let q = Inputs::from_rows(&[[0.3], [2.9], [5.0]]);
    assert_same_prediction(
        &renoised.predict(&q, true).unwrap(),
        &held.predict(&q, true).unwrap(),
        1e-12,
    );
    assert!(fitted.with_noise_variance(-1.0).is_err());
}

#[test]
fn smoother_residual_matches_the_fitted_values_and_the_kernel_eigenvalues() {
    // Two routes the closed forms do not take: the residual sum of squares from predict at
    // the training points, and n − tr S from the eigenvalues λ of the kernel matrix,
    // tr S = Σ λ/(λ + δ). Targets are shifted and scaled, as in the leave-one-out test,
    // so that the sum comes back in target units.
    let mut rng = StdRng::seed_from_u64(11);
    let rows: Vec<[f64; 2]> = (0..40)
        .map(|_| [rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0)])
        .collect();
    let y: Vec<f64> = rows
        .iter()
        .map(|r| -70.0 + 25.0 * (r[0] * r[1]).cos() + 3.0 * rng.sample::<f64, _>(StandardNormal))
        .collect();
    let mean = y.iter().sum::<f64>() / y.len() as f64;
    let std = (y.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / y.len() as f64).sqrt();
    let noise = 0.08;
    let kernel = Kernel::constant(0.9).times(Kernel::rbf(0.7));
    let mut settings = fixed(kernel.clone(), noise * std * std);
    settings.normalize_targets = true;
    let x = Inputs::from_rows(&rows);
    let model = GaussianProcess::fit(&x, &y, &settings).unwrap();
    let r = model.smoother_residual();

    let fitted = model.predict(&x, false).unwrap().mean;
    let rss: f64 = fitted.iter().zip(&y).map(|(f, t)| (t - f).powi(2)).sum();
    let lambda = kernel
        .matrix(&x)
        .self_adjoint_eigenvalues(faer::Side::Lower)
        .unwrap();
    let dof = rows.len() as f64 - lambda.iter().map(|l| l / (l + noise)).sum::<f64>();
    // Both routes are exact up to rounding in a system of condition ~ (λmax + δ)/δ ≈ 500.
    assert!(
        (r.sum_of_squares - rss).abs() < 1e-9 * rss,
        "{} vs {rss}",
        r.sum_of_squares
    );
    assert!(
        (r.degrees_of_freedom - dof).abs() < 1e-9 * dof,
        "{} vs {dof}",
        r.degrees_of_freedom
    );
    // The smoother has taken a part of the rows for signal, and left some to the noise.
    assert!(dof > 5.0 && dof < 35.0, "{dof}");
}
