//! The command line: every command and option, as clap parses them.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

use tamcal::calibrate::Method;
use tamcal::dataset::{
    DataReader, OptionNames, ReferenceColumn, RowRange, VectorColumns, REFERENCE_COLUMN,
};
use tamcal::error::Result;
use tamcal::model_file::ModelFile;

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
pub struct Cli {
    // Listed after each command's own options, not among them.
    /// Print nothing on stderr but errors (no progress bar, no warnings).
    #[arg(short, long, global = true, display_order = 900)]
    pub quiet: bool,
    /// More detail on stderr (fitted hyperparameters, optimiser report).
    #[arg(short, long, global = true, action = clap::ArgAction::Count, display_order = 901)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Simulate readings of a sensor (the paper's Eq. 13; Table 1 by default).
    ///
    /// Example: tamcal simulate --samples 96 --seed 1 -o sim.csv
    Simulate(SimulateArgs),
    /// Fit a calibration model on a data file and save it as JSON.
    ///
    /// Example: tamcal fit sim.csv --method gpr --kernel rbf --rows :80 -o model.json
    Fit(FitArgs),
    /// Correct every row of a data file with a model: all input columns plus b_corr,
    /// b_std (its standard deviation) and, for vector methods, cx,cy,cz. Streams: any
    /// file size.
    ///
    /// Example: tamcal apply model.json sim.csv -o corrected.csv
    Apply(ApplyArgs),
    /// Errors of the magnitude before and after calibration against the reference.
    ///
    /// Score rows the model was not fitted on: on its own training rows (which it knows
    /// by their readings, in any file) the scores flatter it, and it warns.
    ///
    /// Example: tamcal evaluate model.json sim.csv --rows 80: --json
    Evaluate(EvaluateArgs),
    /// What a model file holds: the rows it was fitted on, how well, its parameters with
    /// their standard errors, and what its fit warned of.
    ///
    /// Example: tamcal show model.json
    Show(ShowArgs),
    /// Fit every method and kernel on the same split and compare them (the paper's Table 3).
    ///
    /// Example: tamcal compare sim.csv --train :80 --test 80:
    Compare(CompareArgs),
    /// Reproduce the paper's experiments on built-in simulated data, beside its numbers.
    ///
    /// Example: tamcal paper --seed 1 --out paper-report
    Paper(PaperArgs),
    /// Time fits (GP: exact n = 96, 1000, 2000, sparse n = 100 000; vector models: n = 1000, 100 000) and apply throughput.
    ///
    /// Example: tamcal bench --json --data-dir target/bench-data
    Bench(BenchArgs),
    /// Write an HTML report with the paper's figures for a model on a data file.
    ///
    /// Example: tamcal report model.json data.csv --rows 80: --out report
    Report(ReportArgs),
    /// The Earth's main field at a place and date (World Magnetic Model), to give as
    /// --field where no scalar magnetometer measured it.
    ///
    /// Its total intensity is known to about 138 nT (the model's global 1σ); the crust,
    /// buildings and vehicles add fields of their own, which only a measurement on the
    /// site shows. It sets the level the corrected magnitude is brought to, not its spread.
    ///
    /// Example: tamcal fit log.csv --method ellipsoid --field "$(tamcal field --lat 52.21 --lon 0.09 --unit uT --value)" -o model.json
    Field(FieldArgs),
}

#[derive(Args)]
pub struct SimulateArgs {
    /// Number of readings (attitudes uniform on the sphere).
    #[arg(long, default_value_t = 96)]
    pub samples: usize,
    /// Seed of the attitudes and the noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output CSV (bx,by,bz,b_ref,tx,ty,tz; `-`: standard output).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Noise standard deviation per axis.
    #[arg(long, default_value_t = 1.0)]
    pub noise: f64,
    /// True field magnitude.
    #[arg(long, default_value_t = 50_000.0, conflicts_with = "field_range")]
    pub field: f64,
    /// A different field magnitude on every row, uniform in LO:HI (e.g. 45000:55000).
    #[arg(long, value_name = "LO:HI")]
    pub field_range: Option<String>,
    /// Zero offset z.
    #[arg(
        long,
        value_name = "X,Y,Z",
        default_value = "40,-9,194",
        allow_hyphen_values = true
    )]
    pub offset: String,
    /// Scale factors (diagonal of S).
    #[arg(long, value_name = "X,Y,Z", default_value = "1.005,1.005,0.999")]
    pub scale: String,
    /// Non-orthogonality: the upper entries of N.
    #[arg(
        long,
        value_name = "XY,XZ,YZ",
        default_value = "-0.0088,-0.0031,0.0171",
        allow_hyphen_values = true
    )]
    pub nonorth: String,
    /// Cubic per-axis error K3·F·(Bg/F)³ with F = 50 000.
    #[arg(
        long,
        value_name = "K3",
        default_value_t = 0.0,
        allow_hyphen_values = true
    )]
    pub nonlinear: f64,
}

