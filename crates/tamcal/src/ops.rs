//! The operations the commands are made of: fit a dataset, evaluate a model, compare
//! methods. Nothing here prints.

use std::ops::Range;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::calibrate::{
    constant_value, magnitudes, Calibrator, Corrected, Correction, CubicCalibrator,
    EllipsoidCalibrator, Fitted, GpOptions, GprCalibrator, HybridBase, HybridCalibrator,
    Linear9Calibrator, Method, Model, NoiseEstimate, ParametricOptions, TrainingData,
};
use crate::dataset::{Dataset, RowRange, SkippedRows, UncheckedBatch};
use crate::error::{Error, Result};
use crate::linalg::{norm, Vec3};
use crate::metrics::{significant, BeforeAfter, Metrics, RunningSpread};
use crate::model_file::{readings_digest, ModelFile, TrainingSummary, FORMAT, VERSION};

/// Everything that selects and configures a calibrator.
#[derive(Clone, Debug)]
pub struct FitSpec {
    pub method: Method,
    pub gp: GpOptions,
    /// Base of the hybrid.
    pub base: HybridBase,
    pub robust: bool,
    pub allow_low_coverage: bool,
}

impl Default for FitSpec {
    fn default() -> Self {
        FitSpec {
            method: Method::Gpr,
            gp: GpOptions::default(),
            base: HybridBase::Auto,
            robust: false,
            allow_low_coverage: false,
        }
    }
}

impl FitSpec {
    /// `method` with its own default kernel.
    pub fn with_method(method: Method) -> Self {
        let mut spec = FitSpec {
            method,
            ..FitSpec::default()
        };
        if let Some(k) = method.default_kernel() {
            spec.gp.kernel = k.into();
        }
        spec
    }
    pub fn with_kernel(mut self, kernel: &str) -> Self {
        self.gp.kernel = kernel.to_string();
        self
    }

    /// The calibrator this spec describes.
    pub fn calibrator(&self) -> Box<dyn Calibrator> {
        let parametric = ParametricOptions {
            robust: self.robust,
            allow_low_coverage: self.allow_low_coverage,
        };
        match self.method {
            Method::Gpr => Box::new(self.gpr_calibrator()),
            Method::Ellipsoid => Box::new(EllipsoidCalibrator {
                options: parametric,
            }),
            Method::Linear9 => Box::new(Linear9Calibrator {
                options: parametric.clone(),
            }),
            Method::Cubic => Box::new(CubicCalibrator {
                options: parametric,
            }),
            Method::Hybrid => Box::new(self.hybrid_calibrator()),
        }
    }

    /// The GP options, with this spec's `robust`.
    fn gp_options(&self) -> GpOptions {
        GpOptions {
            robust: self.robust,
            ..self.gp.clone()
        }
    }

    /// The `gpr` calibrator of this spec's options (whatever its method).
    fn gpr_calibrator(&self) -> GprCalibrator {
        GprCalibrator {
            options: self.gp_options(),
            allow_low_coverage: self.allow_low_coverage,
        }
    }

    fn hybrid_calibrator(&self) -> HybridCalibrator {
        HybridCalibrator {
            base: self.base,
            gp: self.gp_options(),
            allow_low_coverage: self.allow_low_coverage,
        }
    }

    /// Fits, reporting finished optimiser starts through `on_start(done, total)`.
    pub fn fit(
        &self,
        data: &TrainingData,
        on_start: &(dyn Fn(usize, usize) + Sync),
    ) -> Result<Fitted> {
        match self.method {
            Method::Gpr => self.gpr_calibrator().fit_observed(data, on_start),
            Method::Hybrid => self.hybrid_calibrator().fit_observed(data, on_start),
            _ => self.calibrator().fit(data),
        }
    }
}

/// Errors of the raw and the corrected magnitude on the same rows.
pub fn before_after(model: &Model, readings: &[Vec3], reference: &[f64]) -> Result<BeforeAfter> {
    let c = model.correct(readings)?;
    Ok(BeforeAfter {
        before: Metrics::of(&magnitudes(readings), reference),
        after: Metrics::of(&c.magnitude, reference),
    })
}

/// Fits `spec` on the rows `range` of `ds`, and builds the model file.
pub fn fit_dataset(
    ds: &Dataset,
    range: RowRange,
    field: Option<f64>,
    spec: &FitSpec,
    on_start: &(dyn Fn(usize, usize) + Sync),
) -> Result<(ModelFile, Model, Fitted)> {
    let rows = range.resolve(ds.len(), &ds.path)?;
    let train = ds.rows(range)?;
    let reference = train.reference(field)?;
    let data = TrainingData {
        readings: &train.readings,
        reference: reference.as_deref(),
    };
    let fitted = spec.fit(&data, on_start)?;
    let model = fitted.model.clone();
    let training_metrics = match &reference {
        Some(r) => Some(before_after(&model, &train.readings, r)?),
        None => {
            // Without a reference, judge against the fitted constant field.
            match model.fitted_field() {
                Some(f) => Some(before_after(
                    &model,
                    &train.readings,
                    &vec![f; train.len()],
                )?),
                None => None,
            }
        }
    };
    let training_magnitudes = magnitude_range(&train.readings);
    let reference_desc = match (field, &ds.reference_column) {
        (Some(f), _) => format!("constant {f}"),
        (None, Some(name)) => format!("column {name}"),
        (None, None) => "none: unknown constant field fitted".to_string(),
    };
    let file = ModelFile {
        format: FORMAT.to_string(),
        version: VERSION,
        tamcal_version: env!("CARGO_PKG_VERSION").to_string(),
        method: model.method(),
        kernel: model.kernel(),
        input_columns: ds.columns.clone(),
        training: TrainingSummary {
            source: ds.path.clone(),
            rows: train.len(),
            // The rows themselves, not the range as typed: `-16:` or `:70%` name
            // different rows in another file, and the report reads this back.
            row_range: format!("{}:{}", rows.start, rows.end),
            reference: reference_desc,
            reference_column: field
                .is_none()
                .then(|| ds.reference_column.clone())
                .flatten(),
            reference_min: reference
                .as_ref()
                .map(|r| r.iter().copied().fold(f64::INFINITY, f64::min)),
            reference_max: reference
                .as_ref()
                .map(|r| r.iter().copied().fold(f64::NEG_INFINITY, f64::max)),
            magnitude_min: training_magnitudes.map(|r| r.0),
            magnitude_max: training_magnitudes.map(|r| r.1),
            readings_digest: Some(readings_digest(&train.readings)),
        },
        coverage: fitted.coverage.clone(),
        training_metrics,
        log_marginal_likelihood: model.lml(),
        warnings: fitted.warnings.clone(),
        rejected_rows: fitted
            .rejected_rows
            .iter()
            .map(|i| i + rows.start)
            .collect(),
        params: model.params(),
    };
    Ok((file, model, fitted))
}

