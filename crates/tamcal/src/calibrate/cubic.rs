//! The paper's sensor model (Eq. 13) with a per-axis cubic transfer error:
//! Bs = N·S·(h(Bg) + z), hᵢ(b) = b + cᵢ·F·(b/F)³, inverted row by row.
//!
//! A fluxgate's or AMR's response departs from a straight line by odd orders first,
//! symmetrically in the field's sign. The GP of `hybrid` learns what such a departure
//! does to the magnitude in the field it was trained in; as a relative error it grows as
//! the square of the field, which the GP cannot know from a single field. The cubic
//! coefficient is a property of the sensor, so this model carries it to other fields.
//!
//! With one field strength F, a cubic is still told apart from a gain: on the sphere
//! |Bg| = F, b³ = (3/5)F²·b plus a spherical harmonic of degree 3, and the gain takes the
//! first part only; the harmonic determines c, which then fixes how much of the gain
//! was the cubic's.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::ellipsoid::rejected;
use super::linear9::{fit_linear9, gradient_through_gain, inverse_gain, n_matrix};
use super::{
    check_training, Calibrator, Corrected, Correction, EllipsoidMode, Fitted, Method, Model,
    ParametricOptions, TrainingData, VectorModel,
};
use crate::error::{Error, Result};
use crate::linalg::{inverse, mul_vec, norm, Mat3, Vec3};
use crate::lsq::{self, CorrelatedRows, Covariance};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CubicStderr {
    pub offset: Vec3,
    pub scale: Vec3,
    /// Standard errors of N's (xy, xz, yz) entries in place, zero elsewhere.
    pub nonorthogonality: Mat3,
    pub cubic: Vec3,
    /// Where the residuals were correlated in row order: by how much, and whether the
    /// standard errors above come from blocks of consecutive rows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub correlated_rows: Option<CorrelatedRows>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CubicModel {
    /// z, in the data's units (added to h(Bg) before scaling).
    pub offset: Vec3,
    /// Diagonal of S.
    pub scale: Vec3,
    /// N: ones on the diagonal, zeros below.
    pub nonorthogonality: Mat3,
    /// cᵢ of hᵢ(b) = b + cᵢ·F·(b/F)³, dimensionless, F = `field`.
    pub cubic: Vec3,
    pub stderr: Option<CubicStderr>,
    /// `reference`, or `unknown-field` when the magnitude was the ellipsoid's fitted F.
    pub mode: EllipsoidMode,
    /// F: the mean reference, or the ellipsoid's fitted field strength.
    pub field: f64,
    pub residual_rms: f64,
    /// The F statistic of the cubic terms against linear9 on the same rows (see
    /// [`SIGNIFICANT_F`]); `None` for a robust fit, whose two fits may set different rows
    /// aside, and on fewer than 20 rows.
    #[serde(default)]
    pub f_statistic: Option<f64>,
    /// The share of linear9's residual sum of squares that the cubic terms take away on
    /// the same rows; given where [`CubicModel::f_statistic`] is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cubic_share: Option<f64>,
    /// The degrees of freedom F is taken on, beside its 3: rows − 12 (absent in files
    /// written before it, which had F from 42 rows on only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub f_dof: Option<usize>,
    /// The covariance of (z₁, z₂, z₃, s₁, s₂, s₃, N₁₂, N₁₃, N₂₃, c₁, c₂, c₃), from the fit:
    /// the standard errors above are its diagonal's roots. Absent where the fit had none,
    /// and in files written before it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub covariance: Option<Covariance>,
    /// On training rows whose residuals were correlated (its standard errors then come
    /// from blocks): the RMS of what the fit would miss on each block of consecutive rows
    /// were it fitted without the block and a margin either side
    /// ([`crate::lsq::LsqFit::held_out_rms`]). A new reading's noise in `b_std` is the
    /// larger of this and `residual_rms`. Absent on independent rows, and in files
    /// written before it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_out_rms: Option<f64>,
}

/// z (3), S's diagonal (3), N above its diagonal (3), c (3).
const PARAMETERS: usize = 12;

/// Rows from which the residuals are computed in parallel: below, a pass takes less
/// than 0.2 ms, and handing it out costs a noticeable share of that.
const PARALLEL_ROWS: usize = 4096;

