//! The report: every figure is well-formed SVG with the expected number of data series,
//! and the tables show the numbers `evaluate --json` prints.

mod common;
use common::*;
use std::collections::BTreeSet;
use tamcal::report::{hex, num, PALETTE};

/// Palette colours used by strokes and fills in an SVG document: one per data series.
fn series_colours(svg: &str) -> BTreeSet<String> {
    let doc = roxmltree::Document::parse(svg).expect("well-formed SVG");
    let palette: Vec<String> = PALETTE.iter().map(hex).collect();
    let mut found = BTreeSet::new();
    for node in doc.descendants().filter(|n| n.is_element()) {
        for attr in ["stroke", "fill"] {
            if let Some(v) = node.attribute(attr) {
                if palette.iter().any(|p| p.eq_ignore_ascii_case(v)) {
                    found.insert(v.to_ascii_uppercase());
                }
            }
        }
    }
    found
}

fn table_row(html: &str, label: &str) -> Vec<String> {
    let start = html
        .find(&format!("<tr><td>{label}</td>"))
        .unwrap_or_else(|| panic!("no row {label}"));
    let row = &html[start..start + html[start..].find("</tr>").unwrap()];
    row.split("<td>")
        .skip(1)
        .map(|c| c.trim_end_matches("</td>").to_string())
        .collect()
}

/// The report of `model` on `rows` of `data`, written to `rep/`, and `evaluate --json`
/// on the same rows.
fn report_and_evaluation(
    d: &std::path::Path,
    model: &str,
    data: &str,
    rows: &str,
) -> (String, serde_json::Value) {
    ok(d, &["report", model, data, "--rows", rows, "--out", "rep"]);
    let e = json(d, &["evaluate", model, data, "--rows", rows, "--json"]);
    let html = std::fs::read_to_string(d.join("rep/report.html")).unwrap();
    (html, e)
}

/// The table row `label` shows the metrics `evaluate --json` gave as `metrics`.
fn assert_row_shows(html: &str, label: &str, metrics: &serde_json::Value) {
    let cells = table_row(html, label);
    for (k, metric) in ["mae", "rmse", "mape", "p2p", "max_abs"].iter().enumerate() {
        assert_eq!(
            cells[k + 1],
            num(metrics[metric].as_f64().unwrap()),
            "{label} {metric}"
        );
    }
}