/// The training metrics on the rows a robust fit kept, of the rows `range` of `ds` it was
/// fitted on (`rejected`: indices into those rows, ascending), against the reference
/// `fit_dataset` scored them on; `None` where no row was set aside or there is nothing to
/// score against.
pub fn kept_rows_metrics(
    model: &Model,
    ds: &Dataset,
    range: RowRange,
    field: Option<f64>,
    rejected: &[usize],
) -> Result<Option<BeforeAfter>> {
    if rejected.is_empty() {
        return Ok(None);
    }
    let train = ds.rows(range)?;
    let reference = match (train.reference(field)?, model.fitted_field()) {
        (Some(r), _) => r,
        (None, Some(f)) => vec![f; train.len()],
        (None, None) => return Ok(None),
    };
    let (readings, reference): (Vec<Vec3>, Vec<f64>) = train
        .readings
        .iter()
        .zip(reference)
        .enumerate()
        .filter(|(i, _)| rejected.binary_search(i).is_err())
        .map(|(_, (x, r))| (*x, r))
        .unzip();
    if readings.is_empty() {
        return Ok(None);
    }
    before_after(model, &readings, &reference).map(Some)
}

/// `evaluate --json`: exactly `{"rows", "before", "after"}`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    pub rows: usize,
    pub before: Metrics,
    pub after: Metrics,
    /// Models with a `b_std`: the share of rows whose reference lies within ±2 `b_std`
    /// of the corrected magnitude (not in the JSON, whose fields the issue fixes).
    #[serde(skip)]
    pub within_two_std: Option<f64>,
}

impl Evaluation {
    /// The scores of `corrected` on `readings` against `reference`.
    pub fn of(readings: &[Vec3], corrected: &Corrected, reference: &[f64]) -> Evaluation {
        Evaluation {
            rows: readings.len(),
            before: Metrics::of(&magnitudes(readings), reference),
            after: Metrics::of(&corrected.magnitude, reference),
            within_two_std: corrected.share_within_two_std(reference),
        }
    }
}

/// The reference of evaluation rows: `--field`, else `b_ref`, else the model's fitted
/// constant field, else an error saying what to give.
pub fn evaluation_reference(ds: &Dataset, field: Option<f64>, model: &Model) -> Result<Vec<f64>> {
    if let Some(r) = ds.reference(field)? {
        return Ok(r);
    }
    model
        .fitted_field()
        .map(|f| vec![f; ds.len()])
        .ok_or_else(|| {
            Error::Usage(format!(
                "{}: no `b_ref` column to evaluate against: give the reference with --field F, or name its column with --reference-column NAME",
                ds.path
            ))
        })
}

/// The constant field strength an ellipsoid fit of `readings` finds: the reference a
/// comparison uses when the data have none, as `magcal` estimates it.
pub fn estimated_field(readings: &[Vec3]) -> Result<f64> {
    let fitted = FitSpec::with_method(Method::Ellipsoid).fit(
        &TrainingData {
            readings,
            reference: None,
        },
        &|_, _| {},
    )?;
    fitted.model.fitted_field().ok_or_else(|| {
        Error::Unsupported("the ellipsoid fit gave no field strength to compare against".into())
    })
}

/// What a comparison scores against: the training rows' reference and the test rows',
/// with what had to be assumed where the data gave none.
#[derive(Clone, Debug, PartialEq)]
pub struct ComparisonReferences {
    pub train: Vec<f64>,
    pub test: Vec<f64>,
    pub assumed: Option<AssumedReference>,
}

/// The reference a comparison assumed for rows that had none; the user must be told.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AssumedReference {
    /// DATA had no reference: its rows are scored against the field strength an
    /// ellipsoid fit of the training rows finds, and so is a test file that has none
    /// (`test_file_too`).
    Estimated { field: f64, test_file_too: bool },
    /// A test file had no reference: it is scored against the training rows' one
    /// constant.
    TrainingReference { field: f64 },
}

impl AssumedReference {
    /// The warning that says so, naming DATA and the test file.
    pub fn warning(&self, data: &str, test: &str) -> String {
        match *self {
            AssumedReference::Estimated {
                field,
                test_file_too,
            } => {
                // A test file may have been recorded elsewhere: DATA's field is then the
                // wrong yardstick, and a model that maps every reading to it looks
                // perfect.
                let also = if test_file_too {
                    format!("; {test} is scored against it too: if it was recorded in another field, give that with --test-field F")
                } else {
                    String::new()
                };
                format!(
                    "{data}: no reference column and no --field: every method is scored against F = {}, the field strength an ellipsoid fit of the training rows finds; give --field F to choose it{also}",
                    significant(field, 8)
                )
            }
            AssumedReference::TrainingReference { field } => format!(
                "{test}: no reference column and no --field or --test-field: it is scored against the training rows' reference, F = {}; if it was recorded in another field, give that with --test-field F",
                significant(field, 8)
            ),
        }
    }
}

/// The references of a comparison's training and test rows: `train_field` and
/// `test_field` if given, else the files' reference columns. DATA without one is scored
/// against one estimated constant, as if the user had typed --field F. A test file
/// without one (`test_is_file`) is scored against the training rows' reference if that
/// is one constant: its own field is unknown, and the training rows' is the one
/// yardstick at hand.
pub fn comparison_references(
    train: &Dataset,
    train_field: Option<f64>,
    test: &Dataset,
    test_field: Option<f64>,
    test_is_file: bool,
) -> Result<ComparisonReferences> {
    Ok(
        match (train.reference(train_field)?, test.reference(test_field)?) {
            (Some(train), Some(test)) => ComparisonReferences {
                train,
                test,
                assumed: None,
            },
            (Some(train_ref), None) => {
                let field = constant_value(&train_ref).ok_or_else(|| {
                    Error::Usage(format!(
                        "{}: no reference column and no --field or --test-field, and the training rows' reference varies, so there is no one field to score against: give --test-field F",
                        test.path
                    ))
                })?;
                ComparisonReferences {
                    train: train_ref,
                    test: vec![field; test.len()],
                    assumed: Some(AssumedReference::TrainingReference { field }),
                }
            }
            (None, test_ref) => {
                let field = estimated_field(&train.readings).map_err(|e| {
                    Error::Usage(format!(
                        "{}: no reference column and no --field, and the field strength cannot be estimated ({e}): give --field F",
                        train.path
                    ))
                })?;
                ComparisonReferences {
                    train: vec![field; train.len()],
                    assumed: Some(AssumedReference::Estimated {
                        field,
                        test_file_too: test_is_file && test_ref.is_none(),
                    }),
                    test: test_ref.unwrap_or_else(|| vec![field; test.len()]),
                }
            }
        },
    )
}

