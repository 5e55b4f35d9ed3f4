//! Fitting, the log marginal likelihood, and prediction.

use std::ops::Range;

use dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::prelude::Solve;
use faer::{Mat, MatMut, MatRef, Par};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::dense;
use crate::optimize::{minimize, LbfgsbSettings, Termination};
use crate::pairs::{cross_into, packed_offset, PairBlock};
use crate::{GpError, InputScaler, InputScaling, Inputs, Kernel};

/// The observation-noise variance σn², in the units of the targets squared.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseVariance {
    /// Held at this value.
    Fixed(f64),
    /// A hyperparameter. Bounds default to 1e-10 … 10 times the target variance; the
    /// start defaults to 1 % of the target variance.
    Fit {
        initial: Option<f64>,
        bounds: Option<(f64, f64)>,
    },
}

/// What [`GaussianProcess::fit`] does.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GpSettings {
    /// The kernel, with its starting hyperparameters and bounds.
    pub kernel: Kernel,
    pub noise: NoiseVariance,
    pub input_scaling: InputScaling,
    /// Fit to (y − mean)/std rather than y.
    pub normalize_targets: bool,
    /// Maximise the likelihood; if false, the kernel's hyperparameters are used as given.
    pub optimize: bool,
    /// Starts beside the first one, drawn log-uniformly within the bounds.
    pub restarts: usize,
    pub seed: u64,
    /// Start length scales at the median distance between training inputs and amplitudes
    /// at the target variance; the kernel's own values are then tried as a second start
    /// (as scikit-learn starts), since on some data they lead to a higher optimum.
    pub data_driven_start: bool,
    pub optimizer: LbfgsbSettings,
}

impl Default for GpSettings {
    fn default() -> Self {
        Self {
            kernel: Kernel::from_spec("rbf").expect("valid spec"),
            noise: NoiseVariance::Fit {
                initial: None,
                bounds: None,
            },
            input_scaling: InputScaling::MinMax,
            normalize_targets: true,
            optimize: true,
            restarts: 0,
            seed: 0,
            data_driven_start: true,
            optimizer: LbfgsbSettings::default(),
        }
    }
}

/// How the hyperparameter search went.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OptimizationReport {
    pub starts: usize,
    /// Starts whose likelihood could not be evaluated at all (skipped).
    pub failed_starts: usize,
    /// Index of the start that won (0 = the data-driven start, 1 = the kernel's own
    /// values when they differ, then the random restarts).
    pub best_start: usize,
    /// The log marginal likelihood each start ended at (`None` for failed ones).
    pub start_lml: Vec<Option<f64>>,
    pub iterations: usize,
    pub evaluations: usize,
    pub termination: Option<Termination>,
    /// Hyperparameters (by name) that ended on a bound, with "lower" or "upper".
    pub at_bounds: Vec<(String, String)>,
}

/// Mean and (if asked) variance of the latent function at query points, in target units.
/// A new observation there varies by the noise too: add the model's noise variance in
/// target units for it.
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    pub mean: Vec<f64>,
    pub variance: Option<Vec<f64>>,
}

/// A fit's residual at its own training points, and the degrees of freedom it leaves
/// ([`GaussianProcess::smoother_residual`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SmootherResidual {
    /// Σ (yᵢ − ŷᵢ)², in target units squared.
    pub sum_of_squares: f64,
    /// n − tr S: n for a fit that explains nothing, 0 for one that interpolates.
    pub degrees_of_freedom: f64,
}

/// A fitted exact Gaussian process.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(try_from = "StoredModel", into = "StoredModel")]
pub struct GaussianProcess {
    kernel: Kernel,
    /// σn² on the normalised target scale.
    noise_variance: f64,
    noise_fitted: bool,
    noise_bounds: (f64, f64),
    jitter: f64,
    scaler: InputScaler,
    target_mean: f64,
    target_scale: f64,
    /// Scaled training inputs.
    train_x: Inputs,
    /// Normalised training targets.
    train_y: Vec<f64>,
    lml: f64,
    report: Option<OptimizationReport>,
    factor: Factor,
}

#[derive(Serialize, Deserialize)]
struct StoredModel {
    kernel: Kernel,
    noise_variance: f64,
    noise_fitted: bool,
    noise_bounds: (f64, f64),
    jitter: f64,
    scaler: InputScaler,
    target_mean: f64,
    target_scale: f64,
    train_x: Inputs,
    train_y: Vec<f64>,
    log_marginal_likelihood: f64,
    optimization: Option<OptimizationReport>,
}

impl TryFrom<StoredModel> for GaussianProcess {
    type Error = String;
    fn try_from(s: StoredModel) -> Result<Self, String> {
        let dim = s.train_x.dim();
        if dim == 0 || !s.train_x.values().len().is_multiple_of(dim) {
            return Err("training inputs have no dimension".into());
        }
        if s.train_x
            .values()
            .iter()
            .chain(&s.train_y)
            .any(|v| !v.is_finite())
        {
            return Err("training data must be finite".into());
        }
        if s.train_x.len() != s.train_y.len() || s.train_x.is_empty() {
            return Err("training inputs and targets do not match".into());
        }
        if s.scaler.offset.len() != s.train_x.dim() || s.scaler.scale.len() != s.train_x.dim() {
            return Err("input scaler does not match the inputs".into());
        }
        if !(s.noise_variance >= 0.0 && s.jitter >= 0.0 && s.target_scale > 0.0) {
            return Err("noise, jitter and target scale must be positive".into());
        }
        let kernel = s.kernel.for_input_dim(s.train_x.dim());
        let factor = Factor::exact(&kernel, &s.train_x, &s.train_y, s.noise_variance + s.jitter)
            .ok_or("the stored model's kernel matrix is not positive definite")?;
        Ok(GaussianProcess {
            kernel,
            noise_variance: s.noise_variance,
            noise_fitted: s.noise_fitted,
            noise_bounds: s.noise_bounds,
            jitter: s.jitter,
            scaler: s.scaler,
            target_mean: s.target_mean,
            target_scale: s.target_scale,
            train_x: s.train_x,
            train_y: s.train_y,
            lml: s.log_marginal_likelihood,
            report: s.optimization,
            factor,
        })
    }
}

impl From<GaussianProcess> for StoredModel {
    fn from(g: GaussianProcess) -> Self {
        StoredModel {
            kernel: g.kernel,
            noise_variance: g.noise_variance,
            noise_fitted: g.noise_fitted,
            noise_bounds: g.noise_bounds,
            jitter: g.jitter,
            scaler: g.scaler,
            target_mean: g.target_mean,
            target_scale: g.target_scale,
            train_x: g.train_x,
            train_y: g.train_y,
            log_marginal_likelihood: g.lml,
            optimization: g.report,
        }
    }
}

