//! A parametric vector model first, then a GP on what it leaves: the relative magnitude
//! error |B̂|/b_ref − 1 as a function of the direction B̂/|B̂|. Taking direction and a
//! relative error makes the learnt correction a property of the sensor, independent of
//! the field strength it was trained in.
//!
//! Where the training rows' field varies far more than that error (a survey with a
//! scalar reference), the GP reads B̂/F instead, F the base model's field strength: the
//! direction, and through |B̂|/F the field strength, on which a cubic non-linearity's
//! relative error depends (as its square). See [`HybridInputs`] for when, and why not
//! otherwise.

use std::collections::BTreeMap;

use gp::{InputScaling, Inputs};
use serde::{Deserialize, Serialize};

use super::cubic::{fit_cubic, CubicFit, CubicModel};
use super::ellipsoid::{fit_ellipsoid, rejected};
use super::gpr::{fit_gp, hyperparameters, FittedGp, GpOptions, DEFAULT_INDUCING, EXACT_LIMIT};
use super::linear9::fit_linear9;
use super::{
    check_training, distinct_rows, magnitude_noise_gains, Calibrator, Corrected, Correction,
    Fitted, Method, Model, TrainingData,
};
use crate::coverage::Coverage;
use crate::error::{Error, Result};
use crate::linalg::{norm, Vec3};
use crate::lsq::{block_margin, CorrelatedRows, BLOCKS};
use crate::metrics::{rms, significant, variance};

/// What the hybrid's GP reads of a base-corrected reading B̂.
///
/// |B̂|/F is the one input that tells field strengths apart, but it is also the GP's
/// target plus one, times b_ref/F: with a constant reference the GP could learn the
/// target from it exactly and "correct" every reading to the reference, the trap of the
/// paper's formulation (measured: held-out RMSE 0.005 nT, far below the 1 nT noise, when
/// two spikes spread the base fit's magnitudes). Where ln b_ref varies across the
/// training rows with a standard deviation q times the target's, a predictor of the
/// target from |B̂|/F explains at most 1/(1 + q²) of its variance; from
/// [`FIELD_SPREAD_RATIO`] on (1 %), the GP reads B̂/F, and the direction otherwise.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HybridInputs {
    /// B̂/|B̂|, blind to the field strength; what model files written before
    /// `gp_inputs` existed have.
    #[default]
    Direction,
    /// B̂/F. Measured on 2 000 rows of a K3 = 0.02 sensor in fields of
    /// 45 000–55 000 nT: held-out RMSE 1.05 nT, where the direction gave 73 nT.
    VectorOverField,
}

/// Above this many training rows a hybrid whose GP reads the direction makes it sparse,
/// with [`DEFAULT_INDUCING`] points, unless `--inducing` says otherwise; one that also
/// reads the field strength stays exact up to [`EXACT_LIMIT`], as
/// `gpr` does. On the sphere, a 2-D input, 256 points hold the smooth error of a sensor
/// by direction. Measured on 1 200 and 1 800 rows of seven sensors (linear, cubic at two
/// strengths, quintic, cross-axis, saturating, a local bump; seeds 1–3), scored on 2 000
/// rows of another seed: the sparse fit's RMSE came within 0.022 % of the exact fit's,
/// and never more than 0.003 % above it, in 1.5–4.8 times less time at 1 200 rows and
/// 3.1–9.8 times at 1 800 (`cargo run --release --example sparse_hybrid`); and so on
/// 1 800 rows of either HMC5883L recording (4.7 s → 0.7 s). Over direction and field
/// strength the same points are spread over a shell: on a survey of a K3 = 0.02 sensor
/// the sparse fit was 0.7–6 % worse (BENCHMARKS.md, nineteenth session).
pub const DIRECTION_EXACT_LIMIT: usize = 1000;

impl HybridInputs {
    /// Above this many training rows a GP reading these inputs is sparse by default.
    pub fn exact_limit(self) -> usize {
        match self {
            HybridInputs::Direction => DIRECTION_EXACT_LIMIT,
            HybridInputs::VectorOverField => EXACT_LIMIT,
        }
    }
}

/// The inducing points of the hybrid's GP on `n` rows: those `given` by `--inducing`, else
/// [`DEFAULT_INDUCING`] above the inputs' [`HybridInputs::exact_limit`].
fn inducing_points(given: Option<usize>, inputs: HybridInputs, n: usize) -> Option<usize> {
    given.or_else(|| (n > inputs.exact_limit()).then_some(DEFAULT_INDUCING))
}

/// The RMS over the rows of `base`'s magnitude noise gain ([`magnitude_noise_gains`]) over
/// each row's reference: noise of σ on the readings is noise of σ times this on the
/// hybrid's target, the relative magnitude error.
pub(crate) fn relative_noise_gain(
    base: &Model,
    readings: &[Vec3],
    reference: &[f64],
) -> Result<f64> {
    let gains = magnitude_noise_gains(base, readings)?;
    let relative: Vec<f64> = gains.iter().zip(reference).map(|(g, b)| g / b).collect();
    Ok(rms(&relative))
}

/// The spread of ln b_ref over the training rows, relative to the spread of the GP's
/// target, from which the hybrid's GP also reads the field strength ([`HybridInputs`]).
pub const FIELD_SPREAD_RATIO: f64 = 10.0;

