//! The paper's error measures (Eq. 10–12, and peak-to-peak) of a magnitude against a
//! reference.

use serde::{Deserialize, Serialize};

/// `v` to `digits` significant digits, in plain decimal notation from 1e-5 to 1e15 and
/// in scientific notation beyond. The data's unit may be nT, µT, gauss, counts or tesla,
/// so no fixed number of decimals suits every file: four decimals print a 2.5e-4 G
/// error as 0.0003, and plain decimals a 6.4e-7 T one as 0.00000064000.
pub fn significant(v: f64, digits: i32) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let exponent = v.abs().log10().floor() as i32;
    if !(-5..15).contains(&exponent) {
        let decimals = (digits - 1).max(0) as usize;
        return format!("{v:.decimals$e}");
    }
    let decimals = (digits - 1 - exponent).max(0) as usize;
    format!("{v:.decimals$}")
}

/// The root mean square of `v` (NaN for none).
pub fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// The root mean square of `value − reference`, pair by pair.
pub fn rms_error(value: &[f64], reference: &[f64]) -> f64 {
    debug_assert_eq!(value.len(), reference.len());
    let sum: f64 = value
        .iter()
        .zip(reference)
        .map(|(v, r)| (v - r) * (v - r))
        .sum();
    (sum / reference.len() as f64).sqrt()
}

/// The population variance of `v` (0 for none).
pub fn variance(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n
}

/// Mean and standard deviation of a series seen one value at a time. The sums are of
/// the values less the first one: magnitudes of 50 000 ± 1 nT summed as they are lose
/// the spread to rounding over millions of rows, and Welford's update drifts in the
/// mean (measured: 1.2e-6 off after the million values of the test below), while their
/// differences from a value among them are small and sum exactly.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RunningSpread {
    count: usize,
    shift: f64,
    sum: f64,
    sum_squares: f64,
}

impl RunningSpread {
    pub fn push(&mut self, v: f64) {
        if self.count == 0 {
            self.shift = v;
        }
        self.count += 1;
        let d = v - self.shift;
        self.sum += d;
        self.sum_squares += d * d;
    }

    pub fn count(&self) -> usize {
        self.count
    }

    /// 0 for no values.
    pub fn mean(&self) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        self.shift + self.sum / self.count as f64
    }

    /// The population standard deviation (0 for no values).
    pub fn sd(&self) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let n = self.count as f64;
        let m = self.sum / n;
        (self.sum_squares / n - m * m).max(0.0).sqrt()
    }
}

/// Errors of a magnitude series against its reference, in the data's units (MAPE in %).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Mean absolute error.
    pub mae: f64,
    /// Root-mean-square error.
    pub rmse: f64,
    /// Mean absolute error relative to the reference, in percent.
    pub mape: f64,
    /// Peak-to-peak of the magnitude itself (max − min over the rows).
    pub p2p: f64,
    /// Largest absolute error.
    pub max_abs: f64,
}

impl Metrics {
    /// `magnitude` and `reference` have one value per row (at least one row).
    pub fn of(magnitude: &[f64], reference: &[f64]) -> Metrics {
        assert_eq!(magnitude.len(), reference.len());
        assert!(!magnitude.is_empty());
        let n = magnitude.len() as f64;
        let (mut sa, mut s2, mut sp, mut mx) = (0.0, 0.0, 0.0, 0.0f64);
        for (m, r) in magnitude.iter().zip(reference) {
            let e = m - r;
            sa += e.abs();
            s2 += e * e;
            sp += (e / r).abs();
            mx = mx.max(e.abs());
        }
        let hi = magnitude.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let lo = magnitude.iter().copied().fold(f64::INFINITY, f64::min);
        Metrics {
            mae: sa / n,
            rmse: (s2 / n).sqrt(),
            mape: 100.0 * sp / n,
            p2p: hi - lo,
            max_abs: mx,
        }
    }
}

/// Before (raw |Bs|) and after (corrected magnitude) calibration, on the same rows.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BeforeAfter {
    pub before: Metrics,
    pub after: Metrics,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_example() {
        // errors +1, −3 against 100 and 50: MAE 2, RMSE √5, MAPE (1% + 6%)/2, p2p 101 − 47 = 54.
        let m = Metrics::of(&[101.0, 47.0], &[100.0, 50.0]);
        assert!((m.mae - 2.0).abs() < 1e-15);
        assert!((m.rmse - 5f64.sqrt()).abs() < 1e-15);
        assert!((m.mape - 3.5).abs() < 1e-13);
        assert_eq!(m.p2p, 54.0);
        assert_eq!(m.max_abs, 3.0);
    }

    #[test]
    fn significant_digits_whatever_the_unit() {
        assert_eq!(significant(333.5874, 5), "333.59");
        assert_eq!(significant(0.000_253_124, 3), "0.000253");
        assert_eq!(significant(2.5e-4, 1), "0.0003");
        assert_eq!(significant(50_000.0, 8), "50000.000");
        assert_eq!(significant(1_089_426.6, 5), "1089427");
        assert_eq!(significant(-1.5, 2), "-1.5");
        assert_eq!(significant(0.0, 5), "0");
        assert_eq!(significant(f64::NAN, 5), "NaN");
        // Tesla-sized errors, and perfect fits, in scientific notation.
        assert_eq!(significant(6.3649e-6, 5), "6.3649e-6");
        assert_eq!(significant(1.00001e-5, 3), "0.0000100");
        assert_eq!(significant(-6.5465e-21, 3), "-6.55e-21");
        assert_eq!(significant(1.272_976_030_761_084e19, 5), "1.2730e19");
    }

    #[test]
    fn running_spread_matches_the_closed_form_where_naive_sums_lose_digits() {
        // 50 000 + (−1, 0, +1, −1, …) over a million values: 333 334 of −1, so the mean
        // is 50 000 − 1e-6 and the variance 666 667e-6 − 1e-12. Σv² is 2.5e15, where one
        // unit in the last place is 0.5: a million such roundings would leave Σv²/n −
        // mean² a few digits at best.
        let n = 1_000_000;
        let mut s = RunningSpread::default();
        for i in 0..n {
            s.push(50_000.0 + [-1.0, 0.0, 1.0][i % 3]);
        }
        assert_eq!(s.count(), n);
        assert!((s.mean() - (50_000.0 - 1e-6)).abs() < 1e-10, "{}", s.mean());
        let sd = (0.666_667f64 - 1e-12).sqrt();
        assert!((s.sd() - sd).abs() < 1e-12, "{} {sd}", s.sd());
        assert_eq!(RunningSpread::default().sd(), 0.0);
    }
}