/// Cholesky factor of K + (σn² + jitter) I and α = (K + σn² I)⁻¹ y.
#[derive(Clone, Debug)]
struct Factor {
    n: usize,
    /// Lower triangle, column-major n × n; the part above the diagonal is never read
    /// (it holds what was there before, or values the factorisation left).
    l: Vec<f64>,
    alpha: Vec<f64>,
    /// Σ log Lᵢᵢ = ½ log det.
    half_log_det: f64,
}

fn cholesky_par(n: usize) -> Par {
    // Measured on 2 cores: faer's sequential Cholesky beats its parallel one below ~3000.
    if n >= 3000 {
        Par::rayon(0)
    } else {
        Par::Seq
    }
}

thread_local! {
    /// n × n buffers kept between likelihood evaluations on this thread: allocating
    /// fresh ones costs a page fault per 4 kB, measured at ~4 ms per evaluation at n = 1000.
    static BUFFERS: std::cell::RefCell<Vec<Vec<f64>>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Set when a thread of the pool has kept a buffer since the pools were last emptied:
/// [`release_buffers`] then has their pools to empty too. A fit that ran on the calling
/// thread alone (n = 96, one start) leaves it unset, and waking the workers to empty
/// nothing set them spinning on the other core after every such fit.
static WORKERS_HOLD_BUFFERS: std::sync::atomic::AtomicBool =
    std::sync::atomic::AtomicBool::new(false);

/// A zeroed buffer of `len` numbers, reused from this thread's pool when possible.
pub(crate) fn take_buffer(len: usize) -> Vec<f64> {
    match BUFFERS.with(|b| b.borrow_mut().pop()) {
        Some(mut v) => {
            v.clear();
            v.resize(len, 0.0);
            v
        }
        None => vec![0.0; len],
    }
}

/// A buffer of `len` numbers whose contents are unspecified (stale values from its last
/// use): for callers that overwrite every element, which saves zeroing hundreds of MB.
pub(crate) fn take_scratch(len: usize) -> Vec<f64> {
    match BUFFERS.with(|b| b.borrow_mut().pop()) {
        Some(mut v) => {
            v.resize(len, 0.0);
            v
        }
        None => vec![0.0; len],
    }
}

/// Empties the pools of this thread and of the thread pool's workers. Called when a fit
/// ends: the pools serve the evaluations of one fit, and a sparse fit of 100 000 points
/// would otherwise leave up to four 200 MB buffers per thread held for nothing.
pub(crate) fn release_buffers() {
    BUFFERS.with(|b| b.borrow_mut().clear());
    if WORKERS_HOLD_BUFFERS.swap(false, std::sync::atomic::Ordering::Relaxed) {
        rayon::broadcast(|_| BUFFERS.with(|b| b.borrow_mut().clear()));
    }
}

/// Returns a buffer to this thread's pool (at most four are kept: K, ∂K, L, K⁻¹).
pub(crate) fn give_back(v: Vec<f64>) {
    BUFFERS.with(|b| {
        let mut b = b.borrow_mut();
        if b.len() < 4 {
            b.push(v);
            if rayon::current_thread_index().is_some() {
                WORKERS_HOLD_BUFFERS.store(true, std::sync::atomic::Ordering::Relaxed);
            }
        }
    });
}

/// Column ranges of the lower triangle that are evaluated together: one block below
/// [`PARALLEL_FROM`], else blocks of about [`BLOCK_PAIRS`] pairs for the thread pool.
fn column_blocks(n: usize) -> Vec<Range<usize>> {
    if n < PARALLEL_FROM {
        return std::iter::once(0..n).collect();
    }
    let mut out = Vec::new();
    let (mut start, mut pairs) = (0, 0);
    for j in 0..n {
        pairs += n - j;
        if pairs >= BLOCK_PAIRS {
            out.push(start..j + 1);
            start = j + 1;
            pairs = 0;
        }
    }
    if start < n {
        out.push(start..n);
    }
    out
}

/// Pairs per block: 16 k pairs keep a block's arrays (128 kB each) in L2.
const BLOCK_PAIRS: usize = 1 << 14;

/// Splits `buf` into the consecutive pieces of `sizes`.
fn split_sizes(mut buf: &mut [f64], sizes: impl Iterator<Item = usize>) -> Vec<&mut [f64]> {
    let mut out = Vec::new();
    for s in sizes {
        let (head, tail) = std::mem::take(&mut buf).split_at_mut(s);
        out.push(head);
        buf = tail;
    }
    out
}

/// Writes the values of a lower-triangle block (packed, column by column) into the
/// columns `cols` of a column-major n × n matrix, whose first column is `dense[0..n]`.
fn scatter_columns(packed: &[f64], cols: Range<usize>, n: usize, diag: f64, dense: &mut [f64]) {
    let mut t = 0;
    for (c, j) in cols.enumerate() {
        let col = &mut dense[c * n + j..(c + 1) * n];
        col.copy_from_slice(&packed[t..t + n - j]);
        col[0] += diag;
        t += n - j;
    }
}

/// Lower triangle of K(X, X) + diag, column-major (upper part zero).
fn kernel_lower(kernel: &Kernel, x: &Inputs, diag: f64) -> Vec<f64> {
    let n = x.len();
    let mut buf = take_buffer(n * n);
    let blocks = column_blocks(n);
    let pieces = split_sizes(&mut buf, blocks.iter().map(|c| c.len() * n));
    let fill = |(cols, dense): (&Range<usize>, &mut [f64])| {
        let pairs = PairBlock::lower(kernel, x, cols.clone());
        let mut k = vec![0.0; pairs.len()];
        kernel.eval_block(&pairs, &mut k, None);
        scatter_columns(&k, cols.clone(), n, diag, dense);
    };
    if blocks.len() > 1 {
        blocks.par_iter().zip(pieces).for_each(fill);
    } else {
        blocks.iter().zip(pieces).for_each(fill);
    }
    buf
}

/// Below this many points the pairwise loops run on the calling thread: handing a
/// sub-millisecond loop to the thread pool costs more than it saves (measured: a fit at
/// n = 100 took 32 ms with threads, most of it waiting on them).
const PARALLEL_FROM: usize = 300;

/// The lower triangle of K(X, X) (column-major; its upper part is stale) and every
/// ∂K/∂θ, in one pass (one exp per pair). The gradients are packed: block b of
/// `blocks` holds its pairs' p arrays, parameter by parameter, from p·(its first pair).
fn kernel_lower_with_gradient(
    kernel: &Kernel,
    x: &Inputs,
    blocks: &[Range<usize>],
    pairs: Option<&[PairBlock]>,
) -> (Vec<f64>, Vec<f64>) {
    let n = x.len();
    let p = kernel.n_params();
    // Only lower triangles are written and read (faer's factorisation, triangular solves
    // and inverse touch only the lower part), so stale upper halves need no zeroing.
    let mut k = take_scratch(n * n);
    let mut g = take_scratch(p * n * (n + 1) / 2);
    let kp = split_sizes(&mut k, blocks.iter().map(|c| c.len() * n));
    let gp = split_sizes(&mut g, blocks.iter().map(|c| p * pairs_in(n, c)));
    let fill = |(b, (dense, grad)): (usize, (&mut [f64], &mut [f64]))| {
        let cols = &blocks[b];
        with_pairs(kernel, x, cols, pairs.map(|v| &v[b]), |pb| {
            let mut kv = vec![0.0; pb.len()];
            kernel.eval_block(pb, &mut kv, Some(grad));
            scatter_columns(&kv, cols.clone(), n, 0.0, dense);
        });
    };
    if blocks.len() > 1 {
        kp.into_par_iter().zip(gp).enumerate().for_each(fill);
    } else {
        kp.into_iter().zip(gp).enumerate().for_each(fill);
    }
    (k, g)
}

/// Runs `f` on the pairs of `cols`: the cached block if there is one, else one built now.
fn with_pairs<R>(
    kernel: &Kernel,
    x: &Inputs,
    cols: &Range<usize>,
    cached: Option<&PairBlock>,
    f: impl FnOnce(&PairBlock) -> R,
) -> R {
    match cached {
        Some(pb) => f(pb),
        None => f(&PairBlock::lower(kernel, x, cols.clone())),
    }
}

/// Pairs (i ≥ j) in columns `cols` of an n × n lower triangle.
fn pairs_in(n: usize, cols: &Range<usize>) -> usize {
    packed_offset(n, cols.end) - packed_offset(n, cols.start)
}

/// Above this many numbers (p·n(n+1)/2) the gradients are recomputed block by block
/// instead of stored, and likewise the pair table: 2²⁵ doubles are 256 MB.
const STORED_GRADIENT_LIMIT: usize = 1 << 25;

impl Factor {
    /// Factorises with exactly `diag` added, or `None` if not positive definite.
    fn exact(kernel: &Kernel, x: &Inputs, y: &[f64], diag: f64) -> Option<Factor> {
        Factor::from_lower(kernel_lower(kernel, x, diag), x.len(), y)
    }

    /// Factorises the matrix whose lower triangle `l` holds (column-major, n × n).
    fn from_lower(mut l: Vec<f64>, n: usize, y: &[f64]) -> Option<Factor> {
        let ok = if n <= dense::SMALL_MAX {
            dense::cholesky_lower(&mut l, n)
        } else {
            let par = cholesky_par(n);
            let mut mem = MemBuffer::new(llt::factor::cholesky_in_place_scratch::<f64>(
                n,
                par,
                Default::default(),
            ));
            let stack = MemStack::new(&mut mem);
            llt::factor::cholesky_in_place(
                MatMut::from_column_major_slice_mut(&mut l, n, n),
                Default::default(),
                par,
                stack,
                Default::default(),
            )
            .is_ok()
        };
        if !ok {
            give_back(l);
            return None;
        }
        let lref = MatRef::from_column_major_slice(&l, n, n);
        let mut half_log_det = 0.0;
        for i in 0..n {
            let d = lref[(i, i)];
            if !(d > 0.0) || !d.is_finite() {
                return None;
            }
            half_log_det += d.ln();
        }
        let mut alpha = y.to_vec();
        if n <= dense::SMALL_MAX {
            dense::solve_with_cholesky(&l, n, &mut alpha);
        } else {
            let rhs = MatMut::from_column_major_slice_mut(&mut alpha, n, 1);
            solve_lower_triangular_in_place(lref, rhs, Par::Seq);
            let rhs = MatMut::from_column_major_slice_mut(&mut alpha, n, 1);
            solve_upper_triangular_in_place(lref.transpose(), rhs, Par::Seq);
        }
        if alpha.iter().any(|v| !v.is_finite()) {
            return None;
        }
        Some(Factor {
            n,
            l,
            alpha,
            half_log_det,
        })
    }

    /// Factorises, adding jitter in growing steps (relative to the mean diagonal) when
    /// the matrix is not numerically positive definite. Returns the factor and jitter.
    fn with_jitter(
        kernel: &Kernel,
        x: &Inputs,
        y: &[f64],
        noise: f64,
    ) -> Result<(Factor, f64), GpError> {
        Factor::with_jitter_from(kernel, x, y, noise, &|d| kernel_lower(kernel, x, d))
    }

    /// As [`Factor::with_jitter`], with `lower(diag)` building the matrix to factorise.
    fn with_jitter_from(
        kernel: &Kernel,
        x: &Inputs,
        y: &[f64],
        noise: f64,
        lower: &dyn Fn(f64) -> Vec<f64>,
    ) -> Result<(Factor, f64), GpError> {
        let n = x.len();
        if let Some(f) = Factor::from_lower(lower(noise), n, y) {
            return Ok((f, 0.0));
        }
        let mean_diag = (0..n)
            .map(|i| kernel.eval(x.row(i), x.row(i), true))
            .sum::<f64>()
            / n as f64
            + noise;
        let mut jitter = 0.0;
        for k in -10..=-2 {
            jitter = mean_diag.abs().max(1e-300) * 10f64.powi(k);
            if let Some(f) = Factor::from_lower(lower(noise + jitter), n, y) {
                return Ok((f, jitter));
            }
        }
        Err(GpError::NotPositiveDefinite { jitter })
    }

    fn lml(&self, y: &[f64]) -> f64 {
        let fit: f64 = y.iter().zip(&self.alpha).map(|(a, b)| a * b).sum();
        -0.5 * fit - self.half_log_det - 0.5 * self.n as f64 * (2.0 * std::f64::consts::PI).ln()
    }

    fn lref(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.l, self.n, self.n)
    }

    /// Lower triangle of K⁻¹, column-major, from the factor.
    fn inverse_lower(&self) -> Vec<f64> {
        let n = self.n;
        // Both write the lower triangle, the only part read: no zeroing needed.
        let mut out = take_scratch(n * n);
        if n <= dense::SMALL_MAX {
            dense::inverse_from_cholesky(&self.l, n, &mut out);
            return out;
        }
        // Measured on 2 cores at n = 1000: the inverse gains from threads (16 → 10 ms)
        // where the factorisation does not.
        let par = if n >= 400 { Par::rayon(0) } else { Par::Seq };
        let mut mem = MemBuffer::new(llt::inverse::inverse_scratch::<f64>(n, par));
        let stack = MemStack::new(&mut mem);
        llt::inverse::inverse(
            MatMut::from_column_major_slice_mut(&mut out, n, n),
            self.lref(),
            par,
            stack,
        );
        out
    }
}

