//! The `tamcal` command: a thin layer over the library that reads arguments, prints
//! tables or JSON on stdout, and logs on stderr.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use tamcal::calibrate::{Method, Model, TrainingData};
use tamcal::dataset::{
    reference_lookalike, DataReader, Dataset, OptionNames, ReferenceColumn, RowRange, SkippedRows,
    VectorColumns, REFERENCE_COLUMN,
};
use tamcal::error::{Error, Result};
use tamcal::io::{write_atomically, write_text};
use tamcal::metrics::significant;
use tamcal::model_file::ModelFile;
use tamcal::ops::{self, FitSpec};
use tamcal::simulate::{self, Field, Sensor};

#[derive(Parser)]
#[command(
    name = "tamcal",
    version,
    about = "Calibrate tri-axial magnetometers: Gaussian process regression, ellipsoid, 9-parameter and hybrid calibrators",
    long_about = "Calibrate tri-axial magnetometers from readings taken while the sensor is rotated in a steady field.\n\n\
Reproduce the paper on built-in simulated data:\n    tamcal paper\n\n\
Calibrate your own sensor (CSV with columns bx,by,bz and optionally b_ref):\n    \
tamcal fit data.csv --method hybrid --rows :80 -o model.json\n    \
tamcal evaluate model.json data.csv --rows 80:\n    \
tamcal apply model.json data.csv -o corrected.csv"
)]
struct Cli {
    // Listed after each command's own options, not among them.
    /// Print nothing on stderr but errors (no progress bar, no warnings).
    #[arg(short, long, global = true, display_order = 900)]
    quiet: bool,
    /// More detail on stderr (fitted hyperparameters, optimiser report).
    #[arg(short, long, global = true, action = clap::ArgAction::Count, display_order = 901)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate readings of a sensor (the paper's Eq. 13; Table 1 by default).
    ///
    /// Example: tamcal simulate --samples 96 --seed 1 -o sim.csv
    Simulate(SimulateArgs),
    /// Fit a calibration model on a data file and save it as JSON.
    ///
    /// Example: tamcal fit sim.csv --method gpr --kernel rbf --rows :80 -o model.json
    Fit(FitArgs),
    /// Correct every row of a data file with a model: all input columns plus b_corr
    /// (b_std for GP methods, cx,cy,cz for vector methods). Streams: any file size.
    ///
    /// Example: tamcal apply model.json sim.csv -o corrected.csv
    Apply(ApplyArgs),
    /// Errors of the magnitude before and after calibration against the reference.
    ///
    /// Example: tamcal evaluate model.json sim.csv --rows 80: --json
    Evaluate(EvaluateArgs),
    /// Fit every method and kernel on the same split and compare them (the paper's Table 3).
    ///
    /// Example: tamcal compare sim.csv --train :80 --test 80:
    Compare(CompareArgs),
    /// Reproduce the paper's experiments on built-in simulated data, beside its numbers.
    ///
    /// Example: tamcal paper --seed 1 --out paper-report
    Paper(PaperArgs),
    /// Time fits (exact n = 96, 1000, 2000; sparse n = 100 000) and apply throughput.
    ///
    /// Example: tamcal bench --json --data-dir target/bench-data
    Bench(BenchArgs),
    /// Write an HTML report with the paper's figures for a model on a data file.
    ///
    /// Example: tamcal report model.json data.csv --rows 80: --out report
    Report(ReportArgs),
}

#[derive(Args)]
struct SimulateArgs {
    /// Number of readings (attitudes uniform on the sphere).
    #[arg(long, default_value_t = 96)]
    samples: usize,
    /// Seed of the attitudes and the noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output CSV (bx,by,bz,b_ref,tx,ty,tz; `-`: standard output).
    #[arg(short, long)]
    output: PathBuf,
    /// Noise standard deviation per axis.
    #[arg(long, default_value_t = 1.0)]
    noise: f64,
    /// True field magnitude.
    #[arg(long, default_value_t = 50_000.0, conflicts_with = "field_range")]
    field: f64,
    /// A different field magnitude on every row, uniform in LO:HI (e.g. 45000:55000).
    #[arg(long, value_name = "LO:HI")]
    field_range: Option<String>,
    /// Zero offset z.
    #[arg(
        long,
        value_name = "X,Y,Z",
        default_value = "40,-9,194",
        allow_hyphen_values = true
    )]
    offset: String,
    /// Scale factors (diagonal of S).
    #[arg(long, value_name = "X,Y,Z", default_value = "1.005,1.005,0.999")]
    scale: String,
    /// Non-orthogonality: the upper entries of N.
    #[arg(
        long,
        value_name = "XY,XZ,YZ",
        default_value = "-0.0088,-0.0031,0.0171",
        allow_hyphen_values = true
    )]
    nonorth: String,
    /// Cubic per-axis error K3·F·(Bg/F)³ with F = 50 000.
    #[arg(
        long,
        value_name = "K3",
        default_value_t = 0.0,
        allow_hyphen_values = true
    )]
    nonlinear: f64,
}