/// Below this F statistic the cubic terms are not told from noise: for a sensor without
/// a cubic error, F has 3 and n − 12 degrees of freedom, and its 5 % point is 2.6 for
/// many rows (χ²₃'s 7.81 over 3; 2.74 at 80 rows, so the note errs towards silence).
/// Measured (`nonlinear_transfer`, seeds 1–30, 80 rows): 0.04–3.4 on a linear sensor
/// (0.17–4.4 at 300 rows), 31–3 100 for K3 = 2e-4 to 1e-3, 124–363 for a saturation
/// (tanh) of 1e-3.
pub const SIGNIFICANT_F: f64 = 2.6;

/// From this F statistic on the cubic terms are plainly there: about the 0.1 % point for
/// a sensor without them at 80 rows (5.4 for many rows). Measured at 80 rows
/// (`nonlinear_transfer`, seeds 1–30): reached by none of a linear sensor's fits, 1 of a
/// quadratic distortion's, 8 of a local bump's, and every fit of a cubic, saturating or
/// quintic one.
pub const STRONG_F: f64 = 6.0;

/// The share of linear9's residual that the cubic terms must take, besides a strong F,
/// for a hybrid to take them as the sensor's (see [`CubicModel::cubic_error`]). A strong
/// F says the terms are there, not that they matter: where other errors dominate what
/// linear9 leaves (a room's field varying along the path, part of the sphere missing),
/// the terms take a small part of it and still pass the F test on many rows, and what
/// they do there is not the sensor's. Measured on 200 random sensors (see
/// [`crate::calibrate::choose_hybrid_base`]): every cubic sensor's fit with a strong F took
/// 27 % or more (the least: K3 = 1e-3 at σ = 10 nT on 60 rows; over 99 % at σ = 1 nT), and
/// on every one of them a cubic base scored better than the ellipsoid in the training
/// field as in another. On held-out quarters of the real recordings (`real_holdout`), the
/// three folds with a strong F took 8 and 10 % (the counts file, F = 7 and 9) and 17 %
/// (the full-sphere HMC5883L, F = 13 from blocks), and there `cubic` scored 5–16 % worse
/// than the ellipsoid on the quarter left out.
pub const CUBIC_SHARE: f64 = 0.25;

/// Degrees of freedom left from which [`SIGNIFICANT_F`] and [`STRONG_F`] stand for F's 5 %
/// and 0.1 % points. With fewer, F's tail is far longer (its 0.1 % point is 7.05 at 30,
/// 15.8 at 8), and those points are F(3, n − 12)'s own ([`f_points_for`]).
const F_EXACT_BELOW_DOF: usize = 30;

/// Degrees of freedom left, at least, for a fit to give F: 20 rows, the fewest of the
/// paper's training sizes. With fewer, twelve parameters leave too little to test them by
/// (F(3, 5)'s 0.1 % point is 33).
const F_MIN_DOF: usize = 8;

/// The upper 5 % and 0.1 % points of F(3, dof): F = dof·x / (3(1 − x)) with x the
/// quantile of Beta(3/2, dof/2).
pub fn f_points_for(dof: usize) -> (f64, f64) {
    let point = |p: f64| {
        let x = puruspe::invbetai(p, 1.5, dof as f64 / 2.0);
        dof as f64 * x / (3.0 * (1.0 - x))
    };
    (point(0.95), point(0.999))
}

/// The F statistic of the cubic terms: the share of linear9's residual they take away
/// per degree of freedom, over what they leave per degree of freedom.
fn f_statistic(linear_rss: f64, cubic_rss: f64, rows: usize) -> f64 {
    let left = rows.saturating_sub(PARAMETERS).max(1) as f64;
    ((linear_rss - cubic_rss) / 3.0) / (cubic_rss / left).max(f64::MIN_POSITIVE)
}

/// The F statistic of the cubic terms where their covariance V comes from G blocks of
/// consecutive rows: Hotelling's T² = cᵀV⁻¹c on G − 1 degrees of freedom, taken to
/// F(3, G − 3) as T²·(G − 3)/(3(G − 1)). Compare with [`BLOCK_SIGNIFICANT_F`].
fn block_f_statistic(covariance: &[f64], c: &[f64], g: usize) -> f64 {
    let v: Mat3 =
        std::array::from_fn(|i| std::array::from_fn(|j| covariance[(9 + i) * PARAMETERS + 9 + j]));
    let c: Vec3 = [c[0], c[1], c[2]];
    let t2 = match inverse(&v) {
        Some(inv) => {
            let vc = mul_vec(&inv, &c);
            c[0] * vc[0] + c[1] * vc[1] + c[2] * vc[2]
        }
        None => return f64::NAN,
    };
    t2 * (g as f64 - 3.0) / (3.0 * (g as f64 - 1.0))
}

