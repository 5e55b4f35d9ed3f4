//! The sparse (VFE) GP against the exact one, its bound's gradient against finite
//! differences, and its leave-block-out predictions against the dense conditional of
//! its prior.

mod common;
use common::{data, truth};
#[path = "common/predictions.rs"]
mod predictions;
use predictions::{assert_same_prediction, population_variance};

use gp::{GaussianProcess, GpSettings, Inputs, Kernel, NoiseVariance, SparseGp, SparseSettings};

#[test]
fn with_every_point_inducing_the_bound_is_the_exact_likelihood() {
    // Z = X makes Qnn = Knn: the trace term vanishes and the bound is log N(y|0, K+σ²I),
    // up to the relative jitter on Kmm's diagonal, set to 1e-12 here.
    let (x, y) = data(60, 1);
    let settings = GpSettings {
        kernel: Kernel::from_spec("rbf").unwrap(),
        noise: NoiseVariance::Fit {
            initial: None,
            bounds: None,
        },
        optimize: false,
        ..GpSettings::default()
    };
    let exact = GaussianProcess::fit(&x, &y, &settings).unwrap();
    let sparse = SparseGp::fit_with_jitter(&x, &y, &settings, 60, 1e-12, &|_, _| {}).unwrap();
    assert!(
        (sparse.bound() - exact.log_marginal_likelihood()).abs()
            < 1e-7 * exact.log_marginal_likelihood().abs()
    );
    let (q, _) = data(50, 2);
    let (a, b) = (
        exact.predict(&q, true).unwrap(),
        sparse.predict(&q, true).unwrap(),
    );
    for i in 0..50 {
        assert!(
            (a.mean[i] - b.mean[i]).abs() < 1e-5,
            "{} vs {}",
            a.mean[i],
            b.mean[i]
        );
        let (va, vb) = (
            a.variance.as_ref().unwrap()[i],
            b.variance.as_ref().unwrap()[i],
        );
        assert!((va - vb).abs() < 1e-5 * va.max(1e-3), "{va} vs {vb}");
    }
    // Optimised (with the default jitter, 1e-6 relative), the bound stays below the exact
    // likelihood's maximum and close to it, and the two predict the same to ~1e-3.
    let opt = GpSettings {
        optimize: true,
        ..settings
    };
    let exact = GaussianProcess::fit(&x, &y, &opt).unwrap();
    let sparse = SparseGp::fit(&x, &y, &opt, 60).unwrap();
    let (le, ls) = (exact.log_marginal_likelihood(), sparse.bound());
    assert!(ls <= le + 1e-6 && le - ls < 1e-2 * le.abs(), "{le} vs {ls}");
    let (a, b) = (
        exact.predict(&q, false).unwrap(),
        sparse.predict(&q, false).unwrap(),
    );
    for i in 0..50 {
        assert!(
            (a.mean[i] - b.mean[i]).abs() < 1e-3,
            "{} vs {}",
            a.mean[i],
            b.mean[i]
        );
    }
}

/// Root-mean-square of a − b.
fn rms_difference(a: &[f64], b: &[f64]) -> f64 {
    (a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / a.len() as f64).sqrt()
}

/// A sparse GP with `m` inducing points and its hyperparameters left at their starts,
/// and a θ away from them, at which to compare gradients.
fn unfitted(spec: &str, x: &Inputs, y: &[f64], m: usize) -> (SparseGp, Vec<f64>) {
    let settings = GpSettings {
        kernel: Kernel::from_spec(spec).unwrap(),
        optimize: false,
        ..GpSettings::default()
    };
    let model = SparseGp::fit(x, y, &settings, m).unwrap();
    let theta = model
        .theta()
        .iter()
        .enumerate()
        .map(|(i, t)| t + 0.2 * (i as f64 - 1.0))
        .collect();
    (model, theta)
}

/// The derivative of `f` at 0 by the five-point stencil with step h = 1e-3. The bound
/// goes through Kmm⁻¹ (condition number up to 1/jitter), so its values carry ~1e-10
/// relative rounding noise: a step of 1e-5 would amplify that to 1e-3. With h = 1e-3 the
/// truncation error is O(h⁴) ≈ 1e-12 and the rounding error ~1e-8/h ≈ 1e-5 at most.
fn five_point(f: impl Fn(f64) -> f64) -> f64 {
    let h = 1e-3;
    (8.0 * (f(h) - f(-h)) - (f(2.0 * h) - f(-2.0 * h))) / (12.0 * h)
}

#[test]
fn bound_gradient_matches_finite_differences() {
    let (x, y) = data(120, 3);
    for spec in ["rbf", "matern52+linear", "rbf-ard"] {
        let (model, theta) = unfitted(spec, &x, &y, 25);
        let (_, grad) = model.bound_at(&x, &y, &theta).unwrap();
        for j in 0..theta.len() {
            let fd = five_point(|d| {
                let mut t = theta.clone();
                t[j] += d;
                model.bound_at(&x, &y, &t).unwrap().0
            });
            assert!(
                (grad[j] - fd).abs() < 1e-5 * grad[j].abs().max(1.0),
                "{spec} θ{j}: {} vs {fd}",
                grad[j]
            );
        }
    }
}

