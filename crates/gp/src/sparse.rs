//! Sparse GP regression by Titsias' variational free energy (VFE): m inducing points Z,
//! the bound
//!
//! F = log N(y | 0, Qnn + σ²I) − tr(Knn − Qnn)/(2σ²),  Qnn = Knm Kmm⁻¹ Kmn,
//!
//! maximised over the hyperparameters with its analytic gradient. One evaluation costs
//! two n×m×m products (S = KmnKnm and the gradient's R·Kmn) and O(nm) memory; nothing
//! n × n is ever formed. Inducing points are chosen by k-means++ seeding on the scaled
//! inputs. By default they then stay where they are. With
//! [`SparseSettings::optimize_inducing`], a second search then moves them together with
//! the hyperparameters, by the bound's analytic gradient in Z. That gradient is the
//! contraction of ∂F/∂Kmn and ∂F/∂Kmm, which the θ gradient already forms, with each
//! kernel's derivative in its first point: O(n m d) more per evaluation.

use std::ops::Range;

use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::BlockStructure;
use faer::linalg::triangular_solve::solve_lower_triangular_in_place;
use faer::prelude::Solve;
use faer::{Accum, Mat, MatMut, MatRef, Par, Side};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::model::{
    check_blocks, check_noise, dot, give_back, predict_in_batches, release_buffers, search,
    split_theta, take_scratch, with_margin, Prepared,
};
use crate::optimize::{minimize, Termination};
use crate::pairs::{by_dimension, cross_into, PairBlock, PairGradient};
use crate::{GpError, GpSettings, InputScaler, Inputs, Kernel, OptimizationReport, Prediction};

/// Kmm's diagonal is multiplied by 1 + KMM_JITTER. Relative to the kernel's own scale, it
/// bounds Kmm's condition number near 1e6 whatever the amplitude, so the O(n m²) products
/// lose at most ~1e-10 to rounding; the bound moves by ~1e-6 relative. Being a fixed
/// factor, it is differentiated with the rest.
pub const KMM_JITTER: f64 = 1e-6;

/// Data points per block of the Kmn passes: with m = 256, 16 k pairs (128 kB per array).
const BLOCK: usize = 64;

/// A fitted sparse (VFE) Gaussian process.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SparseGp {
    kernel: Kernel,
    /// σn² on the normalised target scale.
    noise_variance: f64,
    scaler: InputScaler,
    target_mean: f64,
    target_scale: f64,
    /// Inducing points, in scaled input space.
    inducing: Inputs,
    /// Relative jitter on Kmm's diagonal.
    jitter: f64,
    bound: f64,
    report: Option<OptimizationReport>,
    /// Present when the inducing points were moved.
    #[serde(default)]
    inducing_optimization: Option<InducingOptimization>,
    n_train: usize,
    /// σ⁻² P⁻¹ Kmn y: prediction weights of the inducing points.
    alpha: Vec<f64>,
    /// Lower Cholesky factors of Kmm and of B = I + σ⁻² L⁻¹ S L⁻ᵀ, column-major m × m.
    l_kmm: Vec<f64>,
    l_b: Vec<f64>,
}

/// Indices of m points chosen by k-means++ seeding (D² sampling), deterministic in `seed`.
pub fn kmeans_pp(x: &Inputs, m: usize, seed: u64) -> Vec<usize> {
    let n = x.len();
    let m = m.min(n);
    let mut rng = StdRng::seed_from_u64(seed);
    let mut chosen = vec![rng.random_range(0..n)];
    let d2 = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(p, q)| (p - q) * (p - q)).sum::<f64>();
    let mut dist: Vec<f64> = (0..n).map(|i| d2(x.row(i), x.row(chosen[0]))).collect();
    while chosen.len() < m {
        let total: f64 = dist.iter().sum();
        let next = if total > 0.0 {
            let mut r = rng.random_range(0.0..total);
            let mut pick = n - 1;
            for (i, d) in dist.iter().enumerate() {
                if r < *d {
                    pick = i;
                    break;
                }
                r -= d;
            }
            pick
        } else {
            // Every remaining point coincides with a chosen one.
            match (0..n).find(|i| !chosen.contains(i)) {
                Some(i) => i,
                None => break,
            }
        };
        chosen.push(next);
        let c = x.row(next).to_vec();
        dist.par_iter_mut()
            .enumerate()
            .for_each(|(i, d)| *d = d.min(d2(x.row(i), &c)));
    }
    chosen
}

fn col_major(m: &Mat<f64>) -> Vec<f64> {
    let (r, c) = (m.nrows(), m.ncols());
    let mut v = Vec::with_capacity(r * c);
    for j in 0..c {
        for i in 0..r {
            v.push(m[(i, j)]);
        }
    }
    v
}