/// [`SIGNIFICANT_F`] and [`STRONG_F`] for an F from [`lsq::BLOCKS`] = 20 blocks: the 5 %
/// and 0.1 % points of F(3, 17), where F(3, ∞) has 2.61 and 5.43. Measured on a linear
/// sensor with AR(1) noise on a slow spiral over the sphere, 2 000 rows: the F from
/// s²(JᵀJ)⁻¹ reached 6 on 60 % of 200 seeds (ρ = 0.9); the F from blocks reached 3.20 on
/// 10.5 % of 400 and 8.73 on 0.5 % (ρ = 0.5, 0.9 and 0.97 alike), about twice the nominal
/// rates, as the blocks understate the covariance by 10–20 %.
pub const BLOCK_SIGNIFICANT_F: f64 = 3.20;
/// See [`BLOCK_SIGNIFICANT_F`].
pub const BLOCK_STRONG_F: f64 = 8.73;

impl CubicModel {
    /// The points at which this model's F statistic is significant and strong: those of
    /// F(3, 17) where F comes from blocks of rows, F(3, n − 12)'s own on fewer than 42
    /// rows, and [`SIGNIFICANT_F`] and [`STRONG_F`] otherwise.
    pub fn f_points(&self) -> (f64, f64) {
        match (
            self.stderr.as_ref().and_then(|s| s.correlated_rows?.blocks),
            self.f_dof,
        ) {
            (Some(_), _) => (BLOCK_SIGNIFICANT_F, BLOCK_STRONG_F),
            (None, Some(dof)) if dof < F_EXACT_BELOW_DOF => f_points_for(dof),
            (None, _) => (SIGNIFICANT_F, STRONG_F),
        }
    }

    /// (F, share) where this model's cubic terms are plainly the sensor's: F from
    /// [`CubicModel::f_points`]'s strong point on, and taking [`CUBIC_SHARE`] or more of
    /// linear9's residual.
    pub fn cubic_error(&self) -> Option<(f64, f64)> {
        let strong = self.f_points().1;
        let f = self.f_statistic.filter(|f| *f >= strong)?;
        let share = self.cubic_share.filter(|s| *s >= CUBIC_SHARE)?;
        Some((f, share))
    }

    /// What the fit found, where its cubic terms are plainly the sensor's.
    fn plain_cubic_error(&self) -> Option<String> {
        let (f, share) = self.cubic_error()?;
        let [x, y, z] = self.cubic;
        Some(format!(
            "the sensor has a cubic error on its axes (F statistic {f:.0} for the cubic terms, which take {:.0} % of what linear9 leaves; c = {x:.3e}, {y:.3e}, {z:.3e})",
            100.0 * share
        ))
    }

    /// For a hybrid on another base, whose GP reads the direction alone: the note where
    /// this model's cubic terms are plainly there, for that GP learns their effect in
    /// the training field only.
    pub fn transfer_note(&self) -> Option<String> {
        Some(format!(
            "{}: what it does to the magnitude grows with the field strength, which the hybrid's GP learns at this one; for use in other fields, fit with --base cubic",
            self.plain_cubic_error()?
        ))
    }

    /// For a hybrid that chose this model as its base: why.
    pub fn chosen_base_note(&self) -> Option<String> {
        Some(format!(
            "the hybrid's base: cubic, since {}: what it does to the magnitude grows with the field strength, and a GP on the ellipsoid would learn it only at the field strengths of its training rows (--base ellipsoid keeps the ellipsoid)",
            self.plain_cubic_error()?
        ))
    }

    /// The note where the cubic terms are not told from noise.
    pub fn insignificance_note(&self) -> Option<String> {
        let significant = self.f_points().0;
        let f = self.f_statistic.filter(|f| *f < significant)?;
        Some(format!(
            "the cubic terms are not told from noise (F statistic {f:.2}, below {significant:.2}): this sensor shows no cubic error on these rows, and linear9 or ellipsoid corrects it with three parameters fewer"
        ))
    }
}

