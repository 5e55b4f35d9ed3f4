//! Kernel values and gradients for many point pairs at once.
//!
//! [`Kernel::eval_with_gradient`] walks the kernel's tree once per pair; at the paper's
//! n = 96 that walk, not the arithmetic, was most of a likelihood evaluation (measured:
//! 58 % of a fit in the per-pair calls and their `exp`). Here the per-pair quantities
//! (squared distance, per-dimension squared differences, dot product) are computed once
//! per block of pairs, and every kernel node then runs one tight loop over the block.
//! The per-pair functions stay the definition; tests check the two against each other.

use std::ops::Range;

use crate::kernel::{exp_neg, matern, MaternNu};
use crate::{Inputs, Kernel};

/// A set of point pairs and what the kernels need of them.
pub(crate) struct PairBlock {
    len: usize,
    sq_dist: Vec<f64>,
    /// Per-dimension squared differences, dimension-major (`dim × len`); empty unless an
    /// ARD kernel needs them.
    diff_sq: Vec<f64>,
    /// Dot products, empty unless a linear kernel needs them.
    dot: Vec<f64>,
    /// Positions of pairs of a training point with itself (where white noise applies).
    same: Vec<usize>,
    need: Needs,
}

/// Which per-pair quantities a kernel reads beyond the squared distance.
#[derive(Clone, Copy, Default)]
struct Needs {
    diff_sq: bool,
    dot: bool,
}

fn needs(kernel: &Kernel) -> Needs {
    match kernel {
        Kernel::RbfArd { .. } => Needs {
            diff_sq: true,
            dot: false,
        },
        Kernel::Linear { .. } | Kernel::Polynomial { .. } => Needs {
            diff_sq: false,
            dot: true,
        },
        Kernel::Sum(a, b) | Kernel::Product(a, b) => {
            let (x, y) = (needs(a), needs(b));
            Needs {
                diff_sq: x.diff_sq || y.diff_sq,
                dot: x.dot || y.dot,
            }
        }
        _ => Needs::default(),
    }
}

/// Offset of column `j`'s first pair in the packed lower triangle of an n × n matrix.
pub(crate) fn packed_offset(n: usize, j: usize) -> usize {
    j * n - j * j.saturating_sub(1) / 2
}

impl PairBlock {
    /// Pairs (i, j), i ≥ j, of the lower triangle's columns `cols`, column by column
    /// (the packed order of [`packed_offset`]).
    pub fn lower(kernel: &Kernel, x: &Inputs, cols: Range<usize>) -> PairBlock {
        let n = x.len();
        let len: usize = cols.clone().map(|j| n - j).sum();
        let mut block = PairBlock::empty(kernel, x.dim(), len);
        for j in cols {
            block.same.push(block.sq_dist.len());
            for i in j..n {
                block.push(x.row(i), x.row(j));
            }
        }
        block
    }

    /// Pairs (aᵢ, bⱼ) for every i and j in `cols`, i varying fastest: the columns
    /// `cols` of the cross-covariance K(A, B), column-major. No pair counts as a point
    /// with itself.
    ///
    /// The same numbers as [`PairBlock::push`] for each pair, summed in the same order,
    /// but with the points of `a` dimension by dimension, so that the loops over them
    /// vectorise: the sparse GP's Kmn has n·m pairs (25.6 million at n = 100 000,
    /// m = 256), and pushing them one by one was 15 % of its fit.
    pub fn cross(kernel: &Kernel, a: &Inputs, b: &Inputs, cols: Range<usize>) -> PairBlock {
        let (m, dim) = (a.len(), a.dim());
        debug_assert_eq!(dim, b.dim());
        let len = m * cols.len();
        let mut block = PairBlock::empty(kernel, dim, len);
        let by_dim = by_dimension(a);
        block.sq_dist.resize(len, 0.0);
        if block.need.dot {
            block.dot.resize(len, 0.0);
        }
        for (c, j) in cols.enumerate() {
            let q = b.row(j);
            let at = c * m..(c + 1) * m;
            for (d, (&qd, ad)) in q.iter().zip(by_dim.chunks_exact(m)).enumerate() {
                let sq = &mut block.sq_dist[at.clone()];
                if block.need.diff_sq {
                    let diff = &mut block.diff_sq[d * len..][at.clone()];
                    for ((s, t), &x) in sq.iter_mut().zip(diff).zip(ad) {
                        *t = (x - qd) * (x - qd);
                        *s += *t;
                    }
                } else {
                    for (s, &x) in sq.iter_mut().zip(ad) {
                        *s += (x - qd) * (x - qd);
                    }
                }
                if block.need.dot {
                    for (t, &x) in block.dot[at.clone()].iter_mut().zip(ad) {
                        *t += x * qd;
                    }
                }
            }
        }
        block
    }