#[test]
fn model_report_figures_and_tables() {
    let d = scratch("report_model");
    simulate_96(&d, 1, "sim.csv");
    ok(
        &d,
        &[
            "fit", "sim.csv", "--method", "gpr", "--rows", ":80", "-o", "m.json",
        ],
    );
    let (html, e) = report_and_evaluation(&d, "m.json", "sim.csv", "80:");
    assert!(
        !html.contains("http://") || !html.contains("<script src"),
        "no network resources"
    );
    for (name, series) in [("magnitude", 3), ("error", 1), ("coverage", 1)] {
        let svg = std::fs::read_to_string(d.join(format!("rep/{name}.svg"))).unwrap();
        assert_eq!(series_colours(&svg).len(), series, "{name}");
        assert!(html.contains(&format!("<figure id=\"{name}\">")));
    }
    // gpr has no parameters whose error it could map.
    assert!(!html.contains("<figure id=\"parameter_error\">"));
    // The comparison draws every method that is not off the scale: at least the vector
    // methods and the RBF GP.
    let cmp = std::fs::read_to_string(d.join("rep/comparison.svg")).unwrap();
    let drawn = series_colours(&cmp).len();
    assert!(drawn >= 4);
    // What is not drawn, the caption names: with the table's rows, nothing goes missing.
    let figure = &html[html.find("<figure id=\"comparison\">").unwrap()..];
    let caption =
        &figure[figure.find("<figcaption>").unwrap()..figure.find("</figcaption>").unwrap()];
    let not_drawn: usize = caption
        .split("Not drawn")
        .skip(1)
        .map(|s| {
            s[s.find("): ").unwrap() + 3..s.find('.').unwrap()]
                .split(", ")
                .count()
        })
        .sum();
    let section = &html[html.find("All methods on the same rows").unwrap()..];
    let table = &section[..section.find("</table>").unwrap()];
    assert_eq!(
        drawn + not_drawn,
        table.matches("<tr>").count() - 1,
        "{caption}"
    );
    // The model itself heads the comparison, with evaluate's numbers (its gpr warned
    // of the constant reference); no refit of it stands beside it.
    assert_row_shows(&html, "gpr rbf (this model) *", &e["after"]);
    assert!(!table.contains("<tr><td>gpr rbf *</td>"), "{table}");
    assert!(table.contains("<tr><td>gpr matern32 *</td>"), "{table}");
    // And how often the reference lies within the band of the error figure, which its
    // row of the comparison repeats.
    let share = html
        .split("The reference lies within ±2 b_std of the corrected magnitude on ")
        .nth(1)
        .and_then(|r| r.split(" %").next())
        .unwrap_or_else(|| panic!("no share in {html}"));
    assert_eq!(
        table_row(&html, "gpr rbf (this model) *").last().unwrap(),
        &format!("{share} %")
    );
    // The GP's hyperparameters are said to be those of its scaled problem.
    assert!(html.contains("targets normalised to zero mean and unit variance"));
    // The error figure has the GP's ±2σ band.
    assert!(std::fs::read_to_string(d.join("rep/error.svg"))
        .unwrap()
        .contains("polygon"));
    // Every inline SVG parses too.
    for part in html.split("<svg").skip(1) {
        let svg = format!("<svg{}", &part[..part.find("</svg>").unwrap() + 6]);
        roxmltree::Document::parse(&svg).expect("inline SVG well-formed");
    }
    // The evaluation table shows evaluate's numbers.
    for key in ["before", "after"] {
        assert_row_shows(&html, key, &e[key]);
    }
    // And the embedded data are exactly evaluate's JSON.
    let data = &html[html.find("id=\"data\">").unwrap() + 10..html.rfind("</script>").unwrap()];
    let v: serde_json::Value = serde_json::from_str(data.trim()).unwrap();
    assert_eq!(v, e);
    // Held-out rows are not called in-sample; rows that trained the model are, in the
    // report as on stderr.
    assert!(!html.contains("In-sample"));
    let err = ok_stderr(
        &d,
        &[
            "report", "m.json", "sim.csv", "--rows", "70:", "--out", "rep2",
        ],
    );
    let html = std::fs::read_to_string(d.join("rep2/report.html")).unwrap();
    let said = "10 of the 26 rows evaluated (rows 70:80) are ones the model was fitted on";
    assert!(err.contains(said), "{err}");
    assert!(
        html.contains("<strong>In-sample:</strong> sim.csv: ") && html.contains(said),
        "no in-sample note in the report"
    );
}

#[test]
fn a_vector_model_s_report_maps_its_parameters_error_over_the_sphere() {
    let d = scratch("report_parameter_error");
    simulate_96(&d, 1, "sim.csv");
    for (method, whose) in [("ellipsoid", "the model's"), ("hybrid", "its base's")] {
        let printed = ok_stderr(
            &d,
            &[
                "fit", "sim.csv", "--method", method, "--rows", ":80", "-o", "m.json",
            ],
        );
        let (html, _) = report_and_evaluation(&d, "m.json", "sim.csv", "80:");
        let svg = std::fs::read_to_string(d.join("rep/parameter_error.svg")).unwrap();
        // The training rows' directions: the one data series; the shades are no series'.
        assert_eq!(series_colours(&svg).len(), 1, "{method}");
        let figure = &html[html.find("<figure id=\"parameter_error\">").unwrap()..];
        assert!(figure.contains(&format!("the error of {whose} fitted parameters")));
        // Its range is the one fit prints.
        let said = "their error moves the corrected magnitude by ";
        let line = &printed[printed.find(said).unwrap() + said.len()..];
        let range = &line[..line.find(" (1σ)").unwrap()];
        assert!(
            svg.contains(&format!("from the parameters&apos; error: {range} ")),
            "{method}: {range}"
        );
    }
}

#[test]
fn paper_report_has_every_figure() {
    let d = scratch("report_paper");
    ok(
        &d,
        &["paper", "--seeds", "1", "--restarts", "0", "--out", "p"],
    );
    for (name, series) in [
        ("magnitude", 3),
        ("error", 1),
        ("training_size", 4),
        ("coverage", 1),
    ] {
        let svg = std::fs::read_to_string(d.join(format!("p/{name}.svg"))).unwrap();
        assert_eq!(series_colours(&svg).len(), series, "{name}");
    }
    let html = std::fs::read_to_string(d.join("p/report.html")).unwrap();
    for needle in [
        "§2.1",
        "§2.2",
        "§3.2",
        "Transfer",
        "±",
        "Orientation coverage",
    ] {
        assert!(html.contains(needle), "{needle}");
    }
    let paper = read_json(d.join("p/paper.json"));
    let sim = &paper["simulation"]["test_after"];
    let cells = table_row(&html, "held-out rows, gpr");
    assert_eq!(cells[2], num(sim["rmse"].as_f64().unwrap()));
}

