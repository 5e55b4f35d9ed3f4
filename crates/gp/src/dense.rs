//! Cholesky factor and inverse of small symmetric positive definite matrices.
//!
//! An exact fit's likelihood evaluation factorises K and forms K⁻¹ for the gradient. At
//! the paper's sizes (n ≈ 100) faer's blocked routines spend most of their time in
//! recursion and dispatch (its triangular inverse recurses down to 2 × 2 blocks). On a
//! 2-core AVX2 machine (AMD EPYC), at n = 96, in three runs of a scratch timing, faer
//! took 32–38 µs for the factor and 76–94 µs for the inverse; the loops below took
//! 13–23 and 35–60 µs in the same runs, agreeing with faer to ~1e-13. Past
//! [`SMALL_MAX`] faer's cache blocking wins and it is used instead.
//!
//! Every step is one register-blocked product, [`nt_block`]: an 8 × 4 block of
//! Σₖ X[i, k]·Y[j, k] over columns k of two column-major matrices, eight vector
//! accumulators that LLVM keeps in registers. Matrices whose order is not a multiple of
//! 8 are worked on padded with an identity block, which leaves their factor and inverse
//! unchanged in the leading n × n block.

use std::ops::Range;

use crate::model::{dot, give_back, take_scratch};

/// Largest order given to these routines. Factor and inverse timed alone on the same
/// matrices, in two runs (this machine is noisy): at n = 200, 0.60 and 0.37 ms here
/// against faer's 0.65 and 0.43; at 232 and 256 each won one run; at 280 faer won both
/// (1.54 and 1.22 ms against 1.56 and 1.61). Past the L2 cache (a 256 × 256 matrix is
/// 512 kB) faer's cache blocking is what counts.
pub(crate) const SMALL_MAX: usize = 200;

const ROWS: usize = 8;
const COLS: usize = 4;

/// Σₖ X[i0 + r, k]·Y[j0 + c, k] over `ks`, for r < 8 and c < 4, as `acc[c][r]`; X and Y
/// are column-major with leading dimension `ld`.
#[inline(always)]
fn nt_block(
    x: &[f64],
    y: &[f64],
    ld: usize,
    i0: usize,
    j0: usize,
    ks: Range<usize>,
) -> [[f64; ROWS]; COLS] {
    let mut acc = [[0.0; ROWS]; COLS];
    for k in ks {
        let xs: &[f64; ROWS] = x[k * ld + i0..k * ld + i0 + ROWS].try_into().unwrap();
        let ys: &[f64; COLS] = y[k * ld + j0..k * ld + j0 + COLS].try_into().unwrap();
        for c in 0..COLS {
            for r in 0..ROWS {
                acc[c][r] = xs[r].mul_add(ys[c], acc[c][r]);
            }
        }
    }
    acc
}

fn padded_order(n: usize) -> usize {
    n.div_ceil(ROWS) * ROWS
}

/// Copies the lower triangle of the n × n matrix `a` into an np × np buffer and puts
/// an identity in the padding.
fn pad_lower(a: &[f64], n: usize, np: usize) -> Vec<f64> {
    let mut p = vec![0.0; np * np];
    for j in 0..n {
        p[j * np + j..j * np + n].copy_from_slice(&a[j * n + j..(j + 1) * n]);
    }
    for j in n..np {
        p[j * np + j] = 1.0;
    }
    p
}

/// Copies the lower triangle of the leading n × n block of the np × np `p` into `a`.
fn unpad_lower(p: &[f64], np: usize, a: &mut [f64], n: usize) {
    for j in 0..n {
        a[j * n + j..(j + 1) * n].copy_from_slice(&p[j * np + j..j * np + n]);
    }
}