pub fn evaluate(model: &Model, ds: &Dataset, field: Option<f64>) -> Result<Evaluation> {
    let reference = evaluation_reference(ds, field, model)?;
    let c = model.correct(&ds.readings)?;
    Ok(Evaluation::of(&ds.readings, &c, &reference))
}

/// The rows `tested` shares with `trained`, and how many of `tested` they are, in words
/// ("all 16", "10 of the 26").
fn shared_rows(trained: &Range<usize>, tested: &Range<usize>) -> Option<(Range<usize>, String)> {
    let shared = trained.start.max(tested.start)..trained.end.min(tested.end);
    if shared.is_empty() {
        return None;
    }
    let count = if shared.len() == tested.len() {
        format!("all {}", tested.len())
    } else {
        format!("{} of the {}", shared.len(), tested.len())
    };
    Some((shared, count))
}

/// The warning due when the rows `evaluated` of `ds` include `trained`, the model's own
/// training rows there ([`TrainingSummary::rows_in`]): scores on them are in-sample, and
/// flatter most the model that learnt its training reference.
pub fn in_sample_warning(
    ds: &Dataset,
    trained: Range<usize>,
    evaluated: Range<usize>,
) -> Option<String> {
    let (shared, count) = shared_rows(&trained, &evaluated)?;
    let elsewhere = if trained.end < ds.len() {
        format!("--rows {}:", trained.end)
    } else if trained.start > 0 {
        format!("--rows :{}", trained.start)
    } else {
        "another recording of the sensor".to_string()
    };
    Some(format!(
        "{}: {count} rows evaluated (rows {}:{}) are ones the model was fitted on: their scores are in-sample and flatter it; score rows it was not fitted on ({elsewhere}) to see what it does on new readings",
        ds.path, shared.start, shared.end,
    ))
}

/// The warning due when a comparison's test rows of DATA include training rows.
pub fn shared_test_rows_warning(
    path: &str,
    trained: Range<usize>,
    tested: Range<usize>,
) -> Option<String> {
    let (shared, count) = shared_rows(&trained, &tested)?;
    Some(format!(
        "{path}: {count} test rows (rows {}:{}) are training rows too: their scores are in-sample and flatter every method",
        shared.start, shared.end
    ))
}

/// One method × kernel in a comparison.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CompareResult {
    pub method: Method,
    pub kernel: Option<String>,
    pub after: Metrics,
    pub fit_seconds: f64,
    pub lml: Option<f64>,
    /// The hybrid's base (not in the JSON, whose fields the issue fixes): `auto` may
    /// take a different one on each file, and a row must say which it scored.
    #[serde(skip)]
    pub base: Option<Method>,
    /// The corrected magnitude of every test row (for the figures; not in the JSON).
    #[serde(skip)]
    pub corrected: Vec<f64>,
    /// Methods with a `b_std`: the share of test rows within ±2 `b_std` (not in the
    /// JSON).
    #[serde(skip)]
    pub within_two_std: Option<f64>,
    /// What the fit warned of (as `fit` prints it; not in the JSON).
    #[serde(skip)]
    pub warnings: Vec<String>,
    /// What the fit advised, which puts no score in doubt (not in the JSON).
    #[serde(skip)]
    pub notes: Vec<String>,
}

impl CompareResult {
    /// `method kernel` as the comparison table shows it (`gpr rbf`, `ellipsoid`,
    /// `hybrid-cubic rbf`).
    pub fn label(&self) -> String {
        based_fit_label(self.method, self.base, self.kernel.as_deref())
    }
}

/// `method kernel` as tables show a fit (`gpr rbf`, `ellipsoid`): the constant factor
/// every GP kernel has is left out.
pub fn fit_label(method: Method, kernel: Option<&str>) -> String {
    based_fit_label(method, None, kernel)
}