/// Where the reference magnitude comes from: the `b_ref` column by default.
#[derive(Args, Clone)]
struct ReferenceArgs {
    /// Reference field magnitude for every row, in the data's units (instead of a reference column).
    #[arg(
        long,
        allow_hyphen_values = true,
        conflicts_with = "reference_column",
        value_parser = positive_field
    )]
    field: Option<f64>,
    /// The column holding each row's reference magnitude [default: b_ref, if the file has it].
    #[arg(long, value_name = "NAME")]
    reference_column: Option<String>,
}

/// A reference field strength: a positive number, in the data's units.
fn positive_field(s: &str) -> std::result::Result<f64, String> {
    match s.parse::<f64>() {
        Ok(f) if f > 0.0 && f.is_finite() => Ok(f),
        Ok(_) => Err("the reference field must be a positive number in the data's units".into()),
        Err(e) => Err(format!(
            "{e}: the reference field is a number in the data's units"
        )),
    }
}

#[derive(Args, Clone)]
struct DataArgs {
    #[command(flatten)]
    reference: ReferenceArgs,
    /// The three columns holding the vector.
    #[arg(long, value_name = "X,Y,Z", default_value = "bx,by,bz")]
    columns: VectorColumns,
    #[command(flatten)]
    read: ReadArgs,
}

/// The methods a hybrid can start from: the vector models.
#[derive(Clone, Copy, clap::ValueEnum)]
enum HybridBase {
    /// B̂ = A(Bs − b), A symmetric positive definite (what magcal, ArduPilot, PX4 fit).
    Ellipsoid,
    /// The paper's own sensor model: offset, scale and non-orthogonality (Eq. 13).
    Linear9,
}

impl HybridBase {
    fn method(self) -> Method {
        match self {
            HybridBase::Ellipsoid => Method::Ellipsoid,
            HybridBase::Linear9 => Method::Linear9,
        }
    }
}

/// How a data file is read: the names of its columns if it has no header line, and
/// what to do with rows that cannot be read.
#[derive(Args, Clone)]
struct ReadArgs {
    /// For a file without a header line: the names of its columns, in order (e.g.
    /// bx,by,bz or t,bx,by,bz,b_ref); its first line that is not a comment is then data
    #[arg(long, value_name = "NAMES")]
    header: Option<HeaderNames>,
    /// Pass over rows that cannot be read (a logger's truncated last line, a value that
    /// is not a number), with a warning that counts them and names the first, instead of
    /// stopping at the first
    #[arg(long)]
    skip_bad_rows: bool,
    /// The options errors point to: those of a command's data file, or of `compare`'s
    /// test file.
    #[arg(skip)]
    options: OptionNames,
}

impl ReadArgs {
    fn names(&self) -> Option<&[String]> {
        self.header.as_ref().map(|h| h.0.as_slice())
    }

    /// A reader of `input` (named `shown` in messages) with these settings.
    fn reader<R: std::io::BufRead>(
        &self,
        input: R,
        shown: &str,
        columns: &VectorColumns,
        reference: ReferenceColumn,
    ) -> Result<DataReader<R>> {
        Ok(
            DataReader::with_options(input, shown, columns, reference, self.names(), self.options)?
                .skip_bad_rows(self.skip_bad_rows),
        )
    }
}

/// Warns of the rows a read passed over, if any: how many, and the first errors.
fn warn_skipped(log: &Log, path: &str, skipped: &SkippedRows) {
    if skipped.count == 0 {
        return;
    }
    let more = if skipped.count > skipped.first.len() {
        "\n  …"
    } else {
        ""
    };
    log.warn(&format!(
        "--skip-bad-rows passed over {} row{} of {path} that could not be read:\n  {}{more}",
        skipped.count,
        if skipped.count == 1 { "" } else { "s" },
        skipped.first.join("\n  ")
    ));
}

/// Column names, comma-separated, each given once.
#[derive(Clone)]
struct HeaderNames(Vec<String>);

impl std::str::FromStr for HeaderNames {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let names: Vec<String> = s.split(',').map(|n| n.trim().to_string()).collect();
        if let Some(i) = names.iter().position(String::is_empty) {
            return Err(format!(
                "name {} of `{s}` is empty: give every column a name",
                i + 1
            ));
        }
        for (i, n) in names.iter().enumerate() {
            if names[..i].contains(n) {
                return Err(format!(
                    "`{n}` appears twice in `{s}`: give every column its own name"
                ));
            }
        }
        Ok(HeaderNames(names))
    }
}

/// The columns of a data file that hold the vector a model corrects.
#[derive(Args, Clone)]
struct ModelColumnsArgs {
    /// The three columns holding the vector, in the order of the model's axes, for a file
    /// whose columns are named or ordered differently [default: the columns the model was
    /// fitted on]
    #[arg(long, value_name = "X,Y,Z")]
    columns: Option<VectorColumns>,
    #[command(flatten)]
    read: ReadArgs,
}

