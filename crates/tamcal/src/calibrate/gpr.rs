//! The paper's method: a GP maps the three measured components (min-max scaled with the
//! training minimum and maximum) to the magnitude error e = |Bs| − b_ref; the corrected
//! magnitude is |Bs| − ê.
//!
//! With a constant reference, e is an exact function of the input, and a GP whose noise
//! may go to zero learns it and "corrects" every reading to the training field, whatever
//! field it is later read in. The noise standard deviation is therefore bounded below by
//! the sensor's noise, by default estimated from the residual of an ellipsoid fit, less
//! the part of it that varies smoothly with direction ([`SensorNoiseSource`]).

use std::collections::BTreeMap;

use gp::{
    GaussianProcess, GpSettings, InputScaling, Inputs, Kernel, NoiseVariance, OptimizationReport,
    Prediction, SparseGp, SparseSettings,
};
use serde::{Deserialize, Serialize};

use super::ellipsoid::{fit_ellipsoid, EllipsoidModel};
use super::hybrid::{relative_noise_gain, HybridBase, HybridCalibrator};
use super::{
    check_training, constant_value, magnitude_noise_gains, magnitudes, Calibrator, Corrected,
    Correction, Fitted, Method, Model, TrainingData,
};
use crate::error::{Error, Result};
use crate::linalg::Vec3;
use crate::metrics::{rms, rms_error, significant, variance};

/// Random restarts of an exact fit of at most [`RESTARTS_LIMIT`] rows unless asked
/// otherwise.
pub const DEFAULT_RESTARTS: usize = 2;

/// Above this many training rows an exact fit makes no random restarts unless asked (it
/// still makes its two default starts, which run in parallel on two cores). The
/// restarts found nothing there (`bench/restarts.sh`): on 96 fits of 500 to 2 000
/// simulated rows (linear and cubic sensors; `gpr` with the rbf, Matérn 5/2 and rational
/// quadratic kernels, `hybrid` with its own kernel, the rbf and Matérn 3/2) and 8 of 1 500
/// real HMC5883L rows, the best random restart beat the better default start by at most
/// 0.0052 in log likelihood, and where one ended elsewhere it was lower. Each restart
/// costs as much as a start, and the two of them doubled the fit's time. `gpr` without a
/// noise bound keeps them: its likelihood is rugged there (the trap), and at 1 200 rows
/// restarts found a higher optimum in 5 of 6 fits, by up to 1 880.
pub const RESTARTS_LIMIT: usize = 500;

/// GP settings shared by `gpr` and `hybrid`.
#[derive(Clone, Debug)]
pub struct GpOptions {
    /// Kernel description, e.g. `rbf`, `matern32`, `rbf+linear`.
    pub kernel: String,
    /// Random restarts of the hyperparameter search; `None`: [`DEFAULT_RESTARTS`] for an
    /// exact fit of at most [`RESTARTS_LIMIT`] rows (and for any exact `gpr` fit without
    /// a noise bound), and none above or for a sparse one,
    /// where every start costs O(n m²) (measured at n = 100 000: 17 s with one start,
    /// 50 s with three on two cores).
    pub restarts: Option<usize>,
    pub seed: u64,
    /// Lower bound of the noise standard deviation, the readings' noise in their units:
    /// `None` to estimate it from the training rows (see `residual_by_direction`; the
    /// hybrid has no bound then), `Some(0.0)` for no bound (the unconstrained fit).
    pub sensor_noise: Option<f64>,
    pub robust: bool,
    /// Inducing points of a sparse GP: `None` for exact up to [`EXACT_LIMIT`] training
    /// rows and [`DEFAULT_INDUCING`] above (a hybrid whose GP reads the direction: above
    /// [`DIRECTION_EXACT_LIMIT`](super::hybrid::DIRECTION_EXACT_LIMIT)); `Some(m)` for
    /// sparse with m (exact if m ≥ n).
    pub inducing: Option<usize>,
    /// Move a sparse GP's inducing points to maximise its bound (after its
    /// hyperparameters); no effect on an exact fit.
    pub optimize_inducing: bool,
}

impl GpOptions {
    /// The random restarts of a fit on `rows` training rows; `rugged`: the likelihood has
    /// many optima at any size, as gpr's without a noise bound (see [`RESTARTS_LIMIT`]).
    pub fn restarts_for(&self, rows: usize, rugged: bool) -> usize {
        self.restarts.unwrap_or(
            if self.sparse_inducing(rows).is_none() && (rows <= RESTARTS_LIMIT || rugged) {
                DEFAULT_RESTARTS
            } else {
                0
            },
        )
    }

    /// The inducing points of the GP fitted on `rows` training rows, `None` for an exact
    /// GP.
    pub(crate) fn sparse_inducing(&self, rows: usize) -> Option<usize> {
        match self.inducing {
            Some(m) if m < rows => Some(m),
            Some(_) => None,
            None => (rows > EXACT_LIMIT).then_some(DEFAULT_INDUCING),
        }
    }