/// The likelihood as a function of θ on fixed (scaled, normalised) data.
struct Problem<'a> {
    kernel: &'a Kernel,
    x: &'a Inputs,
    y: &'a [f64],
    /// `Some(σn²)` if the noise is fixed; otherwise its log is the last θ.
    fixed_noise: Option<f64>,
    blocks: Vec<Range<usize>>,
    /// What the kernel needs of every training pair, which does not change with θ: kept
    /// when it fits in [`STORED_GRADIENT_LIMIT`] (at n = 96 building it was 12 % of an
    /// evaluation).
    pairs: Option<Vec<PairBlock>>,
}

/// Fills the mean and variance of the query points from `start` on.
pub(crate) type BatchWork<'a> = dyn Fn(usize, &mut [f64], &mut [f64]) + Sync + 'a;

/// Runs `work(start, mean, variance)` over batches of `batch` query points in parallel
/// and collects the prediction; `variance` is empty when it is not wanted.
pub(crate) fn predict_in_batches(
    count: usize,
    batch: usize,
    with_variance: bool,
    work: &BatchWork,
) -> Prediction {
    let mut mean = vec![0.0; count];
    let mut variance = if with_variance {
        vec![0.0; count]
    } else {
        Vec::new()
    };
    if with_variance {
        mean.par_chunks_mut(batch)
            .zip(variance.par_chunks_mut(batch))
            .enumerate()
            .for_each(|(k, (mc, vc))| work(k * batch, mc, vc));
    } else {
        mean.par_chunks_mut(batch)
            .enumerate()
            .for_each(|(k, mc)| work(k * batch, mc, &mut []));
    }
    Prediction {
        mean,
        variance: with_variance.then_some(variance),
    }
}

