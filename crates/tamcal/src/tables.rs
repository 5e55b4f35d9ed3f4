//! Human-readable tables (the CLI prints them; `--json` prints the structures instead).

use std::fmt::Write;

use crate::calibrate::{EllipsoidMode, Model, VectorModel};
use crate::geomag::MainField;
use crate::linalg::Mat3;
use crate::metrics::{significant, Metrics};
use crate::model_file::ModelFile;
use crate::ops::{Comparison, Evaluation};
use crate::paper::{reference, PaperResults};

/// The width of the label column, which labels longer than it widen.
const LABEL_WIDTH: usize = 24;

/// Five significant digits, whatever the data's unit.
fn metrics_line(width: usize, label: &str, m: &Metrics) -> String {
    let v = |x: f64| significant(x, 5);
    format!(
        "{label:<width$} {:>11} {:>11} {:>11} {:>11} {:>11}",
        v(m.mae),
        v(m.rmse),
        v(m.mape),
        v(m.p2p),
        v(m.max_abs)
    )
}

fn metrics_header(width: usize, first: &str) -> String {
    format!(
        "{first:<width$} {:>11} {:>11} {:>11} {:>11} {:>11}",
        "MAE", "RMSE", "MAPE %", "p2p", "max |e|"
    )
}

/// Three decimals, or three significant digits for values too small for that (a
/// collapsed fit's error of 3e-4 must not print as 0.000).
fn short(v: f64) -> String {
    if v != 0.0 && v.abs() < 0.01 {
        format!("{v:.2e}")
    } else {
        format!("{v:.3}")
    }
}

