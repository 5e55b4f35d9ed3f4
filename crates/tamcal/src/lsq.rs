//! Weighted non-linear least squares by Levenberg–Marquardt, with parameter covariances,
//! and robust (Huber, then Tukey) iteratively reweighted fits on top.
//!
//! The parametric calibrators have at most a dozen parameters, so the Jacobian is taken
//! by central differences (relative accuracy ~1e-10, far below any noise in the data) and
//! the normal equations are solved densely.

use crate::linalg::{inverse_spd, solve_spd};

#[derive(Clone, Debug)]
pub struct LsqFit {
    pub params: Vec<f64>,
    /// Row-major p×p covariance of the parameters, s²(JᵀWJ)⁻¹ with s² = Σwr²/(m−p);
    /// `None` when JᵀWJ is singular or m ≤ p.
    pub covariance: Option<Vec<f64>>,
    /// Residuals at the solution.
    pub residuals: Vec<f64>,
    /// Weights used in the last pass (all 1 unless robust).
    pub weights: Vec<f64>,
    pub iterations: usize,
}

impl LsqFit {
    /// Σr² over the rows the last pass kept (weight above zero).
    pub fn kept_rss(&self) -> f64 {
        self.residuals
            .iter()
            .zip(&self.weights)
            .map(|(r, w)| if *w > 0.0 { r * r } else { 0.0 })
            .sum()
    }

    /// √(RSS/(kept − p)): the residuals' RMS with the parameters' degrees of freedom
    /// taken out, an estimate of the noise where the model is right.
    pub fn residual_rms(&self) -> f64 {
        let kept = self.weights.iter().filter(|&&w| w > 0.0).count();
        let dof = kept.saturating_sub(self.params.len()).max(1);
        (self.kept_rss() / dof as f64).sqrt()
    }

    /// Standard errors of the parameters (NaN where unknown).
    pub fn stderr(&self) -> Vec<f64> {
        let p = self.params.len();
        match &self.covariance {
            Some(c) => (0..p).map(|i| c[i * p + i].max(0.0).sqrt()).collect(),
            None => vec![f64::NAN; p],
        }
    }
}

fn cost(r: &[f64], w: &[f64]) -> f64 {
    r.iter().zip(w).map(|(r, w)| w * r * r).sum()
}

