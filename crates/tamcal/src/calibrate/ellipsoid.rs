//! Ellipsoid calibration: B̂ = A(Bs − b), A symmetric positive definite.

use serde::{Deserialize, Serialize};

use super::{
    check_training, Calibrator, Corrected, Correction, Fitted, Method, Model, ParametricOptions,
    TrainingData, VectorModel,
};
use crate::coverage::sphere_centre;
use crate::error::{Error, Result};
use crate::linalg::{det, inverse, mul_vec, norm, solve_spd, sqrt_spd, sub, Mat3, Vec3};
use crate::lsq::{self, CorrelatedRows, Covariance, LsqFit};

/// What the ellipsoid was fitted against.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EllipsoidMode {
    /// Σ(|A(Bs − b)| − b_ref)²: the reference of each row.
    Reference,
    /// No reference: an unknown constant magnitude F, with A scaled to det(A) = 1 so that
    /// corrected readings keep the sensor's mean gain (as `magcal`'s expected field).
    UnknownField,
    /// Low coverage (`--allow-low-coverage`): offset and one gain only, A = aI.
    Sphere,
}

/// Standard errors of the ellipsoid parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EllipsoidStderr {
    pub offset: Vec3,
    pub matrix: Mat3,
    pub field: Option<f64>,
    /// Where the residuals were correlated in row order: by how much, and whether the
    /// standard errors above come from blocks of consecutive rows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub correlated_rows: Option<CorrelatedRows>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EllipsoidModel {
    /// b, in the data's units.
    pub offset: Vec3,
    /// A (symmetric).
    pub matrix: Mat3,
    /// The field strength: fitted in `unknown-field` mode, else the mean reference.
    pub field: f64,
    pub mode: EllipsoidMode,
    /// RMS of the magnitude residuals on the training rows (√(RSS/(n − p))).
    pub residual_rms: f64,
    pub stderr: Option<EllipsoidStderr>,
    /// The covariance of (A₁₁, A₁₂, A₁₃, A₂₂, A₂₃, A₃₃, b₁, b₂, b₃), and of F where it
    /// was fitted (without a reference), from the fit: the standard errors above are its
    /// diagonal's roots. Absent where the fit had none, and in files written before it.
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

impl EllipsoidModel {
    pub fn apply(&self, r: &Vec3) -> Vec3 {
        mul_vec(&self.matrix, &sub(r, &self.offset))
    }

    /// |B̂| at a reading, and its gradient in the parameters of
    /// [`EllipsoidModel::covariance`]: with v = A(x − b), ∂|v|/∂Aᵢⱼ = vᵢ(x − b)ⱼ/|v| (an
    /// entry off the diagonal stands for two) and ∂|v|/∂b = −Av/|v|, A being symmetric.
    pub fn magnitude_gradient(&self, r: &Vec3) -> (f64, [f64; 9]) {
        let u = sub(r, &self.offset);
        let v = mul_vec(&self.matrix, &u);
        let m = norm(&v);
        let mut g = [0.0; 9];
        for i in 0..3 {
            for j in i..3 {
                let both = if i == j {
                    v[i] * u[i]
                } else {
                    v[i] * u[j] + v[j] * u[i]
                };
                g[SYM_INDEX[i][j]] = both / m;
            }
        }
        let av = mul_vec(&self.matrix, &v);
        for i in 0..3 {
            g[6 + i] = -av[i] / m;
        }
        (m, g)
    }
}

impl VectorModel for EllipsoidModel {
    /// A's six entries and b, or for a sphere b and one gain (or, without a reference,
    /// the field strength in its place).
    fn parameter_count(&self) -> usize {
        match self.mode {
            EllipsoidMode::Sphere => 4,
            EllipsoidMode::Reference | EllipsoidMode::UnknownField => 9,
        }
    }

    fn field(&self) -> f64 {
        self.field
    }

    fn residual_rms(&self) -> f64 {
        self.residual_rms
    }

    /// b + A⁻¹v (NaN for a singular A, which a fit does not give nor a file load).
    fn reading_at(&self, v: &Vec3) -> Vec3 {
        let x = inverse(&self.matrix).map_or([f64::NAN; 3], |inv| mul_vec(&inv, v));
        std::array::from_fn(|i| x[i] + self.offset[i])
    }

    /// F's error counts too, where F was fitted.
    fn relative_magnitude_variance(&self, r: &Vec3) -> Option<f64> {
        let c = self.covariance.as_ref()?;
        let (m, g) = self.magnitude_gradient(r);
        let f = self.field;
        // On the stack: this runs for every row `apply` corrects.
        let mut relative = [0.0; 10];
        for (to, v) in relative.iter_mut().zip(g) {
            *to = v / f;
        }
        relative[9] = -m / (f * f);
        // The tenth, the field strength, is a parameter only where it was fitted.
        let p = c.0.len().min(relative.len());
        Some(c.variance_along(&relative[..p]))
    }

    fn correct_vectors(&self, readings: &[Vec3]) -> Vec<Vec3> {
        readings.iter().map(|r| self.apply(r)).collect()
    }

    fn has_covariance(&self) -> bool {
        self.covariance.is_some()
    }

    fn held_out_rms(&self) -> Option<f64> {
        self.held_out_rms
    }
}

impl Correction for EllipsoidModel {
    fn correct(&self, readings: &[Vec3]) -> Result<Corrected> {
        Ok(Corrected::by_vector_model(self, readings))
    }
}