impl HybridInputs {
    fn of(self, v: &Vec3, field: f64) -> Vec3 {
        let scale = match self {
            HybridInputs::Direction => norm(v).max(f64::MIN_POSITIVE),
            HybridInputs::VectorOverField => field,
        };
        v.map(|c| c / scale)
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct HybridModel {
    /// `ellipsoid`, `linear9` or `cubic`.
    pub base_method: Method,
    /// What the GP reads (absent in older files: the direction).
    #[serde(default)]
    pub gp_inputs: HybridInputs,
    pub base: serde_json::Value,
    pub kernel: String,
    pub hyperparameters: BTreeMap<String, f64>,
    /// The GP's noise of the relative error (dimensionless): fitted, or where the rows
    /// were correlated, chosen on held-out blocks ([`HybridModel::block_validation`]),
    /// where it is a smoothing parameter more than an estimate of the sensor's noise.
    pub noise_std: f64,
    /// At the hyperparameters kept: with [`HybridModel::block_validation`], at the chosen
    /// noise, below the likelihood's maximum.
    pub log_marginal_likelihood: f64,
    /// The GP's RMS residual on its training rows over its leave-one-out RMS residual
    /// (exact GPs only): near 0 when it has fitted the training noise.
    #[serde(default)]
    pub in_sample_over_leave_one_out: Option<f64>,
    /// Training rows that repeat an earlier one exactly (reading and reference), which
    /// the GP counts once (see [`super::distinct_rows`]).
    #[serde(default)]
    pub repeated_rows: usize,
    /// Where the rows were correlated: how the GP's noise was chosen on held-out blocks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub block_validation: Option<BlockValidation>,
    pub gp: FittedGp,
    #[serde(skip)]
    base_model: Option<Box<Model>>,
}

impl HybridModel {
    /// The parameters of the base model.
    pub fn base_parameter_count(&self) -> Option<usize> {
        parameter_count_of(&self.base_model().ok()?)
    }

    /// The noise of one reading's relative magnitude error: [`HybridModel::noise_std`],
    /// as the likelihood found it, unless the rows were correlated. Held-out blocks then
    /// raised the GP's noise to smooth it, and the likelihood's, which counts the rows as
    /// independent, leaves out the noise they share; what the GP misses on a block of rows
    /// it did not see holds it ([`BlockValidation::held_out_rms`]). On the last 30 % of
    /// the full-sphere HMC5883L file (the hybrid fitted on the rest), 86 % of errors lay
    /// within ±2 `b_std` with the likelihood's noise (0.31 % of the field against
    /// 0.42 % missed on held-out blocks), and 93 % with the blocks'. Where the noise the
    /// rows share is all there is, as on a simulated spiral scored at independent
    /// attitudes, this errs on the safe side: 98–100 % against 96–99 % (K3 = 1e-3; the
    /// `correlated_rows` example).
    pub fn reading_noise(&self) -> f64 {
        match &self.block_validation {
            Some(v) => {
                let likelihood = self.noise_std / v.noise_factor.sqrt();
                v.held_out_rms()
                    .map_or(likelihood, |rms| rms.max(likelihood))
            }
            None => self.noise_std,
        }
    }

    /// The variance of a new reading's own relative error, beside the GP's uncertainty
    /// and the base's error: [`HybridModel::reading_noise`], of residuals that the base's
    /// p parameters, fitted on the GP's n rows, left smaller than the noise by (n − p)/n
    /// in variance, the degrees of freedom the fit used. `base` is this model's base, as
    /// `HybridModel::base_model` gives it.
    pub fn reading_variance(&self, base: &Model) -> f64 {
        let n = self.gp.n_train() as f64;
        let p = parameter_count_of(base).unwrap_or(0) as f64;
        self.reading_noise().powi(2) * n / (n - p).max(1.0)
    }

    /// The reading's leverage on the base ([`VectorModel::leverage`](super::VectorModel::leverage)): the variance of
    /// the base's relative magnitude at `reading` from the error of its fitted
    /// parameters, in units of [`HybridModel::reading_variance`]. It grows with the
    /// reading's distance from the training attitudes. (The noise in the base's own
    /// residuals is more than the GP leaves where the base misses a non-linearity, which
    /// the GP then learns; in units of either, the leverage is the same.) A base without
    /// a covariance, in files written before it, takes the mean over the training
    /// attitudes, p/n. Without either, on 80 rows of the simulated sensor, 90–96 % of
    /// held-out errors lay within ±2σ, with the mean 93–97 % (`bench/std_coverage.py 80
    /// hybrid`); but trained on the quarter of the sphere around one pole, with the mean,
    /// 22–53 %.
    pub fn base_leverage(&self, base: &Model, reading: &Vec3) -> f64 {
        let leverage = base.as_vector_model().and_then(|m| m.leverage(reading));
        leverage.unwrap_or_else(|| {
            parameter_count_of(base).unwrap_or(0) as f64 / self.gp.n_train() as f64
        })
    }

    /// The field strength of the base model.
    pub fn base_field(&self) -> Option<f64> {
        field_of(&self.base_model().ok()?)
    }

    /// This model as read from a file, with its base rebuilt (and so checked) once
    /// rather than at every correction.
    pub(super) fn with_base_loaded(mut self) -> Result<Self, String> {
        let base = Model::from_params(self.base_method, self.base.clone())?;
        if field_of(&base).is_none() {
            return Err(format!(
                "its base is {}, which is not a vector model",
                self.base_method.name()
            ));
        }
        self.base_model = Some(Box::new(base));
        Ok(self)
    }

    pub(crate) fn base_model(&self) -> Result<Model> {
        match &self.base_model {
            Some(m) => Ok((**m).clone()),
            None => {
                Model::from_params(self.base_method, self.base.clone()).map_err(Error::Unsupported)
            }
        }
    }
}

/// The parameters of a parametric base model.
fn parameter_count_of(base: &Model) -> Option<usize> {
    base.as_vector_model().map(|m| m.parameter_count())
}

/// The field strength a parametric base model fitted.
fn field_of(base: &Model) -> Option<f64> {
    base.as_vector_model().map(|m| m.field())
}

impl Correction for HybridModel {
    fn correct(&self, readings: &[Vec3]) -> Result<Corrected> {
        let base_model = self.base_model()?;
        let base = base_model
            .as_vector_model()
            .ok_or_else(|| Error::Unsupported("hybrid base is not parametric".into()))?;
        let field = base.field();
        // The base's vectors alone: the hybrid's b_std holds its base's error its own way.
        let vectors = base.correct_vectors(readings);
        let dirs: Vec<f64> = vectors
            .iter()
            .flat_map(|v| self.gp_inputs.of(v, field))
            .collect();
        let p = self.gp.predict(&Inputs::new(dirs, 3)?, true)?;
        // As gpr's: the GP's uncertainty and a reading's noise, and the base's error.
        let reading_variance = self.reading_variance(&base_model);
        let var = p.variance.unwrap_or_default();
        let mut magnitude = Vec::with_capacity(vectors.len());
        let mut std = Vec::with_capacity(vectors.len());
        let mut vector = Vec::with_capacity(vectors.len());
        // A reading's own noise is the sensor's, the same in any field: the relative
        // variance was measured on rows in a field of about F, so F² times it is the
        // variance in the data's units. Taken as relative, it shrank with the field: at
        // 30 000 nT, of a model fitted at 45 000–55 000, 72.5 % of errors lay within
        // ±2 b_std.
        let noise_variance = reading_variance * field * field;
        for (i, (v, r)) in vectors.iter().zip(readings).enumerate() {
            let m = norm(v);
            let g = 1.0 + p.mean[i];
            let c = m / g;
            magnitude.push(c);
            // d(m/g)/dê = −m/g²: the relative error's standard deviation, to first order,
            // for the GP's error and the base's, which scale with the field.
            let relative = var.get(i).copied().unwrap_or(0.0)
                + reading_variance * self.base_leverage(&base_model, r);
            let scale = m / (g * g);
            std.push((scale * scale * relative + noise_variance / (g * g)).sqrt());
            vector.push(v.map(|x| x / g));
        }
        Ok(Corrected {
            magnitude,
            std: Some(std),
            vector: Some(vector),
        })
    }
}

/// Below this in-sample / leave-one-out residual ratio the hybrid's GP is said to have
/// fitted the training noise. Measured on 80 simulated rows, seeds 1–100 (`cargo run
/// --release --example hybrid_noise -- 100 rbf`), with the rbf kernel: with a real
/// non-linearity (K3 = 1e-3) every fit scores 0.22–0.50; at K3 = 2e-4, 99 score
/// 0.27–0.67 and one 0.066; on the linear sensor 0.41–1, there being nothing to learn.
/// Before [`MIN_LENGTH`], 59 of the linear sensor's fits and 4 at K3 = 2e-4 interpolated
/// (below 0.1). With [`KERNEL_WITH_REFERENCE`] none does: 0.63–0.80, 0.31–0.83 and
/// 0.41–1.
const OVERFIT_RATIO: f64 = 0.1;

/// Below this share of its noise σ (RMS over the training rows) the hybrid's GP corrects
/// next to nothing, and the base alone does the same without the GP's cost. Measured with
/// `tamcal fit` and `apply`: on the Table 1 sensor the GP's correction was under 0.0001
/// of σ on every one of seeds 1–3 at 400 and 2 000 rows, where its amplitude fell to its
/// lower bound, as on 100 000 rows of a cubic sensor on the cubic base (0.0007) and on the
/// real counts file (0.0006); a GP that learns a pattern, or the noise of a few rows, stays
/// well above it (0.07–0.36 at 96 rows; 0.11 on 200 rows of a cubic sensor; 0.085 on the
/// full-sphere HMC5883L).
const NEGLIGIBLE_CORRECTION: f64 = 0.01;

/// The shortest length scale of the hybrid's kernel, in radians of direction (its inputs
/// lie on or near the unit sphere, where the distance between two is about the angle
/// between their directions). What a linear model leaves of a magnetometer's error varies
/// slowly with direction: a cubic non-linearity is a spherical harmonic of degree 3, whose
/// features span about a radian. A GP free to go shorter can make every training row
/// independent of the others and take their noise for signal. The likelihood then cannot
/// tell signal from noise, and its best point may be either; with 80 rows, it was the
/// signal on 59 of 100 seeds of a linear sensor (`cargo run --release --example
/// hybrid_noise`). With this bound it was on none, and the held-out RMSE was as good or
/// better with every non-linearity there; on the real recordings the hybrid stays within
/// 2 % of the ellipsoid (`real_holdout`).
pub const MIN_LENGTH: f64 = 0.1;

/// The hybrid's kernel unless told otherwise: [`KERNEL_WITH_REFERENCE`] where the
/// training rows have a reference, [`KERNEL_WITHOUT_REFERENCE`] where the field strength
/// is fitted.
pub const AUTO_KERNEL: &str = "auto";

/// An rbf for what varies locally, and the polynomial kernels of degree 3 and 4, each
/// with its own amplitude, for what a magnetometer's non-linearity leaves. A per-axis
/// error of order 2 or 3 in the field (a quadratic or cubic transfer function, or a
/// product of two axes) changes the magnitude by a polynomial of degree 3 or 4 in the
/// direction; the ellipsoid takes degrees 0–2 of it, and these kernels span the rest,
/// which an rbf alone builds out of local bumps that 80 rows do not pin down. Measured
/// at 80 rows, seeds 1–30 (`cargo run --release --example hybrid_kernels`): held-out
/// RMSE 1.061 nT on a K3 = 1e-3 sensor, against 1.537 for the rbf alone and 1.274 for
/// gpr, and as good or better than the rbf on six other kinds of non-linearity but a
/// local bump (2.031 against 2.004). The kernels are homogeneous, (u·u')^d: given a σ0²
/// of its own, (σ0² + u·u')⁴ took the lowest value allowed on every fit looked at, and
/// the fit took longer (61 s against 51 s on 2 000 rows).
pub const KERNEL_WITH_REFERENCE: &str = "rbf+poly3+poly4";

/// Without a reference the magnitude's spread holds the field's own changes as the
/// sensor moves about (a room's), which a polynomial over direction learns as if it
/// were the sensor's and carries to attitudes the rows did not have; an rbf falls back
/// to zero there. Measured on held-out blocks of the full-sphere HMC5883L recording
/// (`real_holdout`): 0.560 % with the rbf, 0.606 % with the polynomial terms, 0.565 %
/// for the ellipsoid; with the noise chosen on blocks of correlated rows
/// ([`BlockValidation`]), 0.557 % and 0.566 %.
pub const KERNEL_WITHOUT_REFERENCE: &str = "rbf";

/// `kernel`, with [`AUTO_KERNEL`] resolved for training rows with or without a reference.
fn resolve_kernel(kernel: &str, has_reference: bool) -> &str {
    match (kernel, has_reference) {
        (AUTO_KERNEL, true) => KERNEL_WITH_REFERENCE,
        (AUTO_KERNEL, false) => KERNEL_WITHOUT_REFERENCE,
        (other, _) => other,
    }
}

/// The coverage from which a hybrid on another base says where the cubic terms are
/// plainly there. With one field, the cubic is told from the gain by its degree-3
/// harmonic over the sphere; on part of it, other errors that vary along the path can
/// take its place. The first 2 000 rows of the full-sphere HMC5883L file (coverage 50 %)
/// gave F = 264 from blocks with c = 0.27–0.70 and scale factors of 1.03–2.2 (0.91–1.09
/// on the whole file, F = 2.2): no sensor's. Its first 4 000 rows (81 %) gave no note,
/// the first 6 000 (91 %) F = 11 with c within 0.008 of the whole file's. The cost: a
/// simulated sensor with a real cubic error seen over half the sphere gets no note
/// either (K3 = 1e-3, the upper half of 200 rows: F = 1 062), where its F was right; the
/// README's advice on `--base cubic` stands for it.
pub const TRANSFER_NOTE_COVERAGE: f64 = 0.75;

/// Whether `coverage` of `rows` readings is enough for the cubic terms to be taken as the
/// sensor's: [`TRANSFER_NOTE_COVERAGE`], or on fewer rows 80 % of what as many readings
/// at random attitudes over the sphere would cover, for those cannot reach it: 40 such
/// rows cover 72 % of the cells in the median (62 % in the worst 5 %), 20 rows 47 %.
/// Measured on 2 000 draws each: the rule passes 96–100 % of full-sphere sets of 20–60
/// rows; of half-sphere sets (in any orientation), 46 % at 20 rows, 37 % at 30, 8 % at 40
/// and 0.6 % at 60, where F and the share still stand between them and the cubic base.
pub fn covers_enough_for_cubic(coverage: &Coverage, rows: usize) -> bool {
    let at_random = 1.0 - (1.0f64 - 1.0 / coverage.cells.max(1) as f64).powi(rows as i32);
    coverage.fraction >= TRANSFER_NOTE_COVERAGE.min(0.8 * at_random)
}

/// The hybrid's GP noise chosen on held-out blocks of consecutive rows, where the base
/// found its rows correlated and they are at least [`BLOCKS`] × `NOISE_BLOCK_ROWS`.
///
/// The GP's training rows, in their order, are cut into [`BLOCKS`] runs. For σn² the
/// likelihood's times `NOISE_STEP`^k, k = 0 … `NOISE_STEPS`, each run's targets are
/// predicted from the rows outside it and its [`block_margin`] (in closed form, with the
/// kernel as fitted), and the one-standard-error rule picks among them. A run's
/// neighbours share its noise; rows recorded at other times do not, so what the GP learnt
/// of shared noise does not help it there. Raising σn² shrinks the GP's correction, most
/// in what few rows pin down (a local bump) and least in what many do (a cubic error over
/// the sphere); at the largest factor the correction is nil, and the hybrid corrects as
/// its base does.
///
/// Measured on the Table 1 sensor turned along a spiral with AR(1) noise, seeds 0–5,
/// scored on 2 000 rows at independent attitudes with independent noise
/// (`correlated_rows -- N RHO 6 TURNS K3 hybrid`), RMSE with the likelihood's noise →
/// with the blocks' (the ellipsoid's score, for the linear sensor):
/// - linear sensor: 1 500 rows in 20 turns, ρ = 0.9: 1.6–19 % worse than the ellipsoid →
///   the ellipsoid's score on every seed (the largest factor); ρ = 0.5: −0.0 to +0.5 % →
///   the same; 800 rows in 8 turns, ρ = 0.9: 20–29 % worse → the same.
/// - K3 = 1e-3, 1 500 rows: 1.11–1.22 → 1.01–1.10 nT at ρ = 0.9, 1.02–1.08 → 0.99–1.04 at
///   ρ = 0.5, 1.06–1.28 → 1.07–1.14 at ρ = 0.97; 800 rows: 1.27–1.38 → 1.11–1.20 at
///   ρ = 0.9, 1.08–1.15 → 1.02–1.06 at ρ = 0.5.
/// - K3 = 1e-3 with independent noise, whose unmodelled cubic alone makes the ellipsoid's
///   residuals correlated along the path: within 0.25 % of the likelihood's fit (0.8 %
///   on average at 80 rows, 0.1–0.2 % at 120–160).
/// - Fewer rows: see `NOISE_BLOCK_ROWS`.
///
/// On the HMC5883L recordings' held-out quarters (`real_holdout`) the hybrid went from
/// 0.560 to 0.557 % on the full sphere, and from 1.030 to 1.038 % on the tilt file, the
/// ellipsoid's score (1.037 % since the ellipsoid's residuals without a reference are in
/// the readings' units): there the blocks chose the largest factor on all four quarters,
/// where the likelihood's GP had helped on two.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BlockValidation {
    pub blocks: usize,
    /// Rows either side of each block left out with it ([`block_margin`]).
    pub margin: usize,
    /// The chosen σn² over the likelihood's.
    pub noise_factor: f64,
    /// (factor, RMS held-out residual of the target) for each factor tried; the target
    /// is the relative magnitude error.
    pub rms_by_factor: Vec<(f64, f64)>,
    /// RMS of the target itself: what the base alone leaves on the same rows.
    pub rms_base: f64,
}

impl BlockValidation {
    /// The RMS of what the GP, at the chosen noise, missed of the target on each block
    /// predicted from the others: a relative magnitude error.
    pub fn held_out_rms(&self) -> Option<f64> {
        self.rms_by_factor
            .iter()
            .find(|(f, _)| *f == self.noise_factor)
            .map(|(_, rms)| *rms)
    }