/// Everything one evaluation of the bound produces.
struct Evaluation {
    bound: f64,
    gradient: Vec<f64>,
    alpha: Vec<f64>,
    l_kmm: Mat<f64>,
    l_b: Mat<f64>,
}

/// What [`evaluate`] differentiates the bound by.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Gradient {
    None,
    /// θ: the kernel's, then ln σ² if fitted.
    Theta,
    /// θ, then the inducing points' coordinates (point by point, in scaled input space).
    ThetaAndInducing,
}

/// K(Z, X), m × n column-major, into `out`, in parallel over fixed blocks of columns.
fn kmn_into(kernel: &Kernel, z: &Inputs, x: &Inputs, out: &mut [f64]) {
    let m = z.len();
    out.par_chunks_mut(m * BLOCK)
        .enumerate()
        .for_each(|(b, cols)| {
            let from = b * BLOCK;
            cross_into(kernel, z, x, from..from + cols.len() / m, cols);
        });
}

/// The bound and its gradient at θ.
#[allow(clippy::too_many_arguments)]
fn evaluate(
    base: &Kernel,
    fixed_noise: Option<f64>,
    theta: &[f64],
    x: &Inputs,
    y: &[f64],
    z: &Inputs,
    jitter: f64,
    with_gradient: Gradient,
) -> Result<Evaluation, GpError> {
    let (kernel, s2) = split_theta(base, fixed_noise, theta)?;
    let n = x.len();
    let m = z.len();
    let p = kernel.n_params();
    let par = Par::rayon(0);
    // U = Kmn, column j = k(Z, x_j), column-major in a buffer reused between evaluations
    // (fresh 40 MB allocations per evaluation were measured to cost more than the maths).
    let mut ubuf = take_scratch(m * n);
    kmn_into(&kernel, z, x, &mut ubuf);
    let u = MatRef::from_column_major_slice(&ubuf, m, n);
    let kmm = Mat::from_fn(m, m, |a, b| {
        kernel.eval(z.row(a), z.row(b), false) * if a == b { 1.0 + jitter } else { 1.0 }
    });
    let l = kmm
        .llt(Side::Lower)
        .map_err(|_| GpError::NotPositiveDefinite { jitter })?
        .L()
        .to_owned();
    // A = L⁻¹Kmn by a triangular solve, then L⁻¹SL⁻ᵀ = AAᵀ. Forming S = KmnKnm first and
    // sandwiching it between explicit inverses lost precision as cond(Kmm) (the bound's
    // gradient was 1.4 % off at n = 5000, m = 256 when the noise was small).
    let mut abuf = take_scratch(m * n);
    abuf.copy_from_slice(&ubuf);
    solve_lower_triangular_in_place(
        l.as_ref(),
        MatMut::from_column_major_slice_mut(&mut abuf, m, n),
        par,
    );
    let amat = MatRef::from_column_major_slice(&abuf, m, n);
    // Symmetric: only the lower half is computed (half the flops of the largest product
    // here), then mirrored.
    let mut lsl = Mat::<f64>::zeros(m, m);
    faer::linalg::matmul::triangular::matmul(
        lsl.as_mut(),
        BlockStructure::TriangularLower,
        Accum::Replace,
        amat,
        BlockStructure::Rectangular,
        amat.transpose(),
        BlockStructure::Rectangular,
        1.0,
        par,
    );
    for c in 1..m {
        for a in 0..c {
            lsl[(a, c)] = lsl[(c, a)];
        }
    }
    let yv = MatRef::from_column_major_slice(y, n, 1);
    let mut b = vec![0.0; m];
    matmul(
        MatMut::from_column_major_slice_mut(&mut b, m, 1),
        Accum::Replace,
        u,
        yv,
        1.0,
        par,
    );
    let mut ab = vec![0.0; m];
    matmul(
        MatMut::from_column_major_slice_mut(&mut ab, m, 1),
        Accum::Replace,
        amat,
        yv,
        1.0,
        par,
    );
    give_back(abuf);
    // L⁻¹ by a triangular solve of the identity (m × m: used for the small matrices only).
    let mut linv = Mat::<f64>::identity(m, m);
    solve_lower_triangular_in_place(l.as_ref(), linv.as_mut(), Par::Seq);
    let bmat = Mat::from_fn(m, m, |a, c| {
        lsl[(a, c)] / s2 + if a == c { 1.0 } else { 0.0 }
    });
    let l_b = bmat
        .llt(Side::Lower)
        .map_err(|_| GpError::NotPositiveDefinite { jitter })?
        .L()
        .to_owned();
    let mut cvec = Mat::from_fn(m, 1, |i, _| ab[i]);
    solve_lower_triangular_in_place(l_b.as_ref(), cvec.as_mut(), Par::Seq);
    let log_det_b: f64 = (0..m).map(|i| 2.0 * l_b[(i, i)].ln()).sum();
    let bpb: f64 = (0..m).map(|i| cvec[(i, 0)] * cvec[(i, 0)]).sum();
    let tr_q: f64 = (0..m).map(|i| lsl[(i, i)]).sum();
    let t: f64 = (0..n).map(|i| kernel.eval(x.row(i), x.row(i), false)).sum();
    let yy: f64 = y.iter().map(|v| v * v).sum();
    let nf = n as f64;
    let bound = -0.5 * nf * (2.0 * std::f64::consts::PI).ln()
        - 0.5 * (log_det_b + nf * s2.ln())
        - 0.5 * (yy / s2 - bpb / (s2 * s2))
        - 0.5 * (t - tr_q) / s2;
    // v = P⁻¹ b = L⁻ᵀ B⁻¹ L⁻¹ b, from c = LB⁻¹ L⁻¹ b.
    let mut binv_c = cvec.clone();
    faer::linalg::triangular_solve::solve_upper_triangular_in_place(
        l_b.transpose(),
        binv_c.as_mut(),
        Par::Seq,
    );
    let v: Vec<f64> = (0..m)
        .map(|i| (0..m).map(|k| linv[(k, i)] * binv_c[(k, 0)]).sum())
        .collect();
    let alpha: Vec<f64> = v.iter().map(|x| x / s2).collect();
    if !bound.is_finite() || alpha.iter().any(|a| !a.is_finite()) || with_gradient == Gradient::None
    {
        give_back(ubuf);
        if !bound.is_finite() || alpha.iter().any(|a| !a.is_finite()) {
            return Err(GpError::NotPositiveDefinite { jitter });
        }
        return Ok(Evaluation {
            bound,
            gradient: Vec::new(),
            alpha,
            l_kmm: l,
            l_b,
        });
    }

    // M⁻¹ − P⁻¹ = L⁻ᵀ(I − B⁻¹)L⁻¹ and I − B⁻¹ = B⁻¹Φ with Φ = B − I: formed this way,
    // without subtracting the two large inverses, the difference keeps its precision
    // (subtracting them lost enough at n = 5000 to make line searches fail).
    let phi = Mat::from_fn(m, m, |a, c| lsl[(a, c)] / s2);
    let mut cmat = phi.clone();
    solve_lower_triangular_in_place(l_b.as_ref(), cmat.as_mut(), Par::Seq);
    faer::linalg::triangular_solve::solve_upper_triangular_in_place(
        l_b.transpose(),
        cmat.as_mut(),
        Par::Seq,
    );
    // R = σ⁻²(M⁻¹ − P⁻¹) = σ⁻² L⁻ᵀ C L⁻¹, with C = B⁻¹Φ.
    let r = linv.transpose() * &cmat * &linv * (1.0 / s2);
    // M⁻¹SM⁻¹ = L⁻ᵀ (L⁻¹SL⁻ᵀ) L⁻¹.
    let msm = linv.transpose() * &lsl * &linv;
    // G_M = −½P⁻¹ + ½M⁻¹ − ½σ⁻⁴vvᵀ − ½σ⁻²M⁻¹SM⁻¹ = ½σ²R − ½σ⁻⁴vvᵀ − ½σ⁻²M⁻¹SM⁻¹.
    let g_m = Mat::from_fn(m, m, |a, c| {
        0.5 * s2 * r[(a, c)] - 0.5 * v[a] * v[c] / (s2 * s2) - 0.5 * msm[(a, c)] / s2
    });
    // G_U = R U + v zᵀ with z = σ⁻⁴y − σ⁻⁶Uᵀv.
    let mut rubuf = take_scratch(m * n);
    matmul(
        MatMut::from_column_major_slice_mut(&mut rubuf, m, n),
        Accum::Replace,
        r.as_ref(),
        u,
        1.0,
        par,
    );
    let w: Vec<f64> = ubuf.chunks(m).map(|col| dot(col, &v)).collect();
    let wrt_z = with_gradient == Gradient::ThetaAndInducing;
    let dim = z.dim();
    let z_by_dim = if wrt_z { by_dimension(z) } else { Vec::new() };
    let zvec: Vec<f64> = (0..n)
        .map(|j| y[j] / (s2 * s2) - w[j] / (s2 * s2 * s2))
        .collect();
    // Contract with ∂Kmn, ∂Kmm and ∂diag(Knn), in fixed blocks of data points so the
    // sum does not depend on scheduling.
    let blocks: Vec<Vec<f64>> = (0..n.div_ceil(BLOCK))
        .into_par_iter()
        .map(|blk| {
            let cols = blk * BLOCK..((blk + 1) * BLOCK).min(n);
            let pairs = PairBlock::cross(&kernel, z, x, cols.clone());
            let len = pairs.len();
            let mut kv = vec![0.0; len];
            let mut gv = vec![0.0; p * len];
            kernel.eval_block(&pairs, &mut kv, Some(&mut gv));
            let mut c = vec![0.0; len];
            for (cc, j) in cols.clone().enumerate() {
                let ru_j = &rubuf[j * m..(j + 1) * m];
                for ((cv, &r), &vi) in c[cc * m..(cc + 1) * m].iter_mut().zip(ru_j).zip(&v) {
                    *cv = r + vi * zvec[j];
                }
            }
            let mut acc: Vec<f64> = gv.chunks_exact(len).map(|g| dot(g, &c)).collect();
            // ∂F/∂Z through Kmn: c is ∂F/∂Kmn pair by pair, so Σⱼ cᵢⱼ ∂k(zᵢ, xⱼ)/∂zᵢ,
            // appended dimension-major after the θ part.
            if wrt_z {
                let mut pd = PairGradient::for_block(&pairs);
                kernel.eval_block_pair_gradient(&pairs, &mut kv, &mut pd);
                let mut gz = vec![0.0; m * dim];
                pd.add_weighted_wrt_first(&z_by_dim, x, cols.clone(), &c, &mut gz);
                acc.extend(gz);
            }
            let mut g = vec![0.0; p];
            for j in cols {
                let xj = x.row(j);
                kernel.eval_with_gradient(xj, xj, false, &mut g);
                for (a, gk) in acc.iter_mut().zip(&g) {
                    *a -= 0.5 / s2 * gk;
                }
            }
            acc
        })
        .collect();
    give_back(rubuf);
    give_back(ubuf);
    let mut sums = vec![0.0; p + if wrt_z { m * dim } else { 0 }];
    for b in blocks {
        for (a, v) in sums.iter_mut().zip(b) {
            *a += v;
        }
    }
    let mut gz = sums.split_off(p);
    let mut gradient = sums;
    if wrt_z {
        // Through Kmm: every entry (a, c) moves with z_a and with z_c, and G_M and k are
        // symmetric, so ∂F/∂z_a = 2 Σ_c G_M[a, c] ∂k(z_a, z_c)/∂z_a (the jittered
        // diagonal included: there ∂k(z, z)/∂z = 2 ∂₁k(z, z)).
        let pairs = PairBlock::cross(&kernel, z, z, 0..m);
        let mut kv = vec![0.0; m * m];
        let mut pd = PairGradient::for_block(&pairs);
        kernel.eval_block_pair_gradient(&pairs, &mut kv, &mut pd);
        let weights: Vec<f64> = (0..m * m)
            .map(|t| {
                let (a, c) = (t % m, t / m);
                2.0 * g_m[(a, c)] * if a == c { 1.0 + jitter } else { 1.0 }
            })
            .collect();
        pd.add_weighted_wrt_first(&z_by_dim, z, 0..m, &weights, &mut gz);
    }
    let mut g = vec![0.0; p];
    for a in 0..m {
        for c in 0..m {
            kernel.eval_with_gradient(z.row(a), z.row(c), false, &mut g);
            let f = if a == c { 1.0 + jitter } else { 1.0 };
            for (acc, gk) in gradient.iter_mut().zip(&g) {
                *acc += g_m[(a, c)] * gk * f;
            }
        }
    }
    if fixed_noise.is_none() {
        // tr(P⁻¹S) = tr(B⁻¹ L⁻¹SL⁻ᵀ) = σ² tr(C).
        let tr_ps: f64 = s2 * (0..m).map(|a| cmat[(a, a)]).sum::<f64>();
        let bv: f64 = b.iter().zip(&v).map(|(a, c)| a * c).sum();
        // vᵀSv = |Knm v|² = |w|².
        let vsv: f64 = w.iter().map(|x| x * x).sum();
        let d = 0.5 * tr_ps / (s2 * s2) - 0.5 * nf / s2 + 0.5 * yy / (s2 * s2)
            - bv / (s2 * s2 * s2)
            + 0.5 * vsv / (s2 * s2 * s2 * s2)
            + 0.5 * (t - tr_q) / (s2 * s2);
        gradient.push(s2 * d);
    }
    if wrt_z {
        // Point by point, as θ lists the coordinates.
        gradient.extend((0..m * dim).map(|t| gz[(t % dim) * m + t / dim]));
    }
    Ok(Evaluation {
        bound,
        gradient,
        alpha,
        l_kmm: l,
        l_b,
    })
}