#[test]
fn report_on_real_data_without_a_reference() {
    // The SAP6 file has no b_ref: the hybrid's fitted field stands in for it.
    let d = scratch("report_real");
    let data = real("sap6-hc.csv");
    ok(&d, &["fit", &data, "--method", "hybrid", "-o", "h.json"]);
    ok(
        &d,
        &["report", "h.json", &data, "--out", "rep", "--unit", "µT"],
    );
    for name in ["magnitude", "error", "comparison", "coverage"] {
        let svg = std::fs::read_to_string(d.join(format!("rep/{name}.svg"))).unwrap();
        roxmltree::Document::parse(&svg).expect("well-formed SVG");
    }
    let magnitude = std::fs::read_to_string(d.join("rep/magnitude.svg")).unwrap();
    assert!(magnitude.contains("|B| (µT)"));
    // Without --unit the axes claim no unit.
    ok(&d, &["report", "h.json", &data, "-o", "plain"]);
    let magnitude = std::fs::read_to_string(d.join("plain/magnitude.svg")).unwrap();
    assert!(magnitude.contains("|B| (data units)"));
    assert!(!magnitude.contains("nT"));
    let e = json(&d, &["evaluate", "h.json", &data, "--json"]);
    assert!(e["after"]["rmse"].as_f64().unwrap() < 0.2 * e["before"]["rmse"].as_f64().unwrap());
    let html = std::fs::read_to_string(d.join("rep/report.html")).unwrap();
    assert!(html.contains("the grey band is ±2σ") && html.contains("±2 b_std"));
    ok(&d, &["fit", &data, "--method", "ellipsoid", "-o", "e.json"]);
    ok(&d, &["report", "e.json", &data, "-o", "rep_e"]);
    let html = std::fs::read_to_string(d.join("rep_e/report.html")).unwrap();
    assert!(html.contains("the grey band is ±2σ") && html.contains("±2 b_std"));
    // 24 shots, taken one by one: a reading's noise is the residual's.
    let model = read_json(d.join("e.json"));
    assert!(model["params"]["held_out_rms"].is_null());
    let residual = model["params"]["residual_rms"].as_f64().unwrap();
    assert!(html.contains(&format!(
        "{}, the residual RMS",
        tamcal::metrics::significant(residual, 3)
    )));
    // A model without a σ (a vector model's file from before it held its parameters'
    // covariance) has no band, and neither its caption nor the text speaks of one.
    let mut old = read_json(d.join("e.json"));
    old["params"].as_object_mut().unwrap().remove("covariance");
    std::fs::write(d.join("old.json"), old.to_string()).unwrap();
    ok(&d, &["report", "old.json", &data, "-o", "rep_e"]);
    let html = std::fs::read_to_string(d.join("rep_e/report.html")).unwrap();
    assert!(
        !html.contains("grey band") && !html.contains("b_std"),
        "{html}"
    );
    let error = std::fs::read_to_string(d.join("rep_e/error.svg")).unwrap();
    assert!(!error.contains("polygon"));
}