    /// A block with room for `len` pairs and only the arrays `kernel` reads.
    fn empty(kernel: &Kernel, dim: usize, len: usize) -> PairBlock {
        let need = needs(kernel);
        PairBlock {
            len,
            sq_dist: Vec::with_capacity(len),
            diff_sq: if need.diff_sq {
                vec![0.0; dim * len]
            } else {
                Vec::new()
            },
            dot: Vec::with_capacity(if need.dot { len } else { 0 }),
            same: Vec::new(),
            need,
        }
    }

    fn push(&mut self, p: &[f64], q: &[f64]) {
        let t = self.sq_dist.len();
        if self.need.diff_sq {
            for (d, (x, y)) in p.iter().zip(q).enumerate() {
                self.diff_sq[d * self.len + t] = (x - y) * (x - y);
            }
        }
        self.sq_dist
            .push(p.iter().zip(q).map(|(x, y)| (x - y) * (x - y)).sum());
        if self.need.dot {
            self.dot.push(p.iter().zip(q).map(|(x, y)| x * y).sum());
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    /// Numbers stored per pair for `kernel` on inputs of `dim` dimensions.
    pub fn numbers_per_pair(kernel: &Kernel, dim: usize) -> usize {
        let need = needs(kernel);
        1 + if need.diff_sq { dim } else { 0 } + usize::from(need.dot)
    }
}

/// The points' coordinates dimension by dimension: `[d·n + i]` is point i's d-th.
pub(crate) fn by_dimension(x: &Inputs) -> Vec<f64> {
    (0..x.dim())
        .flat_map(|d| (0..x.len()).map(move |i| x.row(i)[d]))
        .collect()
}

/// Columns `cols` of K(A, B), column-major, into `out` (`a.len() · cols.len()` numbers).
pub(crate) fn cross_into(
    kernel: &Kernel,
    a: &Inputs,
    b: &Inputs,
    cols: Range<usize>,
    out: &mut [f64],
) {
    let block = PairBlock::cross(kernel, a, b, cols);
    kernel.eval_block(&block, out, None);
}

/// The gradient parts of a sum's or product's two operands.
type SplitGradient<'g> = Option<(&'g mut [f64], &'g mut [f64])>;

/// The two operands of a sum or product: `a` into `k`, `b` into the returned buffer, each
/// with its share of `grad`, which comes back split as (a's, b's).
fn eval_factors<'g>(
    a: &Kernel,
    b: &Kernel,
    block: &PairBlock,
    k: &mut [f64],
    grad: Option<&'g mut [f64]>,
) -> (Vec<f64>, SplitGradient<'g>) {
    let mut kb = vec![0.0; block.len];
    let grads = grad.map(|g| g.split_at_mut(a.n_params() * block.len));
    match grads {
        Some((ga, gb)) => {
            a.eval_block(block, k, Some(&mut *ga));
            b.eval_block(block, &mut kb, Some(&mut *gb));
            (kb, Some((ga, gb)))
        }
        None => {
            a.eval_block(block, k, None);
            b.eval_block(block, &mut kb, None);
            (kb, None)
        }
    }
}

impl Kernel {
    /// k over every pair of `block` into `k`, and, when `grad` is given, ∂k/∂θ into it
    /// parameter by parameter (`grad[q·len + t]` for parameter q and pair t).
    pub(crate) fn eval_block(&self, block: &PairBlock, k: &mut [f64], grad: Option<&mut [f64]>) {
        let m = block.len;
        debug_assert_eq!(k.len(), m);
        let grad = grad.inspect(|g| debug_assert_eq!(g.len(), self.n_params() * m));
        match self {
            Kernel::Constant { value } => {
                k.fill(value.value);
                if let Some(g) = grad {
                    g.fill(value.value);
                }
            }
            Kernel::Rbf { length } => {
                let inv = 1.0 / (length.value * length.value);
                match grad {
                    Some(g) => {
                        for ((kv, gv), &d) in k.iter_mut().zip(g.iter_mut()).zip(&block.sq_dist) {
                            let s = d * inv;
                            *kv = exp_neg(0.5 * s);
                            *gv = *kv * s;
                        }
                    }
                    None => {
                        for (kv, &d) in k.iter_mut().zip(&block.sq_dist) {
                            *kv = exp_neg(0.5 * d * inv);
                        }
                    }
                }
            }
            Kernel::RbfArd { lengths } => {
                let dim = lengths.len();
                debug_assert_eq!(block.diff_sq.len(), dim * m);
                let mut s = vec![0.0; m];
                for (d, l) in lengths.iter().enumerate() {
                    let inv = 1.0 / (l.value * l.value);
                    for (sv, &p) in s.iter_mut().zip(&block.diff_sq[d * m..(d + 1) * m]) {
                        *sv += p * inv;
                    }
                }
                for (kv, &sv) in k.iter_mut().zip(&s) {
                    *kv = exp_neg(0.5 * sv);
                }
                if let Some(g) = grad {
                    for (d, l) in lengths.iter().enumerate() {
                        let inv = 1.0 / (l.value * l.value);
                        let part = &block.diff_sq[d * m..(d + 1) * m];
                        for ((gv, &p), &kv) in g[d * m..(d + 1) * m].iter_mut().zip(part).zip(&*k) {
                            *gv = kv * p * inv;
                        }
                    }
                }
            }
            Kernel::Matern { nu, length } => {
                let inv = 1.0 / length.value;
                let mut g = grad;
                for (t, (kv, &d)) in k.iter_mut().zip(&block.sq_dist).enumerate() {
                    let (value, dv) = matern(*nu, d.sqrt() * inv);
                    *kv = value;
                    if let Some(g) = g.as_deref_mut() {
                        g[t] = dv;
                    }
                }
            }
            Kernel::RationalQuadratic { length, alpha } => {
                let (l, al) = (length.value, alpha.value);
                let scale = 1.0 / (2.0 * al * l * l);
                let mut g = grad;
                for (t, (kv, &d)) in k.iter_mut().zip(&block.sq_dist).enumerate() {
                    let u = d * scale;
                    let base = 1.0 + u;
                    let value = base.powf(-al);
                    *kv = value;
                    if let Some(g) = g.as_deref_mut() {
                        g[t] = value * 2.0 * al * u / base;
                        g[m + t] = value * al * (u / base - base.ln());
                    }
                }
            }
            Kernel::GammaExponential { length, gamma } => {
                let (inv, gm) = (1.0 / length.value, gamma.value);
                let mut g = grad;
                for (t, (kv, &d)) in k.iter_mut().zip(&block.sq_dist).enumerate() {
                    let r = d.sqrt() * inv;
                    if r == 0.0 {
                        *kv = 1.0;
                        if let Some(g) = g.as_deref_mut() {
                            g[t] = 0.0;
                            g[m + t] = 0.0;
                        }
                        continue;
                    }
                    let p = r.powf(gm);
                    let value = exp_neg(p);
                    *kv = value;
                    if let Some(g) = g.as_deref_mut() {
                        g[t] = value * gm * p;
                        g[m + t] = -value * p * r.ln() * gm;
                    }
                }
            }
            Kernel::Linear { sigma0_sq } => {
                let s0 = sigma0_sq.value;
                for (kv, &d) in k.iter_mut().zip(&block.dot) {
                    *kv = s0 + d;
                }
                if let Some(g) = grad {
                    g.fill(s0);
                }
            }
            Kernel::Polynomial { degree } => {
                for (kv, &t) in k.iter_mut().zip(&block.dot) {
                    *kv = t.powi(*degree as i32);
                }
            }
            Kernel::White { noise } => {
                k.fill(0.0);
                for &t in &block.same {
                    k[t] = noise.value;
                }
                if let Some(g) = grad {
                    g.fill(0.0);
                    for &t in &block.same {
                        g[t] = noise.value;
                    }
                }
            }
            Kernel::Sum(a, b) => {
                let (kb, _) = eval_factors(a, b, block, k, grad);
                for (x, y) in k.iter_mut().zip(&kb) {
                    *x += y;
                }
            }
            Kernel::Product(a, b) if matches!(**a, Kernel::Constant { .. }) => {
                // c·k(x, x'), the amplitude of every term of a kernel spec: scaling in
                // place saves a block-sized buffer and two passes over it.
                let Kernel::Constant { value } = &**a else {
                    unreachable!("matched above")
                };
                let c = value.value;
                match grad {
                    Some(g) => {
                        let (ga, gb) = g.split_at_mut(m);
                        b.eval_block(block, k, Some(gb));
                        for v in gb.iter_mut() {
                            *v *= c;
                        }
                        for (kv, gv) in k.iter_mut().zip(ga.iter_mut()) {
                            *kv *= c;
                            *gv = *kv;
                        }
                    }
                    None => {
                        b.eval_block(block, k, None);
                        for v in k.iter_mut() {
                            *v *= c;
                        }
                    }
                }
            }
            Kernel::Product(a, b) => {
                let (kb, grads) = eval_factors(a, b, block, k, grad);
                if let Some((ga, gb)) = grads {
                    for row in ga.chunks_exact_mut(m) {
                        for (x, y) in row.iter_mut().zip(&kb) {
                            *x *= y;
                        }
                    }
                    for row in gb.chunks_exact_mut(m) {
                        for (x, y) in row.iter_mut().zip(&*k) {
                            *x *= y;
                        }
                    }
                }
                for (x, y) in k.iter_mut().zip(&kb) {
                    *x *= y;
                }
            }
        }
    }
}

/// Derivatives of k, pair by pair, with respect to the quantities a [`PairBlock`] holds:
/// ∂k/∂r², ∂k/∂dᵢ² (per dimension, dimension-major; empty unless an ARD kernel reads the
/// squared differences) and ∂k/∂(p·q) (empty unless a linear kernel reads the dot
/// product). The gradient with respect to the first point of a pair (p, q) then follows
/// by the chain rule, ∂k/∂pᵢ = 2(pᵢ − qᵢ)(∂k/∂r² + ∂k/∂dᵢ²) + qᵢ ∂k/∂(p·q), which is how
/// the sparse GP moves its inducing points: every kernel is written once, in these three
/// quantities, instead of once per input dimension.
pub(crate) struct PairGradient {
    pub sq_dist: Vec<f64>,
    pub diff_sq: Vec<f64>,
    pub dot: Vec<f64>,
}

impl PairGradient {
    /// Zeros shaped for `block`.
    pub fn for_block(block: &PairBlock) -> PairGradient {
        let len = block.len;
        PairGradient {
            sq_dist: vec![0.0; len],
            diff_sq: vec![0.0; block.diff_sq.len()],
            dot: vec![0.0; if block.need.dot { len } else { 0 }],
        }
    }