/// Values with `digits` significant digits each, all in e-notation where the largest is
/// below 0.01 (cubic coefficients of 1e-3 would otherwise be mostly zeros), so that the
/// values of one line read alike.
fn values(v: &[f64], digits: i32) -> String {
    let largest = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let small = largest > 0.0 && largest < 0.01;
    v.iter()
        .map(|&x| {
            if small {
                format!("{x:.*e}", (digits - 1) as usize)
            } else {
                significant(x, digits)
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Three values, five significant digits each, and their standard errors where known.
fn triple(v: [f64; 3], se: Option<[f64; 3]>) -> String {
    match se {
        Some(se) if se.iter().all(|x| x.is_finite()) => {
            format!("{} (± {})", values(&v, 5), values(&se, 2))
        }
        _ => values(&v, 5),
    }
}

/// N's three entries above its diagonal (xy, xz, yz).
fn above_diagonal(n: &Mat3) -> [f64; 3] {
    [n[0][1], n[0][2], n[1][2]]
}
/// What `fit` says of a fit it saved, beside its warnings and notes.
pub struct FitSummary<'a> {
    pub file: &'a ModelFile,
    pub model: &'a Model,
    /// With `--robust`: the training RMSE on the rows kept, and how many.
    pub kept: Option<(f64, usize)>,
    /// Where the model file went, as the user should read it.
    pub written: &'a str,
    /// Whether the command line chose the kernel, and the inducing points: a default
    /// is named with the option that changes it.
    pub kernel_given: bool,
    pub inducing_given: bool,
}

impl FitSummary<'_> {
    /// One line each: the rows, coverage and training RMSE; the fitted parameters; the
    /// GP's noise, default kernel and inducing points.
    pub fn lines(&self) -> Vec<String> {
        let (file, model) = (self.file, self.model);
        let mut out = Vec::new();
        let kept = self.kept.map_or(String::new(), |(rmse, rows)| {
            format!(" ({} on the {rows} rows kept)", significant(rmse, 5))
        });
        let written = self.written;
        let cov = 100.0 * file.coverage.fraction;
        let rows = match model.repeated_rows() {
            0 => format!("{} rows", file.training.rows),
            k => format!(
                "{} rows, {k} of them repeats that its GP counted once",
                file.training.rows
            ),
        };
        out.push(match &file.training_metrics {
            Some(m) => format!(
                "fitted {} on {rows} (coverage {cov:.0} % of the sphere): training RMSE {} → {}{kept}; wrote {written}",
                file.method.name(),
                significant(m.before.rmse, 5),
                significant(m.after.rmse, 5),
            ),
            None => format!("fitted {} on {rows}; wrote {written}", file.method.name()),
        });
        let parameters = vector_parameters(model);
        let indent = match (model, parameters.is_empty()) {
            (Model::Hybrid(m), false) => {
                out.push(format!("  its {} base:", m.base_method.name()));
                "    "
            }
            _ => "  ",
        };
        out.extend(parameters.into_iter().map(|line| format!("{indent}{line}")));
        if let Model::Gpr(g) = model {
            let bound = match g.sensor_noise.sigma {
                Some(s) => format!(
                    "bounded below by the sensor noise {} ({}){}",
                    significant(s, 4),
                    g.sensor_noise.source.describe(),
                    if g.sensor_noise.active {
                        ", which it reached"
                    } else {
                        ""
                    }
                ),
                None => "unbounded".into(),
            };
            out.push(format!(
                "GP noise σ {}, {bound}",
                significant(g.noise_std, 4)
            ));
        }
        if let (Model::Hybrid(_), false) = (model, self.kernel_given) {
            let rows = if file.training.reference_min.is_some() {
                "have a reference"
            } else {
                "have none (the field strength is fitted)"
            };
            out.push(format!(
                "GP kernel {}, the hybrid's where the training rows {rows}; --kernel chooses another",
                model.kernel().unwrap_or_default().replace("const*", "")
            ));
        }
        if let (Some(m), Some(limit), false) =
            (model.inducing(), model.exact_limit(), self.inducing_given)
        {
            out.push(format!(
                "GP sparse, with {m} inducing points (the default above {limit} training rows); --inducing M chooses another number (M ≥ the rows: exact)"
            ));
        }
        if let Some((m, o)) = model.inducing_optimization() {
            // At the cap the bound may still be rising, if slowly: on 5 000 rows with 64
            // points, 200 iterations reached 3553.0 of the 3554.0 that 861 did, with the
            // same held-out RMSE to four digits.
            let stopped = match o.termination {
                gp::Termination::MaxIterations | gp::Termination::MaxEvaluations => format!(
                    ", where the search's limit stopped it after {} iterations, the bound perhaps still rising",
                    o.iterations
                ),
                _ => String::new(),
            };
            out.push(format!(
                "moved the {m} inducing points: bound {} → {} in {} evaluations{stopped}",
                significant(o.bound_before, 8),
                significant(model.lml().unwrap_or(f64::NAN), 8),
                o.evaluations
            ));
        }
        out
    }
}

/// The fitted parameters of a vector model, a hybrid's base included, one line each, as
/// `fit` prints them: the ellipsoid's hard-iron offset and soft-iron matrix (what
/// firmware takes, as magcal's `b` and `A`), or the terms of the paper's Eq. 13. None
/// for `gpr`, which has no vector model.
pub fn vector_parameters(model: &Model) -> Vec<String> {
    match model {
        Model::Ellipsoid(m) => {
            let se = m.stderr.as_ref();
            let rows = m.matrix.map(|r| r.map(|x| significant(x, 5)).join(", "));
            let mut lines = vec![
                format!(
                    "hard-iron offset b: {}",
                    triple(m.offset, se.map(|s| s.offset))
                ),
                format!(
                    "soft-iron matrix A: [{}], corrected = A·(reading − b)",
                    rows.join("; ")
                ),
            ];
            if m.mode == EllipsoidMode::UnknownField {
                let se = m.stderr.as_ref().and_then(|s| s.field);
                lines.push(format!(
                    "field strength fitted: {}{} (det A = 1, so in the sensor's own gain; --field F calibrates to F, which `tamcal field` gives for a place and date)",
                    significant(m.field, 6),
                    se.map_or(String::new(), |s| format!(" ± {}", significant(s, 2)))
                ));
            }
            lines.extend(magnitude_std_line(m));
            lines
        }
        Model::Linear9(m) => {
            let se = m.stderr.as_ref();
            let mut lines = eq13_lines(
                [m.offset, m.scale, above_diagonal(&m.nonorthogonality)],
                se.map(|s| [s.offset, s.scale, above_diagonal(&s.nonorthogonality)]),
            );
            lines.extend(magnitude_std_line(m));
            lines
        }
        Model::Cubic(m) => {
            let se = m.stderr.as_ref();
            let mut lines = eq13_lines(
                [m.offset, m.scale, above_diagonal(&m.nonorthogonality)],
                se.map(|s| [s.offset, s.scale, above_diagonal(&s.nonorthogonality)]),
            );
            lines.push(format!("cubic c: {}", triple(m.cubic, se.map(|s| s.cubic))));
            lines.extend(magnitude_std_line(m));
            lines
        }
        Model::Hybrid(m) => m
            .base_model()
            .map(|base| vector_parameters(&base))
            .unwrap_or_default(),
        Model::Gpr(_) => Vec::new(),
    }
}

/// How far the error of a vector model's parameters moves its corrected magnitude over
/// the sphere, where the model holds their covariance: on part of the sphere, far more
/// away from the attitudes recorded than near them.
fn magnitude_std_line(model: &dyn VectorModel) -> Option<String> {
    let (least, most) = model.magnitude_std_over_sphere()?;
    Some(format!(
        "their error moves the corrected magnitude by {} to {} (1σ) over the sphere of directions, least near the attitudes recorded",
        significant(least, 2),
        significant(most, 2)
    ))
}

/// Eq. 13's offset z, scale S and non-orthogonality N (above its diagonal).
fn eq13_lines(values: [[f64; 3]; 3], se: Option<[[f64; 3]; 3]>) -> Vec<String> {
    ["offset z", "scale S", "non-orthogonality N xy, xz, yz"]
        .iter()
        .enumerate()
        .map(|(k, name)| format!("{name}: {}", triple(values[k], se.map(|s| s[k]))))
        .collect()
}

pub fn evaluation(e: &Evaluation) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{} rows", e.rows);
    let _ = writeln!(s, "{}", metrics_header(LABEL_WIDTH, ""));
    let _ = writeln!(s, "{}", metrics_line(LABEL_WIDTH, "before", &e.before));
    let _ = writeln!(s, "{}", metrics_line(LABEL_WIDTH, "after", &e.after));
    if let Some(w) = e.within_two_std {
        let _ = writeln!(s, "{}", within_two_std_sentence(w));
    }
    s
}

/// What `tamcal show` prints of a model file: what it was fitted on and how well, its
/// parameters with their standard errors, and what its fit warned of.
pub fn model_description(path: &str, file: &ModelFile, model: &Model) -> String {
    let mut s = String::new();
    let t = &file.training;
    let gp = match (model.kernel(), model.inducing()) {
        (None, _) => String::new(),
        (Some(k), None) => format!(", kernel {}, exact GP", k.replace("const*", "")),
        (Some(k), Some(m)) => format!(
            ", kernel {}, sparse GP with {m} inducing points",
            k.replace("const*", "")
        ),
    };
    let _ = writeln!(
        s,
        "{path}: {} model{gp}, written by tamcal {} (model file version {})",
        file.method.name(),
        file.tamcal_version,
        file.version
    );
    let _ = writeln!(
        s,
        "trained on {} rows (rows {}) of {}, columns {}",
        t.rows, t.row_range, t.source, file.input_columns
    );
    let _ = writeln!(s, "reference: {}", t.reference);
    let c = &file.coverage;
    let _ = writeln!(
        s,
        "coverage: {:.0} % of the sphere ({} of {} cells)",
        100.0 * c.fraction,
        c.occupied_cells,
        c.cells
    );
    if let Some((least, most)) = t.magnitude_range() {
        let _ = writeln!(
            s,
            "|Bs| as read on the training rows: {} to {} (apply and evaluate warn of readings far outside)",
            significant(least, 5),
            significant(most, 5)
        );
    }
    if let Some(gauge) = model.field_gauge() {
        let _ = writeln!(
            s,
            "field gauge: an ellipsoid fitted on the training rows, misfit {} RMS, by which apply, evaluate and report read the field of the rows they correct and warn where it is not the training one",
            significant(gauge.residual_rms, 5)
        );
    }
    if let Some(lml) = file.log_marginal_likelihood {
        let _ = writeln!(
            s,
            "log marginal likelihood of the GP: {}",
            significant(lml, 8)
        );
    }
    if let Some(m) = &file.training_metrics {
        let against = match model.fitted_field() {
            Some(f) if t.reference_min.is_none() => {
                format!(", against the field strength fitted, {}", significant(f, 6))
            }
            _ => String::new(),
        };
        let _ = writeln!(s, "\non the training rows{against}:");
        let _ = writeln!(s, "{}", metrics_header(LABEL_WIDTH, ""));
        let _ = writeln!(s, "{}", metrics_line(LABEL_WIDTH, "before", &m.before));
        let _ = writeln!(s, "{}", metrics_line(LABEL_WIDTH, "after", &m.after));
    }
    let _ = writeln!(s, "\nparameters (value ± standard error):");
    if let Some(scales) = crate::report::hyperparameter_scales(model) {
        let _ = writeln!(s, "  {scales}");
    }
    write_rows(&mut s, &crate::report::parameter_rows(model));
    if let Model::Hybrid(h) = model {
        match h.base_model() {
            Ok(base) => {
                let _ = writeln!(s, "\nits {} base:", h.base_method.name());
                write_rows(&mut s, &crate::report::parameter_rows(&base));
            }
            Err(e) => {
                let _ = writeln!(s, "\nits {} base cannot be read: {e}", h.base_method.name());
            }
        }
    }
    if !file.warnings.is_empty() {
        let _ = writeln!(s, "\nits fit warned:");
        for w in &file.warnings {
            let _ = writeln!(s, "  {w}");
        }
    }
    if !file.rejected_rows.is_empty() {
        let shown: Vec<String> = file
            .rejected_rows
            .iter()
            .take(10)
            .map(|r| r.to_string())
            .collect();
        let more = file.rejected_rows.len().saturating_sub(10);
        let _ = writeln!(
            s,
            "\n--robust set aside {} (data rows, 0-based: {}{})",
            match file.rejected_rows.len() {
                1 => "1 training row".to_string(),
                n => format!("{n} training rows"),
            },
            shown.join(", "),
            if more > 0 {
                format!(" and {more} more")
            } else {
                String::new()
            }
        );
    }
    s
}

/// Two columns, the names padded to the longest.
fn write_rows(s: &mut String, rows: &[Vec<String>]) {
    // A combining mark (the hat of B̂) takes no column of its own.
    let width_of = |t: &str| {
        t.chars()
            .filter(|c| !('\u{0300}'..='\u{036f}').contains(c))
            .count()
    };
    let width = rows.iter().map(|r| width_of(&r[0])).max().unwrap_or(0);
    for r in rows {
        let pad = width - width_of(&r[0]);
        let _ = writeln!(s, "  {}{}  {}", r[0], " ".repeat(pad), r[1..].join(" "));
    }
}

/// What the share of rows within ±2 `b_std` says, for `evaluate` and the report.
pub fn within_two_std_sentence(share: f64) -> String {
    format!(
        "The reference lies within ±2 b_std of the corrected magnitude on {:.1} % of the rows (about 95 % where the model describes the sensor and the rows' errors are independent).",
        100.0 * share
    )
}

pub fn comparison(c: &Comparison) -> String {
    // A fit that warned may head the table for the wrong reason (a gpr that learnt the
    // constant reference scores best of all): the mark sends the reader to why.
    let labels: Vec<String> = c
        .results
        .iter()
        .map(|r| {
            let mark = if r.warnings.is_empty() { "" } else { " *" };
            format!("{}{mark}", r.label())
        })
        .collect();
    let width = labels
        .iter()
        .map(|l| l.chars().count())
        .fold(LABEL_WIDTH, usize::max);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "trained on {} rows, tested on {} rows",
        c.train_rows, c.test_rows
    );
    let _ = writeln!(
        s,
        "{} {:>9} {:>12} {:>8}",
        metrics_header(width, "method / kernel"),
        "fit s",
        "LML",
        "±2σ %"
    );
    let _ = writeln!(
        s,
        "{}",
        metrics_line(width, "(before calibration)", &c.before)
    );
    for (r, label) in c.results.iter().zip(&labels) {
        let lml = r.lml.map_or("-".to_string(), |l| format!("{l:.2}"));
        let within = r
            .within_two_std
            .map_or("-".to_string(), |w| format!("{:.1}", 100.0 * w));
        let _ = writeln!(
            s,
            "{} {:>9.3} {:>12} {within:>8}",
            metrics_line(width, label, &r.after),
            r.fit_seconds,
            lml
        );
    }
    if c.results.iter().any(|r| !r.warnings.is_empty()) {
        let _ = writeln!(
            s,
            "* the fit gave a warning (on stderr, unless --quiet): its scores may not mean what they seem"
        );
    }
    if c.results.iter().any(|r| r.within_two_std.is_some()) {
        let _ = writeln!(
            s,
            "±2σ %: the share of test rows whose reference lies within ±2 b_std of the corrected magnitude (about 95 where b_std is right)"
        );
    }
    // gpr's GP models the magnitude error, the hybrid's the relative one left by its base:
    // their likelihoods are of different data.
    if c.results.iter().any(|r| r.lml.is_some()) {
        let _ = writeln!(
            s,
            "LML: the GP's log marginal likelihood of its own targets, comparable between the kernels of one method (and base), not between methods"
        );
    }
    s
}