impl ModelColumnsArgs {
    fn for_model<'a>(&'a self, file: &'a ModelFile) -> &'a VectorColumns {
        self.columns.as_ref().unwrap_or(&file.input_columns)
    }

    /// The whole data file `path`, read through these columns for the model `model_path`,
    /// its reference as `reference` says (by default the column the model was fitted
    /// against).
    fn load(
        &self,
        path: &str,
        model_path: &str,
        file: &ModelFile,
        reference: &ReferenceArgs,
        log: &Log,
    ) -> Result<Dataset> {
        let (columns, field_given) = (self.for_model(file), reference.field.is_some());
        let reference = reference.column_for(file);
        load_data(path, columns, reference, field_given, &self.read, log)
            .map_err(|e| Self::explain(model_path, file, e))
    }

    /// Adds to a missing-column error which columns the model was fitted on (the error
    /// itself already says how to choose others).
    fn explain(model: &str, file: &ModelFile, e: Error) -> Error {
        match e {
            Error::Input { location, message } if message.starts_with("no column") => {
                Error::Input {
                    message: format!(
                        "{message}; the model {model} was fitted on columns {}",
                        file.input_columns
                    ),
                    location,
                }
            }
            e => e,
        }
    }
}

#[derive(Args)]
struct FitArgs {
    /// Data file (CSV with a header, or see --header; `-`: standard input).
    data: String,
    /// Calibration method.
    #[arg(long, value_enum, default_value = "gpr")]
    method: Method,
    /// GP kernel: rbf, rbf-ard, matern12, matern32, matern52, rq, gamma-exp, linear, joined by + or *.
    #[arg(long, default_value = "rbf")]
    kernel: String,
    /// Training rows START:END (0-based, END exclusive), e.g. :80; a bound may count from
    /// the end (-16) or be a share of the rows (:70%).
    #[arg(long, default_value = ":", allow_hyphen_values = true)]
    rows: RowRange,
    #[command(flatten)]
    data_args: DataArgs,
    /// Random restarts of the hyperparameter search [default: 2 for an exact fit, 0 for
    /// a sparse one]
    #[arg(long)]
    restarts: Option<usize>,
    /// Seed of the random restarts.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Lower bound of the GP noise σ in the data's units (default: from an ellipsoid fit's residual; 0: no bound).
    #[arg(long)]
    sensor_noise: Option<f64>,
    /// Parametric base of the hybrid.
    #[arg(long, value_enum, default_value = "ellipsoid")]
    base: HybridBase,
    /// Sparse GP with M inducing points (default: exact up to 2000 training rows, 256
    /// inducing points above).
    #[arg(long, value_name = "M")]
    inducing: Option<usize>,
    /// Set outliers aside (Huber then Tukey weights; for gpr, rows an ellipsoid fit rejects).
    #[arg(long)]
    robust: bool,
    /// Fit a simpler model (offset and one gain) instead of refusing when coverage is low.
    #[arg(long)]
    allow_low_coverage: bool,
    /// Output model file (`-`: standard output).
    #[arg(short, long)]
    output: PathBuf,
}

#[derive(Args)]
struct ApplyArgs {
    /// Model file written by `tamcal fit`.
    model: String,
    /// The readings to correct (CSV with a header, or see --header; `-`: standard input).
    data: String,
    /// Where to write them (`-`: standard output, as the rows are corrected).
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    columns: ModelColumnsArgs,
}

#[derive(Args)]
struct EvaluateArgs {
    /// Model file written by `tamcal fit`.
    model: String,
    /// Data file (CSV with a header, or see --header; `-`: standard input).
    data: String,
    /// Rows to evaluate, e.g. 80:, -16: (the last 16) or 70%:.
    #[arg(long, default_value = ":", allow_hyphen_values = true)]
    rows: RowRange,
    #[command(flatten)]
    reference: ReferenceArgs,
    #[command(flatten)]
    columns: ModelColumnsArgs,
    /// Print {"rows", "before", "after"} as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct CompareArgs {
    /// Data file (CSV with a header, or see --header; `-`: standard input).
    data: String,
    /// Training rows, e.g. :80 or :70%; without it every row of DATA trains.
    #[arg(long, allow_hyphen_values = true)]
    train: Option<RowRange>,
    /// Test rows of DATA, e.g. 80:, 70%: or -16: (the last 16).
    #[arg(long, conflicts_with = "test_file", allow_hyphen_values = true)]
    test: Option<RowRange>,
    #[command(flatten)]
    other: TestFileArgs,
    #[command(flatten)]
    data_args: DataArgs,
    /// Random restarts of each GP fit [default: 2 for an exact fit, 0 for a sparse one]
    #[arg(long)]
    restarts: Option<usize>,
    /// Seed of the random restarts.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print the comparison as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// `compare`'s test file: read as DATA is, but for what these options say.
#[derive(Args)]
struct TestFileArgs {
    /// Test on every row of another file: a second recording of the same sensor, perhaps
    /// in another field.
    #[arg(long)]
    test_file: Option<String>,
    /// The vector's columns in the test file, in the order of DATA's [default: those of
    /// --columns]
    #[arg(long, value_name = "X,Y,Z", requires = "test_file")]
    test_columns: Option<VectorColumns>,
    /// For a test file without a header line: the names of its columns, in order
    /// (--header describes DATA only)
    #[arg(long, value_name = "NAMES", requires = "test_file")]
    test_header: Option<HeaderNames>,
    /// The test file's reference field magnitude for every row, for a recording made in
    /// another field than DATA [default: --field]
    #[arg(
        long,
        value_name = "FIELD",
        allow_hyphen_values = true,
        requires = "test_file",
        conflicts_with = "test_reference_column",
        value_parser = positive_field
    )]
    test_field: Option<f64>,
    /// The test file's column holding each row's reference magnitude [default: that of
    /// --reference-column, else b_ref if the file has it]
    #[arg(long, value_name = "NAME", requires = "test_file")]
    test_reference_column: Option<String>,
}