/// Overwrites the lower triangle of the n × n column-major `a` with its Cholesky factor
/// L (A = L Lᵀ; only the lower triangle of A is read). Returns false if A is not
/// numerically positive definite (a pivot not positive or not finite). Entries above
/// the diagonal may be overwritten with unspecified values.
pub(crate) fn cholesky_lower(a: &mut [f64], n: usize) -> bool {
    debug_assert!(a.len() >= n * n);
    let np = padded_order(n);
    if np == n {
        return cholesky_padded(a, n);
    }
    let mut p = pad_lower(a, n, np);
    let ok = cholesky_padded(&mut p, np);
    if ok {
        unpad_lower(&p, np, a, n);
    }
    ok
}

/// Left-looking Cholesky by panels of four columns; `n` is a multiple of 8.
fn cholesky_padded(a: &mut [f64], n: usize) -> bool {
    for j0 in (0..n).step_by(COLS) {
        // Row blocks start at a multiple of 8, so for half the panels the first block
        // also covers four rows above the diagonal: they receive unused values.
        let r0 = j0 & !(ROWS - 1);
        if j0 > 0 {
            for i0 in (r0..n).step_by(ROWS) {
                let acc = nt_block(a, a, n, i0, j0, 0..j0);
                for (c, acc_c) in acc.iter().enumerate() {
                    let col = &mut a[(j0 + c) * n + i0..(j0 + c) * n + i0 + ROWS];
                    for (v, s) in col.iter_mut().zip(acc_c) {
                        *v -= s;
                    }
                }
            }
        }
        for c in 0..COLS {
            let j = j0 + c;
            for cp in 0..c {
                let jp = j0 + cp;
                let f = a[jp * n + j];
                let (left, right) = a.split_at_mut(j * n);
                for (d, s) in right[j..n].iter_mut().zip(&left[jp * n + j..(jp + 1) * n]) {
                    *d = (-f).mul_add(*s, *d);
                }
            }
            let d = a[j * n + j];
            if !(d > 0.0) || !d.is_finite() {
                return false;
            }
            let d = d.sqrt();
            a[j * n + j] = d;
            let inv = 1.0 / d;
            for v in &mut a[j * n + j + 1..(j + 1) * n] {
                *v *= inv;
            }
        }
    }
    true
}

/// Overwrites `b` with (L Lᵀ)⁻¹ b, by forward and back substitution with the factor
/// that [`cholesky_lower`] made.
pub(crate) fn solve_with_cholesky(l: &[f64], n: usize, b: &mut [f64]) {
    for j in 0..n {
        let bj = b[j] / l[j * n + j];
        b[j] = bj;
        for (bi, lij) in b[j + 1..n].iter_mut().zip(&l[j * n + j + 1..(j + 1) * n]) {
            *bi = (-bj).mul_add(*lij, *bi);
        }
    }
    for i in (0..n).rev() {
        let below = dot(&l[i * n + i + 1..(i + 1) * n], &b[i + 1..n]);
        b[i] = (b[i] - below) / l[i * n + i];
    }
}

/// Writes the lower triangle of (L Lᵀ)⁻¹ into the n × n column-major `out`, from the
/// factor L that [`cholesky_lower`] made (only its lower triangle is read). Entries of
/// `out` above the diagonal may be overwritten.
pub(crate) fn inverse_from_cholesky(l: &[f64], n: usize, out: &mut [f64]) {
    debug_assert!(l.len() >= n * n && out.len() >= n * n);
    let np = padded_order(n);
    let mut t = take_scratch(np * np);
    if np == n {
        transposed_inverse(l, n, &mut t);
        gram_lower(&t, n, out);
    } else {
        transposed_inverse(&pad_lower(l, n, np), np, &mut t);
        let mut w = vec![0.0; np * np];
        gram_lower(&t, np, &mut w);
        unpad_lower(&w, np, out, n);
    }
    give_back(t);
}