/// The kernel and σn² that θ describes (kernel θ, then ln σn² unless the noise is fixed).
pub(crate) fn split_theta(
    kernel: &Kernel,
    fixed_noise: Option<f64>,
    theta: &[f64],
) -> Result<(Kernel, f64), GpError> {
    let p = kernel.n_params();
    let expected = p + usize::from(fixed_noise.is_none());
    if theta.len() != expected {
        return Err(GpError::ThetaLength {
            expected,
            got: theta.len(),
        });
    }
    let mut k = kernel.clone();
    k.set_theta(&theta[..p])?;
    Ok((k, fixed_noise.unwrap_or_else(|| theta[p].exp())))
}

impl<'a> Problem<'a> {
    fn new(
        kernel: &'a Kernel,
        x: &'a Inputs,
        y: &'a [f64],
        fixed_noise: Option<f64>,
    ) -> Problem<'a> {
        let n = x.len();
        let blocks = column_blocks(n);
        let pairs = (PairBlock::numbers_per_pair(kernel, x.dim()) * n * (n + 1) / 2
            <= STORED_GRADIENT_LIMIT)
            .then(|| {
                let lower = |c: &Range<usize>| PairBlock::lower(kernel, x, c.clone());
                if blocks.len() > 1 {
                    blocks.par_iter().map(lower).collect()
                } else {
                    blocks.iter().map(lower).collect()
                }
            });
        Problem {
            kernel,
            x,
            y,
            fixed_noise,
            blocks,
            pairs,
        }
    }

    fn split(&self, theta: &[f64]) -> Result<(Kernel, f64), GpError> {
        split_theta(self.kernel, self.fixed_noise, theta)
    }

    /// Log marginal likelihood and its gradient with respect to θ:
    /// ∂/∂θⱼ = ½ tr((ααᵀ − K⁻¹) ∂K/∂θⱼ). The ∂K are computed with K in one pass and
    /// kept while they fit in [`STORED_GRADIENT_LIMIT`]; beyond it they are recomputed
    /// block by block so that memory stays O(n²).
    fn lml_and_gradient(&self, theta: &[f64]) -> Result<(f64, Vec<f64>, f64), GpError> {
        let (kernel, noise) = self.split(theta)?;
        let x = self.x;
        let n = x.len();
        let p = kernel.n_params();
        let blocks = &self.blocks;
        let pairs = self.pairs.as_deref();
        let stored = (p * n * (n + 1) / 2 <= STORED_GRADIENT_LIMIT)
            .then(|| kernel_lower_with_gradient(&kernel, x, blocks, pairs));
        // K itself is not needed once factorised, so it is factorised in place; only if
        // that fails is it rebuilt for the jittered attempts.
        let (factor, jitter, grads) = match stored {
            Some((mut k, g)) => {
                for j in 0..n {
                    k[j * n + j] += noise;
                }
                match Factor::from_lower(k, n, self.y) {
                    Some(f) => (f, 0.0, Some(g)),
                    None => {
                        let (f, j) = Factor::with_jitter(&kernel, x, self.y, noise)?;
                        (f, j, Some(g))
                    }
                }
            }
            None => {
                let (f, j) = Factor::with_jitter(&kernel, x, self.y, noise)?;
                (f, j, None)
            }
        };
        let lml = factor.lml(self.y);
        let w = factor.inverse_lower();
        let alpha = &factor.alpha;
        // Fixed blocks, partial sums combined in block order: the result does not depend
        // on how rayon schedules the blocks, so fits are reproducible.
        let contract = |b: usize| {
            let cols = &blocks[b];
            let m = pairs_in(n, cols);
            let recomputed;
            let g: &[f64] = match &grads {
                Some(all) => {
                    let from = p * packed_offset(n, cols.start);
                    &all[from..from + p * m]
                }
                None => {
                    let mut kv = vec![0.0; m];
                    let mut gv = vec![0.0; p * m];
                    with_pairs(&kernel, x, cols, pairs.map(|v| &v[b]), |pb| {
                        kernel.eval_block(pb, &mut kv, Some(&mut gv))
                    });
                    recomputed = gv;
                    &recomputed
                }
            };
            // c = weight · (αᵢαⱼ − K⁻¹ᵢⱼ), weight 2 off the diagonal for the upper half.
            let mut c = vec![0.0; m];
            let mut t = 0;
            let mut tr = 0.0;
            for j in cols.clone() {
                let aj = alpha[j];
                let len = n - j;
                for ((cv, &ai), &wi) in c[t..t + len]
                    .iter_mut()
                    .zip(&alpha[j..])
                    .zip(&w[j * n + j..(j + 1) * n])
                {
                    *cv = 2.0 * (ai * aj - wi);
                }
                c[t] *= 0.5;
                tr += w[j * n + j];
                t += len;
            }
            let acc: Vec<f64> = g.chunks_exact(m).map(|gq| dot(gq, &c)).collect();
            (acc, tr)
        };
        let partials: Vec<(Vec<f64>, f64)> = if blocks.len() > 1 {
            (0..blocks.len()).into_par_iter().map(contract).collect()
        } else {
            (0..blocks.len()).map(contract).collect()
        };
        let mut kgrad = vec![0.0; p];
        let mut trace_w = 0.0;
        for (acc, tr) in partials {
            for (k, a) in kgrad.iter_mut().zip(&acc) {
                *k += a;
            }
            trace_w += tr;
        }
        let mut grad: Vec<f64> = kgrad.into_iter().map(|v| 0.5 * v).collect();
        if self.fixed_noise.is_none() {
            let aa: f64 = alpha.iter().map(|a| a * a).sum();
            grad.push(0.5 * noise * (aa - trace_w));
        }
        give_back(w);
        give_back(factor.l);
        if let Some(g) = grads {
            give_back(g);
        }
        Ok((lml, grad, jitter))
    }
}