#[test]
fn bound_gradient_in_the_inducing_points_matches_finite_differences() {
    let (x, y) = data(120, 3);
    for spec in ["rbf", "matern52+linear", "rbf-ard", "rq*linear", "matern32"] {
        let (model, theta) = unfitted(spec, &x, &y, 10);
        // k-means++ picks training points; moved off them (and off each other's grid) so
        // that no inducing point sits on a data point.
        let z0 = model.inducing_points_scaled();
        let moved: Vec<f64> = z0
            .values()
            .iter()
            .enumerate()
            .map(|(i, v)| v + 0.03 * ((i as f64 * 1.7).sin()))
            .collect();
        let z = Inputs::new(moved, 3).unwrap();
        let (_, grad) = model.bound_with_inducing_at(&x, &y, &theta, &z).unwrap();
        assert_eq!(grad.len(), theta.len() + 30);
        // θ's part is the gradient bound_at gives with these points.
        let (_, at_z0) = model.bound_with_inducing_at(&x, &y, &theta, z0).unwrap();
        let (_, theta_only) = model.bound_at(&x, &y, &theta).unwrap();
        assert_eq!(&at_z0[..theta.len()], &theta_only[..]);
        // The coordinates are in the unit cube, as the step assumes.
        for j in 0..30 {
            let fd = five_point(|d| {
                let mut v = z.values().to_vec();
                v[j] += d;
                let zj = Inputs::new(v, 3).unwrap();
                model.bound_with_inducing_at(&x, &y, &theta, &zj).unwrap().0
            });
            let g = grad[theta.len() + j];
            assert!(
                (g - fd).abs() < 1e-5 * g.abs().max(1.0),
                "{spec} inducing point {} coordinate {}: {g} vs {fd}",
                j / 3,
                j % 3
            );
        }
    }
}

#[test]
fn moving_the_inducing_points_raises_the_bound_and_keeps_it_below_the_likelihood() {
    let (x, y) = data(400, 6);
    let settings = GpSettings {
        kernel: Kernel::from_spec("rbf").unwrap(),
        ..GpSettings::default()
    };
    let fixed = SparseGp::fit(&x, &y, &settings, 8).unwrap();
    let moving = |settings: &GpSettings| {
        let sparse = SparseSettings {
            optimize_inducing: true,
            ..SparseSettings::new(8)
        };
        SparseGp::fit_sparse(&x, &y, settings, &sparse, &|_, _| {}).unwrap()
    };
    let moved = moving(&settings);
    let record = moved.inducing_optimization().unwrap();
    assert!(fixed.inducing_optimization().is_none());
    // Told not to optimise, the fit moves nothing, the points included.
    let unmoved = moving(&GpSettings {
        optimize: false,
        ..settings.clone()
    });
    assert!(unmoved.inducing_optimization().is_none());
    // The search starts where the fixed-points fit ended.
    assert!((record.bound_before - fixed.bound()).abs() < 1e-9 * fixed.bound().abs());
    let exact = GaussianProcess::fit(&x, &y, &settings).unwrap();
    let (lf, lm, le) = (
        fixed.bound(),
        moved.bound(),
        exact.log_marginal_likelihood(),
    );
    assert!(lm >= lf, "moved {lm} < fixed {lf}");
    // A lower bound for any points and θ, so also below the exact GP's optimum.
    assert!(lm <= le + 1e-6, "moved {lm} > exact {le}");
    // k-means++ picks training points: back in the inputs' units, each fixed one is one.
    let chosen = fixed.inducing_points();
    assert_eq!(chosen.len(), 8);
    for i in 0..8 {
        let p = chosen.row(i);
        assert!(
            (0..x.len()).any(|j| x.row(j).iter().zip(p).all(|(a, b)| (a - b).abs() < 1e-12)),
            "inducing point {i} {p:?} is no training point"
        );
    }
    assert_eq!(moved.inducing_points().len(), 8);
    let (xt, _) = data(500, 7);
    let noiseless: Vec<f64> = (0..500).map(|i| truth(xt.row(i))).collect();
    let err = |g: &SparseGp| rms_difference(&g.predict(&xt, false).unwrap().mean, &noiseless);
    // Eight points cannot cover the cube where k-means++ puts them; moved, they fit the
    // function ten times better (measured: 0.311 against 0.030; the exact GP 0.011).
    let (ef, em) = (err(&fixed), err(&moved));
    assert!(em < 0.5 * ef, "moved {em} against fixed {ef}");
}