/// How a sparse GP chooses and treats its inducing points.
#[derive(Clone, Debug, PartialEq)]
pub struct SparseSettings {
    /// Inducing points, chosen by k-means++ among the training points (all of them when
    /// this is at least n).
    pub inducing: usize,
    /// After the hyperparameters, maximise the bound over the hyperparameters and the
    /// inducing points' coordinates together (m·d more variables; the gradient with
    /// respect to Z costs O(n m d) per evaluation beside the O(n m²) of the rest, but
    /// the search takes many more evaluations). Never lowers the bound: the search starts
    /// from the fixed-points optimum. Ignored when every training point is inducing, and
    /// when [`GpSettings::optimize`] is off (it moves the hyperparameters too).
    pub optimize_inducing: bool,
    /// Relative jitter on Kmm's diagonal ([`KMM_JITTER`]).
    pub jitter: f64,
}

impl SparseSettings {
    pub fn new(inducing: usize) -> Self {
        SparseSettings {
            inducing,
            optimize_inducing: false,
            jitter: KMM_JITTER,
        }
    }
}

/// What moving the inducing points did ([`SparseSettings::optimize_inducing`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InducingOptimization {
    /// The bound with the k-means++ points, at the hyperparameters optimised for them.
    pub bound_before: f64,
    pub iterations: usize,
    pub evaluations: usize,
    pub termination: Termination,
}