/// Σ aᵢbᵢ with eight partial sums, so that the loop is vectorised and not bound by the
/// latency of one chain of additions; the order is fixed, so the result is reproducible.
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (xa, xb) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += xa[k] * xb[k];
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// Training data scaled and normalised, the kernel at its starting values, and the noise
/// set-up: what exact and sparse fits share.
pub(crate) struct Prepared {
    pub scaler: InputScaler,
    pub x: Inputs,
    pub y: Vec<f64>,
    pub target_mean: f64,
    pub target_scale: f64,
    pub kernel: Kernel,
    pub fixed_noise: Option<f64>,
    pub noise_bounds: (f64, f64),
    pub noise_start: f64,
    /// θ of the kernel as given (before the data-driven start replaced it), when that
    /// differs: tried as a second start.
    pub given_theta: Option<Vec<f64>>,
}

impl Prepared {
    pub fn new(
        inputs: &Inputs,
        targets: &[f64],
        settings: &GpSettings,
    ) -> Result<Prepared, GpError> {
        let n = inputs.len();
        if n == 0 {
            return Err(GpError::Empty);
        }
        if targets.len() != n {
            return Err(GpError::LengthMismatch {
                inputs: n,
                targets: targets.len(),
            });
        }
        inputs.check_finite()?;
        if let Some(i) = targets.iter().position(|v| !v.is_finite()) {
            return Err(GpError::NonFinite {
                what: "target",
                index: i,
            });
        }
        let scaler = InputScaler::fit(settings.input_scaling, inputs);
        let x = scaler.transform(inputs);
        let (target_mean, target_scale) = if settings.normalize_targets {
            let mean = targets.iter().sum::<f64>() / n as f64;
            let var = targets.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n as f64;
            let std = var.sqrt();
            (
                mean,
                if std > 0.0 && std.is_finite() {
                    std
                } else {
                    1.0
                },
            )
        } else {
            (0.0, 1.0)
        };
        let y: Vec<f64> = targets
            .iter()
            .map(|v| (v - target_mean) / target_scale)
            .collect();
        let y_var = {
            let m = y.iter().sum::<f64>() / n as f64;
            let v = y.iter().map(|a| (a - m) * (a - m)).sum::<f64>() / n as f64;
            if v > 0.0 {
                v
            } else {
                1.0
            }
        };
        let s2 = target_scale * target_scale;

        let mut kernel = settings.kernel.clone().for_input_dim(x.dim());
        let given: Vec<f64> = kernel
            .theta()
            .iter()
            .zip(kernel.theta_bounds())
            .map(|(t, (lo, hi))| t.clamp(lo, hi))
            .collect();
        if settings.data_driven_start {
            let length = median_pairwise_distance(&x);
            let names = kernel.param_names();
            let mut theta = kernel.theta();
            for ((t, name), (lo, hi)) in theta.iter_mut().zip(&names).zip(kernel.theta_bounds()) {
                if Kernel::is_length(name) {
                    *t = length.ln().clamp(lo, hi);
                } else if Kernel::is_amplitude(name) {
                    *t = y_var.ln().clamp(lo, hi);
                }
            }
            kernel.set_theta(&theta)?;
        }

        let (fixed_noise, noise_bounds, noise_start) = match &settings.noise {
            NoiseVariance::Fixed(v) => {
                if !(*v >= 0.0) || !v.is_finite() {
                    return Err(GpError::InvalidSettings(format!(
                        "fixed noise variance {v} must be finite and ≥ 0"
                    )));
                }
                (Some(v / s2), (v / s2, v / s2), v / s2)
            }
            NoiseVariance::Fit { initial, bounds } => {
                let (lo, hi) =
                    bounds.map_or((1e-10 * y_var, 10.0 * y_var), |(a, b)| (a / s2, b / s2));
                if !(lo > 0.0 && hi >= lo && hi.is_finite()) {
                    return Err(GpError::InvalidSettings(format!(
                        "noise variance bounds ({lo}, {hi}) must satisfy 0 < lower ≤ upper < ∞ (after scaling)"
                    )));
                }
                let start = initial.map_or(1e-2 * y_var, |v| v / s2).clamp(lo, hi);
                (None, (lo, hi), start)
            }
        };

        let given_theta = (settings.data_driven_start && given != kernel.theta()).then_some(given);
        Ok(Prepared {
            scaler,
            x,
            y,
            target_mean,
            target_scale,
            kernel,
            fixed_noise,
            noise_bounds,
            noise_start,
            given_theta,
        })
    }