/// Writes T = (L⁻¹)ᵀ into `t` (column-major; `n` a multiple of 8): T[i, k] for k ≥ i,
/// and zeros for k < i from the start of i's 8-row block, the only entries that
/// [`gram_lower`] and the later panels read. What `t` held before is never read, so it
/// needs no zeroing.
///
/// Column panel by column panel of L⁻¹, each row block is the panel's right-hand side
/// less what the rows above contribute, times the inverse of L's 8 × 8 diagonal block.
fn transposed_inverse(l: &[f64], n: usize, t: &mut [f64]) {
    let diag_inv: Vec<[[f64; ROWS]; ROWS]> = (0..n / ROWS)
        .map(|b| diagonal_block_inverse(l, n, b * ROWS))
        .collect();
    for j0 in (0..n).step_by(COLS) {
        let r0 = j0 & !(ROWS - 1);
        for i0 in (r0..n).step_by(ROWS) {
            // Rows j0..i0 of the panel are done; the panel is zero above row j0.
            // black_box: inlined next to the transposing code below, the product was
            // vectorised across c instead of r, with lane permutes in its inner loop
            // (seen in `perf annotate`); the fit ran ~4 % slower that way.
            let acc = std::hint::black_box(nt_block(l, t, n, i0, j0, j0..i0));
            let d = &diag_inv[i0 / ROWS];
            let mut m = [[0.0; ROWS]; COLS];
            for c in 0..COLS {
                let mut b = [0.0; ROWS];
                for r in 0..ROWS {
                    b[r] = -acc[c][r];
                }
                if i0 == r0 {
                    b[j0 + c - i0] += 1.0;
                }
                // Kept in a local array: accumulated in m[c] directly, LLVM spilled it
                // and used scalar instructions (the inverse ran 2 × slower).
                let mut mc = [0.0; ROWS];
                for q in 0..ROWS {
                    for r in 0..ROWS {
                        mc[r] = d[q][r].mul_add(b[q], mc[r]);
                    }
                }
                m[c] = mc;
            }
            for r in 0..ROWS {
                let row = &mut t[(i0 + r) * n + j0..(i0 + r) * n + j0 + COLS];
                for (c, v) in row.iter_mut().enumerate() {
                    *v = m[c][r];
                }
            }
        }
    }
}

/// Columns of the inverse of the lower-triangular 8 × 8 block of L at (o, o).
fn diagonal_block_inverse(l: &[f64], n: usize, o: usize) -> [[f64; ROWS]; ROWS] {
    let mut inv = [[0.0; ROWS]; ROWS];
    for (q, col) in inv.iter_mut().enumerate() {
        for r in q..ROWS {
            let mut v = if r == q { 1.0 } else { 0.0 };
            for s in q..r {
                v -= l[(o + s) * n + o + r] * col[s];
            }
            col[r] = v / l[(o + r) * n + o + r];
        }
    }
    inv
}