/// Where the reference magnitude comes from: the `b_ref` column by default.
#[derive(Args, Clone)]
pub struct ReferenceArgs {
    /// Reference field magnitude for every row, in the data's units (instead of a reference column).
    #[arg(
        long,
        allow_hyphen_values = true,
        conflicts_with = "reference_column",
        value_parser = positive_field
    )]
    pub field: Option<f64>,
    /// The column holding each row's reference magnitude [default: b_ref, if the file has it].
    #[arg(long, value_name = "NAME")]
    pub reference_column: Option<String>,
}

/// A reference field strength: a positive number, in the data's units.
pub fn positive_field(s: &str) -> std::result::Result<f64, String> {
    match s.parse::<f64>() {
        Ok(f) if f > 0.0 && f.is_finite() => Ok(f),
        Ok(_) => Err("the reference field must be a positive number in the data's units".into()),
        Err(e) => Err(format!(
            "{e}: the reference field is a number in the data's units"
        )),
    }
}

#[derive(Args, Clone)]
pub struct DataArgs {
    #[command(flatten)]
    pub reference: ReferenceArgs,
    /// The three columns holding the vector.
    #[arg(long, value_name = "X,Y,Z", default_value = "bx,by,bz")]
    pub columns: VectorColumns,
    #[command(flatten)]
    pub read: ReadArgs,
}

/// The methods a hybrid can start from: the vector models, or one chosen from the rows.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum HybridBase {
    /// cubic where the rows show a cubic error on the sensor's axes plainly (F of its
    /// cubic terms at about their 0.1 % point, and a quarter of what linear9 leaves taken
    /// by them; from 20 rows, over most of the sphere), ellipsoid otherwise.
    Auto,
    /// B̂ = A(Bs − b), A symmetric positive definite (what magcal, ArduPilot, PX4 fit).
    Ellipsoid,
    /// The paper's own sensor model: offset, scale and non-orthogonality (Eq. 13).
    Linear9,
    /// linear9 with a per-axis cubic transfer error, which carries a non-linear sensor's
    /// correction to other field strengths.
    Cubic,
}

impl HybridBase {
    pub fn base(self) -> tamcal::calibrate::HybridBase {
        use tamcal::calibrate::HybridBase::{Auto, Given};
        match self {
            HybridBase::Auto => Auto,
            HybridBase::Ellipsoid => Given(Method::Ellipsoid),
            HybridBase::Linear9 => Given(Method::Linear9),
            HybridBase::Cubic => Given(Method::Cubic),
        }
    }
}

/// How a data file is read: the names of its columns if it has no header line, and
/// what to do with rows that cannot be read.
#[derive(Args, Clone)]
pub struct ReadArgs {
    /// For a file without a header line: the names of its columns, in order (e.g.
    /// bx,by,bz or t,bx,by,bz,b_ref); its first line that is not a comment is then data
    #[arg(long, value_name = "NAMES")]
    pub header: Option<HeaderNames>,
    /// Pass over rows that cannot be read (a logger's truncated last line, a value that
    /// is not a number), with a warning that counts them and names the first, instead of
    /// stopping at the first
    #[arg(long)]
    pub skip_bad_rows: bool,
    /// The options errors point to: those of a command's data file, or of `compare`'s
    /// test file.
    #[arg(skip)]
    pub options: OptionNames,
}

impl ReadArgs {
    pub fn names(&self) -> Option<&[String]> {
        self.header.as_ref().map(|h| h.0.as_slice())
    }