    /// What to tell the user when `--inducing` asks for no fewer inducing points than
    /// there are training rows: the fit is then exact, which is what a sparse GP with
    /// every row as an inducing point would equal.
    pub(crate) fn inducing_note(&self, rows: usize) -> Option<String> {
        self.inducing.filter(|&m| m >= rows).map(|m| {
            format!("--inducing {m} is not below the {rows} training rows: fitted the exact GP, which a sparse one with every row as an inducing point equals")
        })
    }

    /// What to tell the user when `--optimize-inducing` has no inducing points to move.
    pub(crate) fn optimize_inducing_note(&self, rows: usize) -> Option<String> {
        (self.optimize_inducing && self.sparse_inducing(rows).is_none()).then(|| {
            format!("--optimize-inducing applies to a sparse GP, and {rows} training rows were fitted exactly (give --inducing M with M below {rows} for a sparse one)")
        })
    }
}

impl Default for GpOptions {
    fn default() -> Self {
        GpOptions {
            kernel: "rbf".into(),
            restarts: None,
            seed: 0,
            sensor_noise: None,
            robust: false,
            inducing: None,
            optimize_inducing: false,
        }
    }
}

/// Above this many training rows the GP is sparse unless `--inducing` says otherwise: an
/// exact fit of 2000 rows takes 7 s here (`gpr`, rbf) to 15–20 s (`hybrid`, with its
/// polynomial terms), and grows as n³.
pub const EXACT_LIMIT: usize = 2000;
/// Inducing points of the automatic sparse GP.
pub const DEFAULT_INDUCING: usize = 256;

/// An exact or a sparse GP.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FittedGp {
    Exact(GaussianProcess),
    Sparse(SparseGp),
}

impl FittedGp {
    /// The points the GP was fitted on.
    pub fn n_train(&self) -> usize {
        match self {
            FittedGp::Exact(g) => g.n_train(),
            FittedGp::Sparse(g) => g.n_train(),
        }
    }

    pub fn predict(&self, x: &Inputs, with_variance: bool) -> Result<Prediction, gp::GpError> {
        match self {
            FittedGp::Exact(g) => g.predict(x, with_variance),
            FittedGp::Sparse(g) => g.predict(x, with_variance),
        }
    }
    /// The RMS residual of the fit at its own training points (`in_sample`, its mean
    /// there) over the RMS residual of predicting each from the others (leave-one-out),
    /// for an exact GP: near 1 for a smooth fit, near 0 for one that has fitted the noise
    /// of every point. `None` for a sparse GP, which has no cheap leave-one-out.
    pub fn in_sample_over_leave_one_out(&self, in_sample: &[f64], target: &[f64]) -> Option<f64> {
        let FittedGp::Exact(g) = self else {
            return None;
        };
        let in_sample = rms_error(in_sample, target);
        let loo = rms_error(&g.leave_one_out().mean, target);
        (loo > 0.0).then(|| in_sample / loo)
    }

    /// Leave-block-out predictions of the training targets `target` at `x` (the GP's
    /// training data), one series per noise variance (normalised scale), each block's
    /// `margin` rows either side left out too:
    /// [`GaussianProcess::leave_blocks_out`], [`SparseGp::leave_blocks_out`].
    pub fn leave_blocks_out(
        &self,
        x: &Inputs,
        target: &[f64],
        blocks: &[std::ops::Range<usize>],
        margin: usize,
        noise_variances: &[f64],
    ) -> Result<Vec<Vec<f64>>, gp::GpError> {
        match self {
            FittedGp::Exact(g) => g.leave_blocks_out(blocks, margin, noise_variances),
            FittedGp::Sparse(g) => g.leave_blocks_out(x, target, blocks, margin, noise_variances),
        }
    }

    /// This GP with its noise variance (normalised scale) set to `noise`, refitted on its
    /// training data `x`, `target` with the kernel kept.
    pub fn with_noise_variance(
        &self,
        x: &Inputs,
        target: &[f64],
        noise: f64,
    ) -> Result<Self, gp::GpError> {
        Ok(match self {
            FittedGp::Exact(g) => FittedGp::Exact(g.with_noise_variance(noise)?),
            FittedGp::Sparse(g) => FittedGp::Sparse(g.with_noise_variance(x, target, noise)?),
        })
    }

