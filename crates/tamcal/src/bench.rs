//! `tamcal bench`: fit and apply timings on simulated data, as JSON. The fit data are
//! written to CSV when asked, so that `bench/sklearn_bench.py` fits scikit-learn on
//! exactly the same numbers.

use std::path::{Path, PathBuf};
use std::time::Instant;

use gp::{GaussianProcess, GpSettings, InputScaling, Inputs, Kernel, NoiseVariance, SparseGp};
use serde::{Deserialize, Serialize};

use crate::calibrate::{magnitudes, TrainingData};
use crate::dataset::{DataReader, ReferenceColumn, VectorColumns};
use crate::error::{Error, Result};
use crate::metrics::variance;
use crate::ops::{apply_stream, FitSpec};
use crate::simulate::{simulate, to_csv, Field, Sensor};

#[derive(Clone, Debug)]
pub struct BenchOptions {
    pub exact_sizes: Vec<usize>,
    pub sparse_size: usize,
    pub inducing: usize,
    pub apply_rows: usize,
    pub restarts: usize,
    /// Rows of the vector-model fits (`ellipsoid`, `linear9`, `cubic`).
    pub vector_sizes: Vec<usize>,
    /// Where to write `fit_<n>.csv` for the scikit-learn script.
    pub data_dir: Option<PathBuf>,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            exact_sizes: vec![96, 1000, 2000],
            sparse_size: 100_000,
            inducing: 256,
            apply_rows: 1_000_000,
            restarts: 0,
            vector_sizes: vec![1000, 100_000],
            data_dir: None,
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Machine {
    pub cpu: String,
    pub cores: usize,
    pub os: String,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FitTiming {
    pub n: usize,
    pub kind: String,
    pub inducing: Option<usize>,
    pub restarts: usize,
    /// Optimiser starts: the first and the restarts.
    #[serde(default)]
    pub starts: usize,
    /// Median over `repeats` identical fits (the first one in the process included).
    pub seconds: f64,
    pub repeats: usize,
    pub seconds_min: f64,
    /// The first fit alone: it also pays for starting the thread pool.
    pub seconds_first: f64,
    /// Log marginal likelihood of the normalised targets (sparse: its lower bound).
    pub lml: f64,
    pub evaluations: usize,
    pub iterations: usize,
    pub termination: String,
    /// Fitted hyperparameters (normalised scale) by name.
    pub hyperparameters: std::collections::BTreeMap<String, f64>,
}

impl FitTiming {
    fn new(
        n: usize,
        kind: &str,
        inducing: Option<usize>,
        restarts: usize,
        times: &[f64],
        lml: f64,
        report: Option<&gp::OptimizationReport>,
    ) -> FitTiming {
        let (seconds, seconds_min) = median_and_min(times);
        FitTiming {
            n,
            kind: kind.into(),
            inducing,
            restarts,
            starts: report.map_or(0, |r| r.starts),
            seconds,
            repeats: times.len(),
            seconds_min,
            seconds_first: times[0],
            lml,
            evaluations: report.map_or(0, |r| r.evaluations),
            iterations: report.map_or(0, |r| r.iterations),
            termination: report
                .and_then(|r| r.termination)
                .map_or("-".into(), |t| format!("{t:?}")),
            hyperparameters: Default::default(),
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ApplyTiming {
    pub method: String,
    pub train_rows: usize,
    pub rows: usize,
    /// Median over `repeats` runs: each writes (and syncs) a 119 MB file, and this
    /// machine's disk makes single runs vary by 2×.
    pub seconds: f64,
    pub repeats: usize,
    pub rows_per_second: f64,
    pub rows_per_second_best: f64,
}

/// Runs of each apply timing.
const APPLY_REPEATS: usize = 3;

/// A vector model's fit, through `FitSpec::fit` as `tamcal fit` makes it (coverage and
/// checks included), on a K3 = 1e-3 sensor so that `cubic` has its terms to find.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct VectorFitTiming {
    pub method: String,
    pub n: usize,
    /// Median over `repeats` fits.
    pub seconds: f64,
    pub repeats: usize,
    pub seconds_min: f64,
    /// The magnitude's RMS residual on the training rows (σ = 1 nT).
    pub residual_rms: f64,
}

/// Runs of each vector-model fit timing.
const VECTOR_REPEATS: usize = 3;

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BenchResults {
    pub machine: Machine,
    pub fits: Vec<FitTiming>,
    #[serde(default)]
    pub vector_fits: Vec<VectorFitTiming>,
    pub apply: Vec<ApplyTiming>,
}

pub fn machine() -> Machine {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    Machine {
        cpu,
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
        os: std::env::consts::OS.to_string(),
    }
}

/// The paper's simulation (Table 1 sensor, 50 000 nT, σ = 1 nT) with n rows, seed 1: the
/// GP maps the three components to e = |Bs| − b_ref.
pub fn fit_data(n: usize) -> (Vec<[f64; 3]>, Vec<f64>) {
    let s = simulate(&Sensor::default(), Field::Constant(50_000.0), n, 1);
    let x: Vec<[f64; 3]> = s.iter().map(|p| p.measured).collect();
    let e = magnitudes(&x)
        .iter()
        .zip(&s)
        .map(|(b, p)| b - p.reference)
        .collect();
    (x, e)
}

/// What scikit-learn's GaussianProcessRegressor adds to the kernel matrix's diagonal
/// (its `alpha`, on the normalised scale), beside the WhiteKernel's noise.
pub const SKLEARN_ALPHA: f64 = 1e-10;

/// GP settings that match scikit-learn's `ConstantKernel() * RBF() + WhiteKernel()` with
/// `normalize_y=True`: amplitude, length and noise bounds 1e-5 … 1e5 on the normalised
/// scale. scikit-learn's noise on the diagonal is the WhiteKernel's plus
/// [`SKLEARN_ALPHA`], so the noise bounds here are shifted by it: both then maximise the
/// same function over the same set. Without the shift, tamcal could go 1e-10 lower, and
/// at n = 1000, where both end with the noise on its lower bound, that alone made
/// tamcal's LML 0.005 higher.
pub fn sklearn_like(restarts: usize, target_var: f64) -> GpSettings {
    let mut kernel = Kernel::from_spec("rbf").expect("valid");
    kernel.set_bounds("const", (1e-5, 1e5));
    kernel.set_bounds("rbf", (1e-5, 1e5));
    GpSettings {
        kernel,
        noise: NoiseVariance::Fit {
            initial: None,
            bounds: Some((
                (1e-5 + SKLEARN_ALPHA) * target_var,
                (1e5 + SKLEARN_ALPHA) * target_var,
            )),
        },
        input_scaling: InputScaling::MinMax,
        normalize_targets: true,
        restarts,
        seed: 0,
        ..GpSettings::default()
    }
}

/// How many times a fit of n points is timed: small fits take milliseconds, and one
/// timing of them is mostly noise (and the thread pool's start); `bench/sklearn_bench.py`
/// repeats its fits as often.
pub fn fit_repeats(n: usize) -> usize {
    match n {
        0..=200 => 15,
        201..=1000 => 3,
        _ => 1,
    }
}

/// The median (the upper one of an even count) and the smallest of `times`.
fn median_and_min(times: &[f64]) -> (f64, f64) {
    let mut sorted = times.to_vec();
    sorted.sort_by(f64::total_cmp);
    (sorted[sorted.len() / 2], sorted[0])
}

/// Runs `fit` `repeats` times; returns the seconds of each run and the last result.
fn timed<T>(repeats: usize, mut fit: impl FnMut() -> Result<T>) -> Result<(Vec<f64>, T)> {
    let mut times = Vec::with_capacity(repeats);
    let mut last = None;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let r = fit()?;
        times.push(t.elapsed().as_secs_f64());
        last = Some(r);
    }
    Ok((times, last.expect("at least one run")))
}

/// Runs every timing; `progress(what)` is called before each.
pub fn run(o: &BenchOptions, progress: &dyn Fn(&str)) -> Result<BenchResults> {
    let mut fits = Vec::new();
    let exact_sizes = o.exact_sizes.iter().copied().filter(|&n| n > 0);
    for n in exact_sizes.clone() {
        progress(&format!("exact fit, n = {n}"));
        let (x, e) = fit_data(n);
        let inputs = Inputs::new(x.iter().flatten().copied().collect(), 3)?;
        // scikit-learn's starts: its kernel's own values and the restarts. tamcal's fits
        // add a data-driven start, which would be one start more than the peer makes; on
        // these data it ends no higher (n = 96 and 1 000; 2.2e-4 higher in the LML at
        // 2 000) and costs 1.5–1.8 × the wall time on this machine's two cores, which
        // share their floating-point work (`cargo run --release --example starts96`).
        let settings = GpSettings {
            data_driven_start: false,
            ..sklearn_like(o.restarts, variance(&e))
        };
        let (times, g) = timed(fit_repeats(n), || {
            Ok(GaussianProcess::fit(&inputs, &e, &settings)?)
        })?;
        let mut t = FitTiming::new(
            n,
            "exact",
            None,
            o.restarts,
            &times,
            g.log_marginal_likelihood(),
            g.optimization(),
        );
        t.hyperparameters = crate::calibrate::gpr_hyperparameters(g.kernel(), g.noise_variance());
        fits.push(t);
    }
    if o.sparse_size > 0 {
        let n = o.sparse_size;
        progress(&format!("sparse fit, n = {n}, m = {}", o.inducing));
        let (x, e) = fit_data(n);
        let inputs = Inputs::new(x.iter().flatten().copied().collect(), 3)?;
        let settings = sklearn_like(0, variance(&e));
        let (times, g) = timed(1, || Ok(SparseGp::fit(&inputs, &e, &settings, o.inducing)?))?;
        let mut t = FitTiming::new(
            n,
            "sparse",
            Some(o.inducing),
            0,
            &times,
            g.bound(),
            g.optimization(),
        );
        t.hyperparameters = crate::calibrate::gpr_hyperparameters(g.kernel(), g.noise_variance());
        fits.push(t);
    }
    let vector_fits = vector_fit_timings(o, progress)?;
    // The fit data are written after every fit is timed: the n = 96 fits timed just after
    // writing (and syncing) them took up to 1.7 × longer, the disk's work sharing the
    // two cores.
    if let Some(dir) = &o.data_dir {
        crate::io::create_folder(dir)?;
        for n in exact_sizes {
            let s = simulate(&Sensor::default(), Field::Constant(50_000.0), n, 1);
            crate::io::write_text(
                &dir.join(format!("fit_{n}.csv")),
                &to_csv(&s, &format!("tamcal bench fit data, n = {n}")),
            )?;
        }
    }
    let mut apply = Vec::new();
    if o.apply_rows > 0 {
        let dir = std::env::temp_dir().join(format!("tamcal-bench-{}", std::process::id()));
        crate::io::create_folder(&dir)?;
        let input = dir.join("apply.csv");
        let result = apply_timings(o, &input, &dir, progress);
        let _ = std::fs::remove_dir_all(&dir);
        apply = result?;
    }
    Ok(BenchResults {
        machine: machine(),
        fits,
        vector_fits,
        apply,
    })
}

fn vector_fit_timings(o: &BenchOptions, progress: &dyn Fn(&str)) -> Result<Vec<VectorFitTiming>> {
    use crate::calibrate::Method;
    let sensor = Sensor {
        k3: 1e-3,
        ..Sensor::default()
    };
    let mut out = Vec::new();
    for &n in o.vector_sizes.iter().filter(|&&n| n > 0) {
        let rows = simulate(&sensor, Field::Constant(50_000.0), n, 3);
        let x: Vec<[f64; 3]> = rows.iter().map(|p| p.measured).collect();
        let r: Vec<f64> = rows.iter().map(|p| p.reference).collect();
        let data = TrainingData {
            readings: &x,
            reference: Some(&r),
        };
        for method in [Method::Ellipsoid, Method::Linear9, Method::Cubic] {
            progress(&format!("{} fit, n = {n}", method.name()));
            let spec = FitSpec::with_method(method);
            let (times, fitted) = timed(VECTOR_REPEATS, || spec.fit(&data, &|_, _| {}))?;
            let residual_rms = fitted
                .model
                .as_vector_model()
                .expect("vector methods only")
                .residual_rms();
            let (seconds, seconds_min) = median_and_min(&times);
            out.push(VectorFitTiming {
                method: method.name().into(),
                n,
                seconds,
                repeats: times.len(),
                seconds_min,
                residual_rms,
            });
        }
    }
    Ok(out)
}

fn apply_timings(
    o: &BenchOptions,
    input: &Path,
    dir: &Path,
    progress: &dyn Fn(&str),
) -> Result<Vec<ApplyTiming>> {
    progress(&format!("writing {} rows to apply", o.apply_rows));
    let s = simulate(
        &Sensor::default(),
        Field::Constant(50_000.0),
        o.apply_rows,
        2,
    );
    crate::io::write_text(input, &to_csv(&s, "tamcal bench apply data"))?;
    let train = simulate(&Sensor::default(), Field::Constant(50_000.0), 80, 1);
    let x: Vec<[f64; 3]> = train.iter().map(|p| p.measured).collect();
    let r: Vec<f64> = train.iter().map(|p| p.reference).collect();
    // As `tamcal apply` does, the rows far from the training attitudes are counted.
    let coverage = crate::coverage::coverage(&x, None);
    let mut out = Vec::new();
    for method in [
        crate::calibrate::Method::Ellipsoid,
        crate::calibrate::Method::Gpr,
    ] {
        progress(&format!("apply {}", method.name()));
        let model = FitSpec::with_method(method)
            .fit(
                &TrainingData {
                    readings: &x,
                    reference: Some(&r),
                },
                &|_, _| {},
            )?
            .model;
        let in_path = input.display().to_string();
        let mut rows = 0;
        let mut run = 0;
        let (times, ()) = timed(APPLY_REPEATS, || {
            // Each run writes a file of its own, as an apply to a new name does, and
            // all are removed after the timings: writing over the last run's output
            // would add the file system's freeing of its ~190 MB to the time (0.14 s
            // on ext4 with `discard`, BENCHMARKS.md).
            run += 1;
            let out_file = dir.join(format!("out_{}_{run}.csv", method.name()));
            let file = std::fs::File::open(input).map_err(|e| Error::io(&in_path, e))?;
            // As `tamcal apply` reads: the reference column is passed through unread.
            let mut reader = DataReader::with_reference_column(
                std::io::BufReader::with_capacity(1 << 20, file),
                &in_path,
                &VectorColumns::default(),
                ReferenceColumn::Unread,
            )?;
            crate::io::write_atomically(&out_file, |w| {
                rows = apply_stream(
                    &model,
                    Some(&coverage),
                    &mut reader,
                    w,
                    &in_path,
                    &out_file.display().to_string(),
                    &|_| {},
                )?
                .rows();
                Ok(())
            })
        })?;
        let (seconds, fastest) = median_and_min(&times);
        out.push(ApplyTiming {
            method: method.name().into(),
            train_rows: 80,
            rows,
            seconds,
            repeats: times.len(),
            rows_per_second: rows as f64 / seconds,
            rows_per_second_best: rows as f64 / fastest,
        });
    }
    Ok(out)
}