pub fn paper(p: &PaperResults) -> String {
    let mut s = String::new();
    let sim = &p.simulation;
    let _ = writeln!(s, "§2.1 Simulation: Table 1 sensor, |Bg| = 50 000 nT, σ = 1 nT, 96 attitudes (seed {}), gpr with rbf, first 80 train", sim.seed);
    let _ = writeln!(s, "{:<34} {:>12} {:>12} {:>12}", "", "tamcal", "paper", "");
    let _ = writeln!(
        s,
        "{:<34} {:>12.2} {:>12.1}",
        "p2p before, all 96 rows (nT)",
        sim.all_before.p2p,
        reference::SIM_P2P_BEFORE
    );
    let _ = writeln!(
        s,
        "{:<34} {:>12.2} {:>12.2}",
        "p2p after, all 96 rows (nT)",
        sim.all_after.p2p,
        reference::SIM_P2P_AFTER
    );
    let _ = writeln!(
        s,
        "{:<34} {:>12.3}",
        "RMSE after, 16 held-out rows (nT)", sim.test_after.rmse
    );
    let _ = writeln!(
        s,
        "noise bound σ = {} nT ({}); unconstrained fit: held-out RMSE {:.3} nT, LML {:.2} vs bounded {:.2}",
        sim.sensor_noise_bound.map_or("-".into(), |v| format!("{v:.3}")),
        sim.sensor_noise_source.map_or("none", |s| s.describe()),
        sim.test_after_unconstrained.rmse,
        sim.lml_unconstrained,
        sim.lml_bounded
    );
    let pr = &p.protocol;
    let _ = writeln!(
        s,
        "\nProtocol over seeds {}–{} (96 samples, 80 train / 16 test): median before: p2p {:.1} nT, RMSE {:.1} nT",
        pr.seeds.first().unwrap_or(&0),
        pr.seeds.last().unwrap_or(&0),
        pr.median_before_p2p,
        pr.median_before_rmse
    );
    let _ = writeln!(
        s,
        "noise floor (a perfect correction, the simulated sensor's own inverse): median RMSE {:.3} nT, p2p {:.3} nT",
        pr.median_noise_floor, pr.median_noise_floor_p2p
    );
    let _ = writeln!(
        s,
        "{:<20} {:>10} {:>10} {:>10} {:>10} {:>11}",
        "method", "RMSE", "MAE", "p2p", "LML", "noise kept"
    );
    for m in &pr.methods {
        let _ = writeln!(
            s,
            "{:<20} {:>10.3} {:>10.3} {:>10.3} {:>10} {:>11.2}",
            m.method,
            m.median_rmse,
            m.median_mae,
            m.median_p2p,
            m.median_lml.map_or("-".into(), |l| format!("{l:.1}")),
            m.noise_kept
        );
    }
    let _ = writeln!(s, "{}", crate::paper::NOISE_KEPT_MEANING);
    let _ = writeln!(s, "{}", crate::paper::PROTOCOL_LML_MEANING);
    let _ = writeln!(
        s,
        "the unconstrained gpr fit has a higher likelihood (by more than {}) on {} of {} seeds",
        crate::paper::LML_TIE,
        pr.unconstrained_higher_lml,
        pr.seeds.len()
    );
    let _ = writeln!(s, "\nTransfer: median after-RMSE (nT) on the same held-out attitudes of the same sensor in other fields (models trained at 50 000 nT)");
    let _ = write!(s, "{:<20}", "method");
    for (f, _) in &pr.methods[0].transfer_rmse {
        let _ = write!(s, " {:>10}", format!("{f:.0}"));
    }
    let _ = writeln!(s);
    for m in &pr.methods {
        let _ = write!(s, "{:<20}", m.method);
        for (_, v) in &m.transfer_rmse {
            let _ = write!(s, " {v:>10.3}");
        }
        let _ = writeln!(s);
    }
    let gauged: Vec<_> = pr
        .methods
        .iter()
        .filter(|m| !m.transfer_gauge_warned.is_empty())
        .collect();
    if !gauged.is_empty() {
        let _ = writeln!(s, "seeds of {} on whose held-out rows gpr's field gauge warns of another field, as apply, evaluate and report do", pr.seeds.len());
        for m in gauged {
            let _ = write!(s, "{:<20}", m.method);
            for (_, k) in &m.transfer_gauge_warned {
                let _ = write!(s, " {k:>10}");
            }
            let _ = writeln!(s);
        }
    }
    let ts = &p.training_size;
    let _ = writeln!(
        s,
        "\n§2.2 Training-set size: {} samples, the same last {} held out (paper: MAE, RMSE, MAPE below 1 from 60 samples, stable from ~100)",
        ts.samples, ts.test_rows
    );
    let _ = writeln!(
        s,
        "{:>6} {:>10} {:>10} {:>10} {:>10} {:>6} {:>14} {:>6} {:>10}",
        "train", "gpr MAE", "RMSE", "MAPE %", "p2p", "kept", "unconstr. RMSE", "kept", "hybrid"
    );
    for r in &ts.rows {
        let _ = writeln!(
            s,
            "{:>6} {:>10.3} {:>10.3} {:>10.5} {:>10.3} {:>6.2} {:>14} {:>6.2} {:>10.3}",
            r.train_rows,
            r.gpr.mae,
            r.gpr.rmse,
            r.gpr.mape,
            r.gpr.p2p,
            r.gpr_noise_kept,
            short(r.gpr_unconstrained.rmse),
            r.gpr_unconstrained_noise_kept,
            r.hybrid.rmse
        );
    }
    let _ = writeln!(s, "\n§3.2 Kernels and methods, median over seeds (80 train / 16 test), ranked by RMSE; paper's experiment beside");
    let _ = writeln!(
        s,
        "{:<26} {:>9} {:>9} {:>9} {:>9}   {:>9} {:>9} {:>9}",
        "method / kernel", "RMSE", "MAE", "MAPE %", "p2p", "paper RMSE", "MAE", "MAPE"
    );
    for r in &p.kernels.ranked {
        let label = match &r.kernel {
            Some(k) => format!("{} {}", r.method.name(), k.replace("const*", "")),
            None => r.method.name().to_string(),
        };
        let paper = r.paper.map_or(String::new(), |(a, b, c)| {
            format!("{a:>10.3} {b:>9.3} {c:>9.3}")
        });
        let _ = writeln!(
            s,
            "{label:<26} {:>9.3} {:>9.3} {:>9.4} {:>9.3}   {paper}",
            r.median_rmse, r.median_mae, r.median_mape, r.median_p2p
        );
    }
    let sv = &p.survey;
    let _ = writeln!(
        s,
        "\nSurvey: non-linear sensor (K3 = {:e}), trained on {} samples at 50 000 nT, tested on {} rows in fields {:.0}–{:.0} nT: median after-RMSE (nT)",
        sv.k3, sv.train_samples, sv.test_rows, sv.field_range.0, sv.field_range.1
    );
    for (m, v, _) in &sv.methods {
        let _ = writeln!(s, "{m:<20} {v:>10.3}");
    }
    s
}