    /// The log marginal likelihood (exact) or its variational lower bound (sparse).
    pub fn log_marginal_likelihood(&self) -> f64 {
        match self {
            FittedGp::Exact(g) => g.log_marginal_likelihood(),
            FittedGp::Sparse(g) => g.bound(),
        }
    }
    pub fn kernel(&self) -> &Kernel {
        match self {
            FittedGp::Exact(g) => g.kernel(),
            FittedGp::Sparse(g) => g.kernel(),
        }
    }
    pub fn noise_variance(&self) -> f64 {
        match self {
            FittedGp::Exact(g) => g.noise_variance(),
            FittedGp::Sparse(g) => g.noise_variance(),
        }
    }
    pub fn noise_variance_in_target_units(&self) -> f64 {
        match self {
            FittedGp::Exact(g) => g.noise_variance_in_target_units(),
            FittedGp::Sparse(g) => g.noise_variance_in_target_units(),
        }
    }
    pub fn optimization(&self) -> Option<&OptimizationReport> {
        match self {
            FittedGp::Exact(g) => g.optimization(),
            FittedGp::Sparse(g) => g.optimization(),
        }
    }
    /// Jitter added to the kernel matrix (exact: absolute, sparse: relative on Kmm).
    pub fn jitter(&self) -> f64 {
        match self {
            FittedGp::Exact(g) => g.jitter(),
            FittedGp::Sparse(_) => 0.0,
        }
    }
    /// Inducing points, for a sparse GP.
    pub fn inducing(&self) -> Option<usize> {
        match self {
            FittedGp::Exact(_) => None,
            FittedGp::Sparse(g) => Some(g.n_inducing()),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SensorNoiseSource {
    /// Given with `--sensor-noise`.
    User,
    /// What an ellipsoid fit leaves once a GP over direction has taken the part of it that
    /// varies smoothly with direction (how: `residual_by_direction`, in this module).
    ResidualByDirection,
    /// RMS residual of an ellipsoid fit on the training rows: the estimate of model files
    /// written before [`SensorNoiseSource::ResidualByDirection`] (in the reference's
    /// units), and the fallback where that cannot be had (in those of |Bs|).
    EllipsoidResidual,
    /// No bound (`--sensor-noise 0`, or the estimate was impossible).
    None,
}

impl SensorNoiseSource {
    /// How tables and reports name the source.
    pub fn describe(self) -> &'static str {
        match self {
            SensorNoiseSource::User => "given",
            SensorNoiseSource::ResidualByDirection => {
                "ellipsoid residual less its part by direction"
            }
            SensorNoiseSource::EllipsoidResidual => "ellipsoid residual",
            SensorNoiseSource::None => "none",
        }
    }
}

fn ellipsoid_residual_source() -> SensorNoiseSource {
    SensorNoiseSource::EllipsoidResidual
}

/// The lower bound put on the GP's noise, and whether the fit ended on it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorNoise {
    /// σ in the data's units (the bound is σ²), if bounded.
    pub sigma: Option<f64>,
    pub source: SensorNoiseSource,
    /// The fitted noise is at the bound.
    pub active: bool,
    /// The default estimate, kept for the record even when not used as bound.
    pub estimate: Option<f64>,
    /// Where `estimate` comes from (files written before this field: the ellipsoid
    /// residual).
    #[serde(default = "ellipsoid_residual_source")]
    pub estimate_source: SensorNoiseSource,
    /// The ellipsoid fit's RMS residual, taken back through the fit to the readings' noise
    /// (the residual is that noise times the fit's gain, [`super::magnitude_noise_gains`]):
    /// the noise, and whatever of the sensor's error the ellipsoid cannot
    /// describe (absent in files written before this field, where `estimate` is it, in
    /// the reference's units).
    #[serde(default)]
    pub ellipsoid_residual: Option<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GprModel {
    pub kernel: String,
    /// Hyperparameters by name. They act on min-max-scaled inputs and on targets
    /// normalised to zero mean and unit variance.
    pub hyperparameters: BTreeMap<String, f64>,
    /// Fitted noise standard deviation in the data's units.
    pub noise_std: f64,
    pub log_marginal_likelihood: f64,
    pub sensor_noise: SensorNoise,
    pub at_bounds: Vec<(String, String)>,
    pub jitter: f64,
    /// Training rows that repeat an earlier one exactly (reading and reference), which
    /// the GP counts once (see [`super::distinct_rows`]).
    #[serde(default)]
    pub repeated_rows: usize,
    /// An ellipsoid fitted robustly on the same training rows against their reference
    /// (whatever `--robust` says), which reads the field strength of rows the GP
    /// corrects: the GP cannot, since it learnt its correction as a function of the
    /// reading in the training field and pulls readings toward it
    /// ([`crate::ops::field_shift`]). Absent below 12 training rows, and in files written
    /// before it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field_gauge: Option<Box<EllipsoidModel>>,
    pub gp: FittedGp,
}

impl Correction for GprModel {
    fn correct(&self, readings: &[Vec3]) -> Result<Corrected> {
        let x = Inputs::new(readings.iter().flatten().copied().collect(), 3)?;
        let p = self.gp.predict(&x, true)?;
        let raw = magnitudes(readings);
        Ok(Corrected {
            magnitude: raw.iter().zip(&p.mean).map(|(b, e)| b - e).collect(),
            // The corrected magnitude stands for the field, and it misses it by the GP's
            // error about ê and by the reading's own noise, which |Bs| carries and no
            // correction removes: the standard deviation has both.
            std: p.variance.map(|v| {
                v.into_iter()
                    .map(|v| (v + self.noise_std * self.noise_std).sqrt())
                    .collect()
            }),
            vector: None,
        })
    }
}

#[derive(Clone, Debug, Default)]
pub struct GprCalibrator {
    pub options: GpOptions,
    /// Fit even when the readings cover too little of the sphere.
    pub allow_low_coverage: bool,
}

/// Fits a GP with the noise variance bounded below by `min_noise_var` (target units²)
/// and the kernel's length scales by `min_length` (in the units of the scaled inputs).
pub(crate) fn fit_gp(
    inputs: &Inputs,
    targets: &[f64],
    options: &GpOptions,
    scaling: InputScaling,
    min_noise_var: Option<f64>,
    min_length: Option<f64>,
    on_start: &(dyn Fn(usize, usize) + Sync),
) -> Result<FittedGp> {
    let mut kernel = Kernel::from_spec(&options.kernel)
        .map_err(|e| Error::Usage(format!("--kernel {}: {e}", options.kernel)))?;
    if let Some(lo) = min_length {
        kernel.bound_lengths_below(lo);
    }
    let var = variance(targets).max(f64::MIN_POSITIVE);
    let noise = match min_noise_var {
        Some(lo) if lo > 0.0 => NoiseVariance::Fit {
            initial: Some((1e-2 * var).max(lo)),
            bounds: Some((lo, (10.0 * var).max(100.0 * lo))),
        },
        _ => NoiseVariance::Fit {
            initial: None,
            bounds: None,
        },
    };
    let settings = GpSettings {
        kernel,
        noise,
        input_scaling: scaling,
        normalize_targets: true,
        seed: options.seed,
        ..GpSettings::default()
    };
    let n = targets.len();
    let inducing = options.sparse_inducing(n);
    let settings = GpSettings {
        // gpr gives its restarts resolved; the hybrid's likelihood is not rugged.
        restarts: options.restarts_for(n, false),
        ..settings
    };
    Ok(match inducing {
        Some(m) => FittedGp::Sparse(SparseGp::fit_sparse(
            inputs,
            targets,
            &settings,
            &SparseSettings {
                optimize_inducing: options.optimize_inducing,
                ..SparseSettings::new(m)
            },
            on_start,
        )?),
        None => FittedGp::Exact(GaussianProcess::fit_observed(
            inputs, targets, &settings, on_start,
        )?),
    })
}

/// Kernel hyperparameters by name, and the noise variance, as model files and the bench
/// report them.
pub(crate) fn hyperparameters(k: &Kernel, noise_variance: f64) -> BTreeMap<String, f64> {
    let mut map: BTreeMap<String, f64> =
        k.param_names().into_iter().zip(k.param_values()).collect();
    map.insert("noise_variance".into(), noise_variance);
    map
}

/// What to say when the in-sample error after calibration, `rmse`, is far below the
/// noise: a correction cannot remove noise. `estimate` is the default estimate of the
/// sensor noise; `sigma` and `source` the noise bound the GP had.
fn in_sample_warning(
    rmse: f64,
    refs: &[f64],
    estimate: Option<f64>,
    sigma: Option<f64>,
    source: SensorNoiseSource,
) -> Option<String> {
    let spread = variance(refs).sqrt();
    // A reference that varies by less than the noise still leaves |Bs| − b_ref nearly a
    // function of Bs, so the trap stays open; one that varies more closes it.
    let trap_open = constant_value(refs).is_some() || estimate.is_some_and(|s| spread < s);
    if trap_open {
        let s = estimate.filter(|&s| rmse < 0.5 * s)?;
        return Some(format!(
            "the in-sample error after calibration ({}) is far below the sensor noise ({}): a real correction cannot remove noise, so the model has learnt the training reference rather than the sensor",
            significant(rmse, 3),
            significant(s, 3)
        ));
    }
    // The GP cannot have learnt a reference that varies this much, so a fit this far below
    // its bound means the bound was not noise.
    match (sigma, source) {
        (Some(s), SensorNoiseSource::EllipsoidResidual) if rmse < 0.5 * s => Some(format!(
            "the in-sample error after calibration ({}) is far below the GP's noise bound, the ellipsoid fit's residual ({}): with a reference that varies, that residual is mostly error the ellipsoid cannot describe (a non-linear sensor), which the bound makes the GP take for noise; give the sensor's own noise with --sensor-noise σ, or use --method hybrid",
            significant(rmse, 3),
            significant(s, 3)
        )),
        _ => None,
    }
}

/// At most this many training rows, evenly spaced, go into [`residual_by_direction`]:
/// enough for σ within about 3 % (1/√(2·500)), and an exact GP of this size fits in a
/// fraction of a second, where one on every row would cost as much as the fit itself.
pub const NOISE_ESTIMATE_ROWS: usize = 500;

/// Below this share of the rows, the degrees of freedom the hybrid leaves are too few for
/// an estimate of the noise: its GP has taken nearly every row for signal.
const MIN_RESIDUAL_DOF_SHARE: f64 = 0.1;

/// The sensor's noise σ in the data's units, estimated from the training rows with
/// `hybrid`'s fit: an ellipsoid, then a GP over direction of the relative magnitude
/// residual. The GP's residual sum of squares over the degrees of freedom the two leave,
/// n − tr S − p (S the GP's smoother, p the ellipsoid's parameters), estimates the
/// relative noise variance ([`gp::GaussianProcess::smoother_residual`]). Over the
/// ellipsoid's relative noise gain ([`relative_noise_gain`]) it is the noise of the
/// readings, and so of |Bs|.
///
/// Why this and not the ellipsoid's residual: that residual holds the noise and every
/// error of the sensor the ellipsoid cannot describe, such as a non-linearity. Those vary
/// smoothly with direction, and the GP takes them. The noise it cannot take, for a
/// reading's direction does not tell its noise, as its vector does to gpr's own GP (the
/// trap). The GP's fitted noise alone is biased low, because it takes some noise for
/// signal; the degrees of freedom correct that. Measured with σ = 1 nT, medians over seeds
/// 1–30 at 80 rows (`cargo run --release --example noise_estimate`): K3 = 0, 2e-4, 1e-3,
/// 5e-3 give 0.97, 1.03, 1.06, 1.10 nT, where the ellipsoid residual gives 1.02, 1.93,
/// 8.48 and 42.6 nT, and the GP's fitted noise 0.89–0.93 nT.
///
/// The GP takes its two default starts and no random restarts: with gpr's two restarts
/// added, every one of those medians came out the same to the digits above.
///
/// `None` where the hybrid cannot be fitted (too few rows, low coverage) or leaves too
/// few degrees of freedom.
fn residual_by_direction(readings: &[Vec3], reference: &[f64], options: &GpOptions) -> Option<f64> {
    let stride = readings.len().div_ceil(NOISE_ESTIMATE_ROWS).max(1);
    let readings: Vec<Vec3> = readings.iter().step_by(stride).copied().collect();
    let reference: Vec<f64> = reference.iter().step_by(stride).copied().collect();
    let hybrid = HybridCalibrator {
        base: HybridBase::Given(Method::Ellipsoid),
        gp: GpOptions {
            kernel: "rbf".into(),
            restarts: Some(0),
            sensor_noise: Some(0.0),
            inducing: None,
            optimize_inducing: false,
            ..options.clone()
        },
        allow_low_coverage: false,
    };
    let data = TrainingData {
        readings: &readings,
        reference: Some(&reference),
    };
    let Model::Hybrid(h) = hybrid.fit(&data).ok()?.model else {
        return None;
    };
    let FittedGp::Exact(g) = &h.gp else {
        return None;
    };
    let residual = g.smoother_residual();
    let dof = residual.degrees_of_freedom - h.base_parameter_count()? as f64;
    if !(dof >= MIN_RESIDUAL_DOF_SHARE * g.n_train() as f64) {
        return None;
    }
    let gain = relative_noise_gain(&h.base_model().ok()?, &readings, &reference).ok()?;
    Some((residual.sum_of_squares / dof).sqrt() / gain).filter(|s| s.is_finite() && *s > 0.0)
}

/// The estimates of the sensor's noise on a set of training rows, from which `gpr` takes
/// its noise bound unless given one. They depend on the rows and on `--robust` alone, not
/// on the kernel, so fits of several kernels on the same rows can share them (`compare`
/// does: each costs a hybrid fit of up to [`NOISE_ESTIMATE_ROWS`] rows).
#[derive(Clone, Debug)]
pub(crate) struct NoiseEstimate {
    estimate: Option<f64>,
    source: SensorNoiseSource,
    ellipsoid_residual: Option<f64>,
    /// An ellipsoid fitted robustly on the same rows, without its standard errors: the
    /// model's [`GprModel::field_gauge`] (the one the residual is of under `--robust`).
    gauge: Option<Box<EllipsoidModel>>,
    /// What it was made from, to catch a use on other rows.
    rows: usize,
    robust: bool,
}

fn reference_of<'a>(data: &TrainingData<'a>) -> Result<&'a [f64]> {
    data.reference.ok_or_else(|| {
        Error::Usage("gpr needs a reference magnitude: a `b_ref` column in the data (or another, named with --reference-column NAME), or --field F in the data's units; without one, --method hybrid or ellipsoid fits the field strength as it calibrates".into())
    })
}

