//! The calibrators, behind one trait, and the models they produce.
//!
//! A [`Calibrator`] fits on training readings (and a reference magnitude where it needs
//! one) and returns a [`Fitted`] model; a model corrects readings through [`Correction`].

mod cubic;
mod ellipsoid;
mod gpr;
mod hybrid;
mod linear9;

pub use cubic::{
    CubicCalibrator, CubicModel, CubicStderr, BLOCK_SIGNIFICANT_F as CUBIC_BLOCK_SIGNIFICANT_F,
    CUBIC_SHARE, SIGNIFICANT_F as CUBIC_SIGNIFICANT_F, STRONG_F as CUBIC_STRONG_F,
};
pub use ellipsoid::{EllipsoidCalibrator, EllipsoidMode, EllipsoidModel};
pub(crate) use gpr::{hyperparameters as gpr_hyperparameters, NoiseEstimate};
pub use gpr::{
    FittedGp, GpOptions, GprCalibrator, GprModel, SensorNoise, SensorNoiseSource, DEFAULT_INDUCING,
    DEFAULT_RESTARTS, EXACT_LIMIT, RESTARTS_LIMIT,
};
pub use hybrid::{
    choose_base as choose_hybrid_base, BlockValidation, HybridBase, HybridCalibrator, HybridInputs,
    HybridModel, AUTO_KERNEL as HYBRID_AUTO_KERNEL,
    DIRECTION_EXACT_LIMIT as HYBRID_DIRECTION_EXACT_LIMIT, FIELD_SPREAD_RATIO,
    KERNEL_WITHOUT_REFERENCE as HYBRID_KERNEL_WITHOUT_REFERENCE,
    KERNEL_WITH_REFERENCE as HYBRID_KERNEL_WITH_REFERENCE,
};
pub use linear9::{Linear9Calibrator, Linear9Model};

use serde::{Deserialize, Serialize};

use crate::coverage::{self, Coverage};
use crate::error::{Error, Result};
use crate::linalg::{norm, Vec3};

/// The calibration methods tamcal has.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// The paper's method: a GP from the three components to |Bs| − b_ref.
    Gpr,
    /// B̂ = A(Bs − b), A symmetric positive definite (what magcal, ArduPilot, PX4 fit).
    Ellipsoid,
    /// The paper's own sensor model: offset, scale and non-orthogonality (Eq. 13).
    Linear9,
    /// linear9 with a per-axis cubic transfer error, which carries a non-linear sensor's
    /// correction to other field strengths.
    Cubic,
    /// A parametric model, then a GP on the relative magnitude error by direction.
    Hybrid,
}

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Method::Gpr => "gpr",
            Method::Ellipsoid => "ellipsoid",
            Method::Linear9 => "linear9",
            Method::Cubic => "cubic",
            Method::Hybrid => "hybrid",
        }
    }
    /// Whether the method has a GP (and so a kernel).
    pub fn has_kernel(self) -> bool {
        matches!(self, Method::Gpr | Method::Hybrid)
    }
    /// The kernel the method's GP has unless told otherwise (`None`: no GP).
    pub fn default_kernel(self) -> Option<&'static str> {
        match self {
            Method::Gpr => Some("rbf"),
            Method::Hybrid => Some(hybrid::AUTO_KERNEL),
            Method::Ellipsoid | Method::Linear9 | Method::Cubic => None,
        }
    }
}

/// Training readings and, if known, the reference magnitude of each.
#[derive(Clone, Copy, Debug)]
pub struct TrainingData<'a> {
    pub readings: &'a [Vec3],
    pub reference: Option<&'a [f64]>,
}

impl TrainingData<'_> {
    /// Whether the reference is one constant value over every row.
    pub fn reference_is_constant(&self) -> bool {
        self.reference.and_then(constant_value).is_some()
    }
}

/// The one value of `values` (the first), if they are all the same to rounding (1e-12
/// relative: a reference computed row by row, say as the magnitude of a fixed vector,
/// differs in its last bits); `None` if they vary or there are none.
pub fn constant_value(values: &[f64]) -> Option<f64> {
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let first = *values.first()?;
    (hi - lo <= 1e-12 * hi.abs()).then_some(first)
}