    /// θ bounds and the first start: kernel θ, then ln σn² when the noise is fitted.
    pub fn bounds_and_start(&self) -> (Vec<(f64, f64)>, Vec<f64>) {
        let mut bounds = self.kernel.theta_bounds();
        let mut start0 = self.kernel.theta();
        if self.fixed_noise.is_none() {
            bounds.push((self.noise_bounds.0.ln(), self.noise_bounds.1.ln()));
            start0.push(self.noise_start.ln());
        }
        (bounds, start0)
    }

    pub fn param_names(&self) -> Vec<String> {
        let mut v = self.kernel.param_names();
        if self.fixed_noise.is_none() {
            v.push("noise_variance".into());
        }
        v
    }
}

/// A function to minimise: value and gradient at θ, or `None` where it cannot be evaluated.
pub(crate) type Objective<'a> = dyn Fn(&[f64]) -> Option<(f64, Vec<f64>)> + Sync + 'a;

/// Minimises `objective` (the negative log likelihood or bound, and its gradient) from
/// the first start and `settings.restarts` seeded log-uniform ones, in parallel; keeps
/// the best. Returns θ and the report (`None` when nothing was optimised).
pub(crate) fn search(
    prep: &Prepared,
    settings: &GpSettings,
    on_start: &(dyn Fn(usize, usize) + Sync),
    objective: &Objective,
) -> Result<(Vec<f64>, Option<OptimizationReport>), GpError> {
    let (bounds, start0) = prep.bounds_and_start();
    let (theta, report) = if settings.optimize && !bounds.is_empty() {
        let mut rng = StdRng::seed_from_u64(settings.seed);
        let mut starts = vec![start0.clone()];
        if let Some(given) = &prep.given_theta {
            let mut t = given.clone();
            t.extend_from_slice(&start0[given.len()..]);
            starts.push(t);
        }
        for _ in 0..settings.restarts {
            starts.push(
                bounds
                    .iter()
                    .map(|&(lo, hi)| {
                        if hi > lo {
                            rng.random_range(lo..hi)
                        } else {
                            lo
                        }
                    })
                    .collect(),
            );
        }
        let total = starts.len();
        let done = std::sync::atomic::AtomicUsize::new(0);
        let run = |s: &Vec<f64>| {
            let r = minimize(objective, s, &bounds, &settings.optimizer);
            let k = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            on_start(k, total);
            r
        };
        // One start stays on the calling thread: handed to the pool, it would run on a
        // worker while this thread waits, for nothing.
        let results: Vec<_> = if total > 1 {
            starts.par_iter().with_max_len(1).map(run).collect()
        } else {
            starts.iter().map(run).collect()
        };
        let start_lml: Vec<Option<f64>> = results
            .iter()
            .map(|r| r.as_ref().map(|m| -m.value))
            .collect();
        let failed = results.iter().filter(|r| r.is_none()).count();
        let (best_start, best) = results
            .iter()
            .enumerate()
            .filter_map(|(i, r)| r.as_ref().map(|m| (i, m)))
            // Ties go to the earliest start, so the result does not depend on scheduling.
            .min_by(|a, b| a.1.value.total_cmp(&b.1.value).then(a.0.cmp(&b.0)))
            .ok_or(GpError::OptimisationFailed { starts: total })?;
        let names = prep.param_names();
        let at_bounds = best
            .x
            .iter()
            .zip(&bounds)
            .zip(&names)
            .filter_map(|((&t, &(lo, hi)), name)| {
                let tol = 1e-6 * (hi - lo).abs().max(1.0);
                if hi - lo <= 0.0 {
                    None
                } else if t - lo <= tol {
                    Some((name.clone(), "lower".to_string()))
                } else if hi - t <= tol {
                    Some((name.clone(), "upper".to_string()))
                } else {
                    None
                }
            })
            .collect();
        let report = OptimizationReport {
            starts: total,
            failed_starts: failed,
            best_start,
            start_lml,
            iterations: best.iterations,
            evaluations: results.iter().flatten().map(|m| m.evaluations).sum(),
            termination: Some(best.termination),
            at_bounds,
        };
        (best.x.clone(), Some(report))
    } else {
        (start0, None)
    };

    Ok((theta, report))
}

/// Median Euclidean distance between pairs of points (at most ~2000 points are used,
/// evenly spaced, so that this stays cheap for large n).
pub fn median_pairwise_distance(x: &Inputs) -> f64 {
    let n = x.len();
    let step = n.div_ceil(2000).max(1);
    let idx: Vec<usize> = (0..n).step_by(step).collect();
    let mut d = Vec::with_capacity(idx.len() * idx.len() / 2);
    for (a, &i) in idx.iter().enumerate() {
        for &j in &idx[a + 1..] {
            let s: f64 = x
                .row(i)
                .iter()
                .zip(x.row(j))
                .map(|(p, q)| (p - q) * (p - q))
                .sum();
            d.push(s.sqrt());
        }
    }
    if d.is_empty() {
        return 1.0;
    }
    let mid = d.len() / 2;
    let (_, m, _) = d.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    if *m > 0.0 {
        *m
    } else {
        1.0
    }
}

/// That `blocks` are consecutive, non-empty ranges covering 0..n in order.
pub(crate) fn check_blocks(blocks: &[Range<usize>], n: usize) -> Result<(), GpError> {
    let mut next = 0;
    for b in blocks {
        if b.start != next || b.end <= b.start {
            return Err(GpError::InvalidSettings(format!(
                "blocks must be consecutive non-empty ranges from 0 to {n}; {b:?} follows row {next}"
            )));
        }
        next = b.end;
    }
    if next != n {
        return Err(GpError::InvalidSettings(format!(
            "blocks end at row {next}, the training rows at {n}"
        )));
    }
    Ok(())
}

/// `block` widened by `margin` rows either side, within 0..n.
pub(crate) fn with_margin(block: &Range<usize>, margin: usize, n: usize) -> Range<usize> {
    block.start.saturating_sub(margin)..(block.end + margin).min(n)
}

pub(crate) fn check_noise(noise: f64) -> Result<(), GpError> {
    if noise > 0.0 && noise.is_finite() {
        Ok(())
    } else {
        Err(GpError::InvalidSettings(format!(
            "a noise variance must be positive and finite, not {noise}"
        )))
    }
}

impl GaussianProcess {
    /// Fits a GP to `targets` at `inputs`.
    pub fn fit(inputs: &Inputs, targets: &[f64], settings: &GpSettings) -> Result<Self, GpError> {
        Self::fit_observed(inputs, targets, settings, &|_, _| {})
    }