/// What `tamcal field` prints: the model's field at the site, and how to use it.
pub fn main_field_description(field: &MainField) -> String {
    let d = field.unit.decimals();
    let u = field.unit.symbol();
    let hemisphere = |v: f64, plus: &str, minus: &str| {
        format!("{:.4}° {}", v.abs(), if v < 0.0 { minus } else { plus })
    };
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} at {}, {}, {} m above the WGS 84 ellipsoid, on {}:",
        field.model,
        hemisphere(field.latitude, "N", "S"),
        hemisphere(field.longitude, "E", "W"),
        field.height_m,
        field.date
    );
    let _ = writeln!(
        s,
        "  total intensity F   {:.d$} {u}  (± {:.d$} {u}: the model's global 1σ; local fields of the crust and of nearby iron come on top)",
        field.total, field.total_uncertainty
    );
    let _ = writeln!(s, "  horizontal H        {:.d$} {u}", field.horizontal);
    let _ = writeln!(
        s,
        "  north, east, down   {:.d$}, {:.d$}, {:.d$} {u}",
        field.north, field.east, field.down
    );
    let _ = writeln!(
        s,
        "  declination         {:.2}°  (± {:.2}°), east of true north positive",
        field.declination_deg, field.declination_uncertainty_deg
    );
    let _ = writeln!(
        s,
        "  inclination         {:.2}°  (± {:.2}°), below the horizontal positive",
        field.inclination_deg, field.inclination_uncertainty_deg
    );
    let _ = writeln!(
        s,
        "For data in {u} recorded there: --field {:.d$}",
        field.total
    );
    s
}