/// Maximises the bound over θ and the inducing points together, from θ (the optimum for
/// the fixed points) and Z. Returns the new θ and Z and what the search did.
fn move_inducing(
    prep: &Prepared,
    settings: &GpSettings,
    theta: &[f64],
    z: &Inputs,
    jitter: f64,
) -> Result<(Vec<f64>, Inputs, InducingOptimization), GpError> {
    let (mut bounds, _) = prep.bounds_and_start();
    let p = theta.len();
    debug_assert_eq!(p, bounds.len());
    let (n, dim) = (prep.x.len(), z.dim());
    // Each coordinate within the training range widened by that range on either side: a
    // point further out is near no data, and only its distance from the rest still
    // moves the bound.
    let range: Vec<(f64, f64)> = (0..dim)
        .map(|d| {
            let (lo, hi) = (0..n).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), i| {
                let v = prep.x.row(i)[d];
                (lo.min(v), hi.max(v))
            });
            let w = if hi > lo { hi - lo } else { 1.0 };
            (lo - w, hi + w)
        })
        .collect();
    for _ in 0..z.len() {
        bounds.extend_from_slice(&range);
    }
    let mut start = theta.to_vec();
    start.extend_from_slice(z.values());
    let per_point = 1.0 / n as f64;
    // The search's first evaluation is at the start (inside the box): the bound before.
    let mut bound_before = None;
    let objective = |t: &[f64]| {
        let (th, coords) = t.split_at(p);
        let points = Inputs::new(coords.to_vec(), dim).ok()?;
        evaluate(
            &prep.kernel,
            prep.fixed_noise,
            th,
            &prep.x,
            &prep.y,
            &points,
            jitter,
            Gradient::ThetaAndInducing,
        )
        .ok()
        .map(|e| {
            bound_before.get_or_insert(e.bound);
            (
                -e.bound * per_point,
                e.gradient.into_iter().map(|g| -g * per_point).collect(),
            )
        })
    };
    let best = minimize(objective, &start, &bounds, &settings.optimizer)
        .ok_or(GpError::OptimisationFailed { starts: 1 })?;
    let bound_before = bound_before.expect("the start was evaluated");
    let (th, coords) = best.x.split_at(p);
    Ok((
        th.to_vec(),
        Inputs::new(coords.to_vec(), dim)?,
        InducingOptimization {
            bound_before,
            iterations: best.iterations,
            evaluations: best.evaluations,
            termination: best.termination,
        },
    ))
}