#[derive(Args)]
struct PaperArgs {
    /// Also write paper.json, report.html and the figures (SVG) to this directory.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print every result as JSON instead of tables.
    #[arg(long)]
    json: bool,
    /// First seed; the tables over seeds use SEED .. SEED + SEEDS.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Number of seeds of the protocol tables.
    #[arg(long, default_value_t = 10)]
    seeds: u64,
    /// Random restarts of each GP fit.
    #[arg(long, default_value_t = 2)]
    restarts: usize,
}

#[derive(Args)]
struct BenchArgs {
    /// Print the timings as JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Also write the fit data (fit_<n>.csv) here, for bench/sklearn_bench.py.
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Random restarts of each exact fit (scikit-learn's n_restarts_optimizer).
    #[arg(long, default_value_t = 0)]
    restarts: usize,
    /// Rows of the sparse fit (0 to skip).
    #[arg(long, default_value_t = 100_000)]
    sparse_n: usize,
    /// Inducing points of the sparse fit.
    #[arg(long, default_value_t = 256)]
    inducing: usize,
    /// Rows of the apply timing (0 to skip).
    #[arg(long, default_value_t = 1_000_000)]
    apply_rows: usize,
    /// Sizes of the exact fits, comma-separated (0: none).
    #[arg(long, default_value = "96,1000,2000", value_delimiter = ',')]
    exact: Vec<usize>,
}

#[derive(Args)]
struct ReportArgs {
    /// Model file written by `tamcal fit`.
    model: String,
    /// Data file (CSV with a header, or see --header; `-`: standard input).
    data: String,
    /// Directory for report.html and the figures.
    #[arg(long)]
    out: PathBuf,
    /// Rows of DATA to evaluate and plot, e.g. 80: or 70%:.
    #[arg(long, default_value = ":", allow_hyphen_values = true)]
    rows: RowRange,
    /// Rows of DATA every method is fitted on for the comparison (default: the model's own
    /// training rows when DATA is its training file; otherwise no comparison).
    #[arg(long, allow_hyphen_values = true)]
    train: Option<RowRange>,
    #[command(flatten)]
    reference: ReferenceArgs,
    #[command(flatten)]
    columns: ModelColumnsArgs,
    /// Unit of the data, for axis labels (nT, µT, G, counts …). tamcal cannot tell it
    /// from the numbers, so without it the axes say "data units".
    #[arg(long, default_value = "data units")]
    unit: String,
}

struct Log {
    quiet: bool,
    verbose: u8,
}

impl Log {
    fn warn(&self, msg: &str) {
        if !self.quiet {
            eprintln!("warning: {msg}");
        }
    }
    fn info(&self, msg: &str) {
        if !self.quiet {
            eprintln!("{msg}");
        }
    }
    fn detail(&self, msg: &str) {
        if !self.quiet && self.verbose > 0 {
            eprintln!("{msg}");
        }
    }
    /// A counter for work of unknown length (rows of a streamed file).
    fn spinner(&self, what: &str) -> ProgressBar {
        if self.quiet || !std::io::stderr().is_terminal() {
            return ProgressBar::hidden();
        }
        let bar = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr());
        bar.set_style(
            ProgressStyle::with_template("{msg}: {pos} {elapsed}").expect("valid template"),
        );
        bar.set_message(what.to_string());
        bar
    }

    fn progress(&self, len: u64, what: &str) -> ProgressBar {
        if self.quiet || !std::io::stderr().is_terminal() {
            return ProgressBar::hidden();
        }
        let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
        bar.set_style(
            ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} {elapsed}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        bar.set_message(what.to_string());
        bar
    }
}