/// Lower triangle of T Tᵀ for T upper triangular, of which only the upper triangle and
/// the zeros below the diagonal within each 8-row block are read (what
/// [`transposed_inverse`] writes): with T = (L⁻¹)ᵀ that is L⁻ᵀL⁻¹ = (L Lᵀ)⁻¹.
fn gram_lower(t: &[f64], n: usize, out: &mut [f64]) {
    for j0 in (0..n).step_by(COLS) {
        let r0 = j0 & !(ROWS - 1);
        for i0 in (r0..n).step_by(ROWS) {
            // T[i, k] = 0 for k < i, so the sum starts at the block's first row.
            let acc = nt_block(t, t, n, i0, j0, i0..n);
            for (c, acc_c) in acc.iter().enumerate() {
                out[(j0 + c) * n + i0..(j0 + c) * n + i0 + ROWS].copy_from_slice(acc_c);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::release_buffers;
    use faer::linalg::solvers::DenseSolveCore;
    use faer::MatRef;
    use rand::rngs::StdRng;
    use rand::{RngExt, SeedableRng};

    /// A random SPD matrix B Bᵀ + n I (column-major, full), well enough conditioned
    /// that faer's and these routines' results agree to ~1e-13.
    fn spd(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = StdRng::seed_from_u64(seed);
        let b: Vec<f64> = (0..n * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut a = vec![0.0; n * n];
        for j in 0..n {
            for i in 0..n {
                let s: f64 = (0..n).map(|k| b[k * n + i] * b[k * n + j]).sum();
                a[j * n + i] = s + if i == j { n as f64 } else { 0.0 };
            }
        }
        a
    }

    /// Largest difference over the lower triangles, relative to max(|b|, 1); infinite
    /// if `a` holds a NaN (which `f64::max` would pass over).
    fn max_lower_difference(a: &[f64], b: MatRef<'_, f64>, n: usize) -> f64 {
        let mut d = 0.0f64;
        for j in 0..n {
            for i in j..n {
                let e = (a[j * n + i] - b[(i, j)]).abs() / b[(i, j)].abs().max(1.0);
                if !e.is_finite() {
                    return f64::INFINITY;
                }
                d = d.max(e);
            }
        }
        d
    }

    #[test]
    fn factor_and_inverse_match_faer_at_every_padding() {
        for n in (1..=41).chain([96, 100, 129, SMALL_MAX]) {
            let a = spd(n, n as u64);
            let reference = MatRef::from_column_major_slice(&a, n, n)
                .llt(faer::Side::Lower)
                .unwrap();
            let mut l = a.clone();
            assert!(cholesky_lower(&mut l, n), "n = {n}");
            let dl = max_lower_difference(&l, reference.L(), n);
            assert!(dl < 1e-13, "n = {n}: factor differs by {dl:e}");
            let mut w = vec![f64::NAN; n * n];
            // The scratch buffer comes from this thread's pool: with only a NaN one
            // there, a NaN in the result would show an entry read before written.
            release_buffers();
            give_back(vec![f64::NAN; padded_order(n).pow(2)]);
            inverse_from_cholesky(&l, n, &mut w);
            let dw = max_lower_difference(&w, reference.inverse().as_ref(), n);
            // The entries of A⁻¹ are ~1/n; the tolerance is relative to 1 (see above).
            assert!(dw < 1e-13, "n = {n}: inverse differs by {dw:e}");
        }
    }

    #[test]
    fn solves_match_the_inverse_applied() {
        for n in [1, 5, 8, 96, 101] {
            let a = spd(n, 11 + n as u64);
            let mut l = a.clone();
            assert!(cholesky_lower(&mut l, n));
            let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).sin()).collect();
            let mut x = b.clone();
            solve_with_cholesky(&l, n, &mut x);
            for i in 0..n {
                // A x = b, with A's lower triangle read symmetrically.
                let ax: f64 = (0..n).map(|k| a[i.min(k) * n + i.max(k)] * x[k]).sum();
                assert!(
                    (ax - b[i]).abs() < 1e-12,
                    "n = {n}, row {i}: {ax} against {}",
                    b[i]
                );
            }
        }
    }

    #[test]
    fn inverse_times_matrix_is_the_identity() {
        let n = 37;
        let a = spd(n, 7);
        let mut l = a.clone();
        assert!(cholesky_lower(&mut l, n));
        let mut w = vec![0.0; n * n];
        inverse_from_cholesky(&l, n, &mut w);
        let sym = |m: &[f64], i: usize, j: usize| m[i.min(j) * n + i.max(j)];
        for i in 0..n {
            for j in 0..n {
                let v: f64 = (0..n).map(|k| sym(&w, i, k) * a[j * n + k]).sum();
                let expected = if i == j { 1.0 } else { 0.0 };
                assert!((v - expected).abs() < 1e-12, "({i}, {j}): {v}");
            }
        }
    }

    #[test]
    fn rejects_matrices_that_are_not_positive_definite() {
        // Eigenvalues 3 and −1.
        assert!(!cholesky_lower(&mut [1.0, 2.0, 2.0, 1.0], 2));
        let n = 20;
        let mut a = spd(n, 3);
        a[12 * n + 12] = -1e6;
        assert!(!cholesky_lower(&mut a, n));
        let mut a = spd(n, 3);
        a[5 * n + 9] = f64::NAN;
        assert!(!cholesky_lower(&mut a, n));
        // Singular: a repeated column.
        let n = 16;
        let mut a = vec![1.0; n * n];
        assert!(!cholesky_lower(&mut a, n));
    }
}