impl SparseGp {
    /// Fits with `inducing` points (all training points if `inducing` ≥ n). The noise is
    /// always part of the model here; a white-noise kernel term is refused.
    pub fn fit(
        inputs: &Inputs,
        targets: &[f64],
        settings: &GpSettings,
        inducing: usize,
    ) -> Result<Self, GpError> {
        Self::fit_sparse(
            inputs,
            targets,
            settings,
            &SparseSettings::new(inducing),
            &|_, _| {},
        )
    }

    pub fn fit_observed(
        inputs: &Inputs,
        targets: &[f64],
        settings: &GpSettings,
        inducing: usize,
        on_start: &(dyn Fn(usize, usize) + Sync),
    ) -> Result<Self, GpError> {
        Self::fit_sparse(
            inputs,
            targets,
            settings,
            &SparseSettings::new(inducing),
            on_start,
        )
    }

    /// As [`SparseGp::fit_observed`] with another relative jitter on Kmm's diagonal.
    pub fn fit_with_jitter(
        inputs: &Inputs,
        targets: &[f64],
        settings: &GpSettings,
        inducing: usize,
        jitter: f64,
        on_start: &(dyn Fn(usize, usize) + Sync),
    ) -> Result<Self, GpError> {
        let sparse = SparseSettings {
            jitter,
            ..SparseSettings::new(inducing)
        };
        Self::fit_sparse(inputs, targets, settings, &sparse, on_start)
    }