/// [`fit_label`] with the hybrid's base joined to its name, as `paper` labels its rows
/// (`hybrid-ellipsoid rbf`).
pub fn based_fit_label(method: Method, base: Option<Method>, kernel: Option<&str>) -> String {
    let name = match base {
        Some(b) => format!("{}-{}", method.name(), b.name()),
        None => method.name().to_string(),
    };
    match kernel {
        Some(k) => format!("{name} {}", k.replace("const*", "")),
        None => name,
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    pub train_rows: usize,
    pub test_rows: usize,
    pub before: Metrics,
    pub results: Vec<CompareResult>,
}

impl Comparison {
    /// Each warning of the fits once, with the labels of the fits that gave it, in the
    /// order first given: six GP kernels warn alike.
    pub fn warnings_by_text(&self) -> Vec<(&str, Vec<String>)> {
        self.by_text(|r| &r.warnings)
    }

    /// Each note of the fits once, with the labels of the fits that gave it.
    pub fn notes_by_text(&self) -> Vec<(&str, Vec<String>)> {
        self.by_text(|r| &r.notes)
    }

    fn by_text(&self, of: impl Fn(&CompareResult) -> &Vec<String>) -> Vec<(&str, Vec<String>)> {
        texts_by_label(self.results.iter().map(|r| (r.label(), of(r).as_slice())))
    }
}

/// Each text once, in the order first given, with the labels of all that gave it.
pub fn texts_by_label<'a>(
    given: impl IntoIterator<Item = (String, &'a [String])>,
) -> Vec<(&'a str, Vec<String>)> {
    let mut texts: Vec<(&str, Vec<String>)> = Vec::new();
    for (label, of_label) in given {
        for t in of_label {
            match texts.iter_mut().find(|(text, _)| text == t) {
                Some((_, labels)) => labels.push(label.clone()),
                None => texts.push((t, vec![label.clone()])),
            }
        }
    }
    texts
}

/// Kernels `compare` tries for the GP methods: the paper's four and the other Matérns
/// and the rational quadratic.
pub const GPR_KERNELS: &[&str] = &[
    "rbf",
    "matern12",
    "matern32",
    "matern52",
    "rq",
    "gamma-exp",
    "linear",
];
/// The hybrid's kernels in `compare`: both that its `auto` chooses between, by name.
/// Where the data have no reference, `compare` trains every method against an assumed
/// constant field, which `auto` would take for a reference.
pub const HYBRID_KERNELS: &[&str] = &[
    crate::calibrate::HYBRID_KERNEL_WITH_REFERENCE,
    crate::calibrate::HYBRID_KERNEL_WITHOUT_REFERENCE,
];

/// Every method × kernel of `compare`.
pub fn comparison_specs(base: &FitSpec) -> Vec<FitSpec> {
    let mut v = Vec::new();
    for k in GPR_KERNELS {
        v.push(
            FitSpec {
                method: Method::Gpr,
                ..base.clone()
            }
            .with_kernel(k),
        );
    }
    v.push(FitSpec {
        method: Method::Ellipsoid,
        ..base.clone()
    });
    v.push(FitSpec {
        method: Method::Linear9,
        ..base.clone()
    });
    v.push(FitSpec {
        method: Method::Cubic,
        ..base.clone()
    });
    for k in HYBRID_KERNELS {
        v.push(
            FitSpec {
                method: Method::Hybrid,
                ..base.clone()
            }
            .with_kernel(k),
        );
    }
    v
}

/// Fits every spec on the training readings and scores it on the test readings. A spec
/// that cannot be fitted on these data is left out of the results and its reason
/// returned beside them.
pub fn compare(
    specs: &[FitSpec],
    train: TrainingData,
    test: &[Vec3],
    test_reference: &[f64],
    on_spec: &(dyn Fn(usize, usize) + Sync),
) -> Result<(Comparison, Vec<(FitSpec, Error)>)> {
    let mut results = Vec::new();
    let mut failures = Vec::new();
    // gpr's noise estimates, made once for every kernel on these rows (by `--robust`),
    // and the seconds each took, counted in every fit that uses it: a fit's time stays
    // what `fit` would take.
    let mut noise_estimates: Vec<(bool, NoiseEstimate, f64)> = Vec::new();
    for (i, spec) in specs.iter().enumerate() {
        let t = Instant::now();
        let mut shared_seconds = 0.0;
        let fitted = if spec.method == Method::Gpr {
            let gpr = spec.gpr_calibrator();
            let k = match noise_estimates.iter().position(|e| e.0 == spec.robust) {
                Some(k) => {
                    shared_seconds = noise_estimates[k].2;
                    Ok(k)
                }
                None => gpr.estimate_noise(&train).map(|e| {
                    noise_estimates.push((spec.robust, e, t.elapsed().as_secs_f64()));
                    noise_estimates.len() - 1
                }),
            };
            k.and_then(|k| gpr.fit_with_noise_estimate(&train, &noise_estimates[k].1, &|_, _| {}))
        } else {
            spec.fit(&train, &|_, _| {})
        };
        match fitted {
            Ok(f) => {
                let secs = t.elapsed().as_secs_f64() + shared_seconds;
                let c = f.model.correct(test)?;
                results.push(CompareResult {
                    method: spec.method,
                    kernel: f.model.kernel(),
                    after: Metrics::of(&c.magnitude, test_reference),
                    fit_seconds: secs,
                    lml: f.model.lml(),
                    base: f.model.base_method(),
                    within_two_std: c.share_within_two_std(test_reference),
                    corrected: c.magnitude,
                    warnings: f.warnings,
                    notes: f.notes,
                });
            }
            Err(e) => failures.push((spec.clone(), e)),
        }
        on_spec(i + 1, specs.len());
    }
    Ok((
        Comparison {
            train_rows: train.readings.len(),
            test_rows: test.len(),
            before: Metrics::of(&magnitudes(test), test_reference),
            results,
        },
        failures,
    ))
}

/// The columns `apply` adds for a model.
pub fn added_columns(model: &Model) -> Vec<&'static str> {
    let mut v = vec!["b_corr"];
    if model.has_std() {
        v.push("b_std");
    }
    if matches!(
        model.method(),
        Method::Ellipsoid | Method::Linear9 | Method::Cubic | Method::Hybrid
    ) {
        v.extend(["cx", "cy", "cz"]);
    }
    v
}

/// Rows per batch in streaming apply, at most: memory stays at a few batches whatever
/// the file.
pub const APPLY_BATCH: usize = 32_768;

/// Rows at which a batch is ready to be corrected and written: reading from a file, the
/// batches are about this size (the reader thread goes on while the other works).
const BATCH_READY: usize = 4096;

/// How long fewer rows than [`BATCH_READY`] wait for more before they go on. From a
/// logger that writes a row at a time into a pipe (`logger | tamcal apply m.json - -o
/// -`), each row comes out this long after it came in, whatever the logger's rate; a
/// program that writes a row and waits for its correction gets it.
const BATCH_WAIT: std::time::Duration = std::time::Duration::from_millis(20);

/// Rows handed from [`apply_stream`]'s reader thread to the thread that writes: the
/// reader adds them one at a time, and the writer takes all that have come, once
/// [`BATCH_READY`] have or [`BATCH_WAIT`] after the first.
struct Handoff {
    gathered: std::sync::Mutex<Gathered>,
    /// Told of a batch's first row, of its [`BATCH_READY`]th, and of the end.
    more: std::sync::Condvar,
    /// Told when the writer has taken the rows, or stopped.
    room: std::sync::Condvar,
}

struct Gathered {
    /// The rows read since the writer last took them.
    batch: UncheckedBatch,
    /// The end of the input, or the error that ended the reading.
    end: Option<Result<()>>,
    /// The writer has stopped (on an error): the reader stops too.
    stop: bool,
}

