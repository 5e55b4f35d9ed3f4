//! Checks shared by the tests of models refitted another way.

use gp::Prediction;

/// That two predictions agree, mean and variance, point by point to within `tol`.
pub fn assert_same_prediction(a: &Prediction, b: &Prediction, tol: f64) {
    let (va, vb) = (a.variance.as_ref().unwrap(), b.variance.as_ref().unwrap());
    for i in 0..a.mean.len() {
        assert!((a.mean[i] - b.mean[i]).abs() < tol, "{a:?} {b:?}");
        assert!((va[i] - vb[i]).abs() < tol, "{} {}", va[i], vb[i]);
    }
}

/// The variance `normalize_targets` divides by (population).
pub fn population_variance(y: &[f64]) -> f64 {
    let mean = y.iter().sum::<f64>() / y.len() as f64;
    y.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / y.len() as f64
}