    /// Fits as `sparse` says; `on_start` is told as each hyperparameter start finishes.
    pub fn fit_sparse(
        inputs: &Inputs,
        targets: &[f64],
        settings: &GpSettings,
        sparse: &SparseSettings,
        on_start: &(dyn Fn(usize, usize) + Sync),
    ) -> Result<Self, GpError> {
        let (inducing, jitter) = (sparse.inducing, sparse.jitter);
        if settings
            .kernel
            .spec()
            .split(['+', '*'])
            .any(|t| t == "white")
        {
            return Err(GpError::InvalidSettings(
                "a sparse GP takes its noise from the likelihood: drop `white` from the kernel"
                    .into(),
            ));
        }
        if inducing == 0 {
            return Err(GpError::InvalidSettings(
                "at least one inducing point is needed".into(),
            ));
        }
        let mut prep = Prepared::new(inputs, targets, settings)?;
        // One start unless restarts are asked for: every evaluation costs O(n m²), and a
        // second start on the other core halves the speed of the first (measured: 24 s →
        // 46 s at n = 100 000).
        prep.given_theta = None;
        let n = prep.x.len();
        let mut z = if inducing >= n {
            prep.x.clone()
        } else {
            prep.x.select(&kmeans_pp(&prep.x, inducing, settings.seed))
        };
        // The bound per training point: its size no longer grows with n, so the
        // optimiser's gradient and progress tolerances mean the same at n = 1000 and
        // n = 100 000 (with the raw bound, 1e5 points took 282 evaluations).
        let per_point = 1.0 / n as f64;
        let result = search(&prep, settings, on_start, &|t| {
            evaluate(
                &prep.kernel,
                prep.fixed_noise,
                t,
                &prep.x,
                &prep.y,
                &z,
                jitter,
                Gradient::Theta,
            )
            .ok()
            .map(|e| {
                (
                    -e.bound * per_point,
                    e.gradient.into_iter().map(|g| -g * per_point).collect(),
                )
            })
        });
        let (mut theta, mut report) = result?;
        if let Some(r) = report.as_mut() {
            for v in r.start_lml.iter_mut().flatten() {
                *v *= n as f64;
            }
        }
        let mut inducing_optimization = None;
        if sparse.optimize_inducing && settings.optimize && inducing < n {
            let (t, moved, record) = move_inducing(&prep, settings, &theta, &z, jitter)?;
            theta = t;
            z = moved;
            inducing_optimization = Some(record);
        }
        release_buffers();
        let e = evaluate(
            &prep.kernel,
            prep.fixed_noise,
            &theta,
            &prep.x,
            &prep.y,
            &z,
            jitter,
            Gradient::None,
        )?;
        let (kernel, noise) = split_theta(&prep.kernel, prep.fixed_noise, &theta)?;
        Ok(SparseGp {
            kernel,
            noise_variance: noise,
            scaler: prep.scaler,
            target_mean: prep.target_mean,
            target_scale: prep.target_scale,
            inducing: z,
            jitter,
            bound: e.bound,
            report,
            inducing_optimization,
            n_train: n,
            alpha: e.alpha,
            l_kmm: col_major(&e.l_kmm),
            l_b: col_major(&e.l_b),
        })
    }

    pub fn kernel(&self) -> &Kernel {
        &self.kernel
    }
    /// σn² on the normalised target scale.
    pub fn noise_variance(&self) -> f64 {
        self.noise_variance
    }
    pub fn noise_variance_in_target_units(&self) -> f64 {
        self.noise_variance * self.target_scale * self.target_scale
    }
    /// The variational lower bound on the log marginal likelihood (normalised targets).
    pub fn bound(&self) -> f64 {
        self.bound
    }
    pub fn optimization(&self) -> Option<&OptimizationReport> {
        self.report.as_ref()
    }
    pub fn n_inducing(&self) -> usize {
        self.inducing.len()
    }
    /// What moving the inducing points did, if they were moved.
    pub fn inducing_optimization(&self) -> Option<&InducingOptimization> {
        self.inducing_optimization.as_ref()
    }
    /// The inducing points in the model's scaled input space (where the kernel sees
    /// them).
    pub fn inducing_points_scaled(&self) -> &Inputs {
        &self.inducing
    }
    /// The inducing points in the units of the training inputs.
    pub fn inducing_points(&self) -> Inputs {
        let d = self.inducing.dim();
        let values = self
            .inducing
            .values()
            .chunks(d)
            .flat_map(|row| {
                row.iter()
                    .zip(&self.scaler.offset)
                    .zip(&self.scaler.scale)
                    .map(|((v, o), s)| v * s + o)
            })
            .collect();
        Inputs::new(values, d).expect("same shape")
    }
    pub fn n_train(&self) -> usize {
        self.n_train
    }
    pub fn jitter(&self) -> f64 {
        self.jitter
    }
    /// θ: kernel θ, then ln σn².
    pub fn theta(&self) -> Vec<f64> {
        let mut t = self.kernel.theta();
        t.push(self.noise_variance.ln());
        t
    }