/// Of the training rows `rows`, those that repeat no earlier one exactly: the same
/// reading with the same reference. A quantised sensor held still repeats its reading to
/// the last bit. Under a GP's model of continuous noise two equal observations say the
/// noise is zero: the likelihood then grows without bound as the fitted noise shrinks,
/// and one repeat can decide the fit (one repeated row of 347 in
/// `ellipsoid-fit-python-counts.csv` made the hybrid's GP fit every row's noise).
/// Counted once, a repeat loses nothing a reading made once would tell.
pub fn distinct_rows(readings: &[Vec3], reference: Option<&[f64]>, rows: &[usize]) -> Vec<usize> {
    // `+ 0.0` makes −0 and 0 one reading.
    let bits = |v: f64| (v + 0.0).to_bits();
    let mut seen = std::collections::HashSet::with_capacity(rows.len());
    rows.iter()
        .copied()
        .filter(|&i| {
            let [x, y, z] = readings[i];
            let r = reference.map_or(0.0, |r| r[i]);
            seen.insert([bits(x), bits(y), bits(z), bits(r)])
        })
        .collect()
}

/// What a model makes of readings.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Corrected {
    pub magnitude: Vec<f64>,
    /// Standard deviation of the corrected magnitude as a measurement of the field: a
    /// reading's own noise and the error of the fitted correction at the reading (for
    /// the GP methods, the GP's uncertainty and, for the hybrid, its base's error too).
    /// `None` for a vector model without its parameters' covariance (older files).
    pub std: Option<Vec<f64>>,
    /// The corrected vectors (methods with a vector model).
    pub vector: Option<Vec<Vec3>>,
}

impl Corrected {
    /// Where there is a `std`: the share of rows whose `reference` lies within ±2 `std`
    /// of the corrected magnitude, which is about 95 % where `std` is right.
    pub fn share_within_two_std(&self, reference: &[f64]) -> Option<f64> {
        let std = self.std.as_ref()?;
        let within = self
            .magnitude
            .iter()
            .zip(reference)
            .zip(std)
            .filter(|((m, r), s)| (*m - *r).abs() <= 2.0 * *s)
            .count();
        Some(within as f64 / self.magnitude.len().max(1) as f64)
    }

    /// A vector model's correction of `readings`: the corrected vectors, their lengths
    /// and, where the model holds its parameters' covariance, each length's standard
    /// deviation ([`VectorModel::magnitude_std`]).
    pub fn by_vector_model(model: &(impl VectorModel + ?Sized), readings: &[Vec3]) -> Corrected {
        let vector = model.correct_vectors(readings);
        let magnitude: Vec<f64> = vector.iter().map(norm).collect();
        let std = model.has_covariance().then(|| {
            readings
                .iter()
                .zip(&magnitude)
                .map(|(r, &m)| model.magnitude_std(r, m))
                .collect()
        });
        Corrected {
            magnitude,
            std,
            vector: Some(vector),
        }
    }
}

/// Corrects readings.
pub trait Correction {
    fn correct(&self, readings: &[Vec3]) -> Result<Corrected>;
}

/// Directions at which [`VectorModel::magnitude_std_over_sphere`] looks: about 4° apart.
pub const SPHERE_DIRECTIONS: usize = 2_000;

/// What the parametric vector models (`ellipsoid`, `linear9`, `cubic`) share: what the
/// hybrid builds on, and what `fit` and the report say of their parameters' error.
pub trait VectorModel {
    /// The parameters fitted.
    fn parameter_count(&self) -> usize;

    /// F: the field strength fitted, or the mean reference.
    fn field(&self) -> f64;

    /// √(RSS/(n − p)) of the magnitude on the training rows.
    fn residual_rms(&self) -> f64;

    /// The variance of |B̂|/F at a reading from the error of the fitted parameters, to
    /// first order, where the model holds their covariance.
    fn relative_magnitude_variance(&self, r: &Vec3) -> Option<f64>;

    /// The reading the model expects where the field is `v` (in the model's frame): its
    /// correction undone.
    fn reading_at(&self, v: &Vec3) -> Vec3;

    /// The corrected vectors of `readings`.
    fn correct_vectors(&self, readings: &[Vec3]) -> Vec<Vec3>;

    /// Whether the model holds its parameters' covariance (files written before it did
    /// not), and so [`VectorModel::relative_magnitude_variance`].
    fn has_covariance(&self) -> bool;