    /// As [`GaussianProcess::fit`], calling `on_start(done, total)` as optimiser starts
    /// finish (from worker threads), for progress display.
    pub fn fit_observed(
        inputs: &Inputs,
        targets: &[f64],
        settings: &GpSettings,
        on_start: &(dyn Fn(usize, usize) + Sync),
    ) -> Result<Self, GpError> {
        let prep = Prepared::new(inputs, targets, settings)?;
        let problem = Problem::new(&prep.kernel, &prep.x, &prep.y, prep.fixed_noise);
        let result = search(&prep, settings, on_start, &|t| {
            problem
                .lml_and_gradient(t)
                .ok()
                .map(|(l, g, _)| (-l, g.into_iter().map(|v| -v).collect()))
        });
        release_buffers();
        let (theta, report) = result?;
        let prep_kernel = prep.kernel.clone();
        let Prepared {
            scaler,
            x,
            y,
            target_mean,
            target_scale,
            fixed_noise,
            noise_bounds,
            ..
        } = prep;
        let (kernel, noise) = split_theta(&prep_kernel, fixed_noise, &theta)?;
        let (factor, jitter) = Factor::with_jitter(&kernel, &x, &y, noise)?;
        let lml = factor.lml(&y);
        Ok(GaussianProcess {
            kernel,
            noise_variance: noise,
            noise_fitted: fixed_noise.is_none(),
            noise_bounds,
            jitter,
            scaler,
            target_mean,
            target_scale,
            train_x: x,
            train_y: y,
            lml,
            report,
            factor,
        })
    }

    /// The fitted kernel (hyperparameters act on scaled inputs and normalised targets).
    pub fn kernel(&self) -> &Kernel {
        &self.kernel
    }
    /// σn² on the normalised target scale.
    pub fn noise_variance(&self) -> f64 {
        self.noise_variance
    }
    /// σn² in target units squared.
    pub fn noise_variance_in_target_units(&self) -> f64 {
        self.noise_variance * self.target_scale * self.target_scale
    }
    /// Bounds of σn² on the normalised scale (equal when the noise was fixed).
    pub fn noise_bounds(&self) -> (f64, f64) {
        self.noise_bounds
    }
    /// Jitter added to the diagonal beyond σn² to make the factorisation succeed.
    pub fn jitter(&self) -> f64 {
        self.jitter
    }
    /// Log marginal likelihood of the normalised targets (the quantity maximised, and
    /// what scikit-learn reports with `normalize_y=True`).
    pub fn log_marginal_likelihood(&self) -> f64 {
        self.lml
    }
    pub fn optimization(&self) -> Option<&OptimizationReport> {
        self.report.as_ref()
    }
    pub fn scaler(&self) -> &InputScaler {
        &self.scaler
    }
    pub fn n_train(&self) -> usize {
        self.train_x.len()
    }
    pub fn input_dim(&self) -> usize {
        self.train_x.dim()
    }
    /// θ of the fitted model: kernel θ, then ln σn² if the noise was fitted.
    pub fn theta(&self) -> Vec<f64> {
        let mut t = self.kernel.theta();
        if self.noise_fitted {
            t.push(self.noise_variance.ln());
        }
        t
    }

    /// Log marginal likelihood and its gradient at θ on this model's training data
    /// (as scikit-learn's `log_marginal_likelihood(theta, eval_gradient=True)`).
    pub fn log_marginal_likelihood_at(&self, theta: &[f64]) -> Result<(f64, Vec<f64>), GpError> {
        let problem = Problem::new(
            &self.kernel,
            &self.train_x,
            &self.train_y,
            (!self.noise_fitted).then_some(self.noise_variance),
        );
        problem.lml_and_gradient(theta).map(|(l, g, _)| (l, g))
    }

    fn prepare(&self, x: &Inputs) -> Result<Inputs, GpError> {
        if x.dim() != self.input_dim() {
            return Err(GpError::DimensionMismatch {
                expected: self.input_dim(),
                got: x.dim(),
            });
        }
        x.check_finite()?;
        Ok(self.scaler.transform(x))
    }

    /// Posterior mean and (if `with_variance`) variance of the latent function at `x`,
    /// in target units. Queries are processed in parallel batches of bounded memory.
    pub fn predict(&self, x: &Inputs, with_variance: bool) -> Result<Prediction, GpError> {
        let q = self.prepare(x)?;
        let m = q.len();
        let n = self.n_train();
        // Keep each batch's n × b cross-covariance near 4 MB.
        let batch = (524_288 / n.max(1)).clamp(16, 4096);
        let lref = self.factor.lref();
        let work = |start: usize, mean: &mut [f64], var: &mut [f64]| {
            let b = mean.len();
            let mut kstar = vec![0.0; n * b];
            cross_into(
                &self.kernel,
                &self.train_x,
                &q,
                start..start + b,
                &mut kstar,
            );
            for (c, col) in kstar.chunks(n).enumerate() {
                mean[c] = dot(col, &self.factor.alpha) * self.target_scale + self.target_mean;
            }
            if !var.is_empty() {
                solve_lower_triangular_in_place(
                    lref,
                    MatMut::from_column_major_slice_mut(&mut kstar, n, b),
                    Par::Seq,
                );
                for (c, col) in kstar.chunks(n).enumerate() {
                    let qr = q.row(start + c);
                    let prior = self.kernel.eval(qr, qr, false);
                    let explained: f64 = col.iter().map(|v| v * v).sum();
                    // Rounding can push a tiny posterior variance below zero.
                    var[c] = (prior - explained).max(0.0) * self.target_scale * self.target_scale;
                }
            }
        };
        Ok(predict_in_batches(m, batch, with_variance, &work))
    }

    /// Leave-one-out predictions of the training targets, in target units: for each i,
    /// the mean and variance of target i given all the others, with this model's
    /// hyperparameters. Rasmussen & Williams (2006), eq. 5.12: μ₋ᵢ = yᵢ − αᵢ/[K⁻¹]ᵢᵢ and
    /// σ²₋ᵢ = 1/[K⁻¹]ᵢᵢ, with K including the noise, so the variance is that of a noisy
    /// target, not of the latent function. Costs one inverse of K, O(n³).
    ///
    /// A model that reproduces its training targets far better than it predicts each of
    /// them from the others has fitted their noise.
    pub fn leave_one_out(&self) -> Prediction {
        let n = self.n_train();
        let w = self.factor.inverse_lower();
        let s2 = self.target_scale * self.target_scale;
        let (mean, variance) = (0..n)
            .map(|i| {
                let d = w[i * n + i];
                let y = self.train_y[i] - self.factor.alpha[i] / d;
                (y * self.target_scale + self.target_mean, s2 / d)
            })
            .unzip();
        give_back(w);
        Prediction {
            mean,
            variance: Some(variance),
        }
    }