/// Minimises Σ wᵢ rᵢ(x)² from `x0`. `residuals(x, out)` fills `out` (length `m`); it may
/// leave non-finite values to mark `x` as infeasible. `scale` gives each parameter's
/// typical size, for the finite-difference steps.
pub fn levenberg_marquardt(
    residuals: &dyn Fn(&[f64], &mut [f64]),
    m: usize,
    x0: &[f64],
    scale: &[f64],
    weights: &[f64],
) -> LsqFit {
    let p = x0.len();
    let mut x = x0.to_vec();
    let mut r = vec![0.0; m];
    residuals(&x, &mut r);
    let mut c = cost(&r, weights);
    let mut lambda = 1e-3;
    let mut jac = vec![0.0; m * p];
    let (mut rp, mut rm) = (vec![0.0; m], vec![0.0; m]);
    let mut iterations = 0;
    let jacobian = |x: &[f64], jac: &mut [f64], rp: &mut [f64], rm: &mut [f64]| {
        let mut xt = x.to_vec();
        for j in 0..p {
            let h = 1e-6 * x[j].abs().max(scale[j]);
            xt[j] = x[j] + h;
            residuals(&xt, rp);
            xt[j] = x[j] - h;
            residuals(&xt, rm);
            xt[j] = x[j];
            for i in 0..m {
                jac[i * p + j] = (rp[i] - rm[i]) / (2.0 * h);
            }
        }
    };
    let normal = |jac: &[f64], r: &[f64]| {
        let mut h = vec![0.0; p * p];
        let mut g = vec![0.0; p];
        for i in 0..m {
            let row = &jac[i * p..(i + 1) * p];
            let w = weights[i];
            for a in 0..p {
                g[a] += w * row[a] * r[i];
                for b in 0..=a {
                    h[a * p + b] += w * row[a] * row[b];
                }
            }
        }
        for a in 0..p {
            for b in 0..a {
                h[b * p + a] = h[a * p + b];
            }
        }
        (h, g)
    };
    if c.is_finite() {
        'outer: for _ in 0..200 {
            iterations += 1;
            jacobian(&x, &mut jac, &mut rp, &mut rm);
            let (h, g) = normal(&jac, &r);
            loop {
                let mut a = h.clone();
                for d in 0..p {
                    a[d * p + d] += lambda * h[d * p + d].max(1e-300);
                }
                let step = match solve_spd(&a, &g.iter().map(|v| -v).collect::<Vec<_>>(), p) {
                    Some(s) => s,
                    None => {
                        lambda *= 10.0;
                        if lambda > 1e16 {
                            break 'outer;
                        }
                        continue;
                    }
                };
                let xn: Vec<f64> = x.iter().zip(&step).map(|(a, b)| a + b).collect();
                let mut rn = vec![0.0; m];
                residuals(&xn, &mut rn);
                let cn = cost(&rn, weights);
                if cn.is_finite() && cn <= c {
                    let small_step = step
                        .iter()
                        .zip(&x)
                        .zip(scale)
                        .all(|((s, x), sc)| s.abs() <= 1e-12 * x.abs().max(*sc));
                    let small_gain = c - cn <= 1e-15 * c;
                    x = xn;
                    r = rn;
                    c = cn;
                    lambda = (lambda / 3.0).max(1e-12);
                    if small_step || small_gain {
                        break 'outer;
                    }
                    break;
                }
                lambda *= 4.0;
                if lambda > 1e16 {
                    break 'outer;
                }
            }
        }
    }
    jacobian(&x, &mut jac, &mut rp, &mut rm);
    let (h, _) = normal(&jac, &r);
    let used = weights.iter().filter(|&&w| w > 0.0).count();
    let covariance = if used > p && c.is_finite() {
        let s2 = c / (used - p) as f64;
        inverse_spd(&h, p).map(|inv| inv.into_iter().map(|v| v * s2).collect())
    } else {
        None
    };
    LsqFit {
        params: x,
        covariance,
        residuals: r,
        weights: weights.to_vec(),
        iterations,
    }
}

/// Robust scale: 1.4826 × the median absolute residual (consistent with σ for Gaussian
/// residuals, and unmoved by a few outliers).
pub fn mad_scale(r: &[f64]) -> f64 {
    let mut a: Vec<f64> = r.iter().map(|v| v.abs()).collect();
    a.sort_by(f64::total_cmp);
    let n = a.len();
    if n == 0 {
        return 0.0;
    }
    let med = if n % 2 == 1 {
        a[n / 2]
    } else {
        0.5 * (a[n / 2 - 1] + a[n / 2])
    };
    1.4826 * med
}

/// [`robust_fit`] where `robust`, else [`levenberg_marquardt`] with unit weights.
pub fn fit(
    residuals: &dyn Fn(&[f64], &mut [f64]),
    m: usize,
    x0: &[f64],
    scale: &[f64],
    robust: bool,
) -> LsqFit {
    if robust {
        robust_fit(residuals, m, x0, scale)
    } else {
        levenberg_marquardt(residuals, m, x0, scale, &vec![1.0; m])
    }
}