impl GprCalibrator {
    pub fn fit_observed(
        &self,
        data: &TrainingData,
        on_start: &(dyn Fn(usize, usize) + Sync),
    ) -> Result<Fitted> {
        let estimate = self.estimate_noise(data)?;
        self.fit_with_noise_estimate(data, &estimate, on_start)
    }

    /// The estimates of the sensor's noise on `data`'s rows.
    pub(crate) fn estimate_noise(&self, data: &TrainingData) -> Result<NoiseEstimate> {
        let reference = reference_of(data)?;
        let o = &self.options;
        // The ellipsoid residual includes whatever the linear model cannot describe, so it
        // overstates the noise of a non-linear sensor; it stays the estimate only where the
        // part of it that varies by direction cannot be taken out. It is the noise of the
        // corrected magnitude, the noise of the readings times the fit's gain at each
        // (`magnitude_noise_gains`); the GP's target moves with |Bs|, whose noise is the
        // readings' own.
        let fit = |robust| {
            (data.readings.len() >= 12)
                .then(|| fit_ellipsoid(data.readings, Some(reference), false, robust).ok())
                .flatten()
                .map(|f| EllipsoidModel {
                    stderr: None,
                    covariance: None,
                    ..f.model
                })
        };
        let ellipsoid = fit(o.robust);
        let ellipsoid_residual = ellipsoid
            .as_ref()
            .and_then(|e| {
                let gains = magnitude_noise_gains(e, data.readings).ok()?;
                Some(e.residual_rms / rms(&gains))
            })
            .filter(|s| s.is_finite() && *s > 0.0);
        // The gauge reads the field of other rows. Two spikes among 80 training rows
        // (seeds 1 and 3) made a plain fit read rows at 49 000 nT as 49 954, and on seed 2
        // the plain fit failed; so it is fitted robustly whatever `--robust` says, at a
        // fraction of the GP's cost (0.3 s on 100 000 rows, whose sparse fit takes 13 s).
        let gauge = if o.robust {
            ellipsoid
        } else {
            fit(true).or(ellipsoid)
        }
        .map(Box::new);
        let (estimate, source) = match residual_by_direction(data.readings, reference, o) {
            Some(s) => (Some(s), SensorNoiseSource::ResidualByDirection),
            None => (ellipsoid_residual, SensorNoiseSource::EllipsoidResidual),
        };
        Ok(NoiseEstimate {
            estimate,
            source,
            ellipsoid_residual,
            gauge,
            rows: data.readings.len(),
            robust: o.robust,
        })
    }

