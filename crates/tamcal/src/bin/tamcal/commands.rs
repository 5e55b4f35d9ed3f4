//! Each command: read its files, call the library, print or write what it made.

use tamcal::calibrate::{Model, TrainingData};
use tamcal::dataset::{
    reference_lookalike, Dataset, OptionNames, ReferenceColumn, RowRange, VectorColumns,
};
use tamcal::error::{Error, Result};
use tamcal::io::{check_output_folder, check_output_path, write_atomically, write_text};
use tamcal::metrics::significant;
use tamcal::model_file::{readings_digest, ModelFile};
use tamcal::ops::{self, FitSpec};
use tamcal::simulate::{self, Field, Sensor};

use crate::args::*;
use crate::log::{warn_skipped, Log};

impl DataArgs {
    /// The whole data file `path`, read as these options say.
    fn load(&self, path: &str, log: &Log) -> Result<Dataset> {
        let reference = self.reference.column();
        let field_given = self.reference.field.is_some();
        load_data(path, &self.columns, reference, field_given, &self.read, log)
    }
}

impl ModelColumnsArgs {
    pub fn for_model<'a>(&'a self, file: &'a ModelFile) -> &'a VectorColumns {
        self.columns.as_ref().unwrap_or(&file.input_columns)
    }

    /// The whole data file `path`, read through these columns for the model `model_path`,
    /// its reference as `reference` says (by default the column the model was fitted
    /// against).
    pub fn load(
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
    pub fn explain(model: &str, file: &ModelFile, e: Error) -> Error {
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

/// Checks, before the work, that `path` can take the output, unless it is standard output.
fn check_output(path: &std::path::Path) -> Result<()> {
    if path.as_os_str() == "-" {
        Ok(())
    } else {
        check_output_path(path)
    }
}

fn print_json<T: serde::Serialize>(v: &T) -> Result<()> {
    print_out(&(serde_json::to_string_pretty(v).expect("serialisable") + "\n"))
}

pub fn cmd_simulate(a: &SimulateArgs, log: &Log) -> Result<()> {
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

pub fn cmd_fit(a: &FitArgs, log: &Log) -> Result<()> {
    check_output(&a.output)?;
    let ds = a.data_args.load(&a.data, log)?;
    let mut spec = FitSpec::with_method(a.method);
    if let Some(k) = &a.kernel {
        spec = spec.with_kernel(k);
    }
    spec.gp.restarts = a.search.restarts;
    spec.gp.seed = a.search.seed;
    spec.gp.sensor_noise = a.sensor_noise;
    if a.sensor_noise.is_some_and(|s| !(s >= 0.0 && s.is_finite())) {
        return Err(Error::Usage(
            "--sensor-noise must be a number ≥ 0 (0: no bound)".into(),
        ));
    }
    spec.base = a.base.base();
    spec.gp.inducing = a.inducing;
    spec.gp.optimize_inducing = a.optimize_inducing;
    if a.inducing == Some(0) {
        return Err(Error::Usage("--inducing must be at least 1".into()));
    }
    spec.robust = a.robust;
    spec.allow_low_coverage = a.allow_low_coverage;
    // The number of starts is known once the fit has chosen them; each report says it.
    let bar = log.progress(1, "fitting");
    let (file, model, fitted) = ops::fit_dataset(
        &ds,
        a.rows,
        a.data_args.reference.field,
        &spec,
        &|done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64)
        },
    )?;
    bar.finish_and_clear();
    for w in &fitted.warnings {
        log.warn(w);
    }
    for n in &fitted.notes {
        log.note(n);
    }
    if !file.rejected_rows.is_empty() {
        log.warn(&set_aside(&ds, &file.rejected_rows));
    }
    let kept = ops::kept_rows_metrics(
        &model,
        &ds,
        a.rows,
        a.data_args.reference.field,
        &fitted.rejected_rows,
    )?
    .map(|m| {
        (
            m.after.rmse,
            file.training.rows - fitted.rejected_rows.len(),
        )
    });
    let written = write_output(&a.output, &file.to_json())?;
    let summary = tamcal::tables::FitSummary {
        file: &file,
        model: &model,
        kept,
        written: &written,
        kernel_given: a.kernel.is_some(),
        inducing_given: a.inducing.is_some(),
    };
    for line in summary.lines() {
        log.info(&line);
    }
    log.detail(
        &serde_json::to_string_pretty(&without_long_arrays(&file.params)).unwrap_or_default(),
    );
    Ok(())
}

/// What `--robust` set aside, by line of the file (the model file keeps the data rows).
fn set_aside(ds: &Dataset, rows: &[usize]) -> String {
    const SHOWN: usize = 10;
    let lines: Vec<String> = rows
        .iter()
        .take(SHOWN)
        .map(|&i| {
            ds.lines
                .get(i)
                .map_or(format!("row {i}"), |l| l.to_string())
        })
        .collect();
    let more = match rows.len().saturating_sub(SHOWN) {
        0 => String::new(),
        k => format!(" and {k} more"),
    };
    match rows.len() {
        1 => format!(
            "--robust set aside 1 row as an outlier: line {} of {}",
            lines[0], ds.path
        ),
        n => format!(
            "--robust set aside {n} rows as outliers: lines {}{more} of {}",
            lines.join(", "),
            ds.path
        ),
    }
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

pub fn cmd_apply(a: &ApplyArgs, log: &Log) -> Result<()> {
    let (file, model) = load_model(&a.model)?;
    let (input, shown_data) = open_data(&a.data)?;
    let mut reader = a
        .columns
        .read
        .reader(
            input,
            shown_data,
            a.columns.for_model(&file),
            ReferenceColumn::Unread,
        )
        .map_err(|e| ModelColumnsArgs::explain(&a.model, &file, e))?;
    let to_stdout = a.output.as_os_str() == "-";
    let shown = if to_stdout {
        STDOUT.to_string()
    } else {
        a.output.display().to_string()
    };
    let mut summary = ops::ApplySummary::default();
    let bar = log.spinner("correcting rows");
    let progress = |n: usize| bar.set_position(n as u64);
    if to_stdout {
        // A pipe cannot be written atomically: a reader downstream sees rows as they come.
        let mut out = std::io::BufWriter::with_capacity(1 << 20, std::io::stdout().lock());
        summary = ops::apply_stream(
            &model,
            Some(&file.coverage),
            &mut reader,
            &mut out,
            shown_data,
            &shown,
            &progress,
        )?;
        std::io::Write::flush(&mut out).map_err(|e| Error::io(&shown, e))?;
    } else {
        write_atomically(&a.output, |w| {
            summary = ops::apply_stream(
                &model,
                Some(&file.coverage),
                &mut reader,
                w,
                shown_data,
                &shown,
                &progress,
            )?;
            Ok(())
        })?;
    }
    bar.finish_and_clear();
    warn_skipped(log, shown_data, reader.skipped());
    let mismatch = file
        .training
        .magnitude_range()
        .and_then(|r| ops::magnitude_mismatch(shown_data, summary.raw.mean(), r));
    let training_rmse = file.training_metrics.map(|m| m.after.rmse);
    // Readings in other units make the spread warning too; the units are what to fix.
    match mismatch.or_else(|| summary.warning(shown_data, training_rmse)) {
        Some(w) if summary.rows() > 0 => log.warn(&w),
        // Rows in other units point anywhere; of a model of this sensor, where, and in
        // what field.
        None => {
            let shift = match (model.field_gauge(), file.training.reference_range()) {
                (Some(gauge), Some(reference)) => {
                    ops::field_shift(&summary.gauged, gauge.residual_rms, reference)
                        .map(|text| format!("{shown_data}: {text}"))
                }
                _ => None,
            };
            let far = ops::far_attitudes_warning(shown_data, summary.far_rows, summary.rows());
            for w in [shift, far].into_iter().flatten() {
                log.warn(&w);
            }
        }
        _ => {}
    }
    let spread = |s: &tamcal::metrics::RunningSpread| {
        format!(
            "mean {}, standard deviation {}",
            significant(s.mean(), 8),
            significant(s.sd(), 5)
        )
    };
    // gpr's corrected mean stays near the rows' field even where its errors grow; what
    // the gauge reads is the field.
    let gauged = if summary.gauged.count() > 0 {
        format!(
            "\n  field gauge:       {} (the {} rows at training attitudes)",
            spread(&summary.gauged),
            summary.gauged.count()
        )
    } else {
        String::new()
    };
    log.info(&format!(
        "corrected {} rows with the {} model; wrote {shown}\n  magnitude as read: {}\n  corrected:         {}{gauged}",
        summary.rows(),
        file.method.name(),
        spread(&summary.raw),
        spread(&summary.corrected),
    ));
    Ok(())
}

/// How standard input and output are named in messages.
pub const STDIN: &str = "<stdin>";

pub const STDOUT: &str = "<stdout>";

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
    // --field replaces the file's reference (and excludes --reference-column), so the
    // column is passed over unread: its gaps are then no errors.
    let reference = if field_given {
        ReferenceColumn::Unread
    } else {
        reference
    };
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

/// Warns where the rows `ds` are far from the magnitudes `model` was fitted on, or else
/// where a `gpr` model reads them as recorded in another field, and where they point far
/// from its training attitudes.
fn warn_rows_unlike_model(log: &Log, ds: &Dataset, file: &ModelFile, model: &Model) {
    let range = file.training.magnitude_range();
    let shift = || {
        let reference = file.training.reference_range();
        ops::rows_field_shift(model, &file.coverage, reference, &ds.readings)
            .map(|text| format!("{}: {text}", ds.path))
    };
    warn_unlike_training(log, ds, range, &file.coverage, shift);
}

/// Warns where the rows `ds` average a magnitude far from the training readings' `range`
/// (where known), or else of what `field_shift` says and where they point far from the
/// training readings' `coverage`: rows in other units point anywhere, and the units are
/// what to fix.
fn warn_unlike_training(
    log: &Log,
    ds: &Dataset,
    range: Option<(f64, f64)>,
    coverage: &tamcal::coverage::Coverage,
    field_shift: impl Fn() -> Option<String>,
) {
    let mismatch = match (range, ops::mean_magnitude(&ds.readings)) {
        (Some(range), Some(mean)) => ops::magnitude_mismatch(&ds.path, mean, range),
        _ => None,
    };
    if let Some(w) = mismatch {
        log.warn(&w);
        return;
    }
    let far = coverage.far_readings(&ds.readings);
    let far = ops::far_attitudes_warning(&ds.path, far, ds.len());
    for w in [field_shift(), far].into_iter().flatten() {
        log.warn(&w);
    }
}

pub fn cmd_evaluate(a: &EvaluateArgs, log: &Log) -> Result<()> {
    let (file, model) = load_model(&a.model)?;
    let all = a
        .columns
        .load(&a.data, &a.model, &file, &a.reference, log)?;
    let ds = all.rows(a.rows)?;
    if let Some(trained) = file.training.rows_in(&all) {
        let evaluated = a.rows.resolve(all.len(), &all.path)?;
        if let Some(w) = ops::in_sample_warning(&all, trained, evaluated) {
            log.warn(&w);
        }
    }
    if let (None, None, Some(f)) = (a.reference.field, &ds.b_ref, model.fitted_field()) {
        // A vector model fitted against a reference takes its field from it.
        let what = match (file.training.reference_min, file.training.reference_max) {
            (Some(lo), Some(hi)) if tamcal::calibrate::constant_value(&[lo, hi]).is_some() => {
                "the reference of the model's training rows"
            }
            (Some(_), Some(_)) => "the mean reference of the model's training rows",
            _ => "the field strength the model fitted",
        };
        log.warn(&format!(
            "{}: no reference column and no --field: scored against F = {}, {what}, so the scores measure how constant the corrected magnitude is",
            ds.path,
            significant(f, 8)
        ));
    }
    warn_rows_unlike_model(log, &ds, &file, &model);
    let e = ops::evaluate(&model, &ds, a.reference.field)?;
    if e.after.rmse > e.before.rmse {
        log.warn(&format!(
            "{}: the model makes these rows worse (RMSE {} before, {} after): the usual causes are a model of another sensor, a sensor whose offsets moved since the fit, or a reference that is not these rows' field",
            ds.path,
            significant(e.before.rmse, 5),
            significant(e.after.rmse, 5),
        ));
    }
    if a.json {
        print_json(&e)?;
    } else {
        print_out(&tamcal::tables::evaluation(&e))?;
    }
    Ok(())
}

pub fn cmd_show(a: &ShowArgs) -> Result<()> {
    let (file, model) = load_model(&a.model)?;
    print_out(&tamcal::tables::model_description(&a.model, &file, &model))
}

pub fn cmd_field(a: &FieldArgs) -> Result<()> {
    use tamcal::geomag;
    let date = match &a.date {
        Some(text) => geomag::parse_date(text)?,
        None => geomag::today_utc()?,
    };
    let site = geomag::Site {
        latitude: a.lat,
        longitude: a.lon,
        height_m: a.height,
    };
    let field = geomag::main_field(&site, date, a.unit)?;
    if a.json {
        print_json(&field)
    } else if a.value {
        print_out(&format!("{:.*}\n", field.unit.decimals(), field.total))
    } else {
        print_out(&tamcal::tables::main_field_description(&field))
    }
}

pub fn cmd_compare(a: &CompareArgs, log: &Log) -> Result<()> {
    let ds = a.data_args.load(&a.data, log)?;
    let trained = a
        .train
        .unwrap_or(RowRange::ALL)
        .resolve(ds.len(), &ds.path)?;
    let train = ds.rows(trained.clone().into())?;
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
    match (a.test, &other.test_file) {
        (None, None) => log.warn(
            "no --test or --test-file: scoring on the training rows, which flatters every method",
        ),
        (Some(test_rows), None) => {
            if let Some(w) = ops::shared_test_rows_warning(
                &ds.path,
                trained.clone(),
                test_rows.resolve(ds.len(), &ds.path)?,
            ) {
                log.warn(&w);
            }
        }
        (_, Some(path)) => {
            // The same rows under another name (or the same file): known by their readings.
            let same = test.len() >= trained.end
                && readings_digest(&test.readings[trained.clone()])
                    == readings_digest(&train.readings);
            if same {
                log.warn(&format!(
                    "{path}: its rows {}:{} are the training rows: their scores are in-sample and flatter every method",
                    trained.start, trained.end
                ));
            }
        }
    }
    let references =
        ops::comparison_references(&train, field, &test, test_field, other.test_file.is_some())?;
    if let Some(assumed) = &references.assumed {
        log.warn(&assumed.warning(&a.data, &test.path));
    }
    // As evaluate says it of one model: the training rows are every method's. Rows of
    // DATA itself are in its units.
    let range = ops::magnitude_range(&train.readings).filter(|_| other.test_file.is_some());
    let coverage = tamcal::coverage::coverage(&train.readings, None);
    warn_unlike_training(log, &test, range, &coverage, || None);
    let mut base = FitSpec::default();
    base.gp.restarts = a.search.restarts;
    base.gp.seed = a.search.seed;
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
    for (text, labels) in cmp.warnings_by_text() {
        log.warn(&format!("{}: {text}", labels.join(", ")));
    }
    for (text, labels) in cmp.notes_by_text() {
        log.note(&format!("{}: {text}", labels.join(", ")));
    }
    if a.json {
        print_json(&cmp)?;
    } else {
        print_out(&tamcal::tables::comparison(&cmp))?;
    }
    Ok(())
}

pub fn cmd_paper(a: &PaperArgs, log: &Log) -> Result<()> {
    if let Some(dir) = &a.out {
        check_output_folder(dir)?;
    }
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

pub fn cmd_report(a: &ReportArgs, log: &Log) -> Result<()> {
    check_output_folder(&a.out)?;
    let (file, model) = load_model(&a.model)?;
    let ds = a
        .columns
        .load(&a.data, &a.model, &file, &a.reference, log)?;
    let eval = ds.rows(a.rows)?;
    warn_rows_unlike_model(log, &eval, &file, &model);
    let field = a.reference.field;
    let eval_reference = ops::evaluation_reference(&eval, field, &model)?;
    let trained = file.training.rows_in(&ds);
    let in_sample = match &trained {
        Some(trained) => {
            ops::in_sample_warning(&ds, trained.clone(), a.rows.resolve(ds.len(), &ds.path)?)
        }
        None => None,
    };
    if let Some(w) = &in_sample {
        log.warn(w);
    }
    let train_range = a.train.or_else(|| trained.map(RowRange::from));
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
        in_sample: in_sample.as_deref(),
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

pub fn cmd_bench(a: &BenchArgs, log: &Log) -> Result<()> {
    let options = tamcal::bench::BenchOptions {
        exact_sizes: a.exact.clone(),
        sparse_size: a.sparse_n,
        inducing: a.inducing,
        apply_rows: a.apply_rows,
        restarts: a.restarts,
        vector_sizes: a.vector.clone(),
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
        for v in &r.vector_fits {
            let _ = writeln!(
                text,
                "fit {:<9} n = {:>6}: {:>9.4} s (median of {}), residual {:.4}",
                v.method, v.n, v.seconds, v.repeats, v.residual_rms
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