    /// Whether the largest factor was chosen, at which the GP corrects nothing: at no
    /// noise tried did it predict the blocks better than its base by more than the blocks
    /// can tell.
    pub fn base_alone(&self) -> bool {
        self.rms_by_factor
            .last()
            .is_some_and(|(f, _)| *f == self.noise_factor)
    }

    /// What the chosen noise does on the held-out blocks, as the fit's note and the
    /// report say it.
    pub fn outcome(&self) -> String {
        if self.base_alone() {
            "at no noise tried did the GP predict the blocks measurably better than the base alone, so it corrects nothing".into()
        } else {
            format!(
                "{:.1} % of the base's held-out residual, against {:.1} % with the likelihood's noise",
                100.0 * self.relative_rms(self.noise_factor).unwrap_or(f64::NAN),
                100.0 * self.relative_rms(1.0).unwrap_or(f64::NAN)
            )
        }
    }

    /// The held-out RMS residual at `factor` over the base's, if it was tried.
    pub fn relative_rms(&self, factor: f64) -> Option<f64> {
        self.rms_by_factor
            .iter()
            .find(|(f, _)| *f == factor)
            .map(|(_, r)| r / self.rms_base)
    }
}

/// The step between the noise variances tried on held-out blocks ([`BlockValidation`]).
pub const NOISE_STEP: f64 = 4.0;
/// The steps tried: at 4⁸ = 65 536 times the likelihood's noise, the GP's held-out
/// residual was that of the base alone to 0.1 % on every fit measured.
pub const NOISE_STEPS: i32 = 8;

/// Rows each held-out block needs, at least, for the GP's noise to be chosen on blocks.
/// Unlike the base's standard errors (which need blocks longer than the correlation,
/// [`crate::lsq::BLOCK_ROWS`]), a held-out block needs no length of its own: its
/// [`block_margin`] keeps the rows that share its noise out of its prediction. Measured
/// with `correlated_rows -- N RHO 12 4 K3 hybrid` (N = 60–160, ρ = 0.7 and 0.9, K3 = 0
/// and 1e-3), where at first only 200 rows or more were validated on blocks: the linear
/// sensor's hybrid went from 6.7–9.9 % worse than the ellipsoid on average to 0.4–3.8 %,
/// and the cubic one's mean RMSE fell by 0.5–5 % on every set-up, though its worst seed
/// rose at 60–120 rows and ρ = 0.9 (1.84 → 2.02 nT at 60, 1.54 → 1.63 at 120). Blocks of
/// 2 rows (40–50 rows) changed the mean by under 1 %.
pub const NOISE_BLOCK_ROWS: usize = 3;

/// The note of a hybrid whose base found its rows correlated.
fn correlated_note(c: &CorrelatedRows, v: Option<&BlockValidation>, base: Method) -> String {
    let chosen = match v {
        None => "its GP takes the rows as independent too, and can learn noise they share as if it were the sensor's: judge the hybrid against ellipsoid on a held-out block of consecutive rows (fit --rows :70%, evaluate --rows 70%:)".to_string(),
        Some(v) if v.base_alone() => format!(
            "its GP, which takes the rows as independent, had its noise chosen by predicting {} blocks of consecutive rows from the others: {}; the hybrid corrects as --method {} does",
            v.blocks,
            v.outcome(),
            base.name()
        ),
        Some(v) => format!(
            "its GP, which takes the rows as independent, had its noise chosen by predicting {} blocks of consecutive rows from the others: {} times the likelihood's, which leaves {}",
            v.blocks,
            v.noise_factor,
            v.outcome()
        ),
    };
    format!("the hybrid's base: {}; {chosen}", c.note())
}

/// Of candidates ordered from the least smoothing to the most, each with its squared
/// residual on every held-out block, the index of the most smoothing one whose mean
/// exceeds the lowest mean by at most one standard error of their paired per-block
/// differences: the one-standard-error rule of cross-validation (Hastie, Tibshirani &
/// Friedman, The Elements of Statistical Learning, 2nd ed., §7.10) on paired
/// differences. Held-out blocks still share a little with the rows
/// that predict them, which flatters the less smoothed fits; the rule leans the other
/// way by no more than the blocks can tell apart. Measured with `correlated_rows` over
/// seeds 0–5 (800 rows in 8 turns, 1 500 in 20, ρ = 0, 0.5, 0.9, K3 = 0 and 1e-3): the
/// lowest mean alone left the hybrid 6.6 % worse than the ellipsoid on one seed of a
/// linear sensor, and 1.38 nT where the others scored 1.11–1.15 on one of a cubic one;
/// this rule gave the ellipsoid's score and 1.20 there, and was within 0.2 % of the
/// lowest mean's mean RMSE on every other set-up. The rule on the best candidate's own
/// per-block spread chose more smoothing still, and cost 1.2 % on 1 500 rows at
/// ρ = 0.9.
fn one_standard_error_choice(per_block: &[Vec<f64>]) -> usize {
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let lowest = (0..per_block.len())
        .min_by(|&a, &b| mean(&per_block[a]).total_cmp(&mean(&per_block[b])))
        .expect("one candidate at least");
    (lowest..per_block.len())
        .rev()
        .find(|&k| {
            let diff: Vec<f64> = per_block[k]
                .iter()
                .zip(&per_block[lowest])
                .map(|(a, b)| a - b)
                .collect();
            let g = diff.len() as f64;
            let m = mean(&diff);
            let sd = (diff.iter().map(|d| (d - m).powi(2)).sum::<f64>() / (g - 1.0)).sqrt();
            m <= sd / g.sqrt()
        })
        .unwrap_or(lowest)
}

/// Chooses the GP's noise variance by leaving out blocks of consecutive rows.
fn noise_from_blocks(
    gp: &FittedGp,
    x: &Inputs,
    target: &[f64],
    lag1: f64,
) -> Result<(FittedGp, BlockValidation)> {
    let n = target.len();
    let blocks: Vec<std::ops::Range<usize>> = (0..BLOCKS)
        .map(|b| b * n / BLOCKS..(b + 1) * n / BLOCKS)
        .collect();
    let margin = block_margin(lag1, n);
    let fitted = gp.noise_variance();
    let factors: Vec<f64> = (0..=NOISE_STEPS).map(|k| NOISE_STEP.powi(k)).collect();
    let noises: Vec<f64> = factors.iter().map(|f| f * fitted).collect();
    let predicted = gp.leave_blocks_out(x, target, &blocks, margin, &noises)?;
    let per_block: Vec<Vec<f64>> = predicted
        .iter()
        .map(|p| {
            blocks
                .iter()
                .map(|b| {
                    b.clone().map(|i| (target[i] - p[i]).powi(2)).sum::<f64>() / b.len() as f64
                })
                .collect()
        })
        .collect();
    // Over all rows: the blocks' mean squares weighted by their rows.
    let rms_by_factor: Vec<(f64, f64)> = factors
        .iter()
        .zip(&per_block)
        .map(|(f, mse)| {
            let ss: f64 = mse
                .iter()
                .zip(&blocks)
                .map(|(m, b)| m * b.len() as f64)
                .sum();
            (*f, (ss / n as f64).sqrt())
        })
        .collect();
    let best = factors[one_standard_error_choice(&per_block)];
    let gp = if best == 1.0 {
        gp.clone()
    } else {
        gp.with_noise_variance(x, target, best * fitted)?
    };
    Ok((
        gp,
        BlockValidation {
            blocks: BLOCKS,
            margin,
            noise_factor: best,
            rms_by_factor,
            rms_base: rms(target),
        },
    ))
}

/// The parametric model a hybrid starts from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum HybridBase {
    /// `cubic` where the rows show a cubic error on the sensor's axes plainly (see
    /// [`choose_base`]), `ellipsoid` otherwise.
    #[default]
    Auto,
    /// This one: `ellipsoid`, `linear9` or `cubic`.
    Given(Method),
}