fn triple(s: &str, what: &str) -> Result<[f64; 3]> {
    let v: Vec<&str> = s.split(',').collect();
    if v.len() != 3 {
        return Err(Error::Usage(format!(
            "--{what} `{s}`: expected three comma-separated numbers"
        )));
    }
    let mut out = [0.0; 3];
    for (o, t) in out.iter_mut().zip(v) {
        *o = t
            .trim()
            .parse()
            .ok()
            .filter(|x: &f64| x.is_finite())
            .ok_or_else(|| Error::Usage(format!("--{what} `{s}`: `{t}` is not a number")))?;
    }
    Ok(out)
}

/// Writes `text` to standard output. Unlike `print!`, which panics, a closed pipe comes
/// back as an error that `main` ends on quietly.
fn print_out(text: &str) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())
        .and_then(|()| out.flush())
        .map_err(|e| Error::io(STDOUT, e))
}

/// Writes `text` whole to the file `path` (a temporary file, then a rename), or to
/// standard output for `-`; returns how the destination is named in messages.
fn write_output(path: &std::path::Path, text: &str) -> Result<String> {
    if path.as_os_str() == "-" {
        print_out(text)?;
        Ok(STDOUT.to_string())
    } else {
        write_text(path, text)?;
        Ok(path.display().to_string())
    }
}

fn print_json<T: serde::Serialize>(v: &T) -> Result<()> {
    print_out(&(serde_json::to_string_pretty(v).expect("serialisable") + "\n"))
}

fn cmd_simulate(a: &SimulateArgs, log: &Log) -> Result<()> {
    let sensor = Sensor {
        offset: triple(&a.offset, "offset")?,
        scale: triple(&a.scale, "scale")?,
        nonorthogonality: triple(&a.nonorth, "nonorth")?,
        noise: a.noise,
        k3: a.nonlinear,
    };
    if !(a.noise >= 0.0) {
        return Err(Error::Usage("--noise must be ≥ 0".into()));
    }
    if a.samples == 0 {
        return Err(Error::Usage("--samples must be at least 1".into()));
    }
    // N is unit upper triangular, so N·S is singular exactly when a scale factor is 0:
    // such a sensor reads nothing but noise on that axis.
    if sensor.scale.iter().any(|s| !(s.abs() > 0.0)) {
        return Err(Error::Usage(format!(
            "--scale {}: every scale factor must be non-zero (1 is a perfect axis)",
            a.scale
        )));
    }
    let field = match &a.field_range {
        Some(r) => {
            let (lo, hi) = r
                .split_once(':')
                .and_then(|(l, h)| {
                    Some((l.trim().parse::<f64>().ok()?, h.trim().parse::<f64>().ok()?))
                })
                .filter(|(l, h)| *l > 0.0 && h >= l && h.is_finite())
                .ok_or_else(|| {
                    Error::Usage(format!(
                        "--field-range `{r}`: expected LO:HI with 0 < LO ≤ HI"
                    ))
                })?;
            Field::Uniform(lo, hi)
        }
        None if a.field > 0.0 && a.field.is_finite() => Field::Constant(a.field),
        None => return Err(Error::Usage("--field must be a positive number".into())),
    };
    let samples = simulate::simulate(&sensor, field, a.samples, a.seed);
    // The comment is the command that writes the same rows again (Rust prints an f64 with
    // the fewest digits that read back to it), so a file carries how it was made.
    let triple = |v: [f64; 3]| format!("{},{},{}", v[0], v[1], v[2]);
    let field_arg = match field {
        Field::Constant(f) => format!("--field {f}"),
        Field::Uniform(lo, hi) => format!("--field-range {lo}:{hi}"),
    };
    let comment = format!(
        "tamcal simulate --samples {} --seed {} {field_arg} --noise {} --offset {} --scale {} --nonorth {} --nonlinear {}",
        a.samples,
        a.seed,
        sensor.noise,
        triple(sensor.offset),
        triple(sensor.scale),
        triple(sensor.nonorthogonality),
        sensor.k3,
    );
    let shown = write_output(&a.output, &simulate::to_csv(&samples, &comment))?;
    log.info(&format!("wrote {} readings to {shown}", samples.len()));
    Ok(())
}

