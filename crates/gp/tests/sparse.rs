//! The sparse (VFE) GP against the exact one, and its bound's gradient against finite
//! differences.

mod common;
use common::data;
use gp::{GaussianProcess, GpSettings, Kernel, NoiseVariance, SparseGp};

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

#[test]
fn bound_gradient_matches_finite_differences() {
    let (x, y) = data(120, 3);
    for spec in ["rbf", "matern52+linear", "rbf-ard"] {
        let settings = GpSettings {
            kernel: Kernel::from_spec(spec).unwrap(),
            optimize: false,
            ..GpSettings::default()
        };
        let model = SparseGp::fit(&x, &y, &settings, 25).unwrap();
        let theta: Vec<f64> = model
            .theta()
            .iter()
            .enumerate()
            .map(|(i, t)| t + 0.2 * (i as f64 - 1.0))
            .collect();
        let (_, grad) = model.bound_at(&x, &y, &theta).unwrap();
        // The bound goes through Kmm⁻¹ (condition number up to 1/jitter), so its values
        // carry ~1e-10 relative rounding noise: a step of 1e-5 would amplify that to 1e-3.
        // A five-point stencil with h = 1e-3 has truncation error O(h⁴) ≈ 1e-12 and
        // rounding error ~1e-8/h ≈ 1e-5 at most.
        let h = 1e-3;
        for j in 0..theta.len() {
            let at = |d: f64| {
                let mut t = theta.clone();
                t[j] += d;
                model.bound_at(&x, &y, &t).unwrap().0
            };
            let fd = (8.0 * (at(h) - at(-h)) - (at(2.0 * h) - at(-2.0 * h))) / (12.0 * h);
            assert!(
                (grad[j] - fd).abs() < 1e-5 * grad[j].abs().max(1.0),
                "{spec} θ{j}: {} vs {fd}",
                grad[j]
            );
        }
    }
}

#[test]
fn sparse_fit_on_2000_points_is_within_5_percent_of_exact() {
    let (x, y) = data(2000, 4);
    let (xt, yt) = data(500, 5);
    let truth: Vec<f64> = (0..500)
        .map(|i| {
            let r = xt.row(i);
            (3.0 * r[0]).sin() + (2.0 * r[1]).cos() * r[2]
        })
        .collect();
    let settings = GpSettings {
        kernel: Kernel::from_spec("rbf").unwrap(),
        ..GpSettings::default()
    };
    let rmse =
        |p: &[f64]| (p.iter().zip(&yt).map(|(a, b)| (a - b).powi(2)).sum::<f64>() / 500.0).sqrt();
    let exact = GaussianProcess::fit(&x, &y, &settings).unwrap();
    let sparse = SparseGp::fit(&x, &y, &settings, 128).unwrap();
    let (pe, ps) = (
        exact.predict(&xt, false).unwrap().mean,
        sparse.predict(&xt, false).unwrap().mean,
    );
    let (re, rs) = (rmse(&pe), rmse(&ps));
    assert!(rs <= 1.05 * re, "sparse {rs} vs exact {re}");
    // And both see through the noise to the function (noise RMS 0.05/√3 ≈ 0.029).
    let err = |p: &[f64]| {
        (p.iter()
            .zip(&truth)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            / 500.0)
            .sqrt()
    };
    assert!(err(&ps) < 0.02, "{}", err(&ps));
    assert!(sparse.bound() <= exact.log_marginal_likelihood() + 1e-6);
}