/// The hybrid's base where it is chosen from the rows ([`HybridBase::Auto`]): `cubic`
/// where its fit finds the sensor's cubic error ([`CubicModel::cubic_error`]: a strong F,
/// and a quarter of linear9's residual taken) over most of the sphere
/// (`covers_enough_for_cubic`), `ellipsoid` otherwise. With `--robust`, whose weights
/// give no F, a plain fit of the rows the robust cubic kept is judged.
///
/// The GP on the ellipsoid learns a cubic error as a relative error by direction, which
/// is right at the training field only (it grows as the square of the field), and the
/// ellipsoid takes part of it into its gain at that field. Measured on random sensors
/// (offset up to 5 % of the field, scale 0.9–1.1, non-orthogonality up to 0.03,
/// K3 ∈ {0, ±1e-3 … 5e-3}, σ = 0.3–10 nT, at 50 000 nT or in 45 000–55 000 nT), scored
/// on 400 rows of another seed at 50 000 and at 45 000 nT, RMSE over σ; seeds 1–200 set
/// [`crate::calibrate::CUBIC_SHARE`]:
/// - seeds 201–400, 40–600 rows: `cubic` chosen for 120 of 121 cubic sensors, none of 79
///   linear ones. At 42 rows or more in a steady field the medians went from 1.11 / 8.76
///   (worst 1.35 / 90) on the ellipsoid to 1.06 / 1.07 (worst 1.25 / 1.24), as `cubic`;
///   in a varying field from 1.32 / 1.45 to 1.04 / 1.04.
/// - seeds 401–600, 20–40 rows: `cubic` chosen for 105 of 116 cubic sensors, none of 84
///   linear ones; in a steady field 1.91 / 8.77 → 1.36 / 1.34, in a varying one
///   8.75 / 10.1 → 1.30 / 1.28.
/// - with `--robust`, on files of 60–600 rows with 1 to n/50 gross errors (readings
///   doubled, tripled, negated, ten times too large, or moved by 1–5 times the field on
///   one axis), a third with t₃ noise on top: `cubic` chosen for 94 of 98 cubic sensors,
///   none of 62 linear ones (25 heavy-tailed); 1.12 / 8.73 → 1.07 / 1.05 with Gaussian
///   noise, 1.31 / 5.53 → 1.16 / 1.14 with heavy-tailed.
///
/// In `nonlinear_transfer` (80 rows, seeds 1–30) it chose `cubic` on every seed of a
/// cubic, saturating or quintic error, on none of a quadratic or cross-axis one, and on 5
/// of a local bump's.
pub fn choose_base(cubic: &CubicModel) -> Method {
    match cubic.cubic_error() {
        Some(_) => Method::Cubic,
        None => Method::Ellipsoid,
    }
}

/// A cubic fit of the training rows, and the model that says whether its cubic terms are
/// the sensor's: the fit itself, or for a robust fit (whose weights give no F) a plain fit
/// of the rows it kept. `None` where the cubic cannot be fitted.
fn judged_cubic(data: &TrainingData, robust: bool) -> Option<(CubicFit, CubicModel)> {
    let fit = fit_cubic(data.readings, data.reference, robust).ok()?;
    if !robust {
        let judge = fit.model.clone();
        return Some((fit, judge));
    }
    let mut kept = vec![true; data.readings.len()];
    for &i in &fit.rejected {
        kept[i] = false;
    }
    fn keep<T: Copy>(rows: &[T], kept: &[bool]) -> Vec<T> {
        rows.iter()
            .zip(kept)
            .filter(|(_, k)| **k)
            .map(|(x, _)| *x)
            .collect()
    }
    let readings = keep(data.readings, &kept);
    let reference = data.reference.map(|r| keep(r, &kept));
    let judge = fit_cubic(&readings, reference.as_deref(), false)
        .ok()?
        .model;
    Some((fit, judge))
}

#[derive(Clone, Debug)]
pub struct HybridCalibrator {
    pub base: HybridBase,
    pub gp: GpOptions,
    pub allow_low_coverage: bool,
}

impl Default for HybridCalibrator {
    fn default() -> Self {
        HybridCalibrator {
            base: HybridBase::Auto,
            gp: GpOptions {
                kernel: AUTO_KERNEL.into(),
                ..GpOptions::default()
            },
            allow_low_coverage: false,
        }
    }
}