/// The b with b + k·b³ = u, on the branch through 0 where h rises (|b| < 1/√(−3k) for
/// k < 0). Beyond that branch's reach, |u| ≥ 2/(3√(−3k)) (with k = c/F², 3.8·F for
/// c = −0.01), the turning point, h's closest approach to u.
fn invert_axis(u: f64, k: f64) -> f64 {
    if k < 0.0 {
        let turn = (-3.0 * k).sqrt().recip();
        let reach = turn + k * turn.powi(3);
        if u.abs() >= reach {
            return turn.copysign(u);
        }
    }
    // Newton from the first-order inverse u − k·u³, which leaves 3k²u⁵ (relative 3e-6
    // at k·u² = 1e-3): two steps reach rounding. It lies short of the root on the side
    // towards 0, so for k < 0, where h is concave away from 0, the iterates rise to the
    // root without overshooting; for k > 0 the first step overshoots and the rest come
    // back monotonically, h being convex there. Far out (|k|·u² ≥ 0.1) from u itself,
    // which for k > 0 is beyond the root and for k < 0 short of it, as either needs.
    let ku2 = k * u * u;
    let mut b = if ku2.abs() < 0.1 { u - ku2 * u } else { u };
    for _ in 0..100 {
        let f = b + k * b * b * b - u;
        // f itself is rounded by about 3ε·|u|.
        if f.abs() <= 8.0 * f64::EPSILON * u.abs() {
            break;
        }
        b -= f / (1.0 + 3.0 * k * b * b);
    }
    b
}

/// What [`fit_cubic`] found.
pub(crate) struct CubicFit {
    pub model: CubicModel,
    /// Training rows a robust fit set aside.
    pub rejected: Vec<usize>,
}

fn correct_one(gain_inverse: &Mat3, offset: &[f64], cubic: &[f64], field: f64, r: &Vec3) -> Vec3 {
    let v = mul_vec(gain_inverse, r);
    std::array::from_fn(|i| invert_axis(v[i] - offset[i], cubic[i] / (field * field)))
}

impl CubicModel {
    fn gain_inverse(&self) -> Mat3 {
        let n = &self.nonorthogonality;
        inverse_gain(&self.scale, &[n[0][1], n[0][2], n[1][2]])
    }

    pub fn apply(&self, r: &Vec3) -> Vec3 {
        correct_one(
            &self.gain_inverse(),
            &self.offset,
            &self.cubic,
            self.field,
            r,
        )
    }

    /// The gradient of |B̂| at a reading in the parameters of [`CubicModel::covariance`].
    /// Each axis's bᵢ solves bᵢ + kᵢbᵢ³ = wᵢ, with w linear9's corrected vector and
    /// kᵢ = cᵢ/F², so that ∂bᵢ/∂wᵢ = 1/(1 + 3kᵢbᵢ²) and ∂bᵢ/∂cᵢ = −bᵢ³/F² of that. Beyond
    /// the inverse's reach (see `invert_axis`, 3.8·F at c = −0.01) bᵢ is held at the
    /// turning point, which w does not move; how cᵢ moves it is left out there.
    pub fn magnitude_gradient(&self, r: &Vec3) -> [f64; 12] {
        let b = self.apply(r);
        let m = norm(&b);
        let f2 = self.field * self.field;
        let mut dw = [0.0; 3];
        let mut g = [0.0; 12];
        for i in 0..3 {
            let slope = 1.0 + 3.0 * self.cubic[i] / f2 * b[i] * b[i];
            let db_dw = if slope > 0.0 { 1.0 / slope } else { 0.0 };
            dw[i] = b[i] / m * db_dw;
            g[9 + i] = -dw[i] * b[i].powi(3) / f2;
        }
        let n = &self.nonorthogonality;
        let linear = gradient_through_gain(&dw, r, &self.scale, &[n[0][1], n[0][2], n[1][2]]);
        g[..9].copy_from_slice(&linear);
        g
    }
}

impl VectorModel for CubicModel {
    /// The offset, S's diagonal, N's three entries above it and the three cubic
    /// coefficients.
    fn parameter_count(&self) -> usize {
        PARAMETERS
    }

    fn field(&self) -> f64 {
        self.field
    }

    fn residual_rms(&self) -> f64 {
        self.residual_rms
    }

    /// N·S·(h(v) + z), hᵢ(b) = b + cᵢ·F·(b/F)³.
    fn reading_at(&self, v: &Vec3) -> Vec3 {
        let f = self.field;
        let scaled = std::array::from_fn(|i| {
            let h = v[i] + self.cubic[i] * f * (v[i] / f).powi(3);
            self.scale[i] * (h + self.offset[i])
        });
        mul_vec(&self.nonorthogonality, &scaled)
    }