#[derive(Clone, Debug, Default)]
pub struct EllipsoidCalibrator {
    pub options: ParametricOptions,
}

/// A symmetric matrix from its upper triangle (a00, a01, a02, a11, a12, a22).
fn sym(p: &[f64]) -> Mat3 {
    [[p[0], p[1], p[2]], [p[1], p[3], p[4]], [p[2], p[4], p[5]]]
}

/// Where each of the six free entries sits in A.
const SYM_INDEX: [[usize; 3]; 3] = [[0, 1, 2], [1, 3, 4], [2, 4, 5]];

/// The mean of the readings and their spread, the RMS distance from it.
fn mean_and_spread<'a>(rows: impl Iterator<Item = &'a Vec3> + Clone) -> (Vec3, f64) {
    let n = rows.clone().count() as f64;
    let mean: Vec3 = std::array::from_fn(|i| rows.clone().map(|r| r[i]).sum::<f64>() / n);
    let spread = (rows.map(|r| norm(&sub(r, &mean)).powi(2)).sum::<f64>() / n).sqrt();
    (mean, spread)
}

/// The algebraic (linear least-squares) ellipsoid through the readings: xᵀMx + 2gᵀx = 1 on
/// centred, scaled data, then centre and shape. Returns (b, A₀) with |A₀(x − b)| ≈ 1, or
/// `None` when the readings do not outline an ellipsoid.
pub(crate) fn algebraic_fit(readings: &[Vec3], weights: Option<&[f64]>) -> Option<(Vec3, Mat3)> {
    // Rows of weight zero take no part, not even in the centring: the robust start's
    // subsets weigh 20 rows of perhaps 100 000.
    let rows = || {
        readings
            .iter()
            .enumerate()
            .map(|(k, r)| (weights.map_or(1.0, |w| w[k]), r))
            .filter(|(w, _)| *w != 0.0)
    };
    let n = rows().count();
    let (mu, s) = mean_and_spread(rows().map(|(_, r)| r));
    if !(s > 0.0) || n < 9 {
        return None;
    }
    let mut ata = [0.0; 81];
    let mut atb = [0.0; 9];
    for (w, r) in rows() {
        let p: Vec3 = std::array::from_fn(|i| (r[i] - mu[i]) / s);
        let row = [
            p[0] * p[0],
            p[1] * p[1],
            p[2] * p[2],
            2.0 * p[1] * p[2],
            2.0 * p[0] * p[2],
            2.0 * p[0] * p[1],
            2.0 * p[0],
            2.0 * p[1],
            2.0 * p[2],
        ];
        for i in 0..9 {
            atb[i] += w * row[i];
            for j in 0..9 {
                ata[i * 9 + j] += w * row[i] * row[j];
            }
        }
    }
    let v = solve_spd(&ata, &atb, 9)?;
    let m = [[v[0], v[5], v[4]], [v[5], v[1], v[3]], [v[4], v[3], v[2]]];
    let g = [v[6], v[7], v[8]];
    let minv = inverse(&m)?;
    let c = mul_vec(&minv, &g).map(|x| -x);
    let k = 1.0
        + c.iter()
            .zip(mul_vec(&m, &c))
            .map(|(a, b)| a * b)
            .sum::<f64>();
    if !(k > 0.0) {
        return None;
    }
    let shape = m.map(|row| row.map(|x| x / k));
    let a0 = sqrt_spd(&shape)?.map(|row| row.map(|x| x / s));
    let b = std::array::from_fn(|i| mu[i] + s * c[i]);
    Some((b, a0))
}

/// Random subsets of rows the robust start tries ([`screened_algebraic_fit`]), and their
/// size: all of a subset's rows are good with chance (1 − share)^20, 0.36 with 5 % of
/// the rows gross errors and 0.12 with 10 %, so that 64 subsets all fail with chance
/// 1e-12 and 2e-4.
const START_SUBSETS: usize = 64;
const START_SUBSET_ROWS: usize = 20;
/// Rows, evenly spaced, on which the robust start is found.
const START_SCORE_ROWS: usize = 2000;

/// Rows of a robust fit's start lie within this many robust standard deviations of
/// their algebraic ellipsoid: the cut of Rousseeuw's reweighted least median of squares,
/// which keeps 98.8 % of Gaussian rows. With the looser [`lsq::GROSS_ERROR_SCALES`] a
/// reading moved by the field on one axis stayed in, and bent the start enough (half a
/// sphere, noise 1.3 % of the field) for least squares to run off from it.
const START_SCALES: f64 = 2.5;