impl HybridCalibrator {
    /// The base as `self.base` asks (`auto`: cubic where [`choose_base`] takes it, from a
    /// cubic fit on rows that cover enough of the sphere, else the ellipsoid), fitted,
    /// with the rows it set aside; its notes go to `notes`.
    fn fit_base(
        &self,
        data: &TrainingData,
        low: bool,
        covers_for_cubic: bool,
        notes: &mut Vec<String>,
    ) -> Result<(Method, Model, Vec<usize>)> {
        let robust = self.gp.robust;
        // The cubic fit that chooses the base, kept as the base where it is chosen.
        let deciding_cubic = match self.base {
            HybridBase::Auto if !low && covers_for_cubic => judged_cubic(data, robust),
            _ => None,
        };
        let base_method = match self.base {
            HybridBase::Given(m) => m,
            HybridBase::Auto => deciding_cubic
                .as_ref()
                .map_or(Method::Ellipsoid, |(_, judge)| choose_base(judge)),
        };
        let (base, rejected_rows) = match base_method {
            Method::Ellipsoid => {
                let f = fit_ellipsoid(data.readings, data.reference, low, robust)?;
                let r = rejected(&f.lsq);
                (Model::Ellipsoid(f.model), r)
            }
            Method::Linear9 => {
                let (m, r) = fit_linear9(data.readings, data.reference, robust)?;
                (Model::Linear9(m), r)
            }
            Method::Cubic => {
                let fit = match deciding_cubic {
                    Some((fit, judge)) => {
                        notes.extend(judge.chosen_base_note());
                        fit
                    }
                    None => {
                        let fit = fit_cubic(data.readings, data.reference, robust)?;
                        notes.extend(
                            fit.model
                                .insignificance_note()
                                .map(|n| format!("the hybrid's base: {n} (--base ellipsoid)")),
                        );
                        fit
                    }
                };
                (Model::Cubic(fit.model), fit.rejected)
            }
            other => {
                return Err(Error::Usage(format!(
                    "--base {} : the hybrid's base must be ellipsoid, linear9 or cubic",
                    other.name()
                )))
            }
        };
        Ok((base_method, base, rejected_rows))
    }

    pub fn fit_observed(
        &self,
        data: &TrainingData,
        on_start: &(dyn Fn(usize, usize) + Sync),
    ) -> Result<Fitted> {
        let (coverage, mut warnings, low) = check_training(
            data,
            12,
            Method::Hybrid,
            self.allow_low_coverage,
            self.gp.robust,
        )?;
        if let (true, HybridBase::Given(m)) = (low, self.base) {
            if m != Method::Ellipsoid {
                return Err(Error::Unsupported(format!(
                    "coverage {:.0} % of the sphere: too little to determine the hybrid's {} base, which has no simpler form; rotate the sensor through more attitudes, or use --base ellipsoid with --allow-low-coverage (offset and one gain)",
                    100.0 * coverage.fraction,
                    m.name()
                )));
            }
        }
        let robust = self.gp.robust;
        let mut notes = Vec::new();
        // On part of the sphere the cubic terms are not told from what else varies along
        // the path (see TRANSFER_NOTE_COVERAGE).
        let covers_for_cubic = covers_enough_for_cubic(&coverage, data.readings.len());
        let (base_method, base, rejected_rows) =
            self.fit_base(data, low, covers_for_cubic, &mut notes)?;
        let correlated = base.correlated_rows();
        let field = field_of(&base).expect("the base is parametric");
        let corrected = base.correct(data.readings)?;
        let vectors = corrected.vector.expect("parametric models give vectors");
        let keep: Vec<usize> = (0..vectors.len())
            .filter(|i| !rejected_rows.contains(i))
            .collect();
        let distinct = distinct_rows(data.readings, data.reference, &keep);
        let repeated_rows = keep.len() - distinct.len();
        let keep = distinct;
        let reference = |i: usize| data.reference.map_or(field, |r| r[i]);
        let target: Vec<f64> = keep
            .iter()
            .map(|&i| norm(&vectors[i]) / reference(i) - 1.0)
            .collect();
        let log_reference: Vec<f64> = keep.iter().map(|&i| reference(i).ln()).collect();
        let field_spread = variance(&log_reference).sqrt();
        let gp_inputs = if field_spread > 0.0
            && field_spread >= FIELD_SPREAD_RATIO * variance(&target).sqrt()
        {
            HybridInputs::VectorOverField
        } else {
            HybridInputs::Direction
        };
        // A cubic error the base given does not model is one the GP learns at this field
        // only. On part of the sphere the cubic terms are not told from what else varies
        // along the path (see TRANSFER_NOTE_COVERAGE), so the note waits for most of it.
        if matches!(self.base, HybridBase::Given(m) if m != Method::Cubic)
            && gp_inputs == HybridInputs::Direction
            && !robust
            && covers_for_cubic
        {
            if let Ok(cubic) = fit_cubic(data.readings, data.reference, false) {
                notes.extend(cubic.model.transfer_note());
            }
        }
        let dirs: Vec<f64> = keep
            .iter()
            .flat_map(|&i| gp_inputs.of(&vectors[i], field))
            .collect();
        let x = Inputs::new(dirs, 3)?;
        // --sensor-noise is in the readings' units; the target is relative and corrected.
        let min_var = match self.gp.sensor_noise.filter(|s| *s > 0.0) {
            Some(s) => {
                let reference: Vec<f64> = (0..data.readings.len()).map(reference).collect();
                Some((s * relative_noise_gain(&base, data.readings, &reference)?).powi(2))
            }
            None => None,
        };
        let n = target.len();
        let options = GpOptions {
            kernel: resolve_kernel(&self.gp.kernel, data.reference.is_some()).into(),
            inducing: inducing_points(self.gp.inducing, gp_inputs, n),
            ..self.gp.clone()
        };
        warnings.extend(options.inducing_note(n));
        warnings.extend(options.optimize_inducing_note(n));
        let gp = fit_gp(
            &x,
            &target,
            &options,
            InputScaling::None,
            min_var,
            Some(MIN_LENGTH),
            on_start,
        )?;
        // The GP's likelihood takes the rows as independent: with noise shared from row
        // to row it learns that noise as a function of the direction, and takes the
        // noise for smaller than it is. Where the base found the rows correlated, the
        // GP's noise is chosen instead by how well it predicts blocks of consecutive
        // rows from the others, which share none of a block's noise (see BlockValidation).
        let (gp, block_validation) = match correlated {
            Some(CorrelatedRows {
                lag1_autocorrelation,
                ..
            }) if n >= BLOCKS * NOISE_BLOCK_ROWS => {
                match noise_from_blocks(&gp, &x, &target, lag1_autocorrelation) {
                    Ok((chosen, v)) => (chosen, Some(v)),
                    // Rounding in a nearly singular system, at most: the likelihood's
                    // noise is still a fit, if a flattering one.
                    Err(e) => {
                        warnings.push(format!(
                            "the hybrid's GP noise could not be chosen on held-out blocks ({e}): it keeps the likelihood's (see the note)"
                        ));
                        (gp, None)
                    }
                }
            }
            _ => (gp, None),
        };
        notes.extend(
            correlated.map(|c| correlated_note(&c, block_validation.as_ref(), base_method)),
        );
        let in_sample = gp.predict(&x, false)?.mean;
        // Where the blocks chose the noise, their note already says whether the GP corrects.
        if block_validation.is_none() {
            let noise = gp.noise_variance_in_target_units().sqrt();
            let correction = rms(&in_sample);
            if correction < NEGLIGIBLE_CORRECTION * noise {
                notes.push(format!(
                    "the hybrid's GP corrects next to nothing on top of its base ({} % of its noise σ, RMS over the training rows): --method {} corrects the same, without the GP's cost",
                    significant(100.0 * correction / noise, 2),
                    base_method.name()
                ));
            }
        }
        let overfit = gp.in_sample_over_leave_one_out(&in_sample, &target);
        if let Some(ratio) = overfit {
            if ratio < OVERFIT_RATIO {
                warnings.push(format!(
                    "the hybrid's GP reproduces its training rows far better than it predicts each of them from the others (in-sample residual {:.0} % of the leave-one-out residual): it has fitted their noise. The training metrics flatter the model; judge it on held-out rows (evaluate --rows, compare --test)",
                    100.0 * ratio,
                ));
            }
        }
        let model = HybridModel {
            base_method,
            gp_inputs,
            base: base.params(),
            kernel: gp::Kernel::from_spec(&options.kernel)?.spec(),
            hyperparameters: hyperparameters(gp.kernel(), gp.noise_variance()),
            noise_std: gp.noise_variance_in_target_units().sqrt(),
            log_marginal_likelihood: gp.log_marginal_likelihood(),
            in_sample_over_leave_one_out: overfit,
            repeated_rows,
            block_validation,
            gp,
            base_model: Some(Box::new(base)),
        };
        Ok(Fitted {
            model: Model::Hybrid(model),
            coverage,
            warnings,
            notes,
            rejected_rows,
        })
    }
}