impl Handoff {
    fn new() -> Self {
        Handoff {
            gathered: std::sync::Mutex::new(Gathered {
                batch: UncheckedBatch::default(),
                end: None,
                stop: false,
            }),
            more: std::sync::Condvar::new(),
            room: std::sync::Condvar::new(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Gathered> {
        self.gathered
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The reader's side: adds what `read` found in `next`, or its end or error. False
    /// when the reader is to stop.
    fn add(&self, read: Result<bool>, next: &mut crate::dataset::UncheckedRecord) -> bool {
        let mut g = self.lock();
        // At most APPLY_BATCH rows wait: memory stays constant.
        while g.batch.len() >= APPLY_BATCH && !g.stop {
            g = self
                .room
                .wait(g)
                .unwrap_or_else(std::sync::PoisonError::into_inner);
        }
        match read {
            _ if g.stop => false,
            Ok(true) => {
                g.batch.push(next);
                if matches!(g.batch.len(), 1 | BATCH_READY) {
                    self.more.notify_one();
                }
                true
            }
            // `ReaderDone` tells the writer.
            Ok(false) => false,
            Err(e) => {
                g.end = Some(Err(e));
                false
            }
        }
    }

    /// The writer's side: waits for rows and swaps them into `batch`, which is empty.
    /// `Some` when none are left and the reading has ended: how it ended.
    fn take(&self, batch: &mut UncheckedBatch) -> Option<Result<()>> {
        let mut g = self.lock();
        while g.batch.is_empty() && g.end.is_none() {
            g = self
                .more
                .wait(g)
                .unwrap_or_else(std::sync::PoisonError::into_inner);
        }
        let deadline = Instant::now() + BATCH_WAIT;
        while g.batch.len() < BATCH_READY && g.end.is_none() {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            g = self
                .more
                .wait_timeout(g, deadline - now)
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .0;
        }
        if g.batch.is_empty() {
            return Some(g.end.take().unwrap_or(Ok(())));
        }
        std::mem::swap(&mut g.batch, batch);
        drop(g);
        self.room.notify_one();
        None
    }

    /// The writer's side, when it stops early: the reader stops at its next row.
    fn stop(&self) {
        self.lock().stop = true;
        self.room.notify_one();
    }
}

/// Ends the input for the writer when the reader thread leaves, however it leaves: a
/// panic there must not leave the writer waiting for rows.
struct ReaderDone<'a>(&'a Handoff);

impl Drop for ReaderDone<'_> {
    fn drop(&mut self) {
        self.0.lock().end.get_or_insert(Ok(()));
        self.0.more.notify_one();
    }
}

/// What `apply` did to the magnitude of the rows it corrected. A file to be corrected
/// usually has no reference, and then this is what shows whether the model belongs to
/// the sensor that recorded it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ApplySummary {
    /// |Bs| as read.
    pub raw: RunningSpread,
    /// The corrected magnitude.
    pub corrected: RunningSpread,
    /// Rows [`crate::coverage::FAR_DEGREES`] or more from every training attitude,
    /// where the model's coverage was given.
    pub far_rows: usize,
    /// The field strength the rows were recorded in, as a `gpr` model's field gauge reads
    /// it ([`gauged_field`]); empty for the other methods, and without the coverage.
    pub gauged: RunningSpread,
}

impl ApplySummary {
    /// Rows corrected.
    pub fn rows(&self) -> usize {
        self.corrected.count()
    }