/// A robust start: the algebraic fit of the readings' core, which rows are in it (weights
/// 1 and 0), and how many readings are gross errors ([`lsq::GROSS_ERROR_SCALES`]) from
/// it. A least-median-of-squares search first (Rousseeuw 1984): of the algebraic
/// ellipsoids through random subsets of rows, the one whose radial residuals have the
/// smallest median, which outliers in under half the rows cannot move. Then the rows
/// within [`START_SCALES`] of the residuals' robust spread are refitted, until the rows
/// kept stop changing. Deterministic: the subsets come from a fixed seed.
fn screened_algebraic_fit(readings: &[Vec3]) -> Option<((Vec3, Mat3), Vec<f64>, usize)> {
    use rand::{rngs::StdRng, SeedableRng};
    // The search and the refits run on at most START_SCORE_ROWS rows, evenly spaced; the
    // rows kept and the gross errors are then counted on all of them.
    let n = readings.len();
    let sample: Vec<Vec3> = (0..n.min(START_SCORE_ROWS))
        .map(|k| readings[k * n / n.min(START_SCORE_ROWS)])
        .collect();
    // In the readings' units, as the fit's own residuals (see `fit_ellipsoid`): left
    // relative to each ellipsoid, the least median picked, among subsets of a full sphere,
    // an ellipsoid centred 70 times the field away, across whose surface the readings lay.
    let radial = |(b, a): &(Vec3, Mat3), rows: &[Vec3]| -> Vec<f64> {
        let units = det(a).cbrt();
        rows.iter()
            .map(|r| (norm(&mul_vec(a, &sub(r, b))) - 1.0) / units)
            .collect()
    };
    let mut rng = StdRng::seed_from_u64(0);
    let m = sample.len();
    let mut best = if m > 2 * START_SUBSET_ROWS {
        (0..START_SUBSETS)
            .filter_map(|_| {
                let mut w = vec![0.0; m];
                for i in rand::seq::index::sample(&mut rng, m, START_SUBSET_ROWS) {
                    w[i] = 1.0;
                }
                algebraic_fit(&sample, Some(&w))
            })
            .map(|fit| {
                let squares: Vec<f64> = radial(&fit, &sample).iter().map(|u| u * u).collect();
                (lsq::median(&squares), fit)
            })
            .filter(|(m, _)| m.is_finite())
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, fit)| fit)
    } else {
        None
    }
    .or_else(|| algebraic_fit(&sample, None))?;
    // Each row's residual from `fit` in robust standard deviations.
    let standardised = |fit: &(Vec3, Mat3), rows: &[Vec3]| lsq::robust_z(&radial(fit, rows));
    let within = |z: &[f64]| -> Vec<f64> {
        z.iter()
            .map(|z| f64::from(u8::from(*z <= START_SCALES)))
            .collect()
    };
    let mut keep = within(&standardised(&best, &sample));
    for _ in 0..10 {
        let Some(fit) = algebraic_fit(&sample, Some(&keep)) else {
            break;
        };
        best = fit;
        let next = within(&standardised(&best, &sample));
        let stable = next == keep;
        keep = next;
        if stable {
            break;
        }
    }
    let z = standardised(&best, readings);
    let gross = z
        .iter()
        .filter(|z| !(**z <= lsq::GROSS_ERROR_SCALES))
        .count();
    Some((best, within(&z), gross))
}

/// How many readings lie so far off the ellipsoid the others outline that they are
/// gross errors ([`lsq::GROSS_ERROR_SCALES`]); 0 where no ellipsoid is found.
pub(crate) fn gross_outliers(readings: &[Vec3]) -> usize {
    screened_algebraic_fit(readings).map_or(0, |(_, _, gross)| gross)
}

/// What the user is told of `far` gross errors among `n` readings, and what to do.
pub(crate) fn gross_outliers_advice(far: usize, n: usize) -> String {
    format!(
        "{far} of the {n} readings lie far off the ellipsoid the others outline (more than {} robust standard deviations: spikes, or readings of something else), and least squares gives them great weight: fit --robust sets such rows aside",
        lsq::GROSS_ERROR_SCALES
    )
}

/// The error of a fit that found no ellipsoid, with what to do: where a plain fit failed
/// and a few readings lie far off the ellipsoid of the others, those are the likelier
/// cause than what `otherwise` advises.
fn not_an_ellipsoid(readings: &[Vec3], robust: bool, what: &str, otherwise: &str) -> Error {
    let far = if robust { 0 } else { gross_outliers(readings) };
    Error::Unsupported(if far > 0 {
        format!("{what}; {}", gross_outliers_advice(far, readings.len()))
    } else {
        format!("{what}; {otherwise}")
    })
}

const MORE_ATTITUDES: &str = "rotate the sensor through more attitudes";

/// A fitted field strength this many times the readings' spread (their RMS distance from
/// their mean) is not an ellipsoid they outline, where they also lie within a small cap
/// of it ([`RUN_OFF_RESULTANT`]). Over the whole sphere the spread is F, over half of it
/// 0.87F, and 0.66F over the cap of a quarter.
pub const RUN_OFF_FIELD_OVER_SPREAD: f64 = 4.0;

/// Mean resultant length of the corrected readings' directions above which they lie
/// within a small cap: 0 over the whole sphere, 0.5 over half of it, 0.75 over a quarter,
/// 0.95 within 25° of one direction.
pub const RUN_OFF_RESULTANT: f64 = 0.95;