    fn fill(&mut self, v: f64) {
        self.sq_dist.fill(v);
        self.diff_sq.fill(v);
        self.dot.fill(v);
    }

    /// The arrays one after the other, for element-wise updates.
    fn parts_mut(&mut self) -> [&mut Vec<f64>; 3] {
        [&mut self.sq_dist, &mut self.diff_sq, &mut self.dot]
    }

    /// Adds Σⱼ wᵢⱼ ∂k(aᵢ, bⱼ)/∂aᵢ into `out[d·m + i]` (dimension-major) for the pairs of
    /// a [`PairBlock::cross`] block of `b`'s columns `cols`, whose m points `a` come here
    /// dimension by dimension (`a_by_dim[d·m + i]`); `weights` follows the block's pair
    /// order. The loops run over i, so that they vectorise.
    pub fn add_weighted_wrt_first(
        &self,
        a_by_dim: &[f64],
        b: &Inputs,
        cols: Range<usize>,
        weights: &[f64],
        out: &mut [f64],
    ) {
        let dim = b.dim();
        let m = a_by_dim.len() / dim;
        let len = m * cols.len();
        debug_assert_eq!(weights.len(), len);
        debug_assert_eq!(out.len(), m * dim);
        for (c, j) in cols.enumerate() {
            let q = b.row(j);
            let at = c * m..(c + 1) * m;
            let w = &weights[at.clone()];
            let radial = &self.sq_dist[at.clone()];
            for (d, &qd) in q.iter().enumerate() {
                let ad = &a_by_dim[d * m..(d + 1) * m];
                let o = &mut out[d * m..(d + 1) * m];
                if self.diff_sq.is_empty() {
                    for (((o, &w), &r), &x) in o.iter_mut().zip(w).zip(radial).zip(ad) {
                        *o += w * 2.0 * (x - qd) * r;
                    }
                } else {
                    let per_dim = &self.diff_sq[d * len..][at.clone()];
                    for ((((o, &w), &r), &x), &rd) in
                        o.iter_mut().zip(w).zip(radial).zip(ad).zip(per_dim)
                    {
                        *o += w * 2.0 * (x - qd) * (r + rd);
                    }
                }
                if !self.dot.is_empty() {
                    for ((o, &w), &t) in o.iter_mut().zip(w).zip(&self.dot[at.clone()]) {
                        *o += w * t * qd;
                    }
                }
            }
        }
    }
}

impl Kernel {
    /// k over every pair of `block` into `k`, and its derivatives with respect to the
    /// block's pair quantities into `d` (shaped by [`PairGradient::for_block`]).
    ///
    /// Where a kernel's derivative in r² is infinite at r = 0 (Matérn ½, and γ-exponential
    /// with γ < 2: a cusp), it is set to 0 there; it only ever multiplies p − q = 0, so
    /// the gradient with respect to a point is then the one-sided 0 rather than NaN.
    pub(crate) fn eval_block_pair_gradient(
        &self,
        block: &PairBlock,
        k: &mut [f64],
        d: &mut PairGradient,
    ) {
        let m = block.len;
        debug_assert_eq!(k.len(), m);
        if m == 0 {
            return;
        }
        match self {
            Kernel::Constant { .. } | Kernel::White { .. } => {
                self.eval_block(block, k, None);
                d.fill(0.0);
            }
            Kernel::Rbf { length } => {
                let inv = 1.0 / (length.value * length.value);
                for ((kv, dv), &s) in k.iter_mut().zip(&mut d.sq_dist).zip(&block.sq_dist) {
                    *kv = exp_neg(0.5 * s * inv);
                    *dv = -0.5 * inv * *kv;
                }
                d.diff_sq.fill(0.0);
                d.dot.fill(0.0);
            }
            Kernel::RbfArd { lengths } => {
                self.eval_block(block, k, None);
                d.sq_dist.fill(0.0);
                d.dot.fill(0.0);
                for (dim, l) in lengths.iter().enumerate() {
                    let inv = 1.0 / (l.value * l.value);
                    for (dv, &kv) in d.diff_sq[dim * m..(dim + 1) * m].iter_mut().zip(&*k) {
                        *dv = -0.5 * inv * kv;
                    }
                }
            }
            Kernel::Matern { nu, length } => {
                let l = length.value;
                let inv_l2 = 1.0 / (l * l);
                for ((kv, dv), &s) in k.iter_mut().zip(&mut d.sq_dist).zip(&block.sq_dist) {
                    let u = s.sqrt() / l;
                    // dk/dr² = k'(u) / (2ℓ²u), with k'(u)/u written out so that it is
                    // finite at u = 0 for ν = 3/2 and 5/2.
                    let (value, slope) = match nu {
                        MaternNu::Half => {
                            let e = exp_neg(u);
                            (e, if u > 0.0 { -e / (2.0 * u) } else { 0.0 })
                        }
                        MaternNu::ThreeHalves => {
                            let a = 3f64.sqrt() * u;
                            let e = exp_neg(a);
                            ((1.0 + a) * e, -1.5 * e)
                        }
                        MaternNu::FiveHalves => {
                            let a = 5f64.sqrt() * u;
                            let e = exp_neg(a);
                            ((1.0 + a + a * a / 3.0) * e, -5.0 / 6.0 * (1.0 + a) * e)
                        }
                    };
                    *kv = value;
                    *dv = slope * inv_l2;
                }
                d.diff_sq.fill(0.0);
                d.dot.fill(0.0);
            }
            Kernel::RationalQuadratic { length, alpha } => {
                let (l, al) = (length.value, alpha.value);
                let scale = 1.0 / (2.0 * al * l * l);
                for ((kv, dv), &s) in k.iter_mut().zip(&mut d.sq_dist).zip(&block.sq_dist) {
                    let base = 1.0 + s * scale;
                    *kv = base.powf(-al);
                    *dv = -al * scale * *kv / base;
                }
                d.diff_sq.fill(0.0);
                d.dot.fill(0.0);
            }
            Kernel::GammaExponential { length, gamma } => {
                let (inv, gm) = (1.0 / length.value, gamma.value);
                for ((kv, dv), &s) in k.iter_mut().zip(&mut d.sq_dist).zip(&block.sq_dist) {
                    if s == 0.0 {
                        *kv = 1.0;
                        *dv = 0.0;
                        continue;
                    }
                    let p = (s.sqrt() * inv).powf(gm);
                    *kv = exp_neg(p);
                    // k = exp(−ρ^γ), ρ² = r²/ℓ²: dk/dr² = −γ ρ^γ k / (2r²).
                    *dv = -gm * p * *kv / (2.0 * s);
                }
                d.diff_sq.fill(0.0);
                d.dot.fill(0.0);
            }
            Kernel::Linear { .. } => {
                self.eval_block(block, k, None);
                d.sq_dist.fill(0.0);
                d.diff_sq.fill(0.0);
                d.dot.fill(1.0);
            }
            Kernel::Polynomial { degree } => {
                let n = *degree as i32;
                for ((kv, dv), &t) in k.iter_mut().zip(&mut d.dot).zip(&block.dot) {
                    let below = t.powi(n - 1);
                    *kv = below * t;
                    *dv = f64::from(n) * below;
                }
                d.sq_dist.fill(0.0);
                d.diff_sq.fill(0.0);
            }
            Kernel::Sum(a, b) => {
                a.eval_block_pair_gradient(block, k, d);
                let mut kb = vec![0.0; m];
                let mut db = PairGradient::for_block(block);
                b.eval_block_pair_gradient(block, &mut kb, &mut db);
                for (x, y) in k.iter_mut().zip(&kb) {
                    *x += y;
                }
                for (da, db) in d.parts_mut().into_iter().zip(db.parts_mut()) {
                    for (x, y) in da.iter_mut().zip(db.iter()) {
                        *x += y;
                    }
                }
            }
            Kernel::Product(a, b) => {
                a.eval_block_pair_gradient(block, k, d);
                let mut kb = vec![0.0; m];
                let mut db = PairGradient::for_block(block);
                b.eval_block_pair_gradient(block, &mut kb, &mut db);
                // d(ab) = b·da + a·db, pair by pair (the per-dimension array holds
                // one run of the pairs per dimension).
                for (da, db) in d.parts_mut().into_iter().zip(db.parts_mut()) {
                    for (ca, cb) in da.chunks_exact_mut(m).zip(db.chunks_exact(m)) {
                        for ((x, y), (ka, kb)) in ca.iter_mut().zip(cb).zip(k.iter().zip(&kb)) {
                            *x = kb * *x + ka * y;
                        }
                    }
                }
                for (x, y) in k.iter_mut().zip(&kb) {
                    *x *= y;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn points(n: usize, dim: usize) -> Inputs {
        // A fixed, irregular cloud, with one point repeated so that r = 0 off the diagonal
        // is covered too.
        let mut v: Vec<f64> = (0..n * dim)
            .map(|i| ((i as f64 * 0.618_033_988_75).fract() - 0.5) * 2.0)
            .collect();
        v.copy_within(0..dim, dim);
        Inputs::new(v, dim).unwrap()
    }

    /// Every kernel of the crate, alone and combined, at non-default values.
    fn kernels() -> Vec<Kernel> {
        let specs = [
            "rbf",
            "rbf-ard",
            "matern12",
            "matern32",
            "matern52",
            "rq",
            "gamma-exp",
            "linear",
            "poly3",
            "white",
            "rbf+white",
            "rbf*linear+matern32",
            "rbf+poly4",
        ];
        // A product of a sum, which the text form cannot write.
        let nested = Kernel::rational_quadratic(1.0, 1.0)
            .plus(Kernel::rbf_ard(&[0.5, 1.0, 2.0]))
            .times(Kernel::gamma_exponential(1.0, 1.5));
        specs
            .iter()
            .map(|s| Kernel::from_spec(s).unwrap())
            .chain([nested])
            .map(|k| {
                let mut k = k.for_input_dim(3);
                let theta: Vec<f64> = (0..k.n_params()).map(|i| -0.4 + 0.3 * i as f64).collect();
                k.set_theta(&theta).unwrap();
                k
            })
            .collect()
    }

    #[test]
    fn blocks_equal_the_per_pair_definition() {
        let x = points(23, 3);
        let n = x.len();
        for kernel in kernels() {
            let p = kernel.n_params();
            for cols in [0..n, 5..11, 22..23] {
                let block = PairBlock::lower(&kernel, &x, cols.clone());
                let m = block.len();
                let mut k = vec![0.0; m];
                let mut g = vec![0.0; p * m];
                kernel.eval_block(&block, &mut k, Some(&mut g));
                let mut k_only = vec![0.0; m];
                kernel.eval_block(&block, &mut k_only, None);
                let mut t = 0;
                let mut want = vec![0.0; p];
                for j in cols.clone() {
                    for i in j..n {
                        let v = kernel.eval_with_gradient(x.row(i), x.row(j), i == j, &mut want);
                        let tol = 1e-13 * (1.0 + v.abs());
                        assert!((k[t] - v).abs() <= tol, "{} k({i},{j})", kernel.spec());
                        assert!((k_only[t] - v).abs() <= tol, "{} k({i},{j})", kernel.spec());
                        for q in 0..p {
                            let (got, w) = (g[q * m + t], want[q]);
                            assert!(
                                (got - w).abs() <= 1e-13 * (1.0 + w.abs()),
                                "{} ∂k/∂θ{q} at ({i},{j}): {got} against {w}",
                                kernel.spec()
                            );
                        }
                        t += 1;
                    }
                }
                assert_eq!(t, m);
            }
        }
    }

    #[test]
    fn cross_blocks_equal_the_per_pair_definition() {
        let a = points(9, 3);
        let b = points(14, 3);
        for kernel in kernels() {
            let p = kernel.n_params();
            let block = PairBlock::cross(&kernel, &a, &b, 3..10);
            let m = block.len();
            assert_eq!(m, 9 * 7);
            let mut k = vec![0.0; m];
            let mut g = vec![0.0; p * m];
            kernel.eval_block(&block, &mut k, Some(&mut g));
            let mut want = vec![0.0; p];
            for (c, j) in (3..10).enumerate() {
                for i in 0..9 {
                    let t = c * 9 + i;
                    let v = kernel.eval_with_gradient(a.row(i), b.row(j), false, &mut want);
                    assert!(
                        (k[t] - v).abs() <= 1e-13 * (1.0 + v.abs()),
                        "{}",
                        kernel.spec()
                    );
                    for q in 0..p {
                        let (got, w) = (g[q * m + t], want[q]);
                        assert!(
                            (got - w).abs() <= 1e-13 * (1.0 + w.abs()),
                            "{}",
                            kernel.spec()
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn pair_gradients_give_the_gradient_in_the_first_point() {
        // Σⱼ wᵢⱼ ∂k(aᵢ, bⱼ)/∂aᵢ against central differences of the per-pair definition,
        // with uneven weights. At the coinciding pairs (b repeats a's points) the
        // differences are 0 even at a cusp, as the block's convention is.
        let a = points(9, 3);
        let b = points(14, 3);
        let cols = 2..12;
        let h = 1e-6;
        for kernel in kernels() {
            let block = PairBlock::cross(&kernel, &a, &b, cols.clone());
            let len = block.len();
            let mut k = vec![0.0; len];
            let mut d = PairGradient::for_block(&block);
            kernel.eval_block_pair_gradient(&block, &mut k, &mut d);
            let weights: Vec<f64> = (0..len).map(|t| (t as f64 * 0.37).sin() + 0.2).collect();
            let mut got = vec![0.0; 9 * 3];
            d.add_weighted_wrt_first(&by_dimension(&a), &b, cols.clone(), &weights, &mut got);
            let mut want = vec![0.0; 9 * 3];
            for (c, j) in cols.clone().enumerate() {
                for i in 0..9 {
                    let t = c * 9 + i;
                    let (p, q) = (a.row(i), b.row(j));
                    let v = kernel.eval(p, q, false);
                    assert!(
                        (k[t] - v).abs() <= 1e-13 * (1.0 + v.abs()),
                        "{}",
                        kernel.spec()
                    );
                    for dim in 0..3 {
                        let mut up = p.to_vec();
                        let mut down = p.to_vec();
                        up[dim] += h;
                        down[dim] -= h;
                        let fd =
                            (kernel.eval(&up, q, false) - kernel.eval(&down, q, false)) / (2.0 * h);
                        want[dim * 9 + i] += weights[t] * fd;
                    }
                }
            }
            for (idx, (g, w)) in got.iter().zip(&want).enumerate() {
                assert!(
                    (g - w).abs() <= 1e-7 * (1.0 + w.abs()),
                    "{} point {} dimension {}: {g} against {w}",
                    kernel.spec(),
                    idx % 9,
                    idx / 9
                );
            }
        }
    }

    #[test]
    fn packed_offsets_follow_the_columns() {
        let n = 7;
        let mut off = 0;
        for j in 0..n {
            assert_eq!(packed_offset(n, j), off);
            off += n - j;
        }
        assert_eq!(packed_offset(n, n), n * (n + 1) / 2);
    }
}