    /// Why the corrected magnitude looks wrong, if it does. A model of this sensor takes
    /// the sensor's share out of the spread of |Bs| and leaves the field's own variation
    /// and the noise, which the raw readings hold too; so a corrected magnitude that
    /// spreads more than the raw one comes from a model of another sensor, or of this
    /// one before its offsets moved. The margins keep quiet a sensor with almost no
    /// error, where a right model adds its estimation error: about √(1 + p/n) of the
    /// spread for p parameters fitted on n rows (5 % for the ellipsoid on 80), against
    /// the 10 % allowed; and in the training field the corrected magnitude spreads as
    /// the training residual `training_rmse`, against the three times allowed.
    pub fn warning(&self, data: &str, training_rmse: Option<f64>) -> Option<String> {
        let (raw, corrected) = (self.raw.sd(), self.corrected.sd());
        let beyond_training = training_rmse.is_none_or(|t| corrected > 3.0 * t);
        (self.rows() >= 2 && corrected > 1.1 * raw && beyond_training).then(|| {
            format!(
                "{data}: the corrected magnitude spreads more than the raw one (standard deviation {} against {}): the model does not describe the sensor that recorded these rows (another sensor, or this one after its offsets moved); fit a model on readings of this session",
                significant(corrected, 5),
                significant(raw, 5),
            )
        })
    }
}

/// The smallest and largest |Bs| of `readings`, `None` for none.
pub fn magnitude_range(readings: &[Vec3]) -> Option<(f64, f64)> {
    let m = magnitudes(readings);
    let lo = m.iter().copied().reduce(f64::min)?;
    let hi = m.iter().copied().reduce(f64::max)?;
    Some((lo, hi))
}

/// The mean |Bs| of `readings`, `None` for none.
pub fn mean_magnitude(readings: &[Vec3]) -> Option<f64> {
    let m = magnitudes(readings);
    (!m.is_empty()).then(|| m.iter().sum::<f64>() / m.len() as f64)
}

/// Readings whose |Bs| averages more than this factor above the training rows' largest,
/// or below their smallest by it, are taken for readings in other units or of another
/// sensor. Units differ by a factor of 10 (mG and µT) or more, and a sensor's gain
/// settings often by more than 3 (the HMC5883L's span 230–1370 LSB/G), where the Earth's
/// field spans 22–67 µT over the globe: a model carried anywhere on Earth stays about
/// within it.
pub const MAGNITUDE_MISMATCH_FACTOR: f64 = 3.0;

/// Why rows whose |Bs| averages `mean` do not look like readings of the model's sensor in
/// the model's units, if they do not; `training` is the smallest and largest |Bs| the
/// model was fitted on. So far from its training rows a model answers anything: `gpr`
/// returns its prior mean there, and its corrected magnitude can come out negative.
pub fn magnitude_mismatch(data: &str, mean: f64, training: (f64, f64)) -> Option<String> {
    let (lo, hi) = training;
    let f = MAGNITUDE_MISMATCH_FACTOR;
    (mean > f * hi || mean < lo / f).then(|| {
        format!(
            "{data}: the readings' magnitude |Bs| averages {}, where the training readings' ran from {} to {}: more than a factor of {f} apart, which no change of the Earth's field explains (22–67 µT over the globe); are these rows in other units (nT, µT, gauss, counts), or from another sensor or gain setting? Fit a model on readings in these rows' units",
            significant(mean, 5),
            significant(lo, 5),
            significant(hi, 5),
        )
    })
}

/// Adds to `gauged` the field strength of each of `readings` that points into a cell
/// of the training `coverage`, as `model`'s field gauge reads it (its corrected
/// magnitude; [`crate::calibrate::Model::field_gauge`]), if it has one. Elsewhere the
/// gauge extrapolates: fitted within 60° of a pole of a sensor with a cubic error
/// (K3 = 1e-3, seeds 3–5), it read the other rows in the training field 78–118 misfits
/// low on average, and 10–17 those of them in cells next to the cap's.
pub fn gauged_field(
    model: &Model,
    coverage: &crate::coverage::Coverage,
    readings: &[Vec3],
    gauged: &mut RunningSpread,
) {
    if let Some(gauge) = model.field_gauge() {
        for r in readings.iter().filter(|r| coverage.in_training_cell(r)) {
            gauged.push(norm(&gauge.apply(r)));
        }
    }
}

/// How far the field its gauge reads from rows may lie outside the training reference
/// before the rows count as recorded in another field: in misfits of the gauge to that
/// reference, or in the standard deviations of what it read over the rows where that is
/// more. The mean over rows in the training field misses the reference by the gauge's
/// misfit averaged over their attitudes: by its noise over the root of their count, and,
/// on a sensor with an error the ellipsoid cannot describe, by up to about the misfit
/// itself for rows at one attitude. Over 2 000 attitudes of simulated sensors one
/// reading missed by at most 3.2 misfits with a cubic error (K3 = 1e-3 and 5e-3,
/// seeds 1–3), and 4.1 from the noise alone. The gauge's spread over the rows is the
/// scale where it describes them worse than on average, which a field the same for every
/// row does not add to: fitted within 45° and within 75° of a pole (K3 = 1e-3, seeds
/// 3–5), it read the rows of the training cells outside the cap 1.3–6.0 misfits low, with
/// a spread over them of 2.8–3.9: at most 1.8 spreads.
pub const FIELD_SHIFT_SCALES: f64 = 5.0;

/// Why a `gpr` model's corrections of rows are not to be trusted, where the field its
/// gauge reads from them (`gauged`, over the rows in training cells, [`gauged_field`];
/// with its RMS `misfit` on the training rows) lies outside the training rows'
/// `reference` range by more than [`FIELD_SHIFT_SCALES`]. `gpr`'s target |Bs| − b_ref is
/// a function of the reading learnt in the training field, so in another it pulls
/// readings toward that field. A field gauge, not the corrected magnitudes, is what can
/// tell: `gpr`'s mean stays near the rows' field (48 997.8 for rows at 49 000 nT of a
/// model fitted at 50 000, seed 1) while its errors grow, and a collapsed fit answers the
/// training field whatever the field.
pub fn field_shift(gauged: &RunningSpread, misfit: f64, reference: (f64, f64)) -> Option<String> {
    let (lo, hi) = reference;
    let field = gauged.mean();
    // The relative margin keeps a noiseless gauge from flagging rounding.
    let margin = FIELD_SHIFT_SCALES * misfit.max(gauged.sd()) + 1e-9 * hi.abs();
    let outside = gauged.count() > 0 && (field < lo - margin || field > hi + margin);
    let training = if constant_value(&[lo, hi]).is_some() {
        format!("the training rows' reference was {}", significant(lo, 6))
    } else {
        format!(
            "the training rows' reference ran from {} to {}",
            significant(lo, 6),
            significant(hi, 6)
        )
    };
    let rows = match gauged.count() {
        1 => "the one row at an attitude those took in was".to_string(),
        n => format!("the {n} rows at attitudes those took in were"),
    };
    outside.then(|| {
        format!(
            "read by the ellipsoid fitted beside the GP on its training rows, {rows} recorded in a field of {} (standard deviation {}), where {training}: gpr learnt its correction as a function of the reading there and pulls readings toward the training field, so its errors here are many times its training ones and b_std covers them only in part (on the paper's protocol, trained at 50 000 nT: a median RMSE of 6.3 nT at 49 000 and 29 at 45 000, against 1.3 in its own field); fit ellipsoid, linear9, cubic or hybrid, which carry to another field strength, or fit gpr on readings recorded in this field",
            significant(field, 6),
            significant(gauged.sd(), 3),
        )
    })
}

/// What `model`'s field gauge reads of the rows `readings` ([`gauged_field`], for a model
/// fitted on rows of `coverage`), with the gauge's RMS misfit on its training rows;
/// `None` for models without a gauge.
pub fn gauge_reading(
    model: &Model,
    coverage: &crate::coverage::Coverage,
    readings: &[Vec3],
) -> Option<(RunningSpread, f64)> {
    let gauge = model.field_gauge()?;
    let mut gauged = RunningSpread::default();
    gauged_field(model, coverage, readings, &mut gauged);
    Some((gauged, gauge.residual_rms))
}

/// [`field_shift`] of the rows `readings`, for a `model` fitted against the reference
/// range `reference` on rows of `coverage`; `None` for models without a field gauge.
pub fn rows_field_shift(
    model: &Model,
    coverage: &crate::coverage::Coverage,
    reference: Option<(f64, f64)>,
    readings: &[Vec3],
) -> Option<String> {
    let (gauged, misfit) = gauge_reading(model, coverage, readings)?;
    field_shift(&gauged, misfit, reference?)
}

/// Why the rows scored or corrected are not vouched for where `far` of their `rows`
/// point far from every attitude of the model's training rows
/// ([`crate::coverage::Coverage::far_readings`]), if any do. A calibration is fitted
/// where its rows were; elsewhere it extrapolates, and `b_std` holds the noise and the
/// parameters' error there, not what the model gets wrong of the sensor: fitted within
/// 60° of a pole, on a sensor with a cubic error, 2–7 % of the other rows' errors lay
/// within ±2 `b_std` for the hybrid and 3–9 % for the ellipsoid (README, the pole case).
pub fn far_attitudes_warning(data: &str, far: usize, rows: usize) -> Option<String> {
    far_attitudes(far, rows).map(|text| format!("{data}: {text}"))
}

/// [`far_attitudes_warning`] without the file's name, as the report says it.
pub fn far_attitudes(far: usize, rows: usize) -> Option<String> {
    (far > 0 && rows > 0).then(|| {
        format!(
            "{far} of {rows} rows ({} %) point {:.0}° or more away from every attitude of the training rows: the correction is extrapolated there, and b_std holds the noise and the fitted parameters' error but not a sensor's departures from the model, which can be many times larger there; fit on readings that take in these attitudes too",
            significant(100.0 * far as f64 / rows as f64, 2),
            crate::coverage::FAR_DEGREES
        )
    })
}

/// Streams every row of `reader` through `model` into `out`: each input row's fields
/// unchanged, then the added columns. A second thread reads the next batch while this
/// one checks, corrects and writes the last, so memory is constant and both cores work.
/// With the model's training `coverage`, the summary counts the rows far from it.
pub fn apply_stream<R: std::io::BufRead + Send, W: std::io::Write>(
    model: &Model,
    coverage: Option<&crate::coverage::Coverage>,
    reader: &mut crate::dataset::DataReader<R>,
    mut out: W,
    data_path: &str,
    out_path: &str,
    on_rows: &dyn Fn(usize),
) -> Result<ApplySummary> {
    let added = added_columns(model);
    let mut header: Vec<String> = reader.header().to_vec();
    for name in &added {
        if header.iter().any(|h| h == name) {
            return Err(Error::Usage(format!(
                "{data_path}: already has a column `{name}`, which apply would write"
            )));
        }
    }
    header.extend(added.iter().map(|s| s.to_string()));
    let put = |out: &mut W, bytes: &[u8]| out.write_all(bytes).map_err(|e| Error::io(out_path, e));
    // The output keeps the input's separator and line ends, so that it opens where the
    // input did.
    let mut w = crate::dataset::RowWriter::new(reader.delimiter(), reader.line_end());
    for name in &header {
        w.field(name.as_bytes());
    }
    w.end_row();
    put(&mut out, w.buffer())?;
    w.clear();
    // The header and then each batch go out as soon as they are written, for a reader
    // down a pipe.
    let flush = |out: &mut W| out.flush().map_err(|e| Error::io(out_path, e));
    flush(&mut out)?;
    let handoff = Handoff::new();
    // The reader thread only reads; this one checks the rows (parsing their numbers),
    // corrects and writes them, which balances the two threads' work.
    let check = reader.row_check();
    let mut skipped = SkippedRows::default();
    let (mut vecs, mut kept) = (Vec::new(), Vec::new());
    let mut rows = 0usize;
    let mut summary = ApplySummary::default();
    // The numbers apply adds are written as the file writes its own: with decimal
    // commas if the first readings that show a decimal separator have commas, and from
    // the batch that holds them on, since a spreadsheet reads a file in one locale.
    let numbers = reader.number_style();
    let mut decimal_comma: Option<bool> = None;
    let result = std::thread::scope(|scope| -> Result<()> {
        // A reborrow goes to the reader thread, so that `reader` is ours again after.
        let reader = &mut *reader;
        let handoff = &handoff;
        scope.spawn(move || {
            let _done = ReaderDone(handoff);
            let mut next = crate::dataset::UncheckedRecord::default();
            while handoff.add(reader.read_unchecked(&mut next), &mut next) {}
        });
        let mut batch = UncheckedBatch::default();
        let mut format = zmij::Buffer::new();
        let outcome = (|| -> Result<()> {
            loop {
                if let Some(end) = handoff.take(&mut batch) {
                    return end;
                }
                check.check_batch(&mut batch, rows, &mut skipped, &mut vecs, &mut kept)?;
                if !kept.is_empty() {
                    let c = model.correct(&vecs)?;
                    for (v, &m) in vecs.iter().zip(&c.magnitude) {
                        summary.raw.push(norm(v));
                        summary.corrected.push(m);
                    }
                    if let Some(cov) = coverage {
                        summary.far_rows += cov.far_readings(&vecs);
                        gauged_field(model, cov, &vecs, &mut summary.gauged);
                    }
                    let recs = batch.records();
                    if decimal_comma.is_none() {
                        decimal_comma = kept
                            .iter()
                            .find_map(|&k| numbers.decimal_comma_in(&recs[k]));
                    }
                    let comma = decimal_comma.unwrap_or(false);
                    for (i, &k) in kept.iter().enumerate() {
                        w.fields(&recs[k]);
                        w.number(c.magnitude[i], comma, &mut format);
                        if let Some(s) = &c.std {
                            w.number(s[i], comma, &mut format);
                        }
                        if let Some(v) = &c.vector {
                            for x in v[i] {
                                w.number(x, comma, &mut format);
                            }
                        }
                        w.end_row();
                        // Written in pieces that stay in cache.
                        if w.buffer().len() >= 1 << 16 {
                            put(&mut out, w.buffer())?;
                            w.clear();
                        }
                    }
                    put(&mut out, w.buffer())?;
                    w.clear();
                    flush(&mut out)?;
                    rows += kept.len();
                    on_rows(rows);
                }
                batch.clear();
            }
        })();
        handoff.stop();
        outcome
    });
    reader.add_checked(rows, skipped);
    result?;
    if rows == 0 {
        return Err(reader.no_rows_error());
    }
    flush(&mut out)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::VectorColumns;

    /// Readings on a sphere of radius `radius` (an exact, centred sensor), with `b_ref`
    /// column values `refs` if given.
    fn sphere(radius: f64, refs: Option<&[f64]>, path: &str) -> Dataset {
        let n = 40;
        let mut text = String::from(if refs.is_some() {
            "bx,by,bz,b_ref\n"
        } else {
            "bx,by,bz\n"
        });
        for i in 0..n {
            let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
            let (r, phi) = ((1.0 - z * z).sqrt(), 2.399_963 * i as f64);
            let v = [r * phi.cos(), r * phi.sin(), z].map(|c| radius * c);
            text += &format!("{},{},{}", v[0], v[1], v[2]);
            if let Some(refs) = refs {
                text += &format!(",{}", refs[i % refs.len()]);
            }
            text += "\n";
        }
        Dataset::from_reader(text.as_bytes(), path, &VectorColumns::default()).unwrap()
    }

    #[test]
    fn apply_warns_only_where_the_correction_adds_spread_beyond_its_margins() {
        let summary = |raw: &[f64], corrected: &[f64]| {
            let mut s = ApplySummary::default();
            for (&r, &c) in raw.iter().zip(corrected) {
                s.raw.push(r);
                s.corrected.push(c);
            }
            s
        };
        // sd 1 raw; corrected sd 1, 1.2, and 1.2 again but within three training residuals.
        let raw = [49.0, 51.0];
        let warned = |c: &[f64], t: Option<f64>| summary(&raw, c).warning("d.csv", t).is_some();
        assert!(!warned(&[49.0, 51.0], None));
        assert!(warned(&[48.8, 51.2], None));
        assert!(warned(&[48.8, 51.2], Some(0.3)));
        assert!(!warned(&[48.8, 51.2], Some(0.5)));
        // One row has no spread to judge.
        assert!(summary(&[50.0], &[90.0]).warning("d.csv", None).is_none());
        let w = summary(&raw, &[48.0, 52.0]).warning("d.csv", None).unwrap();
        assert!(w.starts_with("d.csv: the corrected magnitude spreads more than the raw one (standard deviation 2.0000 against 1.0000)"), "{w}");
    }

    #[test]
    fn readings_a_factor_of_three_beyond_the_training_magnitudes_are_taken_for_other_units() {
        let warned = |mean| magnitude_mismatch("d.csv", mean, (100.0, 110.0)).is_some();
        // Inside, and up to three times the largest or a third of the smallest.
        for mean in [105.0, 330.0, 100.0 / 3.0 + 1e-9] {
            assert!(!warned(mean), "{mean}");
        }
        for mean in [330.1, 33.3, 0.105, 1.05e5] {
            assert!(warned(mean), "{mean}");
        }
        let w = magnitude_mismatch("d.csv", 0.105, (100.0, 110.0)).unwrap();
        assert!(w.starts_with("d.csv: the readings' magnitude |Bs| averages 0.10500, where the training readings' ran from 100.00 to 110.00: more than a factor of 3 apart"), "{w}");
        let rows = [[3.0, 4.0, 0.0], [0.0, 0.0, 10.0]];
        assert_eq!(magnitude_range(&rows), Some((5.0, 10.0)));
        assert_eq!(mean_magnitude(&rows), Some(7.5));
        assert_eq!((magnitude_range(&[]), mean_magnitude(&[])), (None, None));
    }

    #[test]
    fn a_field_more_than_five_gauge_scales_outside_the_training_reference_is_another() {
        let gauged = |values: &[f64]| {
            let mut g = RunningSpread::default();
            values.iter().for_each(|&v| g.push(v));
            g
        };
        let said = |values: &[f64], reference| field_shift(&gauged(values), 1.0, reference);
        // Misfit 1, spread 0.5: the margin is 5 (and 5e-5 of the field for rounding).
        let constant = (50_000.0, 50_000.0);
        assert!(said(&[50_004.4, 50_005.4], constant).is_none());
        assert!(said(&[49_995.6, 49_994.6], constant).is_none());
        assert!(said(&[50_004.6, 50_005.6], constant).is_some());
        assert!(said(&[49_995.4, 49_994.4], constant).is_some());
        // Spread 2 over the rows: the margin is 10.
        assert!(said(&[50_007.5, 50_011.5], constant).is_none());
        assert!(said(&[50_008.1, 50_012.1], constant).is_some());
        // A range of training fields: within it and the margin either side, not another.
        let survey = (45_000.0, 55_000.0);
        for v in [45_000.0, 50_000.0, 54_996.0, 44_996.0] {
            assert!(said(&[v], survey).is_none(), "{v}");
        }
        let w = said(&[55_006.0], survey).unwrap();
        assert!(w.starts_with("read by the ellipsoid fitted beside the GP on its training rows, the one row at an attitude those took in was recorded in a field of 55006.0 (standard deviation 0), where the training rows' reference ran from 45000.0 to 55000.0: gpr"), "{w}");
        let w = said(&[49_000.0, 49_001.0], constant).unwrap();
        assert!(w.contains("the 2 rows at attitudes those took in were recorded in a field of 49000.5 (standard deviation 0.500), where the training rows' reference was 50000.0:"), "{w}");
        // No rows in a training cell: nothing to read.
        assert!(said(&[], constant).is_none());
    }

    #[test]
    fn compare_s_gpr_kernels_share_one_noise_estimate_and_score_as_fits_of_their_own() {
        use crate::simulate::{simulate, Field, Sensor};
        let rows = simulate(&Sensor::default(), Field::Constant(50_000.0), 60, 2);
        let readings: Vec<Vec3> = rows.iter().map(|p| p.measured).collect();
        let reference: Vec<f64> = rows.iter().map(|p| p.reference).collect();
        let train = TrainingData {
            readings: &readings[..48],
            reference: Some(&reference[..48]),
        };
        let mut specs: Vec<FitSpec> = ["rbf", "matern52"]
            .iter()
            .map(|k| FitSpec::with_method(Method::Gpr).with_kernel(k))
            .collect();
        specs.push(FitSpec {
            robust: true,
            ..specs[1].clone()
        });
        let (c, failures) =
            compare(&specs, train, &readings[48..], &reference[48..], &|_, _| {}).unwrap();
        assert!(failures.is_empty());
        for (spec, result) in specs.iter().zip(&c.results) {
            let alone = spec.fit(&train, &|_, _| {}).unwrap().model;
            let Model::Gpr(m) = &alone else {
                unreachable!("gpr fits a gpr model")
            };
            assert!(m.sensor_noise.estimate.is_some());
            let c_alone = alone.correct(&readings[48..]).unwrap().magnitude;
            assert_eq!(result.corrected, c_alone, "{}", spec.gp.kernel);
            assert_eq!(result.lml, alone.lml());
        }
    }

    #[test]
    fn a_comparison_says_what_it_assumed_where_the_data_give_no_reference() {
        let with = sphere(50.0, Some(&[50.0]), "data.csv");
        let without = sphere(45.0, None, "other.csv");
        // Both given: nothing assumed.
        let both = comparison_references(&with, None, &with, None, false).unwrap();
        assert_eq!(
            (both.train[0], both.test[0], both.assumed),
            (50.0, 50.0, None)
        );
        // A test file without one: the training rows' constant, said so.
        let r = comparison_references(&with, None, &without, None, true).unwrap();
        assert_eq!(r.test, vec![50.0; 40]);
        assert_eq!(
            r.assumed,
            Some(AssumedReference::TrainingReference { field: 50.0 })
        );
        assert!(r
            .assumed
            .unwrap()
            .warning("data.csv", "other.csv")
            .starts_with("other.csv: no reference column"));
        // ... and its own field where given.
        let r = comparison_references(&with, None, &without, Some(45.0), true).unwrap();
        assert_eq!((r.test[0], r.assumed), (45.0, None));
        // No reference anywhere: the ellipsoid's field, the radius of these readings.
        let r = comparison_references(&without, None, &without, None, true).unwrap();
        let Some(AssumedReference::Estimated {
            field,
            test_file_too: true,
        }) = r.assumed
        else {
            panic!("{:?}", r.assumed)
        };
        assert!((field - 45.0).abs() < 1e-9, "{field}");
        assert_eq!(r.train, r.test);
        // A varying training reference gives no one field for a test file without one.
        let varying = sphere(50.0, Some(&[49.0, 51.0]), "survey.csv");
        let e = comparison_references(&varying, None, &without, None, true).unwrap_err();
        assert!(e.to_string().contains("give --test-field F"), "{e}");
    }
}