    /// What the fit would miss on held-out blocks of consecutive training rows, where the
    /// rows were correlated ([`crate::lsq::LsqFit::held_out_rms`]).
    fn held_out_rms(&self) -> Option<f64>;

    /// A new reading's noise, as `b_std` takes it: the residual RMS, which holds any
    /// misfit the model leaves on average over its training attitudes; or, on
    /// correlated rows, what the fit would miss on held-out blocks where that is more.
    /// Rows recorded along a path share errors, which a fit to all of them partly takes
    /// up and its residual then leaves out.
    fn reading_noise(&self) -> f64 {
        let s = self.residual_rms();
        self.held_out_rms().map_or(s, |h| h.max(s))
    }

    /// The standard deviation of the corrected magnitude `m` of reading `r` as a
    /// measurement of the field, to first order: a new reading's own noise
    /// ([`VectorModel::reading_noise`]), and the parameters' error at the reading,
    /// which scales with the field (`m`/F times its value in a field of F). On
    /// independent rows its square is s²(1 + h) at F, h the reading's
    /// [`VectorModel::leverage`]: the variance of a prediction in least squares.
    /// Without the covariance, the noise alone.
    fn magnitude_std(&self, r: &Vec3, m: f64) -> f64 {
        let parameters = self.relative_magnitude_variance(r).unwrap_or(0.0).max(0.0);
        (self.reading_noise().powi(2) + m * m * parameters).sqrt()
    }

    /// The least and the largest standard deviation of |B̂| that the parameters' error
    /// gives over the sphere of directions, in a field of F (at [`SPHERE_DIRECTIONS`]
    /// directions spread evenly), where the model holds the parameters' covariance. The
    /// least lies near the attitudes the fit saw, the largest far from them.
    fn magnitude_std_over_sphere(&self) -> Option<(f64, f64)> {
        let f = self.field();
        let mut range = (f64::INFINITY, 0.0f64);
        for u in coverage::even_directions(SPHERE_DIRECTIONS) {
            let reading = self.reading_at(&u.map(|c| c * f));
            let std = f * self.relative_magnitude_variance(&reading)?.max(0.0).sqrt();
            range = (range.0.min(std), range.1.max(std));
        }
        Some(range)
    }

    /// A reading's leverage, where the model holds its parameters' covariance: the
    /// variance of its |B̂|/F from the error of the parameters, in units of the variance
    /// of the model's residuals. With independent errors its mean over the training rows
    /// is p/n, and it grows away from them.
    fn leverage(&self, r: &Vec3) -> Option<f64> {
        let relative_residual = self.residual_rms() / self.field();
        Some(
            self.relative_magnitude_variance(r)? / relative_residual.powi(2).max(f64::MIN_POSITIVE),
        )
    }
}

/// A fitted model of any method.
#[derive(Clone, Debug)]
pub enum Model {
    Gpr(GprModel),
    Ellipsoid(EllipsoidModel),
    Linear9(Linear9Model),
    Cubic(CubicModel),
    Hybrid(HybridModel),
}

impl Model {
    pub fn method(&self) -> Method {
        match self {
            Model::Gpr(_) => Method::Gpr,
            Model::Ellipsoid(_) => Method::Ellipsoid,
            Model::Linear9(_) => Method::Linear9,
            Model::Cubic(_) => Method::Cubic,
            Model::Hybrid(_) => Method::Hybrid,
        }
    }

    /// This model as a parametric vector model; `None` for `gpr` and the hybrid.
    pub fn as_vector_model(&self) -> Option<&dyn VectorModel> {
        match self {
            Model::Ellipsoid(m) => Some(m),
            Model::Linear9(m) => Some(m),
            Model::Cubic(m) => Some(m),
            Model::Gpr(_) | Model::Hybrid(_) => None,
        }
    }

    /// `gpr`'s field gauge ([`GprModel::field_gauge`]), where it has one: the other
    /// methods' corrected magnitudes read the field themselves.
    pub fn field_gauge(&self) -> Option<&EllipsoidModel> {
        match self {
            Model::Gpr(m) => m.field_gauge.as_deref(),
            _ => None,
        }
    }