    /// The fit at its own training points read as a linear smoother: the fitted values are
    /// ŷ = S y with S = K_f (K_f + δI)⁻¹, K_f the kernel matrix and δ the noise variance
    /// (with any jitter). Then y − ŷ = δα and n − tr S = δ tr (K_f + δI)⁻¹, so the sum of
    /// squared residuals over those degrees of freedom estimates the noise variance the
    /// way it is done for smoothing splines (Wahba 1983, JRSS B 45, 133–150), without the
    /// fitted σn²'s downward bias where the smoother has taken some noise for signal.
    /// Costs one inverse of K, O(n³).
    ///
    /// On normalised targets the mean the targets were normalised by is a further
    /// parameter that this does not count.
    pub fn smoother_residual(&self) -> SmootherResidual {
        let n = self.n_train();
        let delta = self.noise_variance + self.jitter;
        let w = self.factor.inverse_lower();
        let trace: f64 = (0..n).map(|i| w[i * n + i]).sum();
        give_back(w);
        let s2 = self.target_scale * self.target_scale;
        SmootherResidual {
            sum_of_squares: delta
                * delta
                * s2
                * self.factor.alpha.iter().map(|a| a * a).sum::<f64>(),
            degrees_of_freedom: delta * trace,
        }
    }

    /// Leave-block-out predictions of the training targets, in target units: for each
    /// noise variance σn² in `noise_variances` (on the normalised scale of
    /// [`GaussianProcess::noise_variance`]) and each row, the mean of its target given
    /// the targets outside its block and outside `margin` rows either side of it, with
    /// this model's kernel. The blocks must be consecutive ranges that cover the
    /// training rows in order. Where neighbouring rows share their noise, leave-one-out
    /// sees a row's noise in its neighbours; leaving out a whole block of them does not,
    /// but for the rows at its ends, which the margin is there to hide ("h-block"
    /// cross-validation: Burman, Chow & Nolan 1994, Biometrika 81, 351–358).
    ///
    /// For the rows C left out, of K = K_f + σn²I, the residual is
    /// y_C − μ_C = ([K⁻¹]_CC)⁻¹ α_C, the block form of Rasmussen & Williams (2006),
    /// eq. 5.12; the block's rows are read off it. Costs one factorisation and one
    /// inverse of K per noise variance, O(n³).
    pub fn leave_blocks_out(
        &self,
        blocks: &[Range<usize>],
        margin: usize,
        noise_variances: &[f64],
    ) -> Result<Vec<Vec<f64>>, GpError> {
        let n = self.n_train();
        check_blocks(blocks, n)?;
        let kf = kernel_lower(&self.kernel, &self.train_x, 0.0);
        let mut out = Vec::with_capacity(noise_variances.len());
        for &noise in noise_variances {
            check_noise(noise)?;
            let (factor, _) = Factor::with_jitter_from(
                &self.kernel,
                &self.train_x,
                &self.train_y,
                noise,
                &|d| {
                    let mut l = take_scratch(n * n);
                    l.copy_from_slice(&kf);
                    for i in 0..n {
                        l[i * n + i] += d;
                    }
                    l
                },
            )?;
            let w = factor.inverse_lower();
            let mut mean = vec![0.0; n];
            for block in blocks {
                let left_out = with_margin(block, margin, n);
                let (s, len) = (left_out.start, left_out.len());
                // [K⁻¹]_CC from the lower triangle (column-major: row r, column c at c·n + r).
                let sub = Mat::from_fn(len, len, |i, j| w[(s + i.min(j)) * n + s + i.max(j)]);
                let rhs = Mat::from_fn(len, 1, |i, _| factor.alpha[s + i]);
                let residual = sub
                    .llt(faer::Side::Lower)
                    .map_err(|_| GpError::NotPositiveDefinite { jitter: noise })?
                    .solve(&rhs);
                for i in block.clone() {
                    let y = self.train_y[i] - residual[(i - s, 0)];
                    mean[i] = y * self.target_scale + self.target_mean;
                }
            }
            give_back(w);
            out.push(mean);
        }
        give_back(kf);
        Ok(out)
    }

    /// This model with the noise variance σn² (normalised scale) set to `noise` and its
    /// kernel kept: refactorised, with the log marginal likelihood at the new σn². The
    /// search's report is kept as it was.
    pub fn with_noise_variance(&self, noise: f64) -> Result<Self, GpError> {
        check_noise(noise)?;
        let (factor, jitter) =
            Factor::with_jitter(&self.kernel, &self.train_x, &self.train_y, noise)?;
        let lml = factor.lml(&self.train_y);
        Ok(GaussianProcess {
            kernel: self.kernel.clone(),
            noise_variance: noise,
            noise_fitted: self.noise_fitted,
            noise_bounds: self.noise_bounds,
            jitter,
            scaler: self.scaler.clone(),
            target_mean: self.target_mean,
            target_scale: self.target_scale,
            train_x: self.train_x.clone(),
            train_y: self.train_y.clone(),
            lml,
            report: self.report.clone(),
            factor,
        })
    }

    /// Posterior mean and full covariance at `x` (m × m: meant for modest m).
    pub fn predict_covariance(&self, x: &Inputs) -> Result<(Vec<f64>, Mat<f64>), GpError> {
        let q = self.prepare(x)?;
        let n = self.n_train();
        let m = q.len();
        let mut v = self.kernel.cross_matrix(&self.train_x, &q);
        let mean: Vec<f64> = (0..m)
            .map(|c| {
                (0..n)
                    .map(|i| v[(i, c)] * self.factor.alpha[i])
                    .sum::<f64>()
                    * self.target_scale
                    + self.target_mean
            })
            .collect();
        solve_lower_triangular_in_place(self.factor.lref(), v.as_mut(), Par::Seq);
        let prior = self.kernel.cross_matrix(&q, &q);
        let explained = v.transpose() * &v;
        let s2 = self.target_scale * self.target_scale;
        let mut cov = Mat::from_fn(m, m, |i, j| (prior[(i, j)] - explained[(i, j)]) * s2);
        for i in 0..m {
            cov[(i, i)] = cov[(i, i)].max(0.0);
        }
        Ok((mean, cov))
    }
}