impl Calibrator for HybridCalibrator {
    fn method(&self) -> Method {
        Method::Hybrid
    }
    fn fit(&self, data: &TrainingData) -> Result<Fitted> {
        self.fit_observed(data, &|_, _| {})
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::EllipsoidCalibrator;
    use crate::simulate::{simulate, Field, Sensor};

    #[test]
    fn the_mean_leverage_of_the_training_rows_is_p_over_n() {
        // With independent errors the base's covariance is s²(JᵀJ)⁻¹, so the leverages
        // gᵀ(JᵀJ)⁻¹g of its own rows sum to the trace of the hat matrix, p, whatever the
        // parametrisation: which checks each model's gradient and its covariance (carried
        // over from the fit's parameters to the file's) against each other. Rounding in the
        // fit's central-difference Jacobian is ~1e-10; without a reference the fit's
        // residuals are divided by det(A)^(1/3), or F is a parameter, which leaves terms of
        // the order of the residuals, σ/F = 2e-5 relative (measured: at most 4e-8 with a
        // reference, 6e-6 without).
        let sensor = Sensor {
            k3: 1e-3,
            ..Sensor::default()
        };
        let rows = simulate(&sensor, Field::Constant(50_000.0), 96, 3);
        let x: Vec<Vec3> = rows.iter().map(|s| s.measured).collect();
        let r: Vec<f64> = rows.iter().map(|s| s.reference).collect();
        for reference in [Some(r.as_slice()), None] {
            let bases = [
                Model::Ellipsoid(fit_ellipsoid(&x, reference, false, false).unwrap().model),
                Model::Ellipsoid(fit_ellipsoid(&x, reference, true, false).unwrap().model),
                Model::Linear9(fit_linear9(&x, reference, false).unwrap().0),
                Model::Cubic(fit_cubic(&x, reference, false).unwrap().model),
            ];
            for base in bases {
                let name = base.method().name();
                let p = parameter_count_of(&base).unwrap() as f64;
                let base = base.as_vector_model().unwrap();
                let sum: f64 = x.iter().map(|v| base.leverage(v).unwrap()).sum();
                assert!(
                    (sum / p - 1.0).abs() < 1e-4,
                    "{name} with reference {}: leverages sum to {sum}, not {p}",
                    reference.is_some()
                );
            }
        }
    }

    #[test]
    fn a_reading_s_noise_in_b_std_is_the_sensor_s_in_any_field() {
        // The Table 1 sensor's noise is 1 nT on each axis in any field: fitted at
        // 50 000 nT and applied to the same sensor at 25 000 nT, b_std keeps its noise
        // (it halved when the relative noise was scaled by the corrected magnitude). The
        // parameters' and the GP's parts, which do scale, are small beside it on 300
        // rows (b_std at 25 000 nT is 0.987 of that at 50 000; it was 0.496); and the
        // held-out errors lie within ±2 b_std as often as in the training field (seeds
        // 1–3: 95–97 % at 50 000 nT; at 25 000, 95–97 %, where it was 70–71 %).
        for seed in 1..=3 {
            let sensor = Sensor::default();
            let train = simulate(&sensor, Field::Constant(50_000.0), 300, seed);
            let x: Vec<Vec3> = train.iter().map(|s| s.measured).collect();
            let r: Vec<f64> = train.iter().map(|s| s.reference).collect();
            let data = TrainingData {
                readings: &x,
                reference: Some(&r),
            };
            let model = HybridCalibrator::default().fit(&data).unwrap().model;
            let mut shares = Vec::new();
            let mut mean_std = Vec::new();
            for field in [50_000.0, 25_000.0] {
                let test = simulate(&sensor, Field::Constant(field), 400, seed + 100);
                let readings: Vec<Vec3> = test.iter().map(|s| s.measured).collect();
                let reference: Vec<f64> = test.iter().map(|s| s.reference).collect();
                let c = model.correct(&readings).unwrap();
                shares.push(c.share_within_two_std(&reference).unwrap());
                let std = c.std.unwrap();
                mean_std.push(std.iter().sum::<f64>() / std.len() as f64);
            }
            let ratio = mean_std[1] / mean_std[0];
            assert!(
                (0.9..=1.0).contains(&ratio),
                "seed {seed}: b_std ratio {ratio}"
            );
            assert!(shares.iter().all(|s| *s >= 0.9), "seed {seed}: {shares:?}");
        }
    }

    #[test]
    fn a_given_sensor_noise_is_taken_through_the_base_to_the_relative_target() {
        // Readings in counts at 0.2 per nT against a reference in nT: the ellipsoid is
        // A = 5I nT per count, so σ counts of noise are 5σ nT on the corrected magnitude,
        // and 5σ/50 000 on the relative target. Reading the noise as nT would make the
        // bound 5 times too small.
        let sensor = Sensor {
            scale: [0.2; 3],
            nonorthogonality: [0.0; 3],
            noise: 0.5,
            ..Sensor::default()
        };
        let rows = simulate(&sensor, Field::Constant(50_000.0), 200, 2);
        let x: Vec<Vec3> = rows.iter().map(|s| s.measured).collect();
        let r: Vec<f64> = rows.iter().map(|s| s.reference).collect();
        let data = TrainingData {
            readings: &x,
            reference: Some(&r),
        };
        let calibrator = HybridCalibrator {
            gp: GpOptions {
                sensor_noise: Some(0.5),
                ..HybridCalibrator::default().gp
            },
            ..HybridCalibrator::default()
        };
        let params = calibrator.fit(&data).unwrap().model.params();
        let gp = &params["gp"]["exact"];
        let bound =
            gp["noise_bounds"][0].as_f64().unwrap().sqrt() * gp["target_scale"].as_f64().unwrap();
        let expected = 5.0 * 0.5 / 50_000.0;
        // The fitted A is 5I to within its standard errors, about 1e-4 relative here.
        assert!(
            (bound / expected - 1.0).abs() < 1e-3,
            "{bound} vs {expected}"
        );
    }

    #[test]
    fn a_hybrid_without_a_reference_takes_a_cubic_sensor_s_base_and_keeps_a_linear_one_s() {
        // F of the cubic terms: 1 000–3 100 at K3 = 1e-3 on 80 rows with a reference
        // (`nonlinear_transfer`); the fitted field strength leaves as much to find.
        let on = |base| HybridCalibrator {
            base,
            ..HybridCalibrator::default()
        };
        let chosen = |n: &String| n.starts_with("the hybrid's base: cubic, since");
        for (k3, cubic_error) in [(1e-3, true), (0.0, false)] {
            let sensor = Sensor {
                k3,
                ..Sensor::default()
            };
            let rows = simulate(&sensor, Field::Constant(50_000.0), 200, 4);
            let x: Vec<Vec3> = rows.iter().map(|s| s.measured).collect();
            let data = TrainingData {
                readings: &x,
                reference: None,
            };
            let fitted = on(HybridBase::Auto).fit(&data).unwrap();
            let Model::Hybrid(h) = &fitted.model else {
                panic!()
            };
            let expected = if cubic_error {
                Method::Cubic
            } else {
                Method::Ellipsoid
            };
            assert_eq!(h.base_method, expected, "K3 = {k3}: {:?}", fitted.notes);
            assert_eq!(fitted.notes.iter().any(chosen), cubic_error);
            // Given the ellipsoid, the hybrid keeps it and says what it cannot carry.
            let fitted = on(HybridBase::Given(Method::Ellipsoid)).fit(&data).unwrap();
            let note = fitted.notes.iter().any(|n| n.contains("--base cubic"));
            assert_eq!(note, cubic_error, "K3 = {k3}: {:?}", fitted.notes);
            // The upper half of the sphere alone: the ellipsoid and no note, whatever F
            // says.
            let upper: Vec<Vec3> = rows
                .iter()
                .filter(|s| s.truth[2] > 0.0)
                .map(|s| s.measured)
                .collect();
            let data = TrainingData {
                readings: &upper,
                reference: None,
            };
            for base in [HybridBase::Auto, HybridBase::Given(Method::Ellipsoid)] {
                let fitted = on(base).fit(&data).unwrap();
                assert!(fitted.coverage.fraction < TRANSFER_NOTE_COVERAGE);
                assert!(!fitted
                    .notes
                    .iter()
                    .any(|n| n.contains("--base cubic") || chosen(n)));
                let Model::Hybrid(h) = &fitted.model else {
                    panic!()
                };
                assert_eq!(h.base_method, Method::Ellipsoid);
            }
            // Where the gate, not F, keeps it back: F = 1 062 at K3 = 1e-3 (4.8 at 0).
            let cubic = fit_cubic(&upper, None, false).unwrap().model;
            let f = cubic.f_statistic.unwrap();
            assert_eq!(f >= cubic.f_points().1, cubic_error, "K3 = {k3}: F = {f}");
        }
    }

    #[test]
    fn a_gp_that_corrects_next_to_nothing_is_said_to() {
        // On 400 rows of a linear sensor the GP's amplitude falls to its bound: the note
        // says so, and on other rows the hybrid corrects as the ellipsoid does, to well
        // under 1 % of the 1 nT noise. Given the ellipsoid as the base of a cubic sensor,
        // the GP learns what the ellipsoid leaves (8–9 nT): no note.
        let said = |f: &Fitted| {
            f.notes
                .iter()
                .any(|n| n.starts_with("the hybrid's GP corrects next to nothing"))
        };
        for seed in 1..=3 {
            for (k3, nothing) in [(0.0, true), (1e-3, false)] {
                let sensor = Sensor {
                    k3,
                    ..Sensor::default()
                };
                let rows = simulate(&sensor, Field::Constant(50_000.0), 400, seed);
                let test = simulate(&sensor, Field::Constant(50_000.0), 200, seed + 100);
                let x: Vec<Vec3> = rows.iter().map(|s| s.measured).collect();
                let r: Vec<f64> = rows.iter().map(|s| s.reference).collect();
                let xt: Vec<Vec3> = test.iter().map(|s| s.measured).collect();
                let data = TrainingData {
                    readings: &x,
                    reference: Some(&r),
                };
                let fitted = HybridCalibrator {
                    base: HybridBase::Given(Method::Ellipsoid),
                    ..HybridCalibrator::default()
                }
                .fit(&data)
                .unwrap();
                assert_eq!(said(&fitted), nothing, "K3 = {k3}: {:?}", fitted.notes);
                let ellipsoid = crate::calibrate::EllipsoidCalibrator::default()
                    .fit(&data)
                    .unwrap();
                let by_gp: Vec<f64> = fitted
                    .model
                    .correct(&xt)
                    .unwrap()
                    .magnitude
                    .iter()
                    .zip(&ellipsoid.model.correct(&xt).unwrap().magnitude)
                    .map(|(h, e)| h - e)
                    .collect();
                let gp_part = rms(&by_gp);
                if nothing {
                    assert!(gp_part < 0.01, "seed {seed}: {gp_part} nT");
                } else {
                    assert!(gp_part > 1.0, "seed {seed}: {gp_part} nT");
                }
            }
        }
    }

    #[test]
    fn on_thirty_rows_the_base_is_chosen_by_f_3_18() {
        // Below 42 rows F is judged by the F(3, n − 12) points themselves (15.8 at 20
        // rows, 8.49 at 30). 30 random attitudes cover about 62 % of the cells, under
        // TRANSFER_NOTE_COVERAGE but within what the gate allows for so few rows.
        // Measured on seeds 1–10: F = 300–1 030 at K3 = 1e-3 (98–99 % of linear9's
        // residual taken); 0.19–3.7 on a linear sensor, against a 0.1 % point of 8.49.
        for seed in 1..=10 {
            for (k3, base) in [(1e-3, Method::Cubic), (0.0, Method::Ellipsoid)] {
                let sensor = Sensor {
                    k3,
                    ..Sensor::default()
                };
                let rows = simulate(&sensor, Field::Constant(50_000.0), 30, seed);
                let x: Vec<Vec3> = rows.iter().map(|s| s.measured).collect();
                let r: Vec<f64> = rows.iter().map(|s| s.reference).collect();
                let data = TrainingData {
                    readings: &x,
                    reference: Some(&r),
                };
                let cubic = fit_cubic(&x, Some(&r), false).unwrap().model;
                assert_eq!(cubic.f_dof, Some(18));
                assert_eq!(cubic.f_points(), crate::calibrate::cubic::f_points_for(18));
                let fitted = HybridCalibrator::default().fit(&data).unwrap();
                let Model::Hybrid(h) = &fitted.model else {
                    panic!()
                };
                assert_eq!(
                    h.base_method, base,
                    "seed {seed}, K3 = {k3}: F = {:?}, share {:?}, coverage {}",
                    cubic.f_statistic, cubic.cubic_share, fitted.coverage.fraction
                );
            }
        }
    }

    #[test]
    fn a_robust_hybrid_chooses_its_base_on_the_rows_it_kept() {
        // Three readings tripled among 200: a robust fit sets them aside, and a plain fit
        // of the rest judges the cubic terms (F is 1 000 and more at K3 = 1e-3).
        for (k3, base) in [(1e-3, Method::Cubic), (0.0, Method::Ellipsoid)] {
            let sensor = Sensor {
                k3,
                ..Sensor::default()
            };
            let rows = simulate(&sensor, Field::Constant(50_000.0), 200, 6);
            let mut x: Vec<Vec3> = rows.iter().map(|s| s.measured).collect();
            for i in [17, 90, 151] {
                x[i] = x[i].map(|c| 3.0 * c);
            }
            let r: Vec<f64> = rows.iter().map(|s| s.reference).collect();
            let calibrator = HybridCalibrator {
                gp: GpOptions {
                    robust: true,
                    ..HybridCalibrator::default().gp
                },
                ..HybridCalibrator::default()
            };
            let fitted = calibrator
                .fit(&TrainingData {
                    readings: &x,
                    reference: Some(&r),
                })
                .unwrap();
            let Model::Hybrid(h) = &fitted.model else {
                panic!()
            };
            assert_eq!(h.base_method, base, "K3 = {k3}: {:?}", fitted.notes);
            for i in [17, 90, 151] {
                assert!(fitted.rejected_rows.contains(&i), "K3 = {k3}: row {i} kept");
            }
        }
    }

    #[test]
    fn a_strong_f_alone_does_not_make_the_cubic_the_base() {
        // F says the cubic terms are there; their share of linear9's residual says
        // whether they matter. Hand-set models either side of each threshold.
        let model = |f, share| CubicModel {
            offset: [0.0; 3],
            scale: [1.0; 3],
            nonorthogonality: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            cubic: [1e-3; 3],
            stderr: None,
            mode: crate::calibrate::EllipsoidMode::Reference,
            field: 50_000.0,
            residual_rms: 1.0,
            f_statistic: f,
            cubic_share: share,
            f_dof: Some(68),
            covariance: None,
            held_out_rms: None,
        };
        let strong = crate::calibrate::CUBIC_STRONG_F;
        let share = crate::calibrate::CUBIC_SHARE;
        for (f, s, base) in [
            (Some(strong), Some(share), Method::Cubic),
            (Some(1e6), Some(0.99), Method::Cubic),
            (Some(strong * 0.99), Some(0.99), Method::Ellipsoid),
            (Some(1e6), Some(share * 0.99), Method::Ellipsoid),
            (None, None, Method::Ellipsoid),
        ] {
            let m = model(f, s);
            assert_eq!(choose_base(&m), base, "F {f:?}, share {s:?}");
            assert_eq!(m.chosen_base_note().is_some(), base == Method::Cubic);
            assert_eq!(m.transfer_note().is_some(), base == Method::Cubic);
        }
    }

    /// `h` as the likelihood alone would have left it: its GP at the likelihood's noise,
    /// refitted on the training rows `readings` (all kept: none repeated or rejected).
    fn with_likelihood_noise(h: &HybridModel, readings: &[Vec3], reference: f64) -> HybridModel {
        let v = h.block_validation.as_ref().unwrap();
        let base = h.base_model().unwrap();
        let field = field_of(&base).unwrap();
        let vectors = base.correct(readings).unwrap().vector.unwrap();
        let dirs = vectors
            .iter()
            .flat_map(|v| h.gp_inputs.of(v, field))
            .collect();
        let target: Vec<f64> = vectors.iter().map(|v| norm(v) / reference - 1.0).collect();
        let gp =
            h.gp.with_noise_variance(
                &Inputs::new(dirs, 3).unwrap(),
                &target,
                h.gp.noise_variance() / v.noise_factor,
            )
            .unwrap();
        HybridModel {
            gp,
            block_validation: None,
            ..h.clone()
        }
    }

    #[test]
    fn on_correlated_rows_the_gp_noise_chosen_on_held_out_blocks_beats_the_likelihoods() {
        // 800 rows in 8 turns of a spiral, AR(1) noise with ρ = 0.9, scored on 2 000
        // rows at independent attitudes with independent noise: the seeds of
        // `correlated_rows -- 800 0.9 6 8 K3 hybrid` where the likelihood's noise did
        // worst, and where the blocks without a margin, or with the lowest mean alone,
        // chose it too. Measured RMSE: linear sensor (seed 2) 1.341 nT with the
        // likelihood's noise, 1.111 for the ellipsoid; K3 = 1e-3 (seed 5) 1.382, and
        // 1.202 with the blocks' choice.
        use crate::simulate::along_spiral;
        use rand::{rngs::StdRng, SeedableRng};
        for (k3, seed) in [(0.0, 2), (1e-3, 5)] {
            let sensor = Sensor {
                k3,
                ..Sensor::default()
            };
            let mut rng = StdRng::seed_from_u64(seed);
            let rows = along_spiral(&sensor, 5e4, 800, 8.0, 0.9, &mut rng);
            let x: Vec<Vec3> = rows.iter().map(|s| s.measured).collect();
            let r = vec![5e4; x.len()];
            let data = TrainingData {
                readings: &x,
                reference: Some(&r),
            };
            let fitted = HybridCalibrator::default().fit(&data).unwrap();
            assert!(fitted
                .notes
                .iter()
                .any(|n| n.contains("blocks of consecutive rows from the others")));
            let Model::Hybrid(h) = &fitted.model else {
                unreachable!()
            };
            let v = h.block_validation.as_ref().unwrap();
            let lag1 = fitted.model.correlated_rows().unwrap().lag1_autocorrelation;
            assert_eq!(v.margin, block_margin(lag1, 800));
            assert_eq!(v.rms_by_factor.len(), NOISE_STEPS as usize + 1);
            let test = simulate(&sensor, Field::Constant(5e4), 2000, seed + 100);
            let q: Vec<Vec3> = test.iter().map(|s| s.measured).collect();
            let rmse = |m: &dyn Correction| {
                let c = m.correct(&q).unwrap().magnitude;
                (c.iter().map(|c| (c - 5e4).powi(2)).sum::<f64>() / c.len() as f64).sqrt()
            };
            let chosen = rmse(h);
            let likelihood = rmse(&with_likelihood_noise(h, &x, 5e4));
            // Differences of 12–18 %, against sampling noise of the scores well under 1 %
            // (the same 2 000 rows score both).
            assert!(
                chosen < 0.95 * likelihood,
                "K3 = {k3}: {chosen} vs {likelihood}"
            );
            let row = crate::report::parameter_rows(&fitted.model)
                .into_iter()
                .find(|r| r[0] == "noise chosen on held-out blocks")
                .unwrap();
            assert!(
                row[1].starts_with(&format!(
                    "{} × the likelihood's variance, on 20 blocks",
                    v.noise_factor
                )),
                "{row:?}"
            );
            if k3 == 0.0 {
                // Nothing to learn: the GP is smoothed until it corrects nothing.
                assert!(v.base_alone(), "{v:?}");
                let ellipsoid = EllipsoidCalibrator::default().fit(&data).unwrap().model;
                let e = rmse(&ellipsoid);
                assert!((chosen / e - 1.0).abs() < 1e-3, "{chosen} vs {e}");
            }
        }
        // Independent rows: the likelihood's noise, unchanged.
        let sensor = Sensor {
            k3: 1e-3,
            ..Sensor::default()
        };
        let rows = simulate(&sensor, Field::Constant(5e4), 300, 1);
        let x: Vec<Vec3> = rows.iter().map(|s| s.measured).collect();
        let r = vec![5e4; x.len()];
        let fitted = HybridCalibrator::default()
            .fit(&TrainingData {
                readings: &x,
                reference: Some(&r),
            })
            .unwrap();
        let Model::Hybrid(h) = &fitted.model else {
            unreachable!()
        };
        assert!(h.block_validation.is_none());
    }

    #[test]
    fn on_short_correlated_recordings_the_blocks_keep_the_gp_from_learning_their_noise() {
        // 120 rows in 4 turns at ρ = 0.9, the linear sensor: below the base's 200 rows
        // for block standard errors, but 20 blocks of 6. Seed 4 of `correlated_rows --
        // 120 0.9 12 4 0 hybrid` is where the likelihood's noise did worst: 1.454 nT
        // against the ellipsoid's 1.163 (25 % worse). 59 rows (seed 5: found correlated)
        // are too few for blocks of 3, and keep the likelihood's noise and the advice to
        // hold out a block.
        use crate::simulate::along_spiral;
        use rand::{rngs::StdRng, SeedableRng};
        let sensor = Sensor::default();
        let test = simulate(&sensor, Field::Constant(5e4), 2000, 104);
        let q: Vec<Vec3> = test.iter().map(|s| s.measured).collect();
        let rmse = |m: &dyn Correction| {
            let c = m.correct(&q).unwrap().magnitude;
            (c.iter().map(|c| (c - 5e4).powi(2)).sum::<f64>() / c.len() as f64).sqrt()
        };
        for (n, seed) in [(120, 4), (59, 5)] {
            let mut rng = StdRng::seed_from_u64(seed);
            let rows = along_spiral(&sensor, 5e4, n, 4.0, 0.9, &mut rng);
            let x: Vec<Vec3> = rows.iter().map(|s| s.measured).collect();
            let r = vec![5e4; n];
            let data = TrainingData {
                readings: &x,
                reference: Some(&r),
            };
            let fitted = HybridCalibrator::default().fit(&data).unwrap();
            let correlated = fitted.model.correlated_rows().unwrap();
            assert_eq!(correlated.blocks, None, "no block standard errors");
            let Model::Hybrid(h) = &fitted.model else {
                unreachable!()
            };
            if n == 59 {
                assert!(h.block_validation.is_none());
                assert!(fitted.notes.iter().any(|n| n.contains("judge the hybrid")));
                continue;
            }
            let v = h.block_validation.as_ref().unwrap();
            assert_eq!(v.blocks, 20);
            // At most two blocks of 6 rows, short of the 29 rows ρ = 0.9 asks for.
            assert_eq!(v.margin, 12);
            assert!(v.base_alone(), "{v:?}");
            let chosen = rmse(h);
            let likelihood = rmse(&with_likelihood_noise(h, &x, 5e4));
            let ellipsoid = rmse(&EllipsoidCalibrator::default().fit(&data).unwrap().model);
            assert!(
                (chosen / ellipsoid - 1.0).abs() < 1e-3,
                "{chosen} vs {ellipsoid}"
            );
            // 20 % apart, where the same 2 000 rows score both.
            assert!(chosen < 0.9 * likelihood, "{chosen} vs {likelihood}");
        }
    }

    #[test]
    fn the_margin_is_where_ar1_noise_still_correlates_by_five_percent() {
        // ρ^h ≥ 0.05 for h below ln 0.05 / ln ρ: 28.4 at ρ = 0.9, 6.95 at 0.65.
        assert_eq!(block_margin(0.9, 2000), 29);
        assert_eq!(block_margin(0.65, 2000), 7);
        assert_eq!(block_margin(0.0, 2000), 0);
        assert_eq!(block_margin(-0.3, 2000), 0);
        // At most two blocks' rows: 2 · 400/20.
        assert_eq!(block_margin(0.99, 400), 40);
        assert_eq!(block_margin(1.0, 400), 40);
    }

    #[test]
    fn one_standard_error_choice_worked_by_hand() {
        // Four blocks. The lowest mean is candidate 1. Candidate 2 adds (0.1, 0.05, 0, 0):
        // mean 3/80 = 0.0375, standard error √(44/192)·0.1/2 = 0.0239, too far. Candidate
        // 3 adds (0.1, −0.05, 0, 0): mean 0.0125, standard error √(76/192)·0.1/2 =
        // 0.0315, within. Candidate 4 is far worse.
        let lowest = [0.5, 0.6, 0.4, 0.5];
        let plus = |d: [f64; 4]| -> Vec<f64> { lowest.iter().zip(d).map(|(a, b)| a + b).collect() };
        let per_block = vec![
            vec![1.0; 4],
            lowest.to_vec(),
            plus([0.1, 0.05, 0.0, 0.0]),
            plus([0.1, -0.05, 0.0, 0.0]),
            vec![2.0, 1.0, 2.0, 1.0],
        ];
        assert_eq!(one_standard_error_choice(&per_block), 3);
        assert_eq!(one_standard_error_choice(&per_block[..3]), 1);
        // The most smoothing candidate, when it is the lowest.
        assert_eq!(one_standard_error_choice(&[vec![2.0; 4], vec![1.0; 4]]), 1);
    }

    #[test]
    fn a_hybrid_reading_the_direction_is_sparse_from_fewer_rows_than_one_reading_the_field() {
        use HybridInputs::{Direction, VectorOverField};
        let limit = DIRECTION_EXACT_LIMIT;
        assert_eq!(inducing_points(None, Direction, limit), None);
        assert_eq!(
            inducing_points(None, Direction, limit + 1),
            Some(DEFAULT_INDUCING)
        );
        // Exact up to EXACT_LIMIT, as gpr is.
        assert_eq!(inducing_points(None, VectorOverField, limit + 1), None);
        assert_eq!(
            inducing_points(None, VectorOverField, EXACT_LIMIT + 1),
            GpOptions::default().sparse_inducing(EXACT_LIMIT + 1)
        );
        let gpr = GpOptions::default();
        assert_eq!(gpr.sparse_inducing(limit + 1), None);
        // --inducing is obeyed either way, and M ≥ the rows asks for the exact GP.
        for inputs in [Direction, VectorOverField] {
            assert_eq!(inducing_points(Some(64), inputs, limit + 1), Some(64));
            let exact = GpOptions {
                inducing: inducing_points(Some(limit + 1), inputs, limit + 1),
                ..GpOptions::default()
            };
            assert_eq!(exact.sparse_inducing(limit + 1), None);
        }
    }

    #[test]
    fn a_model_file_without_gp_inputs_reads_the_direction_as_before() {
        let sensor = Sensor {
            k3: 1e-3,
            ..Sensor::default()
        };
        let rows = simulate(&sensor, Field::Uniform(45_000.0, 55_000.0), 120, 3);
        let x: Vec<Vec3> = rows.iter().map(|s| s.measured).collect();
        let r: Vec<f64> = rows.iter().map(|s| s.reference).collect();
        let data = TrainingData {
            readings: &x,
            reference: Some(&r),
        };
        let fitted = HybridCalibrator::default().fit(&data).unwrap();
        let mut params = fitted.model.params();
        assert_eq!(params["gp_inputs"], "vector-over-field");
        // Written before the field existed: the same GP, read on directions.
        params.as_object_mut().unwrap().remove("gp_inputs");
        let old = Model::from_params(Method::Hybrid, params).unwrap();
        let Model::Hybrid(h) = &old else {
            unreachable!()
        };
        assert_eq!(h.gp_inputs, HybridInputs::Direction);
        let new = fitted.model.correct(&x).unwrap().magnitude;
        let read_old = old.correct(&x).unwrap().magnitude;
        assert!(new.iter().zip(&read_old).any(|(a, b)| a != b));
        // What the old reading gives is what the GP predicts on the directions.
        let Model::Hybrid(fresh) = &fitted.model else {
            unreachable!()
        };
        let base = fresh
            .base_model()
            .unwrap()
            .correct(&x)
            .unwrap()
            .vector
            .unwrap();
        let dirs: Vec<f64> = base.iter().flat_map(|v| v.map(|c| c / norm(v))).collect();
        let p = fresh
            .gp
            .predict(&Inputs::new(dirs, 3).unwrap(), false)
            .unwrap();
        for ((v, m), e) in base.iter().zip(&read_old).zip(&p.mean) {
            assert!((m - norm(v) / (1.0 + e)).abs() <= 1e-9 * m);
        }
    }
}