    /// Whether the model gives its corrected magnitudes' standard deviation (`b_std`):
    /// the GP methods, and the vector models that hold their parameters' covariance.
    pub fn has_std(&self) -> bool {
        self.as_vector_model().is_none_or(|m| m.has_covariance())
    }

    /// The kernel's short description, for methods with a GP.
    pub fn kernel(&self) -> Option<String> {
        match self {
            Model::Gpr(m) => Some(m.kernel.clone()),
            Model::Hybrid(m) => Some(m.kernel.clone()),
            _ => None,
        }
    }

    /// The hybrid's base method; `None` for the other methods.
    pub fn base_method(&self) -> Option<Method> {
        match self {
            Model::Hybrid(m) => Some(m.base_method),
            _ => None,
        }
    }

    /// The constant field strength a vector model fitted or was given (the hybrid's is
    /// its base's); `None` for gpr.
    pub fn fitted_field(&self) -> Option<f64> {
        match self {
            Model::Hybrid(m) => m.base_field(),
            _ => self.as_vector_model().map(|m| m.field()),
        }
    }

    /// Where a vector model's residuals were correlated in row order (a hybrid's: its
    /// base's), what its standard errors made of it.
    pub fn correlated_rows(&self) -> Option<crate::lsq::CorrelatedRows> {
        match self {
            Model::Ellipsoid(m) => m.stderr.as_ref()?.correlated_rows,
            Model::Linear9(m) => m.stderr.as_ref()?.correlated_rows,
            Model::Cubic(m) => m.stderr.as_ref()?.correlated_rows,
            Model::Hybrid(m) => m.base_model().ok()?.correlated_rows(),
            Model::Gpr(_) => None,
        }
    }

    /// The note a vector model's fit gives where its rows were correlated.
    pub fn correlation_note(&self) -> Option<String> {
        let note = self.correlated_rows()?.note();
        let held_out = self
            .as_vector_model()
            .filter(|m| m.reading_noise() > m.residual_rms());
        Some(match held_out {
            Some(m) => format!(
                "{note}; b_std takes a new reading's noise as {}, what the fit would miss on held-out blocks of consecutive rows, over the residual RMS, {}, which errors the rows share leave smaller",
                crate::metrics::significant(m.reading_noise(), 5),
                crate::metrics::significant(m.residual_rms(), 5)
            ),
            None => note,
        })
    }

    /// Training rows that repeated an earlier one exactly, which the GP counted once
    /// (0 for methods without one).
    pub fn repeated_rows(&self) -> usize {
        match self {
            Model::Gpr(m) => m.repeated_rows,
            Model::Hybrid(m) => m.repeated_rows,
            _ => 0,
        }
    }

    /// The GP of the methods that have one.
    fn gp(&self) -> Option<&gpr::FittedGp> {
        match self {
            Model::Gpr(m) => Some(&m.gp),
            Model::Hybrid(m) => Some(&m.gp),
            _ => None,
        }
    }

    /// The inducing points of a sparse GP (`None` for an exact GP or none).
    pub fn inducing(&self) -> Option<usize> {
        self.gp()?.inducing()
    }

    /// Above this many training rows the model's GP is sparse unless `--inducing` says
    /// otherwise (`None` for methods without one).
    pub fn exact_limit(&self) -> Option<usize> {
        match self {
            Model::Gpr(_) => Some(EXACT_LIMIT),
            Model::Hybrid(m) => Some(m.gp_inputs.exact_limit()),
            _ => None,
        }
    }

    /// What moving a sparse GP's inducing points did (`--optimize-inducing`), and how
    /// many there are.
    pub fn inducing_optimization(&self) -> Option<(usize, &gp::InducingOptimization)> {
        match self.gp()? {
            gpr::FittedGp::Sparse(g) => g.inducing_optimization().map(|o| (g.n_inducing(), o)),
            gpr::FittedGp::Exact(_) => None,
        }
    }

    /// Log marginal likelihood of the GP, for methods with one.
    pub fn lml(&self) -> Option<f64> {
        Some(self.gp()?.log_marginal_likelihood())
    }

    /// The method's parameters as the model file stores them.
    pub fn params(&self) -> serde_json::Value {
        let v = match self {
            Model::Gpr(m) => serde_json::to_value(m),
            Model::Ellipsoid(m) => serde_json::to_value(m),
            Model::Linear9(m) => serde_json::to_value(m),
            Model::Cubic(m) => serde_json::to_value(m),
            Model::Hybrid(m) => serde_json::to_value(m),
        };
        v.expect("models serialise to JSON")
    }