    /// Fits with the noise estimate `noise`, made by [`GprCalibrator::estimate_noise`] on
    /// the same rows with the same `robust`.
    pub(crate) fn fit_with_noise_estimate(
        &self,
        data: &TrainingData,
        noise: &NoiseEstimate,
        on_start: &(dyn Fn(usize, usize) + Sync),
    ) -> Result<Fitted> {
        let reference = reference_of(data)?;
        let o = &self.options;
        debug_assert!(
            noise.rows == data.readings.len() && noise.robust == o.robust,
            "a noise estimate of other rows"
        );
        let (coverage, mut warnings, _) =
            check_training(data, 5, Method::Gpr, self.allow_low_coverage, o.robust)?;
        let NoiseEstimate {
            estimate,
            source: estimate_source,
            ellipsoid_residual,
            ..
        } = *noise;
        let field_gauge = noise.gauge.clone();
        let mut rejected_rows = Vec::new();
        let mut keep: Vec<usize> = (0..data.readings.len()).collect();
        if o.robust {
            if let Ok(f) = fit_ellipsoid(data.readings, Some(reference), false, true) {
                rejected_rows = super::ellipsoid::rejected(&f.lsq);
                keep.retain(|i| !rejected_rows.contains(i));
            }
        }
        let distinct = super::distinct_rows(data.readings, Some(reference), &keep);
        let repeated_rows = keep.len() - distinct.len();
        let keep = distinct;
        let (sigma, source) = match o.sensor_noise {
            Some(s) if s > 0.0 => (Some(s), SensorNoiseSource::User),
            Some(_) => (None, SensorNoiseSource::None),
            None => match estimate {
                Some(s) => (Some(s), estimate_source),
                None => {
                    warnings.push("could not estimate the sensor noise from an ellipsoid fit (too few or degenerate rows): the GP noise is unbounded; give --sensor-noise σ".into());
                    (None, SensorNoiseSource::None)
                }
            },
        };
        if data.reference_is_constant() {
            warnings.push("the reference is constant over the training rows: gpr's target |Bs| − b_ref is then an exact function of its own input, and the model can learn to map any reading to this constant; it will not transfer to another field strength (ellipsoid, linear9, cubic and hybrid do)".into());
        }
        let readings: Vec<Vec3> = keep.iter().map(|&i| data.readings[i]).collect();
        let refs: Vec<f64> = keep.iter().map(|&i| reference[i]).collect();
        let x = Inputs::new(readings.iter().flatten().copied().collect(), 3)?;
        let e: Vec<f64> = magnitudes(&readings)
            .iter()
            .zip(&refs)
            .map(|(b, r)| b - r)
            .collect();
        if let (Some(sigma), SensorNoiseSource::User) = (sigma, source) {
            let spread = variance(&e).sqrt();
            // A noise that large explains every error as noise: a σ in other units than
            // the data's (nT for data in µT) is the likely cause.
            if sigma >= spread {
                warnings.push(format!(
                    "--sensor-noise {} is at least the spread of the training rows' magnitude error ({}): the GP takes all of it for noise and corrects next to nothing; give σ in the data's units",
                    significant(sigma, 3),
                    significant(spread, 3)
                ));
            }
        }
        warnings.extend(o.inducing_note(e.len()));
        warnings.extend(o.optimize_inducing_note(e.len()));
        let options = GpOptions {
            restarts: Some(o.restarts_for(e.len(), sigma.is_none())),
            ..o.clone()
        };
        let gp = fit_gp(
            &x,
            &e,
            &options,
            InputScaling::MinMax,
            sigma.map(|s| s * s),
            None,
            on_start,
        )?;
        let noise_var = gp.noise_variance_in_target_units();
        let active = sigma.is_some_and(|s| noise_var <= s * s * (1.0 + 1e-6));
        let at_bounds = gp
            .optimization()
            .map(|r| r.at_bounds.clone())
            .unwrap_or_default();
        let model = GprModel {
            kernel: Kernel::from_spec(&o.kernel)?.spec(),
            hyperparameters: hyperparameters(gp.kernel(), gp.noise_variance()),
            noise_std: noise_var.sqrt(),
            log_marginal_likelihood: gp.log_marginal_likelihood(),
            sensor_noise: SensorNoise {
                sigma,
                source,
                active,
                estimate,
                estimate_source,
                ellipsoid_residual,
            },
            at_bounds,
            jitter: gp.jitter(),
            repeated_rows,
            field_gauge,
            gp,
        };
        let corrected = model.correct(&readings)?.magnitude;
        let rmse = rms_error(&corrected, &refs);
        warnings.extend(in_sample_warning(rmse, &refs, estimate, sigma, source));
        if model.jitter > 0.0 {
            warnings.push(format!(
                "the kernel matrix needed jitter {:.1e} on its diagonal (near-duplicate readings)",
                model.jitter
            ));
        }
        Ok(Fitted {
            model: Model::Gpr(model),
            coverage,
            warnings,
            rejected_rows,
            notes: Vec::new(),
        })
    }
}