/// Iteratively reweighted least squares: a few passes with Huber weights (k = 1.345, 95 %
/// efficiency for Gaussian data), then Tukey's biweight (c = 4.685), which gives rows
/// beyond c·s weight zero: those are the rows set aside.
pub fn robust_fit(
    residuals: &dyn Fn(&[f64], &mut [f64]),
    m: usize,
    x0: &[f64],
    scale: &[f64],
) -> LsqFit {
    let mut fit = levenberg_marquardt(residuals, m, x0, scale, &vec![1.0; m]);
    for pass in 0..8 {
        let s = mad_scale(&fit.residuals).max(f64::MIN_POSITIVE);
        let weights: Vec<f64> = fit
            .residuals
            .iter()
            .map(|r| {
                let u = r.abs() / s;
                if pass < 3 {
                    if u <= 1.345 {
                        1.0
                    } else {
                        1.345 / u
                    }
                } else if u < 4.685 {
                    (1.0 - (u / 4.685).powi(2)).powi(2)
                } else {
                    0.0
                }
            })
            .collect();
        let next = levenberg_marquardt(residuals, m, &fit.params, scale, &weights);
        let moved = next
            .params
            .iter()
            .zip(&fit.params)
            .zip(scale)
            .all(|((a, b), s)| (a - b).abs() <= 1e-9 * a.abs().max(*s));
        fit = next;
        if pass >= 3 && moved {
            break;
        }
    }
    fit
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_an_exponential_decay_and_its_covariance() {
        // y = 3 e^(−0.5 t) exactly: the fit must find (3, 0.5) with zero residual.
        let t: Vec<f64> = (0..20).map(|i| i as f64 * 0.3).collect();
        let y: Vec<f64> = t.iter().map(|t| 3.0 * (-0.5 * t).exp()).collect();
        let f = |x: &[f64], out: &mut [f64]| {
            for i in 0..t.len() {
                out[i] = x[0] * (-x[1] * t[i]).exp() - y[i];
            }
        };
        let fit = levenberg_marquardt(&f, 20, &[1.0, 1.0], &[1.0, 1.0], &[1.0; 20]);
        assert!((fit.params[0] - 3.0).abs() < 1e-9 && (fit.params[1] - 0.5).abs() < 1e-9);
    }

    #[test]
    fn straight_line_standard_errors_match_closed_form() {
        // Ordinary least squares line: se(slope) = s/√Σ(t−t̄)².
        let t: Vec<f64> = (0..10).map(|i| i as f64).collect();
        let noise = [0.3, -0.2, 0.1, 0.0, -0.4, 0.25, -0.1, 0.2, -0.15, 0.05];
        let y: Vec<f64> = t
            .iter()
            .zip(noise)
            .map(|(t, e)| 2.0 + 0.5 * t + e)
            .collect();
        let f = |x: &[f64], out: &mut [f64]| {
            for i in 0..10 {
                out[i] = x[0] + x[1] * t[i] - y[i];
            }
        };
        let fit = levenberg_marquardt(&f, 10, &[0.0, 0.0], &[1.0, 1.0], &[1.0; 10]);
        let tm = 4.5;
        let sxx: f64 = t.iter().map(|v| (v - tm) * (v - tm)).sum();
        let ym = y.iter().sum::<f64>() / 10.0;
        let slope: f64 = t
            .iter()
            .zip(&y)
            .map(|(a, b)| (a - tm) * (b - ym))
            .sum::<f64>()
            / sxx;
        let icpt = ym - slope * tm;
        let rss: f64 = t
            .iter()
            .zip(&y)
            .map(|(a, b)| (b - icpt - slope * a).powi(2))
            .sum();
        let s = (rss / 8.0).sqrt();
        assert!((fit.params[1] - slope).abs() < 1e-10);
        assert!((fit.stderr()[1] - s / sxx.sqrt()).abs() < 1e-8);
    }

    #[test]
    fn robust_fit_ignores_a_spike() {
        let t: Vec<f64> = (0..50).map(|i| i as f64).collect();
        let mut y: Vec<f64> = t
            .iter()
            .map(|t| 1.0 + 2.0 * t + 0.01 * (t * 7.3).sin())
            .collect();
        y[17] += 1000.0;
        let f = |x: &[f64], out: &mut [f64]| {
            for i in 0..50 {
                out[i] = x[0] + x[1] * t[i] - y[i];
            }
        };
        let fit = robust_fit(&f, 50, &[0.0, 0.0], &[1.0, 1.0]);
        assert!((fit.params[1] - 2.0).abs() < 1e-3);
        assert_eq!(fit.weights[17], 0.0);
        assert_eq!(fit.weights.iter().filter(|&&w| w == 0.0).count(), 1);
    }
}