    /// Rebuilds a model from its method and stored parameters, refusing parameters that
    /// no fit gives (an edited or damaged file) rather than correcting to NaN.
    pub fn from_params(method: Method, params: serde_json::Value) -> Result<Model, String> {
        let e = |e: serde_json::Error| format!("params of the {} model: {e}", method.name());
        let model = match method {
            Method::Gpr => Model::Gpr(serde_json::from_value(params).map_err(e)?),
            Method::Ellipsoid => Model::Ellipsoid(serde_json::from_value(params).map_err(e)?),
            Method::Linear9 => Model::Linear9(serde_json::from_value(params).map_err(e)?),
            Method::Cubic => Model::Cubic(serde_json::from_value(params).map_err(e)?),
            Method::Hybrid => Model::Hybrid(
                serde_json::from_value::<HybridModel>(params)
                    .map_err(e)?
                    .with_base_loaded()
                    .map_err(|m| format!("params of the hybrid model: {m}"))?,
            ),
        };
        model
            .check_parameters()
            .map_err(|m| format!("params of the {} model: {m}", method.name()))?;
        Ok(model)
    }

    /// Whether a vector model's parameters can correct a reading: finite, with a positive
    /// field strength and gains. (A GP's are checked as it is rebuilt: its kernel matrix
    /// must factor; a hybrid's base as it is loaded.)
    fn check_parameters(&self) -> Result<(), String> {
        let finite = |name: &str, v: &[f64]| match v.iter().find(|x| !x.is_finite()) {
            Some(x) => Err(format!("{name} holds {x}, not a finite number")),
            None => Ok(()),
        };
        let positive = |name: &str, v: &[f64]| match v.iter().find(|x| !(**x > 0.0)) {
            Some(x) => Err(format!("{name} must be positive, and is {x}")),
            None => Ok(()),
        };
        let covariance = |c: &Option<crate::lsq::Covariance>, sizes: &[usize]| match c {
            Some(c) if sizes.contains(&c.0.len()) => c.check(c.0.len()),
            Some(_) => Err(format!(
                "the covariance must be {}",
                sizes
                    .iter()
                    .map(|p| format!("{p}×{p}"))
                    .collect::<Vec<_>>()
                    .join(" or ")
            )),
            None => Ok(()),
        };
        // A reading's noise in b_std.
        if let Some(v) = self.as_vector_model() {
            for (name, noise) in [
                ("residual_rms", Some(v.residual_rms())),
                ("held_out_rms", v.held_out_rms()),
            ] {
                match noise {
                    Some(x) if !(x.is_finite() && x >= 0.0) => {
                        return Err(format!("{name} must be a number 0 or above, and is {x}"))
                    }
                    _ => {}
                }
            }
        }
        match self {
            Model::Ellipsoid(m) => {
                finite("offset", &m.offset)?;
                finite("matrix", m.matrix.as_flattened())?;
                positive("field", &[m.field])?;
                positive("the matrix's determinant", &[crate::linalg::det(&m.matrix)])?;
                // With F's row and column where F was fitted: without a reference (a sphere
                // may have had one).
                let sizes: &[usize] = match m.mode {
                    EllipsoidMode::Reference => &[9],
                    EllipsoidMode::UnknownField => &[10],
                    EllipsoidMode::Sphere => &[9, 10],
                };
                covariance(&m.covariance, sizes)
            }
            Model::Linear9(m) => {
                finite("offset", &m.offset)?;
                finite("nonorthogonality", m.nonorthogonality.as_flattened())?;
                positive("scale", &m.scale)?;
                positive("field", &[m.field])?;
                covariance(&m.covariance, &[9])
            }
            Model::Cubic(m) => {
                finite("offset", &m.offset)?;
                finite("nonorthogonality", m.nonorthogonality.as_flattened())?;
                finite("cubic", &m.cubic)?;
                positive("scale", &m.scale)?;
                positive("field", &[m.field])?;
                covariance(&m.covariance, &[12])
            }
            Model::Gpr(_) | Model::Hybrid(_) => Ok(()),
        }
    }
}