fn cmd_fit(a: &FitArgs, log: &Log) -> Result<()> {
    let ds = load_data(
        &a.data,
        &a.data_args.columns,
        a.data_args.reference.column(),
        a.data_args.reference.field.is_some(),
        &a.data_args.read,
        log,
    )?;
    let mut spec = FitSpec::with_method(a.method).with_kernel(&a.kernel);
    spec.gp.restarts = a.restarts;
    spec.gp.seed = a.seed;
    spec.gp.sensor_noise = a.sensor_noise;
    if a.sensor_noise.is_some_and(|s| !(s >= 0.0 && s.is_finite())) {
        return Err(Error::Usage(
            "--sensor-noise must be a number ≥ 0 (0: no bound)".into(),
        ));
    }
    spec.base = a.base.method();
    spec.gp.inducing = a.inducing;
    if a.inducing == Some(0) {
        return Err(Error::Usage("--inducing must be at least 1".into()));
    }
    spec.robust = a.robust;
    spec.allow_low_coverage = a.allow_low_coverage;
    let bar = log.progress(
        (a.restarts.unwrap_or(tamcal::calibrate::DEFAULT_RESTARTS) + 1) as u64,
        "fitting",
    );
    let (file, _model, fitted) = ops::fit_dataset(
        &ds,
        a.rows,
        a.data_args.reference.field,
        &spec,
        &|done, _| bar.set_position(done as u64),
    )?;
    bar.finish_and_clear();
    for w in &fitted.warnings {
        log.warn(w);
    }
    if !file.rejected_rows.is_empty() {
        log.warn(&format!(
            "--robust set aside {} rows (0-based data rows): {:?}",
            file.rejected_rows.len(),
            file.rejected_rows
        ));
    }
    let shown = write_output(&a.output, &file.to_json())?;
    let cov = 100.0 * file.coverage.fraction;
    match &file.training_metrics {
        Some(m) => log.info(&format!(
            "fitted {} on {} rows (coverage {cov:.0} % of the sphere): training RMSE {} → {}; wrote {shown}",
            file.method.name(),
            file.training.rows,
            significant(m.before.rmse, 5),
            significant(m.after.rmse, 5),
        )),
        None => log.info(&format!("fitted {} on {} rows; wrote {shown}", file.method.name(), file.training.rows)),
    }
    log.detail(
        &serde_json::to_string_pretty(&without_long_arrays(&file.params)).unwrap_or_default(),
    );
    Ok(())
}

/// The model's parameters with long arrays (training points, weights, factors) replaced
/// by their length: what `-v` shows is the hyperparameters and the optimiser's report.
fn without_long_arrays(v: &serde_json::Value) -> serde_json::Value {
    use serde_json::Value;
    match v {
        Value::Array(a) if a.len() > 12 => Value::String(format!("[{} values]", a.len())),
        Value::Array(a) => Value::Array(a.iter().map(without_long_arrays).collect()),
        Value::Object(o) => Value::Object(
            o.iter()
                .map(|(k, x)| (k.clone(), without_long_arrays(x)))
                .collect(),
        ),
        other => other.clone(),
    }
}

fn load_model(path: &str) -> Result<(ModelFile, Model)> {
    ModelFile::load(path)
}

fn cmd_apply(a: &ApplyArgs, log: &Log) -> Result<()> {
    let (file, model) = load_model(&a.model)?;
    let (input, shown_data) = open_data(&a.data)?;
    let mut reader = a
        .columns
        .read
        .reader(
            input,
            shown_data,
            a.columns.for_model(&file),
            ReferenceColumn::default(),
        )
        .map_err(|e| ModelColumnsArgs::explain(&a.model, &file, e))?;
    let to_stdout = a.output.as_os_str() == "-";
    let shown = if to_stdout {
        STDOUT.to_string()
    } else {
        a.output.display().to_string()
    };
    let mut rows = 0usize;
    let bar = log.spinner("correcting rows");
    let progress = |n: usize| bar.set_position(n as u64);
    if to_stdout {
        // A pipe cannot be written atomically: a reader downstream sees rows as they come.
        let mut out = std::io::BufWriter::with_capacity(1 << 20, std::io::stdout().lock());
        rows = ops::apply_stream(&model, &mut reader, &mut out, shown_data, &shown, &progress)?;
        std::io::Write::flush(&mut out).map_err(|e| Error::io(&shown, e))?;
    } else {
        write_atomically(&a.output, |w| {
            rows = ops::apply_stream(&model, &mut reader, w, shown_data, &shown, &progress)?;
            Ok(())
        })?;
    }
    bar.finish_and_clear();
    warn_skipped(log, shown_data, reader.skipped());
    log.info(&format!(
        "corrected {rows} rows with the {} model; wrote {shown}",
        file.method.name(),
    ));
    Ok(())
}

/// How standard input and output are named in messages.
const STDIN: &str = "<stdin>";
const STDOUT: &str = "<stdout>";

/// The data file `path`, or standard input for `-`, buffered; and its name for messages.
fn open_data(path: &str) -> Result<(std::io::BufReader<Box<dyn std::io::Read + Send>>, &str)> {
    let (input, shown): (Box<dyn std::io::Read + Send>, &str) = if path == "-" {
        (Box::new(std::io::stdin()), STDIN)
    } else {
        let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        (Box::new(f), path)
    };
    Ok((std::io::BufReader::with_capacity(1 << 20, input), shown))
}

/// A whole data file, or standard input for `-`, read as `read` says. Warns of rows it
/// passed over, and, unless a field was given instead (`field_given`), of a reference
/// column not taken because its name carries a unit.
fn load_data(
    path: &str,
    columns: &VectorColumns,
    reference: ReferenceColumn,
    field_given: bool,
    read: &ReadArgs,
    log: &Log,
) -> Result<Dataset> {
    let (input, shown) = open_data(path)?;
    let ds = Dataset::from_data_reader(read.reader(input, shown, columns, reference)?)?;
    warn_skipped(log, shown, &ds.skipped);
    if let (None, false, ReferenceColumn::IfPresent(name)) = (&ds.b_ref, field_given, reference) {
        if let Some(lookalike) = reference_lookalike(&ds.header, name) {
            log.warn(&format!(
                "{shown}: no column `{name}`, so no reference; to take {lookalike} as the reference, give {} {lookalike}",
                read.options.reference_column
            ));
        }
    }
    Ok(ds)
}