    /// The bound and its gradient at θ on the given training data (for tests).
    pub fn bound_at(
        &self,
        inputs: &Inputs,
        targets: &[f64],
        theta: &[f64],
    ) -> Result<(f64, Vec<f64>), GpError> {
        self.bound_with(inputs, targets, theta, &self.inducing, Gradient::Theta)
    }

    /// The bound at θ with the inducing points `inducing` (in the scaled input space of
    /// [`SparseGp::inducing_points_scaled`]), and its gradient: θ's part, then the
    /// points' coordinates point by point (for tests).
    pub fn bound_with_inducing_at(
        &self,
        inputs: &Inputs,
        targets: &[f64],
        theta: &[f64],
        inducing: &Inputs,
    ) -> Result<(f64, Vec<f64>), GpError> {
        self.bound_with(inputs, targets, theta, inducing, Gradient::ThetaAndInducing)
    }

    fn bound_with(
        &self,
        inputs: &Inputs,
        targets: &[f64],
        theta: &[f64],
        inducing: &Inputs,
        gradient: Gradient,
    ) -> Result<(f64, Vec<f64>), GpError> {
        if inducing.dim() != self.inducing.dim() {
            return Err(GpError::DimensionMismatch {
                expected: self.inducing.dim(),
                got: inducing.dim(),
            });
        }
        let x = self.scaler.transform(inputs);
        let y: Vec<f64> = targets
            .iter()
            .map(|v| (v - self.target_mean) / self.target_scale)
            .collect();
        let e = evaluate(
            &self.kernel,
            None,
            theta,
            &x,
            &y,
            inducing,
            self.jitter,
            gradient,
        )?;
        Ok((e.bound, e.gradient))
    }

    /// `inputs` and `targets`, checked, on the model's scales: the inputs scaled, the
    /// targets normalised.
    fn training_data(
        &self,
        inputs: &Inputs,
        targets: &[f64],
    ) -> Result<(Inputs, Vec<f64>), GpError> {
        if inputs.dim() != self.inducing.dim() {
            return Err(GpError::DimensionMismatch {
                expected: self.inducing.dim(),
                got: inputs.dim(),
            });
        }
        if targets.len() != inputs.len() {
            return Err(GpError::LengthMismatch {
                inputs: inputs.len(),
                targets: targets.len(),
            });
        }
        inputs.check_finite()?;
        let y = targets
            .iter()
            .map(|v| (v - self.target_mean) / self.target_scale)
            .collect();
        Ok((self.scaler.transform(inputs), y))
    }

    /// Leave-block-out predictions of the training targets `targets` at `inputs` (this
    /// model's training data: a sparse model does not keep it), in target units: for each
    /// noise variance σn² in `noise_variances` (normalised scale) and each row, the mean
    /// of its target given the targets outside its block and outside `margin` rows
    /// either side of it, with this model's kernel and inducing points. The blocks must
    /// be consecutive ranges that cover the rows in order (see
    /// [`crate::GaussianProcess::leave_blocks_out`]).
    ///
    /// The VFE mean is that of Bayesian linear regression on the features
    /// φ(x) = L⁻¹k_m(x) (LLᵀ = Kmm), weights w ~ N(0, I): w = (σn²I + ΦᵀΦ)⁻¹Φᵀy. Leaving
    /// out rows C takes Φ_CᵀΦ_C and Φ_Cᵀy_C from the sums, so each block and noise
    /// costs one m × m factorisation beside the O(n m²) of the features, once. Inducing
    /// points moved by the bound ([`SparseSettings::optimize_inducing`]) were moved with
    /// every row's target in view.
    pub fn leave_blocks_out(
        &self,
        inputs: &Inputs,
        targets: &[f64],
        blocks: &[Range<usize>],
        margin: usize,
        noise_variances: &[f64],
    ) -> Result<Vec<Vec<f64>>, GpError> {
        let (x, y) = self.training_data(inputs, targets)?;
        let (m, n) = (self.inducing.len(), x.len());
        check_blocks(blocks, n)?;
        // Φᵀ = L⁻¹Kmn, m × n.
        let mut phi_t = vec![0.0; m * n];
        kmn_into(&self.kernel, &self.inducing, &x, &mut phi_t);
        let l = MatRef::from_column_major_slice(&self.l_kmm, m, m);
        solve_lower_triangular_in_place(
            l,
            MatMut::from_column_major_slice_mut(&mut phi_t, m, n),
            Par::rayon(0),
        );
        let phi_t = MatRef::from_column_major_slice(&phi_t, m, n);
        let yv = MatRef::from_column_major_slice(&y, n, 1);
        let gram_of = |r: &Range<usize>| {
            let a = phi_t.subcols(r.start, r.len());
            (a * a.transpose(), a * yv.subrows(r.start, r.len()))
        };
        let (gram, phi_y) = gram_of(&(0..n));
        let parts: Vec<(Mat<f64>, Mat<f64>)> = blocks
            .par_iter()
            .map(|b| gram_of(&with_margin(b, margin, n)))
            .collect();
        let mut out = Vec::with_capacity(noise_variances.len());
        for &noise in noise_variances {
            check_noise(noise)?;
            let predicted: Vec<Result<Vec<f64>, GpError>> = blocks
                .par_iter()
                .zip(&parts)
                .map(|(r, (g, v))| {
                    let a = Mat::from_fn(m, m, |i, j| {
                        gram[(i, j)] - g[(i, j)] + if i == j { noise } else { 0.0 }
                    });
                    let w = a
                        .llt(Side::Lower)
                        .map_err(|_| GpError::NotPositiveDefinite { jitter: noise })?
                        .solve(&phi_y - v);
                    let mean = phi_t.subcols(r.start, r.len()).transpose() * &w;
                    Ok((0..r.len())
                        .map(|i| mean[(i, 0)] * self.target_scale + self.target_mean)
                        .collect())
                })
                .collect();
            let mut all = Vec::with_capacity(n);
            for p in predicted {
                all.extend(p?);
            }
            out.push(all);
        }
        Ok(out)
    }