impl Calibrator for GprCalibrator {
    fn method(&self) -> Method {
        Method::Gpr
    }
    fn fit(&self, data: &TrainingData) -> Result<Fitted> {
        self.fit_observed(data, &|_, _| {})
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn above_the_restart_limit_an_exact_fit_makes_only_its_default_starts_unless_unbounded() {
        let default = GpOptions::default();
        assert_eq!(
            default.restarts_for(RESTARTS_LIMIT, false),
            DEFAULT_RESTARTS
        );
        assert_eq!(default.restarts_for(RESTARTS_LIMIT + 1, false), 0);
        assert_eq!(default.restarts_for(EXACT_LIMIT + 1, false), 0);
        assert_eq!(default.restarts_for(EXACT_LIMIT, true), DEFAULT_RESTARTS);
        assert_eq!(default.restarts_for(EXACT_LIMIT + 1, true), 0);
        let asked = GpOptions {
            restarts: Some(3),
            ..GpOptions::default()
        };
        assert_eq!(asked.restarts_for(EXACT_LIMIT + 1, false), 3);

        // The starts the optimiser made: the data-driven one and the kernel's own values,
        // and the two restarts where the noise is unbounded.
        use crate::simulate::{simulate, Field, Sensor};
        let rows = simulate(
            &Sensor::default(),
            Field::Constant(50_000.0),
            RESTARTS_LIMIT + 1,
            1,
        );
        let readings: Vec<Vec3> = rows.iter().map(|p| p.measured).collect();
        let reference: Vec<f64> = rows.iter().map(|p| p.reference).collect();
        let data = TrainingData {
            readings: &readings,
            reference: Some(&reference),
        };
        let starts = |sensor_noise, inducing| {
            let calibrator = GprCalibrator {
                options: GpOptions {
                    sensor_noise,
                    inducing,
                    ..GpOptions::default()
                },
                allow_low_coverage: false,
            };
            match calibrator.fit(&data).unwrap().model {
                Model::Gpr(m) => m.gp.optimization().unwrap().starts,
                _ => unreachable!("gpr fits a gpr model"),
            }
        };
        assert_eq!(starts(None, None), 2);
        assert_eq!(starts(Some(0.0), None), 2 + DEFAULT_RESTARTS);
        // A sparse fit makes its one start, bounded or not.
        assert_eq!(starts(Some(0.0), Some(16)), 1);
    }

    #[test]
    fn spikes_in_the_training_rows_do_not_move_the_field_gauge() {
        // Two of 80 training readings ten and minus eight times too large on x and y. The
        // gauge must still read the same sensor's rows at 49 000 nT (attitudes and noise
        // of the same seed) within its margin of the simulator's field; a plain ellipsoid
        // fit read them as 49 954 on seeds 1 and 3, and failed on seed 2.
        use crate::simulate::{simulate, Field, Sensor};
        let sensor = Sensor::default();
        for seed in 1..=3 {
            let rows = simulate(&sensor, Field::Constant(50_000.0), 80, seed);
            let mut readings: Vec<Vec3> = rows.iter().map(|p| p.measured).collect();
            let reference: Vec<f64> = rows.iter().map(|p| p.reference).collect();
            for k in [10, 40] {
                readings[k][0] *= 10.0;
                readings[k][1] *= -8.0;
            }
            let data = TrainingData {
                readings: &readings,
                reference: Some(&reference),
            };
            let calibrator = GprCalibrator::default();
            let Model::Gpr(m) = calibrator.fit(&data).unwrap().model else {
                unreachable!("gpr fits a gpr model")
            };
            let gauge = m.field_gauge.expect("a gauge from 80 rows");
            let elsewhere = simulate(&sensor, Field::Constant(49_000.0), 80, seed);
            let read: Vec<f64> = elsewhere
                .iter()
                .map(|p| crate::linalg::norm(&gauge.apply(&p.measured)))
                .collect();
            let mean = read.iter().sum::<f64>() / read.len() as f64;
            let margin = crate::ops::FIELD_SHIFT_SCALES * gauge.residual_rms;
            assert!(
                gauge.residual_rms < 2.0,
                "seed {seed}: {}",
                gauge.residual_rms
            );
            assert!((mean - 49_000.0).abs() < margin, "seed {seed}: {mean}");
        }
    }

    #[test]
    fn the_noise_estimate_is_the_readings_noise_whatever_the_hard_iron_offset() {
        // A hard-iron offset of 2.3 times the field, as a phone's or a drone's sensor can
        // have, makes |Bs| average 2.4 times the field; the noise of |Bs| stays that of the
        // readings. Both estimates have a relative standard error of about 1/√(2·dof),
        // 4 % at 400 rows, so 15 % is nearly 4 of them.
        use crate::simulate::{simulate, Field, Sensor};
        let sensor = Sensor {
            offset: [60.0, -70.0, 50.0],
            scale: [1.2, 0.9, 1.05],
            nonorthogonality: [0.08, -0.05, 0.12],
            noise: 0.3,
            k3: 0.0,
        };
        let calibrator = GprCalibrator {
            options: GpOptions::default(),
            allow_low_coverage: false,
        };
        for seed in 1..=4 {
            let rows = simulate(&sensor, Field::Constant(45.0), 400, seed);
            let readings: Vec<Vec3> = rows.iter().map(|p| p.measured).collect();
            let reference: Vec<f64> = rows.iter().map(|p| p.reference).collect();
            let mean_magnitude = magnitudes(&readings).iter().sum::<f64>() / 400.0;
            assert!(mean_magnitude > 2.2 * 45.0, "{mean_magnitude}");
            let data = TrainingData {
                readings: &readings,
                reference: Some(&reference),
            };
            let e = calibrator.estimate_noise(&data).unwrap();
            assert_eq!(e.source, SensorNoiseSource::ResidualByDirection);
            for s in [e.estimate.unwrap(), e.ellipsoid_residual.unwrap()] {
                assert!((s / sensor.noise - 1.0).abs() < 0.15, "seed {seed}: {s}");
            }
        }
    }

    #[test]
    fn a_fit_below_the_noise_is_blamed_on_the_reference_only_where_it_could_be_learnt() {
        use SensorNoiseSource::{EllipsoidResidual, User};
        let warn =
            |refs: &[f64], source| in_sample_warning(0.01, refs, Some(1.0), Some(1.0), source);
        let learnt = "learnt the training reference";
        let not_noise = "mostly error the ellipsoid cannot describe";
        // Constant, or varying by less than the noise: the trap.
        for refs in [[50_000.0; 4], [50_000.0, 50_000.2, 49_999.9, 50_000.1]] {
            for source in [EllipsoidResidual, User] {
                assert!(warn(&refs, source).unwrap().contains(learnt), "{refs:?}");
            }
        }
        // Varying by far more: not the trap; the ellipsoid's residual was no noise bound.
        let survey = [45_000.0, 52_000.0, 48_500.0, 55_000.0];
        assert!(warn(&survey, EllipsoidResidual)
            .unwrap()
            .contains(not_noise));
        // A bound the user gave is the user's to judge.
        assert_eq!(warn(&survey, User), None);
        // An in-sample error near the noise says nothing.
        assert_eq!(
            in_sample_warning(0.9, &survey, Some(1.0), Some(1.0), EllipsoidResidual),
            None
        );
        assert_eq!(
            in_sample_warning(0.9, &[50_000.0; 4], Some(1.0), Some(1.0), User),
            None
        );
    }
}