#[test]
fn sparse_fit_on_2000_points_is_within_5_percent_of_exact() {
    let (x, y) = data(2000, 4);
    let (xt, yt) = data(500, 5);
    let noiseless: Vec<f64> = (0..500).map(|i| truth(xt.row(i))).collect();
    let settings = GpSettings {
        kernel: Kernel::from_spec("rbf").unwrap(),
        ..GpSettings::default()
    };
    let rmse = |p: &[f64]| rms_difference(p, &yt);
    let exact = GaussianProcess::fit(&x, &y, &settings).unwrap();
    let sparse = SparseGp::fit(&x, &y, &settings, 128).unwrap();
    let (pe, ps) = (
        exact.predict(&xt, false).unwrap().mean,
        sparse.predict(&xt, false).unwrap().mean,
    );
    let (re, rs) = (rmse(&pe), rmse(&ps));
    assert!(rs <= 1.05 * re, "sparse {rs} vs exact {re}");
    // And both see through the noise to the function (noise RMS 0.05/√3 ≈ 0.029).
    let err = |p: &[f64]| rms_difference(p, &noiseless);
    assert!(err(&ps) < 0.02, "{}", err(&ps));
    assert!(sparse.bound() <= exact.log_marginal_likelihood() + 1e-6);
}

#[test]
fn leave_blocks_out_is_the_conditional_mean_under_the_sparse_prior() {
    // The VFE mean is that of a GP with covariance Qnn + σ²I. Here that matrix is formed
    // whole, from the kernel and the model's own inducing points, and each block's mean
    // is read off it as Q_BR (Q_RR + σ²I)⁻¹ y_R, R the rows outside the block and its
    // margin: the function-space route, where the method takes the weight-space one. Targets are normalised by the model, so the
    // conditional is taken on the normalised targets and mapped back.
    use faer::prelude::Solve;
    use faer::{Mat, Side};
    let n = 150;
    let (x, y) = data(n, 4);
    let settings = GpSettings {
        kernel: Kernel::from_spec("rbf").unwrap(),
        input_scaling: gp::InputScaling::None,
        ..GpSettings::default()
    };
    let model = SparseGp::fit(&x, &y, &settings, 25).unwrap();
    let blocks = [0..40, 40..41, 41..100, 100..150];
    let noises = [model.noise_variance(), 0.3];
    let margin = 5;
    let got = model
        .leave_blocks_out(&x, &y, &blocks, margin, &noises)
        .unwrap();
    let z = model.inducing_points_scaled();
    let k = model.kernel();
    let m = z.len();
    let kmm = Mat::from_fn(m, m, |a, b| {
        k.eval(z.row(a), z.row(b), false) * if a == b { 1.0 + model.jitter() } else { 1.0 }
    });
    let knm = Mat::from_fn(n, m, |i, a| k.eval(x.row(i), z.row(a), false));
    let q = &knm * kmm.llt(Side::Lower).unwrap().solve(knm.transpose());
    let mean = y.iter().sum::<f64>() / n as f64;
    let std = (y.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
    for (noise, got) in noises.iter().zip(&got) {
        for b in &blocks {
            let out = b.start.saturating_sub(margin)..b.end + margin;
            let rest: Vec<usize> = (0..n).filter(|j| !out.contains(j)).collect();
            let qrr = Mat::from_fn(rest.len(), rest.len(), |i, j| {
                q[(rest[i], rest[j])] + if i == j { *noise } else { 0.0 }
            });
            let yr = Mat::from_fn(rest.len(), 1, |i, _| (y[rest[i]] - mean) / std);
            let w = qrr.llt(Side::Lower).unwrap().solve(&yr);
            for i in b.clone() {
                let want = (0..rest.len())
                    .map(|j| q[(i, rest[j])] * w[(j, 0)])
                    .sum::<f64>()
                    * std
                    + mean;
                // Both routes solve systems of condition up to 1/σn² (σn² near 1e-3 at the
                // fitted noise) times that of Kmm.
                assert!(
                    (got[i] - want).abs() < 1e-6 * std,
                    "noise {noise}, row {i}: {} vs {want}",
                    got[i]
                );
            }
        }
    }
    assert!(model
        .leave_blocks_out(&x, &y, &blocks[1..], 0, &noises)
        .is_err());
}

#[test]
fn a_sparse_model_given_another_noise_is_the_fit_with_that_noise_held() {
    let (x, y) = data(300, 6);
    let fitted = SparseGp::fit(&x, &y, &GpSettings::default(), 40).unwrap();
    let noise = 10.0 * fitted.noise_variance();
    let renoised = fitted.with_noise_variance(&x, &y, noise).unwrap();
    // The same kernel and the same k-means++ points (same data, same seed), the noise
    // started where it is wanted and not searched.
    let held = SparseGp::fit(
        &x,
        &y,
        &GpSettings {
            kernel: fitted.kernel().clone(),
            noise: NoiseVariance::Fit {
                initial: Some(noise * population_variance(&y)),
                bounds: None,
            },
            optimize: false,
            data_driven_start: false,
            ..GpSettings::default()
        },
        40,
    )
    .unwrap();
    assert_eq!(
        held.inducing_points_scaled(),
        fitted.inducing_points_scaled()
    );
    assert!((held.noise_variance() / noise - 1.0).abs() < 1e-12);
    assert!((renoised.bound() - held.bound()).abs() < 1e-9 * held.bound().abs());
    assert!(renoised.bound() < fitted.bound());
    let (q, _) = data(20, 7);
    assert_same_prediction(
        &renoised.predict(&q, true).unwrap(),
        &held.predict(&q, true).unwrap(),
        1e-10,
    );
}