    /// F is held: the gains carry the overall scale.
    fn relative_magnitude_variance(&self, r: &Vec3) -> Option<f64> {
        let c = self.covariance.as_ref()?;
        Some(c.variance_along(&self.magnitude_gradient(r)) / (self.field * self.field))
    }

    fn correct_vectors(&self, readings: &[Vec3]) -> Vec<Vec3> {
        let t = self.gain_inverse();
        readings
            .iter()
            .map(|r| correct_one(&t, &self.offset, &self.cubic, self.field, r))
            .collect()
    }

    fn has_covariance(&self) -> bool {
        self.covariance.is_some()
    }

    fn held_out_rms(&self) -> Option<f64> {
        self.held_out_rms
    }
}

impl Correction for CubicModel {
    fn correct(&self, readings: &[Vec3]) -> Result<Corrected> {
        Ok(Corrected::by_vector_model(self, readings))
    }
}

#[derive(Clone, Debug, Default)]
pub struct CubicCalibrator {
    pub options: ParametricOptions,
}

pub(crate) fn fit_cubic(
    readings: &[Vec3],
    reference: Option<&[f64]>,
    robust: bool,
) -> Result<CubicFit> {
    let m = readings.len();
    let (linear, _) = fit_linear9(readings, reference, robust)?;
    let field = linear.field;
    let refs: Vec<f64> = match reference {
        Some(r) => r.to_vec(),
        None => vec![field; m],
    };
    let n = &linear.nonorthogonality;
    let mut x0 = Vec::with_capacity(PARAMETERS);
    x0.extend(linear.offset);
    x0.extend(linear.scale);
    x0.extend([n[0][1], n[0][2], n[1][2]]);
    x0.extend([0.0; 3]);
    let k = (field * field).recip();
    let residuals = |p: &[f64], out: &mut [f64]| {
        let t = inverse_gain(&p[3..6], &p[6..9]);
        let c = &p[9..12];
        let residual = |(o, (x, r)): (&mut f64, (&Vec3, &f64))| {
            let v = mul_vec(&t, x);
            let b: Vec3 = std::array::from_fn(|a| invert_axis(v[a] - p[a], c[a] * k));
            *o = norm(&b) - r;
        };
        // The Jacobian takes 24 of these per iteration; on many rows, both cores share
        // them (100 000 rows: 1.10 → 0.65–0.72 s a fit, the linear9 start included).
        if m >= PARALLEL_ROWS {
            out.par_iter_mut()
                .zip(readings.par_iter().zip(refs.par_iter()))
                .for_each(residual);
        } else {
            out.iter_mut()
                .zip(readings.iter().zip(&refs))
                .for_each(residual);
        }
    };
    let zs = field.abs().max(f64::MIN_POSITIVE) * 1e-3;
    let scale = [
        zs, zs, zs, 1.0, 1.0, 1.0, 1e-2, 1e-2, 1e-2, 1e-3, 1e-3, 1e-3,
    ];
    let lsq = lsq::fit(&residuals, m, &x0, &scale, robust);
    let p = &lsq.params;
    if !p.iter().all(|v| v.is_finite()) || p[3..6].iter().any(|s| !(*s > 0.0)) {
        return Err(Error::Unsupported(
            "the cubic fit did not converge: rotate the sensor through more attitudes".into(),
        ));
    }
    let se = lsq.stderr();
    let linear_rss =
        linear.residual_rms.powi(2) * m.saturating_sub(linear.parameter_count()).max(1) as f64;
    let has_f = !robust && m >= PARAMETERS + F_MIN_DOF;
    // F and the degrees of freedom it is taken on, from one choice: from blocks only where
    // the covariance came from them (there may be blocks and no covariance, when JᵀWJ is
    // singular).
    let f_test = has_f.then(|| match (lsq.blocks, &lsq.covariance) {
        (Some(g), Some(cov)) => (block_f_statistic(cov, &p[9..12], g), g - 3),
        _ => (f_statistic(linear_rss, lsq.kept_rss(), m), m - PARAMETERS),
    });
    let model = CubicModel {
        offset: [p[0], p[1], p[2]],
        scale: [p[3], p[4], p[5]],
        nonorthogonality: n_matrix(&p[6..9]),
        cubic: [p[9], p[10], p[11]],
        stderr: lsq.covariance.as_ref().map(|_| CubicStderr {
            offset: [se[0], se[1], se[2]],
            scale: [se[3], se[4], se[5]],
            nonorthogonality: [[0.0, se[6], se[7]], [0.0, 0.0, se[8]], [0.0, 0.0, 0.0]],
            cubic: [se[9], se[10], se[11]],
            correlated_rows: lsq.correlated_rows(),
        }),
        mode: linear.mode,
        field,
        residual_rms: lsq.residual_rms(),
        f_statistic: f_test.map(|(f, _)| f),
        cubic_share: has_f
            .then(|| (linear_rss - lsq.kept_rss()) / linear_rss.max(f64::MIN_POSITIVE)),
        f_dof: f_test.map(|(_, dof)| dof),
        covariance: lsq.parameter_covariance(),
        held_out_rms: lsq.held_out_rms,
    };
    Ok(CubicFit {
        model,
        rejected: rejected(&lsq),
    })
}