/// Where a fit without a reference ran off to an ellipsoid far larger than the readings,
/// across a small part of whose surface they lie, what it did. Such an ellipsoid can fit
/// very noisy readings on half a sphere better than the true one (an elongated
/// ellipsoid's tip matches a sphere's cap to second order), and "corrects" them to its own
/// field. On 360 random clean files (`bench/spikes.py`'s, seeds 1–6, without the spikes),
/// five plain fits did so, all on half a sphere with noise of 1.6–2 % of the field and
/// heavy-tailed noise of three times that on top: to 13–16 times the true field, at 16–18
/// times the readings' spread. Every other fit was under 1.2 times.
fn run_off(readings: &[Vec3], a: &Mat3, b: &Vec3, field: f64) -> Option<String> {
    let n = readings.len() as f64;
    let (_, spread) = mean_and_spread(readings.iter());
    if !(field > RUN_OFF_FIELD_OVER_SPREAD * spread) {
        return None;
    }
    let mut resultant = [0.0; 3];
    for r in readings {
        let c = mul_vec(a, &sub(r, b));
        let l = norm(&c).max(f64::MIN_POSITIVE);
        for i in 0..3 {
            resultant[i] += c[i] / l / n;
        }
    }
    let resultant = norm(&resultant);
    (resultant > RUN_OFF_RESULTANT).then(|| {
        format!(
            "the ellipsoid fit ran off to one {:.0} times the readings' spread, across a small part of whose surface they lie (mean resultant length of their directions {resultant:.3}): the readings do not determine the ellipsoid",
            field / spread,
        )
    })
}

/// What to do about [`run_off`] where no gross errors explain it.
const RUN_OFF_ADVICE: &str = "their noise is large for the part of the sphere they cover. Rotate the sensor through more attitudes, or give the field strength with --field F (from a geomagnetic model), which fixes the ellipsoid's size";

/// A start when the algebraic fit fails: the fitted sphere.
fn sphere_start(readings: &[Vec3]) -> (Vec3, Mat3) {
    let c = sphere_centre(readings);
    let r = readings.iter().map(|x| norm(&sub(x, &c))).sum::<f64>() / readings.len() as f64;
    let a = 1.0 / r.max(f64::MIN_POSITIVE);
    (c, [[a, 0.0, 0.0], [0.0, a, 0.0], [0.0, 0.0, a]])
}

pub(crate) struct EllipsoidFit {
    pub model: EllipsoidModel,
    pub lsq: LsqFit,
}