#[test]
fn the_comparison_draws_the_reported_model_on_top_and_flags_fits_that_warned() {
    // A non-linear sensor, so that the curves differ; eleven fits for eight colours.
    let d = scratch("report_comparison");
    ok(
        &d,
        &[
            "simulate",
            "--samples",
            "300",
            "--seed",
            "8",
            "--nonlinear",
            "0.003",
            "-o",
            "nl.csv",
        ],
    );
    ok(
        &d,
        &[
            "fit", "nl.csv", "--method", "hybrid", "--rows", ":200", "-o", "h.json",
        ],
    );
    ok(
        &d,
        &[
            "report", "h.json", "nl.csv", "--rows", "200:", "--train", ":200", "-o", "rep",
        ],
    );
    // Legend entries in drawing order: the model's own is the last drawn, so on top.
    let legend = |folder: &str| -> Vec<String> {
        let svg = std::fs::read_to_string(d.join(folder).join("comparison.svg")).unwrap();
        let doc = roxmltree::Document::parse(&svg).unwrap();
        doc.descendants()
            .filter(|n| n.has_tag_name("text"))
            .filter_map(|n| n.text().map(|t| t.trim().to_string()))
            .filter(|t| {
                t.starts_with("gpr")
                    || t.starts_with("hybrid")
                    || t.starts_with("ellipsoid")
                    || t.starts_with("linear9")
            })
            .collect()
    };
    let drawn = legend("rep");
    assert_eq!(
        drawn.last().map(String::as_str),
        Some("hybrid-cubic rbf+poly3+poly4 (this model)"),
        "{drawn:?}"
    );
    // A model fitted on a base `auto` would not take is compared on its own base, so
    // that its curve is still drawn, on top.
    ok(
        &d,
        &[
            "fit",
            "nl.csv",
            "--method",
            "hybrid",
            "--base",
            "ellipsoid",
            "--rows",
            ":200",
            "-o",
            "he.json",
        ],
    );
    ok(
        &d,
        &[
            "report", "he.json", "nl.csv", "--rows", "200:", "--train", ":200", "-o", "rep_e",
        ],
    );
    let drawn = legend("rep_e");
    assert_eq!(
        drawn.last().map(String::as_str),
        Some("hybrid-ellipsoid rbf+poly3+poly4 (this model)"),
        "{drawn:?}"
    );
    // The constant reference makes every gpr fit warn: its rows are marked and the
    // warning stands under the table.
    let html = std::fs::read_to_string(d.join("rep/report.html")).unwrap();
    assert!(html.contains("<tr><td>gpr rbf *</td>"));
    // The hybrid's rows name the base each chose.
    assert!(html.contains("<tr><td>hybrid-cubic rbf</td>"), "{html}");
    assert!(html.contains("the reference is constant over the training rows"));
    // This sensor's cubic error made the hybrid take the cubic base, which the
    // parameters say.
    assert!(
        html.contains("<tr><td>base</td><td>cubic</td></tr>"),
        "{html}"
    );
    // The coverage figure fills each covered cell, and only those.
    let svg = std::fs::read_to_string(d.join("rep/coverage.svg")).unwrap();
    let filled = roxmltree::Document::parse(&svg)
        .unwrap()
        .descendants()
        .filter(|n| n.has_tag_name("polygon") && n.attribute("fill") == Some("#BEE6D7"))
        .count();
    let percent: f64 = svg
        .split("Orientation coverage: ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(
        filled,
        (percent / 100.0 * 32.0).round() as usize,
        "{percent} %"
    );
    assert!(
        filled < 32,
        "on this seed one cell holds none of the 200 training directions"
    );
}

#[test]
fn above_the_rows_where_the_comparison_leaves_gps_out_the_reported_gp_stays_in_it() {
    // 1 600 training rows, over the comparison's 1 500; a sparse fit keeps it quick.
    let d = scratch("report_many_rows");
    ok(
        &d,
        &[
            "simulate",
            "--samples",
            "1700",
            "--seed",
            "3",
            "-o",
            "big.csv",
        ],
    );
    ok(
        &d,
        &[
            "fit",
            "big.csv",
            "--method",
            "gpr",
            "--inducing",
            "64",
            "--rows",
            ":1600",
            "-o",
            "g.json",
        ],
    );
    let (html, e) = report_and_evaluation(&d, "g.json", "big.csv", "1600:");
    let section = &html[html.find("All methods on the same rows").unwrap()..];
    let table = &section[..section.find("</table>").unwrap()];
    assert!(section.contains("Other GP methods are left out above 1500 training rows"));
    assert_row_shows(table, "gpr rbf (this model) *", &e["after"]);
    assert_eq!(table.matches("<tr><td>gpr").count(), 1, "{table}");
    assert!(table.contains("<tr><td>ellipsoid</td>"), "{table}");
    // Its curve is drawn, on top.
    let svg = std::fs::read_to_string(d.join("rep/comparison.svg")).unwrap();
    let doc = roxmltree::Document::parse(&svg).unwrap();
    let legend: Vec<String> = doc
        .descendants()
        .filter(|n| n.has_tag_name("text"))
        .filter_map(|n| n.text().map(|t| t.trim().to_string()))
        .filter(|t| t.starts_with("gpr") || t.starts_with("ellipsoid"))
        .collect();
    assert_eq!(
        legend.last().map(String::as_str),
        Some("gpr rbf (this model)"),
        "{legend:?}"
    );
}