    /// A reader of `input` (named `shown` in messages) with these settings.
    pub fn reader<R: std::io::BufRead>(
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

/// Column names, comma-separated, each given once.
#[derive(Clone)]
pub struct HeaderNames(pub Vec<String>);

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
pub struct ModelColumnsArgs {
    /// The three columns holding the vector, in the order of the model's axes, for a file
    /// whose columns are named or ordered differently [default: the columns the model was
    /// fitted on]
    #[arg(long, value_name = "X,Y,Z")]
    pub columns: Option<VectorColumns>,
    #[command(flatten)]
    pub read: ReadArgs,
}

/// How a GP's hyperparameters are searched for.
#[derive(Args)]
pub struct SearchArgs {
    /// Random restarts of each GP's hyperparameter search [default: 2 for an exact fit of
    /// at most 500 rows or of gpr without a noise bound; 0 otherwise]
    #[arg(long)]
    pub restarts: Option<usize>,
    /// Seed of the random restarts.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

#[derive(Args)]
pub struct FitArgs {
    /// Data file (CSV with a header, or see --header; `-`: standard input).
    pub data: String,
    /// Calibration method.
    #[arg(long, value_enum, default_value = "gpr")]
    pub method: Method,
    /// GP kernel: rbf, rbf-ard, matern12, matern32, matern52, rq, gamma-exp, linear, poly2 … poly9, joined by + or * [default: rbf for gpr; for hybrid `auto`: rbf+poly3+poly4 where the rows have a reference, rbf where the field is fitted].
    #[arg(long)]
    pub kernel: Option<String>,
    /// Training rows START:END (0-based, END exclusive), e.g. :80; a bound may count from
    /// the end (-16) or be a share of the rows (:70%).
    #[arg(long, default_value = ":", allow_hyphen_values = true)]
    pub rows: RowRange,
    #[command(flatten)]
    pub data_args: DataArgs,
    #[command(flatten)]
    pub search: SearchArgs,
    /// Lower bound of the GP noise σ: the readings' noise, in their units (gpr's default: estimated from the residual of an ellipsoid fit, less its part that varies by direction; the hybrid's: no bound; 0: no bound).
    #[arg(long)]
    pub sensor_noise: Option<f64>,
    /// Parametric base of the hybrid.
    #[arg(long, value_enum, default_value = "auto")]
    pub base: HybridBase,
    /// Sparse GP with M inducing points (default: exact up to 2000 training rows, 256
    /// inducing points above; for a hybrid whose GP reads the direction alone, as it does
    /// in a steady field, above 1000).
    #[arg(long, value_name = "M")]
    pub inducing: Option<usize>,
    /// Move the sparse GP's inducing points to maximise its bound (slower: every point's
    /// coordinates join the search).
    #[arg(long)]
    pub optimize_inducing: bool,
    /// Set outliers aside (Huber then Tukey weights; for gpr, rows an ellipsoid fit rejects).
    #[arg(long)]
    pub robust: bool,
    /// Fit a simpler model (offset and one gain) instead of refusing when coverage is low.
    #[arg(long)]
    pub allow_low_coverage: bool,
    /// Output model file (`-`: standard output).
    #[arg(short, long)]
    pub output: PathBuf,
}

#[derive(Args)]
pub struct ApplyArgs {
    /// Model file written by `tamcal fit`.
    pub model: String,
    /// The readings to correct (CSV with a header, or see --header; `-`: standard input).
    pub data: String,
    /// Where to write them (`-`: standard output, as the rows are corrected).
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub columns: ModelColumnsArgs,
}

#[derive(Args)]
pub struct EvaluateArgs {
    /// Model file written by `tamcal fit`.
    pub model: String,
    /// Data file (CSV with a header, or see --header; `-`: standard input).
    pub data: String,
    /// Rows to evaluate, e.g. 80:, -16: (the last 16) or 70%:.
    #[arg(long, default_value = ":", allow_hyphen_values = true)]
    pub rows: RowRange,
    #[command(flatten)]
    pub reference: ReferenceArgs,
    #[command(flatten)]
    pub columns: ModelColumnsArgs,
    /// Print {"rows", "before", "after"} as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct FieldArgs {
    /// Latitude in degrees, north positive (WGS 84).
    #[arg(long, allow_hyphen_values = true)]
    pub lat: f64,
    /// Longitude in degrees, east positive (-180 to 180, or 0 to 360).
    #[arg(long, allow_hyphen_values = true)]
    pub lon: f64,
    /// Height above the WGS 84 ellipsoid, in metres. The height above sea level will do:
    /// the two differ by at most ~110 m, which moves the field by ~3 nT (a dipole field
    /// falls as 1/r³: 3 · 110 m / 6 371 km of it).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub height: f64,
    /// The day of the recording, as YYYY-MM-DD or a decimal year (2026.5); today (UTC)
    /// by default.
    #[arg(long)]
    pub date: Option<String>,
    /// The unit of the data the field will be the reference of: nT, uT, mG or G.
    #[arg(long, default_value = "nT")]
    pub unit: tamcal::geomag::FluxUnit,
    /// Print the field as JSON.
    #[arg(long, conflicts_with = "value")]
    pub json: bool,
    /// Print the total intensity alone, for --field "$(tamcal field … --value)".
    #[arg(long)]
    pub value: bool,
}

#[derive(Args)]
pub struct ShowArgs {
    /// Model file written by `tamcal fit`.
    pub model: String,
}

#[derive(Args)]
pub struct CompareArgs {
    /// Data file (CSV with a header, or see --header; `-`: standard input).
    pub data: String,
    /// Training rows, e.g. :80 or :70%; without it every row of DATA trains.
    #[arg(long, allow_hyphen_values = true)]
    pub train: Option<RowRange>,
    /// Test rows of DATA, e.g. 80:, 70%: or -16: (the last 16).
    #[arg(long, conflicts_with = "test_file", allow_hyphen_values = true)]
    pub test: Option<RowRange>,
    #[command(flatten)]
    pub other: TestFileArgs,
    #[command(flatten)]
    pub data_args: DataArgs,
    #[command(flatten)]
    pub search: SearchArgs,
    /// Print the comparison as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `compare`'s test file: read as DATA is, but for what these options say.
#[derive(Args)]
pub struct TestFileArgs {
    /// Test on every row of another file: a second recording of the same sensor, perhaps
    /// in another field.
    #[arg(long)]
    pub test_file: Option<String>,
    /// The vector's columns in the test file, in the order of DATA's [default: those of
    /// --columns]
    #[arg(long, value_name = "X,Y,Z", requires = "test_file")]
    pub test_columns: Option<VectorColumns>,
    /// For a test file without a header line: the names of its columns, in order
    /// (--header describes DATA only)
    #[arg(long, value_name = "NAMES", requires = "test_file")]
    pub test_header: Option<HeaderNames>,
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
    pub test_field: Option<f64>,
    /// The test file's column holding each row's reference magnitude [default: that of
    /// --reference-column, else b_ref if the file has it]
    #[arg(long, value_name = "NAME", requires = "test_file")]
    pub test_reference_column: Option<String>,
}

#[derive(Args)]
pub struct PaperArgs {
    /// Also write paper.json, report.html and the figures (SVG) to this directory.
    #[arg(short = 'o', long)]
    pub out: Option<PathBuf>,
    /// Print every result as JSON instead of tables.
    #[arg(long)]
    pub json: bool,
    /// First seed; the tables over seeds use SEED .. SEED + SEEDS.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Number of seeds of the protocol tables.
    #[arg(long, default_value_t = 10)]
    pub seeds: u64,
    /// Random restarts of each GP fit.
    #[arg(long, default_value_t = 2)]
    pub restarts: usize,
}

#[derive(Args)]
pub struct BenchArgs {
    /// Print the timings as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also write the fit data (fit_<n>.csv) here, for bench/sklearn_bench.py.
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Random restarts of each exact fit (scikit-learn's n_restarts_optimizer).
    #[arg(long, default_value_t = 0)]
    pub restarts: usize,
    /// Rows of the sparse fit (0 to skip).
    #[arg(long, default_value_t = 100_000)]
    pub sparse_n: usize,
    /// Inducing points of the sparse fit.
    #[arg(long, default_value_t = 256)]
    pub inducing: usize,
    /// Rows of the apply timing (0 to skip).
    #[arg(long, default_value_t = 1_000_000)]
    pub apply_rows: usize,
    /// Sizes of the exact fits, comma-separated (0: none).
    #[arg(long, default_value = "96,1000,2000", value_delimiter = ',')]
    pub exact: Vec<usize>,
    /// Sizes of the ellipsoid, linear9 and cubic fits, comma-separated (0: none).
    #[arg(long, default_value = "1000,100000", value_delimiter = ',')]
    pub vector: Vec<usize>,
}

#[derive(Args)]
pub struct ReportArgs {
    /// Model file written by `tamcal fit`.
    pub model: String,
    /// Data file (CSV with a header, or see --header; `-`: standard input).
    pub data: String,
    /// Directory for report.html and the figures.
    #[arg(short = 'o', long)]
    pub out: PathBuf,
    /// Rows of DATA to evaluate and plot, e.g. 80: or 70%:.
    #[arg(long, default_value = ":", allow_hyphen_values = true)]
    pub rows: RowRange,
    /// Rows of DATA every method is fitted on for the comparison (default: the model's own
    /// training rows when DATA is its training file; otherwise no comparison).
    #[arg(long, allow_hyphen_values = true)]
    pub train: Option<RowRange>,
    #[command(flatten)]
    pub reference: ReferenceArgs,
    #[command(flatten)]
    pub columns: ModelColumnsArgs,
    /// Unit of the data, for axis labels (nT, µT, G, counts …). tamcal cannot tell it
    /// from the numbers, so without it the axes say "data units".
    #[arg(long, default_value = "data units")]
    pub unit: String,
}

impl ReferenceArgs {
    /// The column named with --reference-column, else `default` if the file has it.
    pub fn column_or<'a>(&'a self, default: &'a str) -> ReferenceColumn<'a> {
        match &self.reference_column {
            Some(name) => ReferenceColumn::Required(name),
            None => ReferenceColumn::IfPresent(default),
        }
    }

    /// The column named with --reference-column, else `b_ref` if the file has it.
    pub fn column(&self) -> ReferenceColumn<'_> {
        self.column_or(REFERENCE_COLUMN)
    }

    /// For a model's evaluation: by default the column it was trained against.
    pub fn column_for<'a>(&'a self, file: &'a ModelFile) -> ReferenceColumn<'a> {
        self.column_or(
            file.training
                .reference_column
                .as_deref()
                .unwrap_or(REFERENCE_COLUMN),
        )
    }
}