impl ReferenceArgs {
    /// The column named with --reference-column, else `default` if the file has it.
    fn column_or<'a>(&'a self, default: &'a str) -> ReferenceColumn<'a> {
        match &self.reference_column {
            Some(name) => ReferenceColumn::Required(name),
            None => ReferenceColumn::IfPresent(default),
        }
    }

    /// The column named with --reference-column, else `b_ref` if the file has it.
    fn column(&self) -> ReferenceColumn<'_> {
        self.column_or(REFERENCE_COLUMN)
    }

    /// For a model's evaluation: by default the column it was trained against.
    fn column_for<'a>(&'a self, file: &'a ModelFile) -> ReferenceColumn<'a> {
        self.column_or(
            file.training
                .reference_column
                .as_deref()
                .unwrap_or(REFERENCE_COLUMN),
        )
    }
}

fn cmd_evaluate(a: &EvaluateArgs, log: &Log) -> Result<()> {
    let (file, model) = load_model(&a.model)?;
    let ds = a
        .columns
        .load(&a.data, &a.model, &file, &a.reference, log)?
        .rows(a.rows)?;
    if let (None, None, Some(f)) = (a.reference.field, &ds.b_ref, model.fitted_field()) {
        log.warn(&format!(
            "{}: no reference column and no --field: scored against F = {}, the field strength the model fitted, so the scores measure how constant the corrected magnitude is",
            ds.path,
            significant(f, 8)
        ));
    }
    let e = ops::evaluate(&model, &ds, a.reference.field)?;
    if a.json {
        print_json(&e)?;
    } else {
        print_out(&tamcal::tables::evaluation(&e))?;
    }
    Ok(())
}

fn cmd_compare(a: &CompareArgs, log: &Log) -> Result<()> {
    let ds = load_data(
        &a.data,
        &a.data_args.columns,
        a.data_args.reference.column(),
        a.data_args.reference.field.is_some(),
        &a.data_args.read,
        log,
    )?;
    let train = ds.rows(a.train.unwrap_or(RowRange::ALL))?;
    let field = a.data_args.reference.field;
    let other = &a.other;
    let (test, test_field) = match (&other.test_file, a.test) {
        (Some(path), _) => {
            let reference = match &other.test_reference_column {
                Some(name) => ReferenceColumn::Required(name),
                None => a.data_args.reference.column(),
            };
            let read = ReadArgs {
                header: other.test_header.clone(),
                options: OptionNames::TEST_FILE,
                ..a.data_args.read.clone()
            };
            let columns = other.test_columns.as_ref().unwrap_or(&a.data_args.columns);
            // A column named for the test file is its reference, whatever --field says
            // of DATA.
            let test_field = match other.test_reference_column {
                Some(_) => None,
                None => other.test_field.or(field),
            };
            let test = load_data(path, columns, reference, test_field.is_some(), &read, log)?;
            (test, test_field)
        }
        (None, Some(r)) => (ds.rows(r)?, field),
        (None, None) => (train.clone(), field),
    };
    if a.test.is_none() && other.test_file.is_none() {
        log.warn(
            "no --test or --test-file: scoring on the training rows, which flatters every method",
        );
    }
    let references =
        ops::comparison_references(&train, field, &test, test_field, other.test_file.is_some())?;
    if let Some(assumed) = &references.assumed {
        log.warn(&assumed.warning(&a.data, &test.path));
    }
    let mut base = FitSpec::default();
    base.gp.restarts = a.restarts;
    base.gp.seed = a.seed;
    let specs = ops::comparison_specs(&base);
    let bar = log.progress(specs.len() as u64, "fitting");
    let (cmp, failures) = ops::compare(
        &specs,
        TrainingData {
            readings: &train.readings,
            reference: Some(&references.train),
        },
        &test.readings,
        &references.test,
        &|done, _| bar.set_position(done as u64),
    )?;
    bar.finish_and_clear();
    for (spec, e) in &failures {
        log.warn(&format!(
            "{} {}: not fitted: {e}",
            spec.method.name(),
            spec.gp.kernel
        ));
    }
    // Each warning once, with the fits that gave it: six GP kernels warn alike.
    let mut warned: Vec<(&str, Vec<String>)> = Vec::new();
    for r in &cmp.results {
        let label = r.label();
        for w in &r.warnings {
            match warned.iter_mut().find(|(text, _)| text == w) {
                Some((_, labels)) => labels.push(label.clone()),
                None => warned.push((w, vec![label.clone()])),
            }
        }
    }
    for (text, labels) in warned {
        log.warn(&format!("{}: {text}", labels.join(", ")));
    }
    if a.json {
        print_json(&cmp)?;
    } else {
        print_out(&tamcal::tables::comparison(&cmp))?;
    }
    Ok(())
}