impl Correction for Model {
    fn correct(&self, readings: &[Vec3]) -> Result<Corrected> {
        match self {
            Model::Gpr(m) => m.correct(readings),
            Model::Ellipsoid(m) => m.correct(readings),
            Model::Linear9(m) => m.correct(readings),
            Model::Cubic(m) => m.correct(readings),
            Model::Hybrid(m) => m.correct(readings),
        }
    }
}

/// A model and what the fit noticed on the way.
#[derive(Clone, Debug)]
pub struct Fitted {
    pub model: Model,
    pub coverage: Coverage,
    /// Things the user should know (low coverage, constant reference, …).
    pub warnings: Vec<String>,
    /// Advice that puts no score in doubt (parameters the rows show no need for).
    pub notes: Vec<String>,
    /// Training rows (0-based, within the training rows) set aside by `--robust`.
    pub rejected_rows: Vec<usize>,
}

/// Fits a model on training data.
pub trait Calibrator {
    fn method(&self) -> Method;
    fn fit(&self, data: &TrainingData) -> Result<Fitted>;
}

/// Options every parametric fit shares.
#[derive(Clone, Debug, Default)]
pub struct ParametricOptions {
    /// Iteratively reweighted fit that sets outliers aside.
    pub robust: bool,
    /// Fit a simpler model (offset and one gain) instead of refusing when coverage is low.
    pub allow_low_coverage: bool,
}

/// Checks what every method needs: enough rows, finite values, a reference that is
/// positive, and readings spread over the sphere. Returns the coverage, the warnings and
/// whether the coverage is low (`allow_low_coverage` fits anyway; `linear9` and `cubic`
/// have no simpler model to fall back on, and are refused).
pub(crate) fn check_training(
    data: &TrainingData,
    min_rows: usize,
    method: Method,
    allow_low_coverage: bool,
    robust: bool,
) -> Result<(Coverage, Vec<String>, bool)> {
    let simpler = !matches!(method, Method::Linear9 | Method::Cubic);
    let allow_low_coverage = allow_low_coverage && simpler;
    let method = method.name();
    let n = data.readings.len();
    if n < min_rows {
        return Err(Error::Unsupported(format!(
            "{method} needs at least {min_rows} training readings, got {n}: record more attitudes"
        )));
    }
    if let Some(r) = data.reference {
        if r.len() != n {
            return Err(Error::Usage(format!(
                "{} reference values for {n} readings",
                r.len()
            )));
        }
        if let Some(i) = r.iter().position(|v| !(*v > 0.0 && v.is_finite())) {
            return Err(Error::Unsupported(format!(
                "training row {i}: reference magnitude {} must be a positive number",
                r[i]
            )));
        }
    }
    let first = data.readings[0];
    if data.readings.iter().all(|r| *r == first) {
        return Err(Error::Unsupported(format!(
            "all {n} training readings are identical: the sensor was not rotated; rotate it through many attitudes while recording"
        )));
    }
    // Squares of the components (|B|², the ellipsoid's quadratic terms) must stay
    // finite and resolvable in f64; any physical unit is far inside these limits.
    let largest = data
        .readings
        .iter()
        .flatten()
        .fold(0.0f64, |m, v| m.max(v.abs()));
    if !(1e-100..=crate::dataset::LARGEST_VALUE).contains(&largest) {
        return Err(Error::Unsupported(format!(
            "the readings reach {largest:e} at most: tamcal squares them, which 64-bit floating point holds only for values between 1e-100 and 1e100; give them in another unit"
        )));
    }
    let cov = coverage::coverage(data.readings, None);
    let mut warnings = Vec::new();
    let pct = 100.0 * cov.fraction;
    let mut low = false;
    if cov.thickness < coverage::FLAT_BELOW || cov.fraction < coverage::REFUSE_BELOW {
        let what = if cov.thickness < coverage::FLAT_BELOW {
            format!(
                "the readings lie close to one plane (thickness {:.3})",
                cov.thickness
            )
        } else {
            format!("coverage {pct:.0} % of the sphere")
        };
        if !allow_low_coverage {
            let instead = if simpler {
                "pass --allow-low-coverage"
            } else {
                "use --method ellipsoid --allow-low-coverage"
            };
            return Err(Error::Unsupported(format!(
                "{what}: too little to fit --method {method}. Rotate the sensor through more attitudes (aim for over {:.0} % of the sphere), or {instead} to fit a simpler model (offset and one gain)",
                100.0 * coverage::WARN_BELOW
            )));
        }
        low = true;
        warnings.push(format!(
            "{what}: fitting anyway because of --allow-low-coverage ({}); trust the calibration only near the attitudes recorded",
            if method == "gpr" { "the GP learns only where there are readings" } else { "offset and one gain only" }
        ));
    } else if cov.fraction < coverage::WARN_BELOW {
        warnings.push(format!(
            "coverage {pct:.0} % of the sphere is low: the calibration is only trustworthy near the attitudes recorded; rotate the sensor through more attitudes"
        ));
    }
    if !robust {
        let far = ellipsoid::gross_outliers(data.readings);
        if far > 0 {
            warnings.push(ellipsoid::gross_outliers_advice(far, n));
        }
    }
    Ok((cov, warnings, low))
}