impl Calibrator for CubicCalibrator {
    fn method(&self) -> Method {
        Method::Cubic
    }

    fn fit(&self, data: &TrainingData) -> Result<Fitted> {
        let (coverage, warnings, low) = check_training(
            data,
            PARAMETERS + 1,
            Method::Cubic,
            self.options.allow_low_coverage,
            self.options.robust,
        )?;
        debug_assert!(!low);
        let fit = fit_cubic(data.readings, data.reference, self.options.robust)?;
        let insignificance = fit.model.insignificance_note();
        let model = Model::Cubic(fit.model);
        Ok(Fitted {
            notes: model
                .correlation_note()
                .into_iter()
                .chain(insignificance)
                .collect(),
            model,
            coverage,
            warnings,
            rejected_rows: fit.rejected,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::Linear9Model;
    use crate::simulate::{simulate, Field, Sensor};

    #[test]
    fn the_magnitude_s_gradient_is_its_central_differences() {
        // z (nT), s, N's entries, c: a sensor far from ideal on every axis, so that no
        // term of the gradient is small beside the others.
        let truth = [
            40.0, -9.0, 194.0, 1.02, 0.97, 1.01, -0.03, 0.02, 0.04, 2e-3, -1e-3, 5e-4,
        ];
        let field = 50_000.0;
        let model_of = |p: &[f64]| CubicModel {
            offset: [p[0], p[1], p[2]],
            scale: [p[3], p[4], p[5]],
            nonorthogonality: n_matrix(&p[6..9]),
            cubic: [p[9], p[10], p[11]],
            stderr: None,
            mode: EllipsoidMode::Reference,
            field,
            residual_rms: 1.0,
            f_statistic: None,
            cubic_share: None,
            f_dof: None,
            covariance: None,
            held_out_rms: None,
        };
        let linear_of = |p: &[f64]| {
            let m = model_of(p);
            Linear9Model {
                offset: m.offset,
                scale: m.scale,
                nonorthogonality: m.nonorthogonality,
                stderr: None,
                mode: m.mode,
                field,
                residual_rms: 1.0,
                covariance: None,
                held_out_rms: None,
            }
        };
        // Steps of about 1e-6 of each parameter's scale: central differences are then
        // good to ~1e-10 relative, from rounding in a magnitude of 5e4.
        let steps = [
            1e-2, 1e-2, 1e-2, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6,
        ];
        for reading in [
            [31_000.0, -27_000.0, 28_500.0],
            [-800.0, 1_200.0, -49_700.0],
        ] {
            let analytic = model_of(&truth).magnitude_gradient(&reading);
            let linear = linear_of(&truth).magnitude_gradient(&reading);
            for k in 0..12 {
                let moved = |sign: f64| {
                    let mut p = truth;
                    p[k] += sign * steps[k];
                    (
                        norm(&model_of(&p).apply(&reading)),
                        norm(&linear_of(&p).apply(&reading)),
                    )
                };
                let ((cu, lu), (cd, ld)) = (moved(1.0), moved(-1.0));
                let close = |a: f64, b: f64| (a - b).abs() <= 1e-6 * b.abs().max(1.0);
                let numeric = (cu - cd) / (2.0 * steps[k]);
                assert!(
                    close(analytic[k], numeric),
                    "cubic, {k}: {} against {numeric}",
                    analytic[k]
                );
                if k < 9 {
                    let numeric = (lu - ld) / (2.0 * steps[k]);
                    assert!(
                        close(linear[k], numeric),
                        "linear9, {k}: {} against {numeric}",
                        linear[k]
                    );
                }
            }
        }
    }

    #[test]
    fn the_inverse_undoes_the_cubic_on_both_branches() {
        for k in [0.0, 1e-9, -1e-9, 3e-3, -3e-3] {
            for u in [-2.0, -0.3, 0.0, 1e-12, 0.7, 5.0] {
                let b = invert_axis(u, k);
                assert!(
                    (b + k * b * b * b - u).abs() <= 1e-14 * u.abs().max(1.0),
                    "{k} {u}"
                );
            }
        }
        // Beyond the reach of h(b) = b − b³/3, whose turning point is b = 1, h = 2/3.
        assert_eq!(invert_axis(0.9, -1.0 / 3.0), 1.0);
        assert_eq!(invert_axis(-0.9, -1.0 / 3.0), -1.0);
        assert!((invert_axis(0.6, -1.0 / 3.0) - 0.6).abs() > 0.05);
    }

    #[test]
    fn recovers_a_cubic_sensor_and_finds_none_in_a_linear_one() {
        for k3 in [1e-3, 0.0] {
            let sensor = Sensor {
                k3,
                ..Sensor::default()
            };
            let samples = simulate(&sensor, Field::Constant(50_000.0), 300, 4);
            let readings: Vec<Vec3> = samples.iter().map(|s| s.measured).collect();
            let refs: Vec<f64> = samples.iter().map(|s| s.reference).collect();
            let fit = fit_cubic(&readings, Some(&refs), false).unwrap();
            let m = &fit.model;
            let se = m.stderr.as_ref().unwrap();
            for i in 0..3 {
                // The simulator's k3·F₀·(b/F₀)³ with F₀ = 50 000 nT = `field`: c = k3.
                let err = m.cubic[i] - k3;
                assert!(
                    err.abs() < 4.0 * se.cubic[i],
                    "c{i} {} ± {}",
                    m.cubic[i],
                    se.cubic[i]
                );
                // Far below the 1e-3 to find: the cubic is told from the gain.
                assert!(se.cubic[i] < 5e-5, "c{i} ± {}", se.cubic[i]);
                assert!((m.offset[i] - sensor.offset[i]).abs() < 4.0 * se.offset[i]);
                assert!((m.scale[i] - sensor.scale[i]).abs() < 4.0 * se.scale[i]);
            }
            // √(RSS/(n − 12)) estimates the noise, σ = 1 nT, with a standard deviation of
            // 0.04 over 288 degrees of freedom: 1.15 is 3.6 of them. Without the cubic
            // terms, the K3 = 1e-3 sensor leaves 8.5 nT (linear9).
            assert!(m.residual_rms < 1.15, "{}", m.residual_rms);
        }
    }

    #[test]
    fn the_f_points_are_those_of_the_published_tables() {
        // Upper 5 % and 0.1 % points of F(3, d), as printed to two decimals in the usual
        // tables of the F distribution (Abramowitz & Stegun); for d → ∞, χ²₃'s 7.815
        // and 16.266 over 3.
        for (d, p5, p01) in [
            (8, 4.07, 15.83),
            (17, 3.20, 8.73),
            (30, 2.92, 7.05),
            (60, 2.76, 6.17),
            (120, 2.68, 5.78),
        ] {
            let (a, b) = f_points_for(d);
            assert!(
                (a - p5).abs() < 0.006 && (b - p01).abs() < 0.006,
                "F(3, {d}): {a}, {b}"
            );
        }
        let (a, b) = f_points_for(10_000_000);
        assert!((a - 7.815 / 3.0).abs() < 1e-3 && (b - 16.266 / 3.0).abs() < 1e-3);
        // The blocks' points are F(3, 17)'s.
        let (a, b) = f_points_for(lsq::BLOCKS - 3);
        assert!((a - BLOCK_SIGNIFICANT_F).abs() < 0.005 && (b - BLOCK_STRONG_F).abs() < 0.005);
    }

    #[test]
    fn the_f_statistic_tells_a_cubic_error_from_noise() {
        // Without a cubic error, F follows F(3, 68) at 80 rows, which is below 2.6 with
        // probability 0.94: the note must come on nearly every seed. 32 or more of 40
        // is what a rate of 0.94 gives with probability 0.999 (binomial).
        let (mut quiet, mut loud) = (0, 0);
        for seed in 1..=40 {
            for k3 in [0.0, 2e-4] {
                let sensor = Sensor {
                    k3,
                    ..Sensor::default()
                };
                let samples = simulate(&sensor, Field::Constant(50_000.0), 80, seed);
                let readings: Vec<Vec3> = samples.iter().map(|s| s.measured).collect();
                let refs: Vec<f64> = samples.iter().map(|s| s.reference).collect();
                let fit = fit_cubic(&readings, Some(&refs), false).unwrap();
                let f = fit.model.f_statistic.unwrap();
                if k3 == 0.0 {
                    quiet += usize::from(fit.model.insignificance_note().is_some());
                    loud += usize::from(fit.model.transfer_note().is_some());
                } else {
                    // A cubic error of at most 10 nT on an axis, 1 nT noise: F of 31 or
                    // more on seeds 1–30 (`nonlinear_transfer`).
                    assert!(f > 4.0 * SIGNIFICANT_F, "seed {seed}: F = {f}");
                    assert!(fit.model.insignificance_note().is_none());
                    assert!(fit.model.transfer_note().is_some(), "seed {seed}: F = {f}");
                }
            }
        }
        assert!(quiet >= 32, "{quiet} of 40");
        // F ≥ 6 has a probability of 0.001 there: more than one of 40 has 0.0008.
        assert!(loud <= 1, "{loud} of 40");
        // By hand: linear9 leaves 200 over 88 rows, the cubic 140; (60/3)/(140/76) = 10.86.
        assert!((f_statistic(200.0, 140.0, 88) - 20.0 / (140.0 / 76.0)).abs() < 1e-12);
    }

    #[test]
    fn correlated_rows_get_standard_errors_and_an_f_from_blocks() {
        // A linear sensor turned along a slow spiral over the sphere (20 turns in 2 000
        // rows), its noise AR(1) with ρ = 0.9, as a logger sampling faster than the
        // noise changes. Taken as independent, the rows' s²(JᵀJ)⁻¹ gives about a quarter
        // of the offsets' true spread, and F ≥ 6 on 60 % of seeds; the blocks give
        // 0.85–0.90 of the spread (both measured on 200 seeds).
        use rand::{rngs::StdRng, SeedableRng};
        let (m, rho, seeds) = (2000, 0.9_f64, 24);
        let sensor = Sensor::default();
        let refs = vec![5e4; m];
        let (mut offsets, mut stderrs) = (Vec::new(), Vec::new());
        let mut loud = 0;
        for seed in 0..seeds {
            let mut rng = StdRng::seed_from_u64(seed);
            let readings: Vec<Vec3> =
                crate::simulate::along_spiral(&sensor, 5e4, m, 20.0, rho, &mut rng)
                    .iter()
                    .map(|s| s.measured)
                    .collect();
            let fit = fit_cubic(&readings, Some(&refs), false).unwrap();
            let model = &fit.model;
            let se = model.stderr.as_ref().unwrap();
            let correlated = se.correlated_rows.unwrap();
            assert_eq!(correlated.blocks, Some(lsq::BLOCKS));
            assert!(correlated.lag1_autocorrelation > 0.8);
            offsets.push(model.offset[0]);
            stderrs.push(se.offset[0]);
            loud += usize::from(model.transfer_note().is_some());
            // The F from independent rows, for contrast, on the first seed.
            if seed == 0 {
                let (linear, _) = fit_linear9(&readings, Some(&refs), false).unwrap();
                let linear_rss = linear.residual_rms.powi(2) * (m - 9) as f64;
                let cubic_rss = model.residual_rms.powi(2) * (m - PARAMETERS) as f64;
                let independent = f_statistic(linear_rss, cubic_rss, m);
                assert!(
                    independent > model.f_statistic.unwrap(),
                    "{independent} {:?}",
                    model.f_statistic
                );
            }
        }
        let mean = offsets.iter().sum::<f64>() / seeds as f64;
        let spread =
            (offsets.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (seeds - 1) as f64).sqrt();
        let stderr = (stderrs.iter().map(|v| v * v).sum::<f64>() / seeds as f64).sqrt();
        // 24 seeds give the spread to about ±15 %: 0.6–1.4 holds the 0.85–0.90 measured,
        // and rules out the classical quarter.
        let ratio = stderr / spread;
        assert!((0.6..1.4).contains(&ratio), "stderr / spread {ratio}");
        // F ≥ 8.73 on 0.5 % of 400 such seeds: one of 24 at most.
        assert!(loud <= 1, "{loud} of {seeds}");
    }
}