/// Fits the ellipsoid in the given mode; shared with `linear9` (its start) and `gpr`
/// (its sensor-noise estimate).
pub(crate) fn fit_ellipsoid(
    readings: &[Vec3],
    reference: Option<&[f64]>,
    sphere_only: bool,
    robust: bool,
) -> Result<EllipsoidFit> {
    let m = readings.len();
    // A robust fit starts from the rows its screen kept: least squares on them first,
    // from their algebraic ellipsoid, then reweighting on all rows.
    let screened = (robust && !sphere_only)
        .then(|| screened_algebraic_fit(readings))
        .flatten();
    let (b0, a0) = if sphere_only {
        sphere_start(readings)
    } else if let Some((start, _, _)) = &screened {
        *start
    } else {
        algebraic_fit(readings, None).unwrap_or_else(|| sphere_start(readings))
    };
    let mode = match (sphere_only, reference.is_some()) {
        (true, _) => EllipsoidMode::Sphere,
        (false, true) => EllipsoidMode::Reference,
        (false, false) => EllipsoidMode::UnknownField,
    };
    let mean_ref = reference.map(|r| r.iter().sum::<f64>() / r.len() as f64);
    let spread = readings.iter().map(|x| norm(&sub(x, &b0))).sum::<f64>() / m as f64;
    // Parameters: A (6 entries, or one gain for the sphere), then b (3). A sphere without
    // a reference has A = I and the unknown field F as its last parameter instead, since
    // a gain and F cannot both be told from magnitudes alone.
    let gain = mean_ref.unwrap_or(1.0);
    let free_field = sphere_only && reference.is_none();
    let mut x0: Vec<f64> = if free_field {
        Vec::new()
    } else if sphere_only {
        vec![a0[0][0] * gain]
    } else {
        [a0[0][0], a0[0][1], a0[0][2], a0[1][1], a0[1][2], a0[2][2]]
            .into_iter()
            .map(|v| v * gain)
            .collect()
    };
    let na = x0.len();
    x0.extend_from_slice(&b0);
    if free_field {
        x0.push(spread);
    }
    let amat = |p: &[f64]| -> Mat3 {
        if free_field {
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        } else if sphere_only {
            [[p[0], 0.0, 0.0], [0.0, p[0], 0.0], [0.0, 0.0, p[0]]]
        } else {
            sym(&p[..6])
        }
    };
    // Without a reference, A is fitted against a magnitude of 1 and scaled to det(A) = 1
    // after. Its residuals are divided by det(A)^(1/3) so as to be in the readings' units:
    // with A = aA₁, det(A₁) = 1, (a|A₁(x − b)| − 1)/a = |A₁(x − b)| − F, F = 1/a. Left
    // relative, they shrink as the ellipsoid grows, so that any readings are fitted ever
    // better by an ever larger ellipsoid far away: on 120 random files with spikes, that
    // took five robust fits without a reference to 7–12 times the RMSE of the same files'
    // plain fits without their spikes.
    let unknown_field = mode == EllipsoidMode::UnknownField;
    let residuals = |p: &[f64], out: &mut [f64]| {
        let a = amat(p);
        let b = [p[na], p[na + 1], p[na + 2]];
        let target_const = if free_field { p[na + 3] } else { 1.0 };
        let units = if unknown_field { det(&a).cbrt() } else { 1.0 };
        for (i, (x, o)) in readings.iter().zip(out.iter_mut()).enumerate() {
            let t = reference.map_or(target_const, |r| r[i]);
            *o = (norm(&mul_vec(&a, &sub(x, &b))) - t) / units;
        }
    };
    let a_scale = x0[..na]
        .iter()
        .map(|v| v.abs())
        .fold(0.0, f64::max)
        .max(f64::MIN_POSITIVE);
    let mut scale: Vec<f64> = vec![a_scale; na];
    scale.extend([spread.max(f64::MIN_POSITIVE); 3]);
    if free_field {
        scale.push(spread.max(f64::MIN_POSITIVE));
    }
    let lsq = match &screened {
        Some((_, keep, _)) => lsq::robust_fit_from(&residuals, m, &x0, &scale, Some(keep)),
        None => lsq::fit(&residuals, m, &x0, &scale, robust),
    };
    let p = &lsq.params;
    let np = p.len();
    let mut a = amat(p);
    let b = [p[na], p[na + 1], p[na + 2]];
    let unit = |k: usize| -> Vec<f64> { (0..np).map(|l| f64::from(u8::from(k == l))).collect() };
    // The file's parameters (A's six entries, then b) as functions of the fit's, by the
    // rows of their Jacobian, which carry the fit's covariance over to them; and F's row,
    // where F is fitted.
    let mut jacobian: Vec<Vec<f64>> = (0..6)
        .map(|k| match (free_field, sphere_only) {
            (true, _) => vec![0.0; np],
            (false, true) if matches!(k, 0 | 3 | 5) => unit(0),
            (false, true) => vec![0.0; np],
            (false, false) => unit(k),
        })
        .collect();
    jacobian.extend((0..3).map(|i| unit(na + i)));
    let mut field_row = free_field.then(|| unit(na + 3));
    let mut field = mean_ref.unwrap_or(if free_field { p[na + 3] } else { 1.0 });
    if mode == EllipsoidMode::UnknownField {
        let d = det(&a);
        let c = d.powf(-1.0 / 3.0);
        let Some((f_row, a_rows)) = unit_determinant_jacobian(&a, c).filter(|_| d > 0.0) else {
            return Err(not_an_ellipsoid(
                readings,
                robust,
                "the readings do not determine an ellipsoid (the fitted shape is degenerate)",
                MORE_ATTITUDES,
            ));
        };
        let padded = |row: &[f64; 6]| -> Vec<f64> {
            row.iter()
                .copied()
                .chain(std::iter::repeat(0.0))
                .take(np)
                .collect()
        };
        for (k, row) in a_rows.iter().enumerate() {
            jacobian[k] = padded(row);
        }
        field_row = Some(padded(&f_row));
        a = a.map(|row| row.map(|v| v * c));
        field = c;
        if let Some(what) = run_off(readings, &a, &b, field) {
            return Err(not_an_ellipsoid(readings, robust, &what, RUN_OFF_ADVICE));
        }
    }
    if !a.iter().flatten().chain(&b).all(|v| v.is_finite()) || sqrt_spd(&a).is_none() {
        return Err(not_an_ellipsoid(
            readings,
            robust,
            "the ellipsoid fit did not converge to a positive-definite shape: the readings do not outline an ellipsoid",
            MORE_ATTITUDES,
        ));
    }
    jacobian.extend(field_row);
    let covariance = lsq.parameter_covariance().map(|c| c.transformed(&jacobian));
    let stderr = covariance.as_ref().map(|cov| {
        let se = cov.stderr();
        EllipsoidStderr {
            offset: [se[6], se[7], se[8]],
            matrix: std::array::from_fn(|i| std::array::from_fn(|j| se[SYM_INDEX[i][j]])),
            field: se.get(9).copied(),
            correlated_rows: lsq.correlated_rows(),
        }
    });
    let model = EllipsoidModel {
        offset: b,
        matrix: a,
        field,
        mode,
        residual_rms: lsq.residual_rms(),
        stderr,
        covariance,
        held_out_rms: lsq.held_out_rms,
    };
    Ok(EllipsoidFit { model, lsq })
}

/// The Jacobian of F = det(A)^(−1/3) and of the unit-determinant matrix F·A in the six
/// entries of A, fitted against a magnitude of 1: ∂F/∂A = −(F/3)·A⁻¹ (A symmetric, so an
/// entry off the diagonal counts twice), and ∂(F·aₖ)/∂aₗ = F·δₖₗ + aₖ·∂F/∂aₗ. The second
/// term takes out of F·A the overall scale that F holds: on an evenly covered sphere,
/// where the diagonal's errors have covariance ∝ I − J/5 (from the moments of uᵢ²), it
/// leaves the diagonal √(5/6) of F times A's own error.
fn unit_determinant_jacobian(a: &Mat3, field: f64) -> Option<([f64; 6], [[f64; 6]; 6])> {
    let inv = inverse(a)?;
    let (mut gradient, mut entries) = ([0.0; 6], [0.0; 6]);
    for i in 0..3 {
        for j in i..3 {
            let twice = if i == j { 1.0 } else { 2.0 };
            gradient[SYM_INDEX[i][j]] = -field / 3.0 * twice * inv[i][j];
            entries[SYM_INDEX[i][j]] = a[i][j];
        }
    }
    let rows = std::array::from_fn(|k| {
        std::array::from_fn(|l| field * f64::from(u8::from(k == l)) + entries[k] * gradient[l])
    });
    Some((gradient, rows))
}

/// Training rows a robust fit gave zero weight.
pub(crate) fn rejected(lsq: &LsqFit) -> Vec<usize> {
    lsq.weights
        .iter()
        .enumerate()
        .filter(|(_, &w)| w == 0.0)
        .map(|(i, _)| i)
        .collect()
}