/// |v| of each reading.
pub fn magnitudes(readings: &[Vec3]) -> Vec<f64> {
    readings.iter().map(norm).collect()
}

/// How much `model`'s correction scales, on the corrected magnitude, noise of the same σ
/// on every axis of each reading: to first order σ becomes σ·|∇|B̂|| there, the length of
/// the corrected magnitude's gradient, here by central differences. The raw magnitude
/// |Bs| keeps σ whatever the offset, so this is what takes a noise measured on corrected
/// magnitudes back to the readings' noise. The ratio of the magnitudes, |B̂| over |Bs|,
/// would count a hard-iron offset as gain: one of 2.3 times the field makes it 2.4 times
/// too small.
///
/// The step is 1e-6 of the mean |Bs|: the truncation error, of order the step squared
/// over |B̂|², is then far below the rounding error, about ε/1e-6 ≈ 2e-10 relative.
pub fn magnitude_noise_gains(model: &dyn Correction, readings: &[Vec3]) -> Result<Vec<f64>> {
    let mean = readings.iter().map(norm).sum::<f64>() / readings.len().max(1) as f64;
    let h = 1e-6 * mean;
    let mut gradients = vec![[0.0; 3]; readings.len()];
    for axis in 0..3 {
        let moved = |step: f64| -> Result<Vec<f64>> {
            let shifted: Vec<Vec3> = readings
                .iter()
                .map(|r| {
                    let mut r = *r;
                    r[axis] += step;
                    r
                })
                .collect();
            Ok(model.correct(&shifted)?.magnitude)
        };
        let (up, down) = (moved(h)?, moved(-h)?);
        for (g, (u, d)) in gradients.iter_mut().zip(up.iter().zip(&down)) {
            g[axis] = (u - d) / (2.0 * h);
        }
    }
    Ok(gradients.iter().map(norm).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simulate::{simulate, Field, Sensor};

    /// Readings of a cubic sensor (K3 = 1e-3, σ = 1 nT) at 50 000 nT and their
    /// references: 600 rows over the sphere, or those of them within 60° of one pole.
    fn rows(cap: bool) -> (Vec<Vec3>, Vec<f64>) {
        let sensor = Sensor {
            k3: 1e-3,
            ..Sensor::default()
        };
        simulate(&sensor, Field::Constant(50_000.0), 600, 2)
            .into_iter()
            .filter(|s| !cap || s.truth[2] > 25_000.0)
            .map(|s| (s.measured, s.reference))
            .unzip()
    }

    fn vector_models(x: &[Vec3], r: &[f64]) -> [Model; 3] {
        [
            Model::Ellipsoid(
                ellipsoid::fit_ellipsoid(x, Some(r), false, false)
                    .unwrap()
                    .model,
            ),
            Model::Linear9(linear9::fit_linear9(x, Some(r), false).unwrap().0),
            Model::Cubic(cubic::fit_cubic(x, Some(r), false).unwrap().model),
        ]
    }

    #[test]
    fn a_vector_model_s_expected_reading_is_what_it_corrects_to_the_field() {
        let (x, r) = rows(false);
        for model in vector_models(&x, &r) {
            let m = model.as_vector_model().unwrap();
            for u in coverage::even_directions(50) {
                let v = u.map(|c| c * 50_000.0);
                let back = model.correct(&[m.reading_at(&v)]).unwrap().vector.unwrap()[0];
                let miss = norm(&std::array::from_fn(|i| back[i] - v[i]));
                // Rounding, and for the cubic the inverse's Newton steps, to ~1e-15 of F.
                assert!(
                    miss < 1e-8,
                    "{}: {v:?} came back as {back:?}",
                    model.method().name()
                );
            }
        }
    }

    #[test]
    fn the_magnitude_s_error_over_the_sphere_is_the_mean_leverage_s_where_rows_cover_it() {
        // Over an evenly covered sphere a reading's mean leverage is p/n, so the standard
        // deviation s·√(p/n) must lie between the least and the largest, and these close
        // together (measured: 1.11 apart for the ellipsoid and linear9, 1.61 for the cubic,
        // whose terms move the magnitude most along the axes); over a quarter of it the
        // largest, far from the rows, is many times the least. The ellipsoid and linear9
        // are one family of corrections in two parametrisations (their vectors differ by
        // a rotation only), so they must agree to what two fits' convergence leaves
        // (measured on this cap: 0.63 to 45 nT for both, 71 times, to 2.5e-4).
        let (x, r) = rows(false);
        let [ellipsoid, linear9, cubic] = vector_models(&x, &r);
        for model in [&ellipsoid, &linear9, &cubic] {
            let m = model.as_vector_model().unwrap();
            let (least, most) = m.magnitude_std_over_sphere().unwrap();
            let mean = m.residual_rms() * (m.parameter_count() as f64 / x.len() as f64).sqrt();
            let name = model.method().name();
            assert!(
                least < mean && mean < most,
                "{name}: {least} < {mean} < {most}"
            );
            assert!(most < 2.0 * least, "{name}: {least} to {most}");
        }
        let (x, r) = rows(true);
        let [ellipsoid, linear9, _] = vector_models(&x, &r);
        let range = |m: &Model| {
            m.as_vector_model()
                .unwrap()
                .magnitude_std_over_sphere()
                .unwrap()
        };
        let ((e_least, e_most), (l_least, l_most)) = (range(&ellipsoid), range(&linear9));
        assert!(e_most > 20.0 * e_least, "{e_least} to {e_most}");
        for (e, l) in [(e_least, l_least), (e_most, l_most)] {
            assert!((e / l - 1.0).abs() < 1e-3, "ellipsoid {e}, linear9 {l}");
        }
    }

    #[test]
    fn a_repeated_observation_is_counted_once() {
        let readings = [
            [1.0, 2.0, 3.0],
            [1.0, 2.0, 3.0],
            [-0.0, 1.0, 1.0],
            [0.0, 1.0, 1.0],
            [1.0, 2.0, 3.0],
        ];
        // Rows 1 and 4 repeat row 0, row 3 row 2 (−0 is 0); row 1 has another reference.
        assert_eq!(distinct_rows(&readings, None, &[0, 1, 2, 3, 4]), [0, 2]);
        let reference = [50.0, 51.0, 50.0, 50.0, 50.0];
        assert_eq!(
            distinct_rows(&readings, Some(&reference), &[0, 1, 2, 3, 4]),
            [0, 1, 2]
        );
        // Only the rows asked about, in their order.
        assert_eq!(distinct_rows(&readings, None, &[4, 3, 1]), [4, 3]);
    }

    #[test]
    fn a_constant_is_one_value_to_rounding() {
        // |(30 000, 40 000, 0)| rotated row by row varies in its last bits only.
        let rounded: Vec<f64> = (0..50)
            .map(|i| {
                let a = 0.1 * i as f64;
                let (x, y) = (
                    30_000.0 * a.cos() - 40_000.0 * a.sin(),
                    30_000.0 * a.sin() + 40_000.0 * a.cos(),
                );
                (x * x + y * y).sqrt()
            })
            .collect();
        assert!(
            rounded.iter().any(|&r| r != rounded[0]),
            "no rounding to test"
        );
        assert_eq!(constant_value(&rounded), Some(rounded[0]));
        assert_eq!(constant_value(&[7.0]), Some(7.0));
        assert_eq!(constant_value(&[50_000.0, 50_000.001]), None);
        assert_eq!(constant_value(&[]), None);
    }
}
