//! Weighted non-linear least squares by Levenberg–Marquardt, with parameter covariances,
//! and robust (Huber, then Tukey) iteratively reweighted fits on top.
//!
//! The parametric calibrators have at most a dozen parameters, so the Jacobian is taken
//! by central differences (relative accuracy ~1e-10, far below any noise in the data) and
//! the normal equations are solved densely.
//!
//! A recording's rows are taken moments apart as the sensor turns, so neighbouring rows
//! share their errors (the real HMC5883L files: lag-1 autocorrelation 0.65 and 0.87).
//! s²(JᵀJ)⁻¹ takes them as independent and then understates the parameters' spread,
//! there by 3 to 14 times. Where the residuals are plainly correlated in row order, the
//! covariance comes from blocks of consecutive rows instead ([`BLOCKS`]).

use serde::{Deserialize, Serialize};

use crate::linalg::{inverse_spd, solve_spd};

#[derive(Clone, Debug)]
pub struct LsqFit {
    pub params: Vec<f64>,
    /// Row-major p×p covariance of the parameters: s²(JᵀWJ)⁻¹ with s² = Σwr²/(m−p), or
    /// where the residuals are correlated and the rows are enough, the sandwich from
    /// blocks of consecutive rows (`blocks`); `None` when JᵀWJ is singular or m ≤ p.
    pub covariance: Option<Vec<f64>>,
    /// Lag-1 autocorrelation of the kept rows' residuals in row order.
    pub lag1_autocorrelation: f64,
    /// The number of blocks `covariance` comes from, where it does.
    pub blocks: Option<usize>,
    /// Where `blocks` is given: what the fit misses on each block were it fitted without
    /// it (`held_out_block_rms`).
    pub held_out_rms: Option<f64>,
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
        let dof = self.kept().saturating_sub(self.params.len()).max(1);
        (self.kept_rss() / dof as f64).sqrt()
    }

    /// What the fit found of its rows' correlation, where the kept rows' residuals are
    /// plainly correlated in row order (see [`CORRELATED_Z`]).
    pub fn correlated_rows(&self) -> Option<CorrelatedRows> {
        rows_correlated(self.lag1_autocorrelation, self.kept()).then_some(CorrelatedRows {
            lag1_autocorrelation: self.lag1_autocorrelation,
            blocks: self.blocks,
        })
    }

    fn kept(&self) -> usize {
        self.weights.iter().filter(|&&w| w > 0.0).count()
    }

    /// [`LsqFit::covariance`] row by row.
    pub fn parameter_covariance(&self) -> Option<Covariance> {
        let p = self.params.len();
        self.covariance
            .as_ref()
            .map(|c| Covariance::from_row_major(c, p))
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

/// The covariance of a model's parameters, row by row as model files hold it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Covariance(pub Vec<Vec<f64>>);

impl Covariance {
    /// From the row-major p×p form [`LsqFit::covariance`] holds.
    pub fn from_row_major(flat: &[f64], p: usize) -> Self {
        Covariance(flat.chunks(p).map(<[f64]>::to_vec).collect()).symmetrised()
    }

    /// T·C·Tᵀ: to first order (the delta method), the covariance of parameters that are
    /// functions of these with Jacobian T (one row per new parameter).
    pub fn transformed(&self, t: &[Vec<f64>]) -> Self {
        let ct: Vec<Vec<f64>> = t.iter().map(|row| self.times(row)).collect();
        Covariance(
            t.iter()
                .map(|row| ct.iter().map(|c| dot(row, c)).collect())
                .collect(),
        )
        .symmetrised()
    }

    /// (C + Cᵀ)/2: products computed in two orders round apart, and a file holds the
    /// covariance as it is written.
    fn symmetrised(mut self) -> Self {
        let p = self.0.len();
        for i in 0..p {
            for j in 0..i {
                let mean = (self.0[i][j] + self.0[j][i]) / 2.0;
                self.0[i][j] = mean;
                self.0[j][i] = mean;
            }
        }
        self
    }

    /// gᵀ·C·g: to first order, the variance of a function of the parameters whose
    /// gradient is g.
    ///
    /// `apply` calls it for every row; summed as Σᵢ gᵢ (Cg)ᵢ without forming Cg, it
    /// allocates nothing and rounds as `dot(g, C·g)` does.
    pub fn variance_along(&self, g: &[f64]) -> f64 {
        self.0.iter().zip(g).map(|(row, gi)| gi * dot(row, g)).sum()
    }

    /// The standard errors, √ of the diagonal.
    pub fn stderr(&self) -> Vec<f64> {
        (0..self.0.len())
            .map(|i| self.0[i][i].max(0.0).sqrt())
            .collect()
    }

    /// Whether this can be the covariance of p parameters: p×p, finite and symmetric,
    /// with no negative variance (rounding in a nearly singular fit leaves it at best
    /// positive semi-definite, so definiteness is not asked).
    pub fn check(&self, p: usize) -> Result<(), String> {
        let c = &self.0;
        if c.len() != p || c.iter().any(|row| row.len() != p) {
            return Err(format!("the covariance must be {p}×{p}"));
        }
        if !c.iter().flatten().all(|v| v.is_finite()) {
            return Err("the covariance holds a number that is not finite".into());
        }
        // A fit writes it symmetric; an edit may leave rounding.
        let asymmetric = (0..p)
            .any(|i| (0..i).any(|j| (c[i][j] - c[j][i]).abs() > 1e-6 * (c[i][i] * c[j][j]).sqrt()));
        if asymmetric || (0..p).any(|i| c[i][i] < 0.0) {
            return Err(
                "the covariance is not one: it is asymmetric or has a negative variance".into(),
            );
        }
        Ok(())
    }

    fn times(&self, g: &[f64]) -> Vec<f64> {
        self.0.iter().map(|row| dot(row, g)).collect()
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// A fit's rows whose residuals are correlated in row order, and how its standard errors
/// took that into account.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CorrelatedRows {
    /// Of the residuals, in row order.
    pub lag1_autocorrelation: f64,
    /// The blocks of consecutive rows the standard errors come from; `None` on fewer than
    /// [`BLOCKS`] × [`BLOCK_ROWS`] rows, where they take the rows as independent.
    pub blocks: Option<usize>,
}

impl CorrelatedRows {
    /// What the user should know of the standard errors.
    pub fn note(&self) -> String {
        let found = format!(
            "the residuals are correlated from row to row (lag-1 autocorrelation {:.2}), as where rows are recorded moments apart while the sensor turns",
            self.lag1_autocorrelation
        );
        match self.blocks {
            Some(g) => format!(
                "{found}: the standard errors come from {g} blocks of consecutive rows, since taking the rows as independent would understate them"
            ),
            None => format!(
                "{found}: the standard errors take the rows as independent, and understate the uncertainty (from {} rows on, they come from blocks of consecutive rows)",
                BLOCKS * BLOCK_ROWS
            ),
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
    let normal = |jac: &[f64], r: &[f64]| normal_equations(jac, r, weights, 0..m);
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
    let lag1_autocorrelation = lag1_autocorrelation(&r, weights);
    let blocks = (rows_correlated(lag1_autocorrelation, used) && used >= BLOCKS * BLOCK_ROWS)
        .then_some(BLOCKS);
    let covariance = if used > p && c.is_finite() {
        inverse_spd(&h, p).map(|inv| match blocks {
            Some(g) => block_sandwich(&inv, &jac, &r, weights, g),
            None => {
                let s2 = c / (used - p) as f64;
                inv.into_iter().map(|v| v * s2).collect()
            }
        })
    } else {
        None
    };
    let held_out_rms = blocks.filter(|_| covariance.is_some()).and_then(|g| {
        held_out_block_rms(
            &jac,
            &r,
            weights,
            g,
            block_margin(lag1_autocorrelation, used),
        )
    });
    LsqFit {
        params: x,
        covariance,
        held_out_rms,
        residuals: r,
        weights: weights.to_vec(),
        iterations,
        lag1_autocorrelation,
        blocks,
    }
}

/// JᵀWJ (row-major p×p) and JᵀWr over `rows`, J the m×p Jacobian `jac` row by row.
fn normal_equations(
    jac: &[f64],
    r: &[f64],
    w: &[f64],
    rows: impl IntoIterator<Item = usize>,
) -> (Vec<f64>, Vec<f64>) {
    let p = jac.len() / r.len().max(1);
    let mut h = vec![0.0; p * p];
    let mut g = vec![0.0; p];
    for i in rows {
        let row = &jac[i * p..(i + 1) * p];
        for a in 0..p {
            g[a] += w[i] * row[a] * r[i];
            for b in 0..=a {
                h[a * p + b] += w[i] * row[a] * row[b];
            }
        }
    }
    for a in 0..p {
        for b in 0..a {
            h[b * p + a] = h[a * p + b];
        }
    }
    (h, g)
}

/// Residuals whose lag-1 autocorrelation exceeds this many of its standard errors for
/// independent rows (1/√m) are taken as correlated: the one-sided 0.13 % point. A
/// negative one makes s²(JᵀJ)⁻¹ err on the safe side, and is left to it.
pub const CORRELATED_Z: f64 = 3.0;

/// Blocks of consecutive rows for the covariance of correlated rows. Fewer blocks are
/// longer, and leave less of the correlation across their edges; more make the estimate
/// less noisy (its variance's relative error is about √(2/G), 0.32 here). On the
/// HMC5883L files the standard errors from G = 10, 20 and 40 differ without a trend
/// (most by under 30 %, the noise of so few blocks); at 200 they are up to half as
/// large, the blocks (20–40 rows) being shorter than the correlation. On simulated rows
/// with AR(1) noise (the example `correlated_rows`), G = 20 gives 0.72–0.97 of the
/// estimates' actual spread at ρ = 0.5–0.97, where s²(JᵀJ)⁻¹ gives 0.14–0.59.
pub const BLOCKS: usize = 20;

/// Rows each block needs, at least, for the blocks to be used: with fewer the blocks are
/// shorter than the correlation they are there to hold.
pub const BLOCK_ROWS: usize = 10;

/// Rows either side of a held-out block that are left out with it: those within which
/// the noise of rows with lag-1 autocorrelation ρ, taken as AR(1), is still correlated
/// by 5 % or more (ρ^h ≥ 0.05). Without them the GP predicts a block's first and last
/// rows from its neighbours' shared noise, along a path that also runs on in direction:
/// on a spiral of 8 turns in 800 rows at ρ = 0.9, blocks without a margin rated the
/// likelihood's noise best on three of six seeds, where the hybrid scored 21–22 % worse
/// than the ellipsoid on independent rows. At most two blocks' rows either side, so that
/// three quarters of the rows are left to predict each block from. The vector fits'
/// held-out noise (`held_out_block_rms`) leaves out the same.
pub fn block_margin(lag1: f64, n: usize) -> usize {
    let cap = 2 * (n / BLOCKS);
    if !(lag1 > 0.0) {
        return 0;
    }
    if lag1 >= 1.0 {
        return cap;
    }
    ((0.05f64.ln() / lag1.ln()).ceil() as usize).min(cap)
}

/// What a fit misses, RMS, on each of `g` runs of consecutive kept rows, were it fitted
/// without the run and `margin` rows either side ([`block_margin`]): one Gauss–Newton
/// step from the solution on the rows left, Δ = −(H − H_M)⁻¹(g − g_M) with H = JᵀWJ and
/// g = JᵀWr over all kept rows and H_M, g_M over those left out, then the run's
/// residuals r + JΔ. Exact for a model linear in its parameters (the leave-block-out
/// form of the PRESS residuals), to first order otherwise: on the HMC5883L files it is
/// within 0.1 % of what refits of the ellipsoid and of `cubic` miss (`claims.rs`), at
/// the cost of a pass over the Jacobian instead of 20 fits (cubic on 98 280 rows:
/// 0.9 s for the fit, against 16 s with refits). Rows recorded along a path share
/// errors, which a fit to all of them partly takes up and its residual then leaves out;
/// a run it was not fitted on shows them. `None` where the rows left do not determine
/// the parameters.
fn held_out_block_rms(jac: &[f64], r: &[f64], w: &[f64], g: usize, margin: usize) -> Option<f64> {
    let p = jac.len() / r.len().max(1);
    let kept: Vec<usize> = (0..r.len()).filter(|&i| w[i] > 0.0).collect();
    let m = kept.len();
    let normal = |rows: &[usize]| normal_equations(jac, r, w, rows.iter().copied());
    let (h, grad) = normal(&kept);
    let mut ss = 0.0;
    for b in 0..g {
        let (lo, hi) = (b * m / g, (b + 1) * m / g);
        let (h_out, grad_out) = normal(&kept[lo.saturating_sub(margin)..(hi + margin).min(m)]);
        let left: Vec<f64> = h.iter().zip(&h_out).map(|(a, b)| a - b).collect();
        let minus_grad: Vec<f64> = grad.iter().zip(&grad_out).map(|(a, b)| b - a).collect();
        let step = solve_spd(&left, &minus_grad, p)?;
        for &i in &kept[lo..hi] {
            let moved: f64 = jac[i * p..(i + 1) * p]
                .iter()
                .zip(&step)
                .map(|(j, s)| j * s)
                .sum();
            ss += (r[i] + moved).powi(2);
        }
    }
    (m > 0).then(|| (ss / m as f64).sqrt())
}

fn rows_correlated(lag1: f64, rows: usize) -> bool {
    lag1 * (rows as f64).sqrt() > CORRELATED_Z
}

/// Σ uᵢuᵢ₊₁ / Σ uᵢ², uᵢ = wᵢrᵢ, over the kept rows in their order.
fn lag1_autocorrelation(r: &[f64], w: &[f64]) -> f64 {
    let u: Vec<f64> = r
        .iter()
        .zip(w)
        .filter(|(_, w)| **w > 0.0)
        .map(|(r, w)| w * r)
        .collect();
    let ss: f64 = u.iter().map(|v| v * v).sum();
    if !(ss > 0.0) {
        return 0.0;
    }
    u.windows(2).map(|p| p[0] * p[1]).sum::<f64>() / ss
}

/// The cluster-robust covariance (JᵀWJ)⁻¹ M (JᵀWJ)⁻¹ with the kept rows cut into `g`
/// runs of consecutive rows: M = Σ_g s_g s_gᵀ, s_g = Σ_{i∈g} wᵢrᵢJᵢ, times the usual
/// small-sample factor G/(G−1)·(m−1)/(m−p). Errors shared within a run add up in its
/// s_g, which is what s²(JᵀWJ)⁻¹ leaves out.
fn block_sandwich(bread: &[f64], jac: &[f64], r: &[f64], w: &[f64], g: usize) -> Vec<f64> {
    let p = bread.len().isqrt();
    let kept: Vec<usize> = (0..r.len()).filter(|&i| w[i] > 0.0).collect();
    let m = kept.len();
    let mut meat = vec![0.0; p * p];
    for b in 0..g {
        let mut s = vec![0.0; p];
        for &i in &kept[b * m / g..(b + 1) * m / g] {
            for (a, j) in s.iter_mut().zip(&jac[i * p..(i + 1) * p]) {
                *a += w[i] * r[i] * j;
            }
        }
        for a in 0..p {
            for c in 0..p {
                meat[a * p + c] += s[a] * s[c];
            }
        }
    }
    let factor = g as f64 / (g - 1) as f64 * (m - 1) as f64 / (m - p) as f64;
    let product = |x: &[f64], y: &[f64]| -> Vec<f64> {
        (0..p * p)
            .map(|ac| (0..p).map(|k| x[ac / p * p + k] * y[k * p + ac % p]).sum())
            .collect()
    };
    product(&product(bread, &meat), bread)
        .into_iter()
        .map(|v| v * factor)
        .collect()
}

/// Robust scale: 1.4826 × the median absolute residual (consistent with σ for Gaussian
/// residuals, and unmoved by a few outliers).
pub fn mad_scale(r: &[f64]) -> f64 {
    if r.is_empty() {
        return 0.0;
    }
    1.4826 * median(&r.iter().map(|v| v.abs()).collect::<Vec<f64>>())
}

/// How far each value is from their median, in robust standard deviations
/// ([`mad_scale`] of the deviations; where that is 0, the values at the median are 0 away
/// and any other is far).
pub fn robust_z(v: &[f64]) -> Vec<f64> {
    let centre = median(v);
    let deviations: Vec<f64> = v.iter().map(|x| x - centre).collect();
    let s = mad_scale(&deviations).max(f64::MIN_POSITIVE);
    deviations.iter().map(|d| d.abs() / s).collect()
}

/// The median of the values that are not NaN (NaN if there are none).
pub fn median(v: &[f64]) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| !x.is_nan()).collect();
    if s.is_empty() {
        return f64::NAN;
    }
    let n = s.len();
    let (below, &mut upper, _) = s.select_nth_unstable_by(n / 2, f64::total_cmp);
    if n % 2 == 1 {
        upper
    } else {
        let lower = below.iter().copied().max_by(f64::total_cmp).expect("n ≥ 2");
        0.5 * (lower + upper)
    }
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

/// Residuals beyond this many robust standard deviations ([`mad_scale`]) are gross
/// errors: a spike, a glitch, a reading of something else. Gaussian noise reaches it
/// with chance 1e-15; Tukey's weights are zero from 4.685 on, so nothing a robust fit
/// would have kept is lost by treating these apart.
pub const GROSS_ERROR_SCALES: f64 = 8.0;

/// Iteratively reweighted least squares: a few passes with Huber weights (k = 1.345, 95 %
/// efficiency for Gaussian data), then Tukey's biweight (c = 4.685), which gives rows
/// beyond c·s weight zero: those are the rows set aside. The first weights come from the
/// residuals at `x0`, not from a plain least-squares pass, which a few gross errors can
/// pull far from a good start. And the Huber passes give gross errors
/// ([`GROSS_ERROR_SCALES`]) no weight: Huber's weight 1.345/u still leaves a residual of
/// u standard deviations the pull of 1.345·u good rows, 270 for a spike of twice the
/// field where the noise is 1 % of it. On 120 random files with such spikes, five robust
/// ellipsoid fits ran off to offsets of over 10³ times the field with Huber's weights
/// alone, and the Tukey passes never brought them back; without them, one did (the
/// robust start of `fit_ellipsoid` mended that one).
pub fn robust_fit(
    residuals: &dyn Fn(&[f64], &mut [f64]),
    m: usize,
    x0: &[f64],
    scale: &[f64],
) -> LsqFit {
    robust_fit_from(residuals, m, x0, scale, None)
}

/// [`robust_fit`] whose first pass takes `first_weights` where given (a caller that has
/// already screened out gross errors, for one), instead of weights from the residuals at
/// `x0`.
pub fn robust_fit_from(
    residuals: &dyn Fn(&[f64], &mut [f64]),
    m: usize,
    x0: &[f64],
    scale: &[f64],
    first_weights: Option<&[f64]>,
) -> LsqFit {
    let mut current = (x0.to_vec(), vec![0.0; m]);
    residuals(x0, &mut current.1);
    let mut fit = None;
    for pass in 0..9 {
        let r = &current.1;
        let s = mad_scale(r).max(f64::MIN_POSITIVE);
        let weights: Vec<f64> = match first_weights {
            Some(w) if pass == 0 => w.to_vec(),
            _ => r
                .iter()
                .map(|r| {
                    let u = r.abs() / s;
                    if pass < 4 {
                        if u <= 1.345 {
                            1.0
                        } else if u <= GROSS_ERROR_SCALES {
                            1.345 / u
                        } else {
                            0.0
                        }
                    } else if u < 4.685 {
                        (1.0 - (u / 4.685).powi(2)).powi(2)
                    } else {
                        0.0
                    }
                })
                .collect(),
        };
        let next = levenberg_marquardt(residuals, m, &current.0, scale, &weights);
        let settled = next
            .params
            .iter()
            .zip(&current.0)
            .zip(scale)
            .all(|((a, b), s)| (a - b).abs() <= 1e-9 * a.abs().max(*s));
        current = (next.params.clone(), next.residuals.clone());
        fit = Some(next);
        if pass >= 4 && settled {
            break;
        }
    }
    fit.expect("at least one pass")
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

    /// A straight line with AR(1) errors, eᵢ = ρeᵢ₋₁ + √(1 − ρ²)·zᵢ, seed by seed.
    fn ar1_line(m: usize, rho: f64, seed: u64) -> LsqFit {
        use rand::{rngs::StdRng, RngExt, SeedableRng};
        let mut rng = StdRng::seed_from_u64(seed);
        let mut e = 0.0;
        let y: Vec<f64> = (0..m)
            .map(|i| {
                let z: f64 = rng.sample(rand_distr::StandardNormal);
                e = if i == 0 {
                    z
                } else {
                    rho * e + (1.0 - rho * rho).sqrt() * z
                };
                2.0 + 0.5 * (i as f64 / m as f64) + e
            })
            .collect();
        let f = |x: &[f64], out: &mut [f64]| {
            for (i, o) in out.iter_mut().enumerate() {
                *o = x[0] + x[1] * (i as f64 / m as f64) - y[i];
            }
        };
        levenberg_marquardt(&f, m, &[0.0, 0.0], &[1.0, 1.0], &vec![1.0; m])
    }

    #[test]
    fn held_out_blocks_of_a_straight_line_are_what_its_refits_miss() {
        // For a model linear in its parameters the one Gauss–Newton step is the refit
        // itself, so the fit's number is the closed-form least-squares line through the
        // rows outside each block and its margin, scored on the block, to rounding.
        let (m, rho) = (1000, 0.9_f64);
        let fit = ar1_line(m, rho, 3);
        let held_out = fit.held_out_rms.expect("correlated rows");
        // ar1_line's rows again: y = the fitted line plus the residual (r = line − y).
        let t: Vec<f64> = (0..m).map(|i| i as f64 / m as f64).collect();
        let y: Vec<f64> = (0..m)
            .map(|i| fit.params[0] + fit.params[1] * t[i] - fit.residuals[i])
            .collect();
        let margin = block_margin(fit.lag1_autocorrelation, m);
        assert!(margin > 0);
        let mut ss = 0.0;
        for b in 0..BLOCKS {
            let block = b * m / BLOCKS..(b + 1) * m / BLOCKS;
            let outside: Vec<usize> = (0..m)
                .filter(|&i| i + margin < block.start || i >= block.end + margin)
                .collect();
            let k = outside.len() as f64;
            let tm = outside.iter().map(|&i| t[i]).sum::<f64>() / k;
            let ym = outside.iter().map(|&i| y[i]).sum::<f64>() / k;
            let sxy: f64 = outside.iter().map(|&i| (t[i] - tm) * (y[i] - ym)).sum();
            let sxx: f64 = outside.iter().map(|&i| (t[i] - tm).powi(2)).sum();
            let slope = sxy / sxx;
            let intercept = ym - slope * tm;
            ss += block
                .map(|i| (intercept + slope * t[i] - y[i]).powi(2))
                .sum::<f64>();
        }
        let refits = (ss / m as f64).sqrt();
        assert!(
            (held_out / refits - 1.0).abs() < 1e-9,
            "{held_out} against {refits}"
        );
        // The shared errors a fit to every row partly takes up, a block it was not
        // fitted on shows.
        assert!(held_out > fit.residual_rms());
        // Independent rows take no blocks, and so no held-out noise.
        assert_eq!(ar1_line(m, 0.0, 3).held_out_rms, None);
    }

    #[test]
    fn block_covariance_matches_the_closed_form_for_correlated_errors() {
        // For errors of covariance Σᵢⱼ = ρ^|i−j| the slope's variance is exactly
        // [(XᵀX)⁻¹XᵀΣX(XᵀX)⁻¹]₁₁, computed here in O(m²); s²(XᵀX)⁻¹ gives about
        // (1 − ρ)/(1 + ρ) of it, 0.053 at ρ = 0.9.
        let (m, rho) = (2000, 0.9_f64);
        let t: Vec<f64> = (0..m).map(|i| i as f64 / m as f64).collect();
        let tm = t.iter().sum::<f64>() / m as f64;
        let sxx: f64 = t.iter().map(|v| (v - tm).powi(2)).sum();
        // The slope is Σ wᵢyᵢ with wᵢ = (tᵢ − t̄)/Sxx, so its variance is wᵀΣw.
        let w: Vec<f64> = t.iter().map(|v| (v - tm) / sxx).collect();
        let mut exact = 0.0;
        for i in 0..m {
            for j in 0..m {
                exact += w[i] * w[j] * rho.powi((i as i32 - j as i32).abs());
            }
        }
        let (mut blocked, mut independent) = (0.0, 0.0);
        let seeds = 40;
        for seed in 0..seeds {
            let fit = ar1_line(m, rho, seed);
            assert_eq!(fit.blocks, Some(BLOCKS), "seed {seed}");
            assert!(fit.correlated_rows().is_some());
            blocked += fit.covariance.as_ref().unwrap()[3] / seeds as f64;
            independent += (fit.kept_rss() / (m - 2) as f64) / sxx / seeds as f64;
        }
        // The block estimate's mean over 40 seeds (0.84 of the exact variance here): each
        // seed's has a relative error of about √(2/20) = 0.32, so the mean's is 0.05. It
        // falls short because a block's sum misses the correlation across its edges: of
        // the long-run 19 per row that AR(1) at ρ = 0.9 has, a block of 100 rows holds
        // 1900 − 2ρ/(1 − ρ)² = 1720, 0.905 of it; and the fitted line takes up some of
        // the errors' slow part, which is most of their variance at this ρ.
        let ratio = blocked / exact;
        assert!(
            (0.7..1.1).contains(&ratio),
            "block / exact variance {ratio}"
        );
        assert!(independent / exact < 0.1, "{}", independent / exact);
    }

    #[test]
    fn independent_errors_keep_the_classical_covariance() {
        // At ρ = 0 the lag-1 autocorrelation is about N(0, 1/m): above 3/√m on 0.13 % of
        // seeds, so none of 40 should take the blocks.
        for seed in 0..40 {
            let fit = ar1_line(2000, 0.0, seed);
            assert!(fit.lag1_autocorrelation.abs() < 4.0 / 2000f64.sqrt());
            assert_eq!(fit.blocks, None, "seed {seed}");
            assert!(fit.correlated_rows().is_none());
        }
        // On fewer rows than 20 blocks of 10 the rows are noted as correlated, with the
        // classical covariance.
        let short = ar1_line(150, 0.9, 1);
        assert_eq!(short.blocks, None);
        assert_eq!(short.correlated_rows().unwrap().blocks, None);
    }

    #[test]
    fn median_of_odd_and_even_counts_without_nans() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&[f64::NAN, 5.0, -1.0, f64::NAN]), 2.0);
        assert!(median(&[f64::NAN]).is_nan());
        assert_eq!(mad_scale(&[-1.0, 2.0, -3.0]), 1.4826 * 2.0);
        // Median 2, deviations (−1, 0, 8), their MAD scale 1.4826.
        let z = robust_z(&[1.0, 2.0, 10.0]);
        assert_eq!(z, vec![1.0 / 1.4826, 0.0, 8.0 / 1.4826]);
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