impl Calibrator for EllipsoidCalibrator {
    fn method(&self) -> Method {
        Method::Ellipsoid
    }

    fn fit(&self, data: &TrainingData) -> Result<Fitted> {
        let (coverage, warnings, low) = check_training(
            data,
            10,
            Method::Ellipsoid,
            self.options.allow_low_coverage,
            self.options.robust,
        )?;
        let fit = fit_ellipsoid(data.readings, data.reference, low, self.options.robust)?;
        let model = Model::Ellipsoid(fit.model);
        Ok(Fitted {
            rejected_rows: rejected(&fit.lsq),
            notes: model.correlation_note().into_iter().collect(),
            model,
            coverage,
            warnings,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sphere_points(n: usize) -> Vec<Vec3> {
        (0..n)
            .map(|i| {
                let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
                let r = (1.0 - z * z).sqrt();
                let phi = 2.399_963_229_728_653 * i as f64;
                [r * phi.cos(), r * phi.sin(), z]
            })
            .collect()
    }

    #[test]
    fn pure_offset_is_recovered_exactly() {
        let b = [12.0, -7.0, 3.5];
        let readings: Vec<Vec3> = sphere_points(60)
            .iter()
            .map(|u| std::array::from_fn(|i| 50.0 * u[i] + b[i]))
            .collect();
        let refs = vec![50.0; 60];
        let fit = fit_ellipsoid(&readings, Some(&refs), false, false)
            .unwrap()
            .model;
        for i in 0..3 {
            assert!((fit.offset[i] - b[i]).abs() < 1e-8);
            for j in 0..3 {
                assert!((fit.matrix[i][j] - f64::from(u8::from(i == j))).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn the_fitted_field_s_standard_error_matches_root_n_its_spread_and_differences() {
        // On an evenly covered sphere the field strength is the fit's constant term,
        // orthogonal to the offset's degree-1 and the shape's degree-2 terms, so to first
        // order its error is the mean of the magnitudes' noise, uᵢ·εᵢ: σ/√n. Here
        // 0.5/√2000 = 0.0112; s² from 1 990 degrees of freedom is within 2 % of σ², and
        // the first-order terms left out are of order σ/F = 1 %.
        use rand::{rngs::StdRng, RngExt, SeedableRng};
        let (n, sigma, b) = (2000, 0.5, [12.0, -7.0, 3.5]);
        let mut rng = StdRng::seed_from_u64(7);
        let readings: Vec<Vec3> = sphere_points(n)
            .iter()
            .map(|u| {
                std::array::from_fn(|i| {
                    let z: f64 = rng.sample(rand_distr::StandardNormal);
                    50.0 * u[i] + b[i] + sigma * z
                })
            })
            .collect();
        let fit = fit_ellipsoid(&readings, None, false, false).unwrap();
        assert_eq!(fit.model.mode, EllipsoidMode::UnknownField);
        assert!(fit.lsq.correlated_rows().is_none());
        let se = fit.model.stderr.unwrap().field.unwrap();
        let expected = sigma / (n as f64).sqrt();
        assert!(
            (se / expected - 1.0).abs() < 0.05,
            "{se} against {expected}"
        );
        assert!((fit.model.field - 50.0).abs() < 4.0 * expected);

        // A sheared ellipsoid, where A⁻¹'s entries off the diagonal enter the gradient:
        // F's and the unit-determinant matrix's standard errors against the spread of
        // those estimates over 100 seeds, which has a relative error of 7 %.
        let m = [[1.2, 0.3, 0.1], [0.3, 0.9, 0.2], [0.1, 0.2, 1.1]];
        // F, A[0][0], A[0][1], A[1][2]: estimates and standard errors.
        let (mut estimates, mut errors) = (vec![vec![]; 4], vec![vec![]; 4]);
        for seed in 0..100 {
            let mut rng = StdRng::seed_from_u64(seed);
            let readings: Vec<Vec3> = sphere_points(400)
                .iter()
                .map(|u| {
                    let v = mul_vec(&m, &u.map(|c| 50.0 * c));
                    std::array::from_fn(|i| {
                        let z: f64 = rng.sample(rand_distr::StandardNormal);
                        v[i] + b[i] + sigma * z
                    })
                })
                .collect();
            let fit = fit_ellipsoid(&readings, None, false, false).unwrap().model;
            let se = fit.stderr.unwrap();
            for (k, (e, s)) in [
                (fit.field, se.field.unwrap()),
                (fit.matrix[0][0], se.matrix[0][0]),
                (fit.matrix[0][1], se.matrix[0][1]),
                (fit.matrix[1][2], se.matrix[1][2]),
            ]
            .into_iter()
            .enumerate()
            {
                estimates[k].push(e);
                errors[k].push(s);
            }
        }
        for k in 0..4 {
            let mean = estimates[k].iter().sum::<f64>() / 100.0;
            let spread =
                (estimates[k].iter().map(|f| (f - mean).powi(2)).sum::<f64>() / 99.0).sqrt();
            let rms = (errors[k].iter().map(|e| e * e).sum::<f64>() / 100.0).sqrt();
            assert!(
                (rms / spread - 1.0).abs() < 0.2,
                "{k}: {rms} against a spread of {spread}"
            );
        }

        // The Jacobian itself, entry by entry, against central differences of
        // det(A)^(−1/3) and of det(A)^(−1/3)·A.
        let p = [0.021, 0.004, -0.002, 0.018, 0.006, 0.025];
        let field = |p: &[f64]| det(&sym(p)).powf(-1.0 / 3.0);
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-6 * b.abs().max(1e-3);
        let (f_row, a_rows) = unit_determinant_jacobian(&sym(&p), field(&p)).unwrap();
        for l in 0..6 {
            let h = 1e-7;
            let (mut up, mut down) = (p, p);
            up[l] += h;
            down[l] -= h;
            let numeric = (field(&up) - field(&down)) / (2.0 * h);
            assert!(
                close(f_row[l], numeric),
                "F, entry {l}: {} against {numeric}",
                f_row[l]
            );
            for (k, row) in a_rows.iter().enumerate() {
                let numeric = (field(&up) * up[k] - field(&down) * down[k]) / (2.0 * h);
                assert!(
                    close(row[l], numeric),
                    "entry {k} of F·A, by entry {l}: {} against {numeric}",
                    row[l]
                );
            }
        }
    }

    /// An ellipsoid with every entry of A and b set, none small.
    fn skewed_model() -> EllipsoidModel {
        EllipsoidModel {
            offset: [30.0, -12.0, 80.0],
            matrix: [[0.83, 0.04, -0.02], [0.04, 1.11, 0.07], [-0.02, 0.07, 0.95]],
            field: 45.0,
            mode: EllipsoidMode::Reference,
            residual_rms: 0.3,
            stderr: None,
            covariance: None,
            held_out_rms: None,
        }
    }

    #[test]
    fn the_magnitude_s_gradient_is_its_central_differences() {
        let model = skewed_model();
        let reading = [52.0, 31.0, 47.0];
        let (m, g) = model.magnitude_gradient(&reading);
        assert_eq!(m, norm(&model.apply(&reading)));
        let entries = |k: usize| -> Vec<(usize, usize)> {
            (0..3)
                .flat_map(|i| (0..3).map(move |j| (i, j)))
                .filter(|&(i, j)| SYM_INDEX[i][j] == k)
                .collect()
        };
        for (k, gk) in g.iter().enumerate() {
            let h = 1e-6;
            let moved = |step: f64| {
                let mut m = model.clone();
                if k < 6 {
                    for (i, j) in entries(k) {
                        m.matrix[i][j] += step;
                    }
                } else {
                    m.offset[k - 6] += step * 100.0;
                }
                norm(&m.apply(&reading))
            };
            let scale = if k < 6 { 1.0 } else { 100.0 };
            let numeric = (moved(h) - moved(-h)) / (2.0 * h * scale);
            assert!(
                (gk - numeric).abs() <= 1e-7 * numeric.abs().max(1.0),
                "parameter {k}: {gk} against {numeric}"
            );
        }
    }

    #[test]
    fn pure_scale_is_inverted_and_unknown_field_has_unit_determinant() {
        let s = [1.2, 0.9, 1.05];
        let readings: Vec<Vec3> = sphere_points(80)
            .iter()
            .map(|u| std::array::from_fn(|i| 40.0 * s[i] * u[i]))
            .collect();
        let refs = vec![40.0; 80];
        let fit = fit_ellipsoid(&readings, Some(&refs), false, false)
            .unwrap()
            .model;
        for i in 0..3 {
            assert!((fit.matrix[i][i] - 1.0 / s[i]).abs() < 1e-9);
            assert!(fit.offset[i].abs() < 1e-8);
        }
        let free = fit_ellipsoid(&readings, None, false, false).unwrap().model;
        assert_eq!(free.mode, EllipsoidMode::UnknownField);
        assert!((det(&free.matrix) - 1.0).abs() < 1e-9);
        // det(A) = 1 with A = diag(c/sᵢ): F = 40·c = 40·(s₁s₂s₃)^(1/3).
        let expect = 40.0 * (s[0] * s[1] * s[2]).powf(1.0 / 3.0);
        assert!(
            (free.field - expect).abs() < 1e-7,
            "{} vs {expect}",
            free.field
        );
        for r in &readings {
            assert!((norm(&free.apply(r)) - free.field).abs() < 1e-7);
        }
    }

    #[test]
    fn the_magnitude_noise_gain_of_an_ellipsoid_is_a_closed_form() {
        // d|A(Bs − b)| = ûᵀA·dBs, û the corrected direction and A symmetric, so noise of σ
        // on each axis becomes σ·|Aû|, which the central differences must reproduce.
        let model = skewed_model();
        let readings: Vec<Vec3> = sphere_points(20)
            .iter()
            .map(|u| std::array::from_fn(|i| 45.0 * u[i] + model.offset[i] + 10.0))
            .collect();
        let gains = super::super::magnitude_noise_gains(&model, &readings).unwrap();
        for (r, gain) in readings.iter().zip(gains) {
            let corrected = model.apply(r);
            let u = corrected.map(|c| c / norm(&corrected));
            let closed = norm(&mul_vec(&model.matrix, &u));
            // Rounding in the differences: about 2e-10 relative (see the function).
            assert!((gain - closed).abs() < 1e-8, "{gain} vs {closed}");
        }
        // A = aI scales any noise by a, whatever the offset.
        let sphere = EllipsoidModel {
            matrix: [[0.8, 0.0, 0.0], [0.0, 0.8, 0.0], [0.0, 0.0, 0.8]],
            ..model
        };
        let gains = super::super::magnitude_noise_gains(&sphere, &[[500.0, 3.0, -4.0]]).unwrap();
        assert!((gains[0] - 0.8).abs() < 1e-8, "{gains:?}");
    }

    /// The Table 1 sensor with an offset of 40 % of the field, on the upper half of the
    /// sphere (about 150 of 300 attitudes), noise σ; and the same rows with rows 5, 40
    /// and 77 read three times too large, as a glitching logger might.
    fn half_sphere_with_spikes(seed: u64, noise: f64) -> (Vec<Vec3>, Vec<Vec3>) {
        use crate::simulate::{simulate, Field, Sensor};
        let sensor = Sensor {
            offset: [20_000.0, -15_000.0, 8_000.0],
            noise,
            ..Sensor::default()
        };
        let clean: Vec<Vec3> = simulate(&sensor, Field::Constant(5e4), 300, seed)
            .into_iter()
            .filter(|s| s.truth[2] > 0.0)
            .map(|s| s.measured)
            .collect();
        let mut spiked = clean.clone();
        for i in [5, 40, 77] {
            spiked[i] = spiked[i].map(|v| 3.0 * v);
        }
        (clean, spiked)
    }

    #[test]
    fn a_robust_fit_sets_three_spikes_aside_on_half_a_sphere() {
        // Before the robust start, all 18 such fits (seeds 1–3, σ = 1, 100, 500 nT, with
        // and without a reference) failed or ran off to an offset of 4e8 nT: the spikes
        // left the algebraic start no ellipsoid, or pulled the first least-squares pass
        // away from it. Now the robust fit should be the clean rows' own fit: Tukey's
        // weights on the clean rows are near 1, so to well within its standard errors.
        for seed in 1..=3 {
            for with_reference in [false, true] {
                let (clean, spiked) = half_sphere_with_spikes(seed, 100.0);
                let reference = vec![5e4; clean.len()];
                let reference = with_reference.then_some(reference.as_slice());
                let robust = fit_ellipsoid(&spiked, reference, false, true).unwrap();
                assert_eq!(rejected(&robust.lsq), vec![5, 40, 77], "seed {seed}");
                let plain = fit_ellipsoid(&clean, reference, false, false).unwrap();
                let se = plain.model.stderr.as_ref().unwrap().offset;
                for k in 0..3 {
                    let d = robust.model.offset[k] - plain.model.offset[k];
                    assert!(
                        d.abs() < 0.5 * se[k],
                        "seed {seed}, reference {with_reference}, axis {k}: {d} against {}",
                        se[k]
                    );
                }
            }
        }
    }

    #[test]
    fn a_plain_fit_says_when_gross_errors_are_in_its_rows() {
        let (clean, spiked) = half_sphere_with_spikes(2, 1.0);
        assert_eq!(gross_outliers(&spiked), 3);
        assert_eq!(gross_outliers(&clean), 0);
        // Whether it fails or not, the user hears of the three rows and of --robust.
        let data = TrainingData {
            readings: &spiked,
            reference: None,
        };
        let said = match EllipsoidCalibrator::default().fit(&data) {
            Ok(fitted) => fitted.warnings.join("\n"),
            Err(e) => e.to_string(),
        };
        let n = spiked.len();
        assert!(
            said.contains(&format!("3 of the {n} readings lie far off")),
            "{said}"
        );
        assert!(said.contains("--robust"), "{said}");
    }

    #[test]
    fn without_a_reference_the_field_is_the_mean_corrected_magnitude() {
        // The fit without a reference minimises Σ(|A₁(x − b)| − F)², det A₁ = 1, whose
        // derivative in F vanishes where F is the mean of |A₁(x − b)|. Residuals left
        // relative to the ellipsoid, Σ(|A₁(x − b)|/F − 1)², put F higher by σ²/F (their
        // derivative vanishes where mean − F = −mean((|A₁(x − b)| − F)²)/F): 5 nT here at
        // σ = 500 nT, against a fit converged to well under 0.01 nT.
        let (clean, _) = half_sphere_with_spikes(1, 500.0);
        let fit = fit_ellipsoid(&clean, None, false, false).unwrap();
        let m = &fit.model;
        let mean = clean
            .iter()
            .map(|r| norm(&mul_vec(&m.matrix, &sub(r, &m.offset))))
            .sum::<f64>()
            / clean.len() as f64;
        assert!((m.field - mean).abs() < 0.01, "{} vs {mean}", m.field);
    }

    #[test]
    fn a_fit_that_ran_off_to_a_far_larger_ellipsoid_is_refused() {
        // Readings on the upper half of the unit sphere. Its own sphere (F = 1, b = 0) is
        // a fit; a sphere of radius 101 centred 100 below the pole, or 100 to one side of
        // it, is not: seen from there the readings lie within 0.6° of one direction, and
        // F is 117 times their spread (0.87).
        let upper: Vec<Vec3> = sphere_points(400)
            .into_iter()
            .filter(|p| p[2] > 0.0)
            .collect();
        let identity = crate::linalg::IDENTITY;
        assert_eq!(run_off(&upper, &identity, &[0.0; 3], 1.0), None);
        for centre in [[0.0, 0.0, -100.0], [100.0, 0.0, 1.0]] {
            let what = run_off(&upper, &identity, &centre, 101.0).unwrap();
            assert!(what.contains("117 times the readings' spread"), "{what}");
        }
    }
}