    /// This model with the noise variance σn² (normalised scale) set to `noise`, its kernel
    /// and inducing points kept, refitted on its training data `inputs`, `targets`: the
    /// bound at the new σn². The search's report is kept as it was.
    pub fn with_noise_variance(
        &self,
        inputs: &Inputs,
        targets: &[f64],
        noise: f64,
    ) -> Result<Self, GpError> {
        check_noise(noise)?;
        let (x, y) = self.training_data(inputs, targets)?;
        let mut theta = self.kernel.theta();
        theta.push(noise.ln());
        let e = evaluate(
            &self.kernel,
            None,
            &theta,
            &x,
            &y,
            &self.inducing,
            self.jitter,
            Gradient::None,
        )?;
        release_buffers();
        Ok(SparseGp {
            noise_variance: noise,
            bound: e.bound,
            n_train: x.len(),
            alpha: e.alpha,
            l_kmm: col_major(&e.l_kmm),
            l_b: col_major(&e.l_b),
            ..self.clone()
        })
    }

    /// Posterior mean and (if asked) variance at `x`: mean k*ᵀα, variance
    /// k** − k*ᵀ(Kmm⁻¹ − P⁻¹)k*, computed in parallel batches.
    pub fn predict(&self, x: &Inputs, with_variance: bool) -> Result<Prediction, GpError> {
        if x.dim() != self.inducing.dim() {
            return Err(GpError::DimensionMismatch {
                expected: self.inducing.dim(),
                got: x.dim(),
            });
        }
        x.check_finite()?;
        let q = self.scaler.transform(x);
        let m = self.inducing.len();
        let count = q.len();
        let l = MatRef::from_column_major_slice(&self.l_kmm, m, m);
        let lb = MatRef::from_column_major_slice(&self.l_b, m, m);
        let batch = (524_288 / m.max(1)).clamp(16, 4096);
        let s2 = self.target_scale * self.target_scale;
        let work = |start: usize, mean: &mut [f64], var: &mut [f64]| {
            let b = mean.len();
            let mut kbuf = vec![0.0; m * b];
            cross_into(
                &self.kernel,
                &self.inducing,
                &q,
                start..start + b,
                &mut kbuf,
            );
            for (c, col) in kbuf.chunks(m).enumerate() {
                mean[c] = dot(col, &self.alpha) * self.target_scale + self.target_mean;
            }
            let mut k = MatMut::from_column_major_slice_mut(&mut kbuf, m, b);
            if !var.is_empty() {
                solve_lower_triangular_in_place(l, k.as_mut(), Par::Seq);
                let a2: Vec<f64> = (0..b)
                    .map(|c| (0..m).map(|i| k[(i, c)] * k[(i, c)]).sum())
                    .collect();
                solve_lower_triangular_in_place(lb, k.as_mut(), Par::Seq);
                for c in 0..b {
                    let qr = q.row(start + c);
                    let back: f64 = (0..m).map(|i| k[(i, c)] * k[(i, c)]).sum();
                    var[c] = (self.kernel.eval(qr, qr, false) - a2[c] + back).max(0.0) * s2;
                }
            }
        };
        Ok(predict_in_batches(count, batch, with_variance, &work))
    }
}