fn cmd_paper(a: &PaperArgs, log: &Log) -> Result<()> {
    let options = tamcal::paper::PaperOptions {
        seed: a.seed,
        seeds: a.seeds,
        restarts: a.restarts,
    };
    let bar = log.progress(2 * a.seeds.max(1) + 2, "paper");
    let results = tamcal::paper::run(&options, &|done, _, what| {
        bar.set_message(what.to_string());
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    if let Some(dir) = &a.out {
        let (html, figures) = tamcal::report::paper_report(&results)?;
        tamcal::report::write_report(dir, &html, &figures)?;
        let json = serde_json::to_string_pretty(&results).expect("serialisable");
        write_text(&dir.join("paper.json"), &json)?;
        log.info(&format!(
            "wrote {}, {} figures and paper.json",
            dir.join("report.html").display(),
            figures.len()
        ));
    }
    if a.json {
        print_json(&results)?;
    } else {
        print_out(&tamcal::tables::paper(&results))?;
    }
    Ok(())
}

fn cmd_report(a: &ReportArgs, log: &Log) -> Result<()> {
    let (file, model) = load_model(&a.model)?;
    let ds = a
        .columns
        .load(&a.data, &a.model, &file, &a.reference, log)?;
    let eval = ds.rows(a.rows)?;
    let field = a.reference.field;
    let eval_reference = ops::evaluation_reference(&eval, field, &model)?;
    let train_range = a.train.or_else(|| {
        (file.training.source == a.data)
            .then(|| file.training.row_range.parse().ok())
            .flatten()
    });
    let train = match train_range {
        Some(r) => {
            let t = ds.rows(r)?;
            match (t.reference(field)?, model.fitted_field()) {
                (Some(rf), _) => Some((t, rf)),
                // No reference at all: every method is judged against the constant field
                // this model fitted, i.e. by the spread of its corrected magnitude.
                (None, Some(f)) => {
                    let rf = vec![f; t.len()];
                    Some((t, rf))
                }
                (None, None) => {
                    log.warn(
                        "no reference for the training rows: the comparison of methods is left out",
                    );
                    None
                }
            }
        }
        None => None,
    };
    let bar = log.progress(1, "report");
    let (html, figures, _) = tamcal::report::model_report(&tamcal::report::ModelReportInput {
        model_path: &a.model,
        file: &file,
        model: &model,
        eval: &eval,
        eval_reference: &eval_reference,
        train: train.as_ref().map(|(t, r)| (t, r.clone())),
        unit: &a.unit,
    })?;
    bar.finish_and_clear();
    tamcal::report::write_report(&a.out, &html, &figures)?;
    log.info(&format!(
        "wrote {} and {} figures",
        a.out.join("report.html").display(),
        figures.len()
    ));
    Ok(())
}

fn cmd_bench(a: &BenchArgs, log: &Log) -> Result<()> {
    let options = tamcal::bench::BenchOptions {
        exact_sizes: a.exact.clone(),
        sparse_size: a.sparse_n,
        inducing: a.inducing,
        apply_rows: a.apply_rows,
        restarts: a.restarts,
        data_dir: a.data_dir.clone(),
    };
    let r = tamcal::bench::run(&options, &|what| log.info(what))?;
    if a.json {
        print_json(&r)?;
    } else {
        use std::fmt::Write;
        let mut text = format!("{} ({} cores)\n", r.machine.cpu, r.machine.cores);
        for f in &r.fits {
            let _ = writeln!(
                text,
                "fit {:<7} n = {:>6}{}: {:>9.4} s (median of {}), LML {:.2}, {} evaluations",
                f.kind,
                f.n,
                f.inducing.map_or(String::new(), |m| format!(", m = {m}")),
                f.seconds,
                f.repeats,
                f.lml,
                f.evaluations
            );
        }
        for p in &r.apply {
            let _ = writeln!(
                text,
                "apply {:<9} {} rows: {:.3} s, {:.0} rows/s",
                p.method, p.rows, p.seconds, p.rows_per_second
            );
        }
        print_out(&text)?;
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let log = Log {
        quiet: cli.quiet,
        verbose: cli.verbose,
    };
    let result = match &cli.command {
        Command::Simulate(a) => cmd_simulate(a, &log),
        Command::Fit(a) => cmd_fit(a, &log),
        Command::Apply(a) => cmd_apply(a, &log),
        Command::Evaluate(a) => cmd_evaluate(a, &log),
        Command::Compare(a) => cmd_compare(a, &log),
        Command::Paper(a) => cmd_paper(a, &log),
        Command::Report(a) => cmd_report(a, &log),
        Command::Bench(a) => cmd_bench(a, &log),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.is_broken_pipe() => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code() as u8)
        }
    }
}
