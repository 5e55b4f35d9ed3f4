//! The binary end to end on simulated files: the JSON shapes the issues specify, and the
//! numbers behind them.

mod common;
use common::*;

const METRICS: [&str; 5] = ["mae", "rmse", "mape", "p2p", "max_abs"];

fn keys(v: &serde_json::Value) -> Vec<String> {
    let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
    k.sort();
    k
}

fn sorted(v: &[&str]) -> Vec<String> {
    let mut k: Vec<String> = v.iter().map(|s| s.to_string()).collect();
    k.sort();
    k
}

/// `compare DATA` trained on its first 80 rows and tested on every row of `test`,
/// without restarts, as JSON; `extra` adds options.
fn compare_on_file(
    d: &std::path::Path,
    data: &str,
    test: &str,
    extra: &[&str],
) -> serde_json::Value {
    let args = [
        "compare",
        data,
        "--train",
        ":80",
        "--test-file",
        test,
        "--restarts",
        "0",
        "--json",
    ];
    json(d, &[&args[..], extra].concat())
}

/// What a comparison scored, without its timings: the metrics before, and each fit's
/// after.
fn scores(c: &serde_json::Value) -> (serde_json::Value, Vec<serde_json::Value>) {
    let after = c["results"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["after"].clone())
        .collect();
    (c["before"].clone(), after)
}

#[test]
fn fit_evaluate_apply_round_trip() {
    let d = scratch("round_trip");
    simulate_96(&d, 1, "sim.csv");
    ok(
        &d,
        &[
            "fit",
            "sim.csv",
            "--method",
            "gpr",
            "--kernel",
            "rbf",
            "--rows",
            ":80",
            "-o",
            "model.json",
        ],
    );
    let e = json(
        &d,
        &[
            "evaluate",
            "model.json",
            "sim.csv",
            "--rows",
            "80:",
            "--json",
        ],
    );
    assert_eq!(keys(&e), sorted(&["rows", "before", "after"]));
    assert_eq!(e["rows"], 16);
    assert_eq!(keys(&e["after"]), sorted(&METRICS));
    let before = e["before"]["rmse"].as_f64().unwrap();
    let after = e["after"]["rmse"].as_f64().unwrap();
    assert!(before > 100.0 && after < 3.0, "{before} → {after}");
    // MAPE is in percent: for errors of ~300 nT at 50 000 nT it is ~0.6, not 0.006.
    let mape = e["before"]["mape"].as_f64().unwrap();
    assert!((0.1..2.0).contains(&mape), "{mape}");

    let m = read_json(d.join("model.json"));
    assert_eq!(m["format"], "tamcal-model");
    assert_eq!(m["version"], 1);
    assert_eq!(m["method"], "gpr");
    assert_eq!(m["kernel"], "const*rbf");
    assert!(m["log_marginal_likelihood"].is_number());
    assert_eq!(m["training"]["rows"], 80);
    assert!(m["params"]["sensor_noise"]["sigma"].as_f64().unwrap() > 0.5);
    assert!(m["params"]["hyperparameters"]["rbf.length"].is_number());

    ok(&d, &["apply", "model.json", "sim.csv", "-o", "out.csv"]);
    let text = std::fs::read_to_string(d.join("out.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "bx,by,bz,b_ref,tx,ty,tz,b_corr,b_std"
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 96);
    // The corrected magnitude of the held-out rows, recomputed from out.csv, gives the
    // RMSE evaluate printed.
    let sq: f64 = rows[80..].iter().map(|r| (r[7] - r[3]).powi(2)).sum();
    assert!(((sq / 16.0).sqrt() - after).abs() < 1e-9);
    assert!(rows.iter().all(|r| r[8] >= 0.0));
    // evaluate's table says how often the reference lies within ±2 b_std, counted here
    // from out.csv.
    let within = rows[80..]
        .iter()
        .filter(|r| (r[7] - r[3]).abs() <= 2.0 * r[8])
        .count();
    let table = ok(&d, &["evaluate", "model.json", "sim.csv", "--rows", "80:"]);
    let said = format!(
        "within ±2 b_std of the corrected magnitude on {:.1} % of the rows",
        100.0 * within as f64 / 16.0
    );
    assert!(table.contains(&said), "{table}");
}

#[test]
fn files_separated_by_spaces_or_without_a_header_read_as_their_csv() {
    let d = scratch("spaces_and_no_header");
    // A real recording (µT), written as other tools write it: separated by runs of
    // spaces, with and without its header line (Magneto's input has none).
    let csv = std::fs::read_to_string(real("sap6-hc.csv")).unwrap();
    let mut lines = csv.lines();
    let comment = lines.next().unwrap();
    let header = lines.next().unwrap();
    let rows: Vec<&str> = lines.collect();
    let spaced = |l: &str| format!("  {}  ", l.replace(',', "   "));
    let with_header: String = std::iter::once(spaced(header))
        .chain(rows.iter().map(|l| spaced(l)))
        .map(|l| l + "\n")
        .collect();
    let without: String = std::iter::once(comment.to_string())
        .chain(rows.iter().map(|l| spaced(l)))
        .map(|l| l + "\n")
        .collect();
    std::fs::write(d.join("spaced.txt"), with_header).unwrap();
    std::fs::write(d.join("magneto.txt"), without).unwrap();
    let names = header; // bx,by,bz,gx,gy,gz
    let fit = |data: &str, model: &str, extra: &[&str]| {
        let mut args = vec!["fit", data, "--method", "ellipsoid", "-o", model];
        args.extend_from_slice(extra);
        ok(&d, &args);
        read_json(d.join(model))["params"].clone()
    };
    let original = fit(&real("sap6-hc.csv"), "a.json", &[]);
    assert_eq!(fit("spaced.txt", "b.json", &[]), original);
    assert_eq!(fit("magneto.txt", "c.json", &["--header", names]), original);

    // apply keeps the file's separator and adds the header it lacked.
    ok(
        &d,
        &["apply", "a.json", &real("sap6-hc.csv"), "-o", "a.csv"],
    );
    ok(
        &d,
        &[
            "apply",
            "a.json",
            "magneto.txt",
            "--header",
            names,
            "-o",
            "c.txt",
        ],
    );
    let a = std::fs::read_to_string(d.join("a.csv")).unwrap();
    let c = std::fs::read_to_string(d.join("c.txt")).unwrap();
    assert_eq!(
        c.lines().next().unwrap(),
        a.lines().next().unwrap().replace(',', " ")
    );
    assert_eq!(c.lines().count(), rows.len() + 1);
    for (x, y) in a.lines().zip(c.lines()).skip(1) {
        let x: Vec<f64> = x.split(',').map(|v| v.parse().unwrap()).collect();
        let y: Vec<f64> = y.split(' ').map(|v| v.parse().unwrap()).collect();
        assert_eq!(x, y);
    }
    // evaluate reads it the same way.
    let e = |data: &str, extra: &[&str]| {
        let mut args = vec!["evaluate", "a.json", data, "--json"];
        args.extend_from_slice(extra);
        json(&d, &args)
    };
    assert_eq!(
        e("magneto.txt", &["--header", names]),
        e(&real("sap6-hc.csv"), &[])
    );
}

#[cfg(unix)]
#[test]
fn outputs_to_devices_and_links_are_written_through_them() {
    use std::os::unix::fs::FileTypeExt;
    let d = scratch("special_outputs");
    simulate_96(&d, 2, "sim.csv");
    ok(
        &d,
        &["fit", "sim.csv", "--method", "ellipsoid", "-o", "m.json"],
    );
    // Written as a temporary file renamed over it, /dev/null became a regular file that
    // kept whatever was written to it (and fed it to every later reader).
    ok(&d, &["apply", "m.json", "sim.csv", "-o", "/dev/null"]);
    ok(
        &d,
        &["fit", "sim.csv", "--method", "ellipsoid", "-o", "/dev/null"],
    );
    let meta = std::fs::metadata("/dev/null").unwrap();
    assert!(
        meta.file_type().is_char_device(),
        "/dev/null is no longer a device"
    );
    // A link stays a link, and its target (existing or not yet) gets the file.
    std::fs::create_dir(d.join("store")).unwrap();
    std::os::unix::fs::symlink("store/out.csv", d.join("out.csv")).unwrap();
    ok(&d, &["apply", "m.json", "sim.csv", "-o", "out.csv"]);
    ok(&d, &["apply", "m.json", "sim.csv", "-o", "out.csv"]);
    let link = std::fs::symlink_metadata(d.join("out.csv")).unwrap();
    assert!(link.file_type().is_symlink());
    let text = std::fs::read_to_string(d.join("store/out.csv")).unwrap();
    assert_eq!(text.lines().count(), 97);
}

#[test]
fn rows_counted_from_the_end_or_by_share_select_the_same_rows_as_numbers() {
    let d = scratch("row_bounds");
    simulate_96(&d, 4, "sim.csv");
    // 83.4 % of 96 rows is 80.06, rounded down to 80.
    for (rows, model) in [(":80", "a.json"), (":-16", "b.json"), (":83.4%", "c.json")] {
        ok(
            &d,
            &[
                "fit",
                "sim.csv",
                "--method",
                "ellipsoid",
                "--rows",
                rows,
                "-o",
                model,
            ],
        );
    }
    let a = read_json(d.join("a.json"));
    for other in ["b.json", "c.json"] {
        let b = read_json(d.join(other));
        assert_eq!(a["params"], b["params"], "{other}");
        assert_eq!(b["training"]["row_range"], "0:80", "{other}");
    }
    let by_number = json(
        &d,
        &["evaluate", "a.json", "sim.csv", "--rows", "80:", "--json"],
    );
    for rows in ["-16:", "83.4%:"] {
        let e = json(
            &d,
            &["evaluate", "a.json", "sim.csv", "--rows", rows, "--json"],
        );
        assert_eq!(e, by_number, "{rows}");
    }
    let c = json(
        &d,
        &[
            "compare", "sim.csv", "--train", ":50%", "--test", "50%:", "--json",
        ],
    );
    assert_eq!(
        (c["train_rows"].as_u64(), c["test_rows"].as_u64()),
        (Some(48), Some(48))
    );
    let out = run(&d, &["evaluate", "a.json", "sim.csv", "--rows", "-100:"]);
    let err = String::from_utf8_lossy(&out.stderr);
    // A usage error, as clap's own are.
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("sim.csv, which has 96 data rows"), "{err}");
}

#[test]
fn evaluate_and_compare_say_when_the_rows_scored_trained_the_model() {
    let d = scratch("in_sample");
    simulate_96(&d, 5, "sim.csv");
    ok(
        &d,
        &[
            "fit",
            "sim.csv",
            "--method",
            "ellipsoid",
            "--rows",
            ":80",
            "-o",
            "m.json",
            "-q",
        ],
    );
    let held_out = ok_stderr(&d, &["evaluate", "m.json", "sim.csv", "--rows", "80:"]);
    assert!(!held_out.contains("in-sample"), "{held_out}");
    let partly = ok_stderr(&d, &["evaluate", "m.json", "sim.csv", "--rows", "70:"]);
    assert!(
        partly.contains(
            "sim.csv: 10 of the 26 rows evaluated (rows 70:80) are ones the model was fitted on"
        ) && partly.contains("(--rows 80:)"),
        "{partly}"
    );
    // Known by the readings, not the name: a copy under another name holds the training
    // rows, and the same name holding other rows does not.
    std::fs::copy(d.join("sim.csv"), d.join("copy.csv")).unwrap();
    let copy = ok_stderr(&d, &["evaluate", "m.json", "copy.csv", "--rows", "10:20"]);
    assert!(
        copy.contains("copy.csv: all 10 rows evaluated (rows 10:20)"),
        "{copy}"
    );
    simulate_96(&d, 6, "sim.csv");
    let other = ok_stderr(&d, &["evaluate", "m.json", "sim.csv"]);
    assert!(!other.contains("in-sample"), "{other}");

    let compare = |test: &str| {
        ok_stderr(
            &d,
            &[
                "compare", "copy.csv", "--train", ":80", "--test", test, "--json",
            ],
        )
    };
    let shared = compare("70:");
    assert!(
        shared.contains("copy.csv: 10 of the 26 test rows (rows 70:80) are training rows too"),
        "{shared}"
    );
    let apart = compare("80:");
    assert!(!apart.contains("training rows too"), "{apart}");
    let test_file = |data: &str, test: &str| {
        ok_stderr(
            &d,
            &[
                "compare",
                data,
                "--train",
                ":80",
                "--test-file",
                test,
                "--json",
            ],
        )
    };
    let itself = test_file("copy.csv", "copy.csv");
    assert!(
        itself.contains("copy.csv: its rows 0:80 are the training rows"),
        "{itself}"
    );
    let other = test_file("copy.csv", "sim.csv");
    assert!(!other.contains("are the training rows"), "{other}");
}

#[test]
fn a_plain_fit_refuses_spikes_in_a_real_recording_and_a_robust_one_sets_them_aside() {
    // The counts file (347 rows after a comment and a header) with data rows 10, 100 and
    // 200 read three times too large, as a glitching logger might.
    let d = scratch("real_spikes");
    let text = std::fs::read_to_string(real("ellipsoid-fit-python-counts.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    for row in [10, 100, 200] {
        let line = &mut lines[2 + row];
        *line = line
            .split(',')
            .map(|v| (3 * v.parse::<i64>().unwrap()).to_string())
            .collect::<Vec<_>>()
            .join(",");
    }
    std::fs::write(d.join("spiked.csv"), lines.join("\n") + "\n").unwrap();
    let fit = |robust: bool, data: &str, out: &str| {
        let mut args = vec!["fit", data, "--method", "ellipsoid", "-o", out];
        if robust {
            args.push("--robust");
        }
        ok_stderr(&d, &args)
    };
    // Least squares runs off with the spikes to an ellipsoid 37 times the readings'
    // spread (its offset 10⁵ standard errors from the clean file's), which is refused,
    // saying why and what to do.
    let plain = run(
        &d,
        &[
            "fit",
            "spiked.csv",
            "--method",
            "ellipsoid",
            "-o",
            "plain.json",
        ],
    );
    let said = String::from_utf8_lossy(&plain.stderr);
    assert_eq!(plain.status.code(), Some(1), "{said}");
    assert!(said.contains("the ellipsoid fit ran off"), "{said}");
    assert!(
        said.contains("3 of the 347 readings lie far off the ellipsoid the others outline"),
        "{said}"
    );
    assert!(said.contains("fit --robust sets such rows aside"), "{said}");
    assert!(!d.join("plain.json").exists());
    let clean = fit(
        false,
        &real("ellipsoid-fit-python-counts.csv"),
        "clean.json",
    );
    assert!(!clean.contains("far off"), "{clean}");
    let robust = fit(true, "spiked.csv", "robust.json");
    assert!(
        robust.contains("--robust set aside 3 rows as outliers: lines 13, 103, 203 of spiked.csv"),
        "{robust}"
    );
    // With the spikes set aside, the robust fit is a fit of the clean rows: its offset is
    // the plain fit's of the clean file to well within that fit's standard errors
    // (Tukey's weights on the clean rows are near 1).
    let offset = |file: &str, key: &str| -> Vec<f64> {
        read_json(d.join(file))["params"][key]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let (o_clean, se) = (
        offset("clean.json", "offset"),
        read_json(d.join("clean.json")),
    );
    let se: Vec<f64> = se["params"]["stderr"]["offset"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let o_robust = offset("robust.json", "offset");
    for k in 0..3 {
        assert!(
            (o_robust[k] - o_clean[k]).abs() < 0.5 * se[k],
            "{o_robust:?} vs {o_clean:?} ± {se:?}"
        );
    }
}

#[test]
fn robust_fits_name_the_lines_they_set_aside_and_score_the_rows_kept() {
    let d = scratch("robust_lines");
    simulate_96(&d, 3, "sim.csv");
    let text = std::fs::read_to_string(d.join("sim.csv")).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    // After the comment and the header, 40 rows, a comment, then a spike on line 44.
    lines.insert(42, "# bumped");
    lines.insert(43, "46000,20000,-3000,50000,0,0,0");
    std::fs::write(d.join("spiked.csv"), lines.join("\n") + "\n").unwrap();
    let err = ok_stderr(
        &d,
        &[
            "fit",
            "spiked.csv",
            "--method",
            "ellipsoid",
            "--robust",
            "-o",
            "m.json",
        ],
    );
    assert!(
        err.contains("--robust set aside 1 row as an outlier: line 44 of spiked.csv"),
        "{err}"
    );
    assert_eq!(
        read_json(d.join("m.json"))["rejected_rows"],
        serde_json::json!([40])
    );
    let shown = ok(&d, &["show", "m.json"]);
    assert!(
        shown.contains("\n--robust set aside 1 training row (data rows, 0-based: 40)\n"),
        "{shown}"
    );
    // The score of the rows kept is what evaluate gives on the file without the spike.
    let kept = err
        .lines()
        .flat_map(|l| l.split(" ("))
        .find_map(|s| s.strip_suffix(" on the 96 rows kept); wrote m.json"))
        .unwrap_or_else(|| panic!("no score of the rows kept in {err}"));
    let e = json(&d, &["evaluate", "m.json", "sim.csv", "--json"]);
    let rmse = e["after"]["rmse"].as_f64().unwrap();
    assert_eq!(kept, tamcal::metrics::significant(rmse, 5), "{err}");
}

#[test]
fn a_reference_column_of_another_name_is_used_by_fit_and_remembered_by_the_model() {
    let d = scratch("reference_column_cli");
    simulate_96(&d, 2, "sim.csv");
    let text = std::fs::read_to_string(d.join("sim.csv")).unwrap();
    let renamed = text.replacen("bx,by,bz,b_ref,", "bx,by,bz,F_scalar,", 1);
    assert_ne!(text, renamed);
    std::fs::write(d.join("renamed.csv"), renamed).unwrap();
    let fit = |data: &str, out: &str, extra: &[&str]| {
        let args = [
            &[
                "fit", data, "--method", "hybrid", "--rows", ":80", "-o", out,
            ][..],
            extra,
        ]
        .concat();
        ok(&d, &args);
    };
    fit("sim.csv", "b_ref.json", &[]);
    fit(
        "renamed.csv",
        "named.json",
        &["--reference-column", "f_scalar"],
    );
    let (a, b) = (
        read_json(d.join("b_ref.json")),
        read_json(d.join("named.json")),
    );
    assert_eq!(b["training"]["reference"], "column F_scalar");
    assert_eq!(b["training"]["reference_column"], "F_scalar");
    assert_eq!(a["params"], b["params"]);
    assert_eq!(a["training_metrics"], b["training_metrics"]);
    // evaluate looks for the column the model was trained against, as it does for the
    // vector columns, and a model without one (older files) falls back to b_ref.
    let evaluate =
        |m: &str, data: &str| json(&d, &["evaluate", m, data, "--rows", "80:", "--json"]);
    let expected = evaluate("b_ref.json", "sim.csv");
    assert_eq!(evaluate("named.json", "renamed.csv"), expected);
    let mut old = a.clone();
    old["training"]
        .as_object_mut()
        .unwrap()
        .remove("reference_column");
    std::fs::write(d.join("old.json"), old.to_string()).unwrap();
    assert_eq!(evaluate("old.json", "sim.csv"), expected);
    // Without the column, a vector model is scored against its own field, and says
    // where that came from: the reference it was fitted against, or its own fit.
    let no_reference = |model: &str| {
        let o = run(&d, &["evaluate", model, "renamed.csv", "--json"]);
        assert!(o.status.success());
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let err = no_reference("b_ref.json");
    assert!(err.contains("no reference column and no --field: scored against F = 50000.000, the reference of the model's training rows,"), "{err}");
    fit_ellipsoid(&d, "renamed.csv", "fitted.json");
    let err = no_reference("fitted.json");
    assert!(
        err.contains("no reference column and no --field: scored against F = ")
            && err.contains(", the field strength the model fitted,"),
        "{err}"
    );
}

#[test]
fn a_model_reads_a_file_whose_columns_are_named_and_ordered_otherwise() {
    let d = scratch("model_columns");
    simulate_96(&d, 3, "sim.csv");
    ok(
        &d,
        &[
            "fit",
            "sim.csv",
            "--method",
            "hybrid",
            "-o",
            "model.json",
            "-q",
        ],
    );
    // The same rows with the vector columns renamed and moved: z first, then x, then y.
    let text = std::fs::read_to_string(d.join("sim.csv")).unwrap();
    let mut moved = String::new();
    for line in text.lines() {
        if line.starts_with('#') {
            moved.push_str(line);
        } else {
            let f: Vec<&str> = line.split(',').collect();
            let (bx, by, bz) = if f[0] == "bx" {
                ("mag_x", "mag_y", "mag_z")
            } else {
                (f[0], f[1], f[2])
            };
            moved.push_str(&[bz, bx, by].join(","));
            moved.push(',');
            moved.push_str(&f[3..].join(","));
        }
        moved.push('\n');
    }
    std::fs::write(d.join("moved.csv"), moved).unwrap();
    let columns = ["--columns", "mag_x,mag_y,mag_z"];

    let evaluate = |data: &str, extra: &[&str]| {
        json(
            &d,
            &[&["evaluate", "model.json", data, "--json"][..], extra].concat(),
        )
    };
    assert_eq!(evaluate("moved.csv", &columns), evaluate("sim.csv", &[]));

    ok(&d, &["apply", "model.json", "sim.csv", "-o", "a.csv"]);
    ok(
        &d,
        &[
            &["apply", "model.json", "moved.csv", "-o", "b.csv"][..],
            &columns,
        ]
        .concat(),
    );
    let last_five = |name: &str| -> Vec<String> {
        std::fs::read_to_string(d.join(name))
            .unwrap()
            .lines()
            .map(|l| l.rsplitn(6, ',').take(5).collect::<Vec<_>>().join(","))
            .collect()
    };
    // b_corr, b_std, cx, cy, cz are the same, whatever the input's column order.
    assert_eq!(last_five("b.csv"), last_five("a.csv"));

    ok(
        &d,
        &[
            &["report", "model.json", "moved.csv", "--out", "report"][..],
            &columns,
        ]
        .concat(),
    );
    // compare reads its test file through --test-columns.
    let compare = |test: &str, extra: &[&str]| scores(&compare_on_file(&d, "sim.csv", test, extra));
    assert_eq!(
        compare("moved.csv", &["--test-columns", "mag_x,mag_y,mag_z"]),
        compare("sim.csv", &[])
    );

    // Without --columns the error says which columns the model was fitted on.
    let o = run(&d, &["apply", "model.json", "moved.csv", "-o", "c.csv"]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("no column `bx`") && err.contains("was fitted on columns bx,by,bz"),
        "{err}"
    );
    assert!(!d.join("c.csv").exists());
}

#[test]
fn a_calibration_carries_over_to_a_second_recording_once_its_columns_are_matched() {
    // The HMC5883L's two recordings have their y and z columns swapped (claims.rs shows
    // it from the fitted matrices). A model of the full-sphere recording, scored on the
    // tilt recording against the field it fitted, makes that file worse read as it is and
    // better read as bx,bz,by. It does not reach the 0.0025 G of its own file: the offset
    // (hard iron) moved between the sessions.
    let d = scratch("second_recording");
    let full = common::real("hmc5883l-full-sphere.csv");
    let tilt = common::real("hmc5883l-tilt-sphere.csv");
    ok(
        &d,
        &[
            "fit",
            &full,
            "--method",
            "ellipsoid",
            "-o",
            "full.json",
            "-q",
        ],
    );
    let rmse = |extra: &[&str]| {
        let e = json(
            &d,
            &[&["evaluate", "full.json", &tilt, "--json", "-q"][..], extra].concat(),
        );
        (
            e["before"]["rmse"].as_f64().unwrap(),
            e["after"]["rmse"].as_f64().unwrap(),
        )
    };
    let (before, as_is) = rmse(&[]);
    let (_, matched) = rmse(&["--columns", "bx,bz,by"]);
    assert!(as_is > before, "as it is: {before} → {as_is}");
    assert!(matched < 0.6 * before, "matched: {before} → {matched}");
}

#[test]
fn a_test_file_is_read_with_options_of_its_own() {
    let d = scratch("test_file_options");
    simulate_96(&d, 1, "sim.csv");
    // The same sensor in another field, then that recording as loggers write it: without
    // its reference, without a header, with the reference under another name.
    simulate_96_with(&d, 2, "far.csv", &["--field", "45000"]);
    let rows_of = |name: &str| -> Vec<String> {
        let text = std::fs::read_to_string(d.join(name)).unwrap();
        text.lines().skip(2).map(String::from).collect()
    };
    let write = |name: &str, header: Option<&str>, rows: &[String], fields: usize| {
        let mut text: String = header.map(|h| format!("{h}\n")).unwrap_or_default();
        for r in rows {
            let kept: Vec<&str> = r.split(',').take(fields).collect();
            text += &(kept.join(",") + "\n");
        }
        std::fs::write(d.join(name), text).unwrap();
    };
    let far = rows_of("far.csv");
    write("far_no_ref.csv", Some("bx,by,bz"), &far, 3);
    write("far_bare.csv", None, &far, 3);
    write("far_f.csv", Some("bx,by,bz,F"), &far, 4);
    let expected = scores(&compare_on_file(&d, "sim.csv", "far.csv", &[]));
    let same = |data: &str, test: &str, extra: &[&str]| {
        assert_eq!(
            scores(&compare_on_file(&d, data, test, extra)),
            expected,
            "{data} {test} {extra:?}"
        );
    };
    same("sim.csv", "far_no_ref.csv", &["--test-field", "45000"]);
    same(
        "sim.csv",
        "far_bare.csv",
        &["--test-header", "bx,by,bz", "--test-field", "45000"],
    );
    same("sim.csv", "far_f.csv", &["--test-reference-column", "F"]);
    // A column named for the test file is its reference, whatever --field says of DATA.
    same(
        "sim.csv",
        "far_f.csv",
        &["--test-reference-column", "F", "--field", "50000"],
    );
    // --header describes DATA alone: the test file keeps its header line.
    write("sim_bare.csv", None, &rows_of("sim.csv"), 4);
    same("sim_bare.csv", "far.csv", &["--header", "bx,by,bz,b_ref"]);

    // Without a reference the test file is scored against the training rows' constant
    // reference, and the warning says how to give its own.
    let o = run(
        &d,
        &[
            "compare",
            "sim.csv",
            "--train",
            ":80",
            "--test-file",
            "far_no_ref.csv",
            "--restarts",
            "0",
            "--json",
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("far_no_ref.csv: no reference column")
            && err.contains("F = 50000")
            && err.contains("--test-field F"),
        "{err}"
    );
    let c: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        scores(&c),
        scores(&compare_on_file(
            &d,
            "sim.csv",
            "far_no_ref.csv",
            &["--test-field", "50000"]
        ))
    );
    // A reading 5 000 nT from that reference is far off it: the yardstick was the wrong
    // one, and only --test-field puts it right.
    assert!(c["before"]["mae"].as_f64().unwrap() > 4000.0, "{c}");
}

#[test]
fn inducing_points_not_below_the_rows_give_the_exact_gp_and_say_so() {
    let d = scratch("inducing_exact");
    simulate_96(&d, 3, "sim.csv");
    for method in ["gpr", "hybrid"] {
        let o = run(
            &d,
            &[
                "fit",
                "sim.csv",
                "--method",
                method,
                "--rows",
                ":80",
                "--inducing",
                "80",
                "-o",
                "m.json",
            ],
        );
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{err}");
        assert!(
            err.contains("--inducing 80 is not below the 80 training rows"),
            "{method}: {err}"
        );
        let m = read_json(d.join("m.json"));
        assert!(m["params"]["gp"]["exact"].is_object(), "{method}");
    }
}

#[test]
fn optimize_inducing_moves_a_sparse_gp_s_points_and_says_what_it_gained() {
    let d = scratch("optimize_inducing");
    let sim = |seed: &str, rows: &str, name: &str| {
        ok(
            &d,
            &[
                "simulate",
                "--samples",
                rows,
                "--seed",
                seed,
                "--nonlinear",
                "0.02",
                "--field-range",
                "45000:55000",
                "-o",
                name,
            ],
        );
    };
    sim("5", "1000", "train.csv");
    sim("6", "400", "test.csv");
    let fit = |extra: &[&str], out: &str| {
        let mut args = vec![
            "fit",
            "train.csv",
            "--method",
            "gpr",
            "--inducing",
            "16",
            "-o",
            out,
        ];
        args.extend_from_slice(extra);
        let o = run(&d, &args);
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(o.status.success(), "{err}");
        (
            err,
            read_json(d.join(out))["params"]["gp"]["sparse"].clone(),
        )
    };
    let (err, fixed) = fit(&[], "fixed.json");
    assert!(!err.contains("inducing points:"), "{err}");
    assert!(fixed["inducing_optimization"].is_null(), "{fixed}");
    let (err, moved) = fit(&["--optimize-inducing"], "moved.json");
    assert!(err.contains("moved the 16 inducing points: bound"), "{err}");
    let record = &moved["inducing_optimization"];
    // fit says when the search stopped at its limit, and only then.
    let capped = matches!(
        record["termination"].as_str(),
        Some("max_iterations" | "max_evaluations")
    );
    assert_eq!(
        err.contains("the search's limit stopped it"),
        capped,
        "{err}"
    );
    let (before, after) = (
        record["bound_before"].as_f64().unwrap(),
        moved["bound"].as_f64().unwrap(),
    );
    // The second search starts where the fixed-points fit ended, and only climbs.
    let fixed_bound = fixed["bound"].as_f64().unwrap();
    assert!(
        (before - fixed_bound).abs() <= 1e-9 * fixed_bound.abs(),
        "{before} vs {fixed_bound}"
    );
    assert!(after > before, "{after} vs {before}");
    // Sixteen points where k-means++ puts them leave the GP next to nothing of this
    // sensor's cubic error to learn (held-out RMSE 176 nT, in fields the training rows
    // did not have exactly); moved, they carry most of it (29 nT). Training on
    // simulation seeds 7 and 9 instead gave 173 → 30 and 176 → 34 nT.
    let rmse = |model: &str| {
        let out = ok(&d, &["evaluate", model, "test.csv", "--json"]);
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        v["after"]["rmse"].as_f64().unwrap()
    };
    let (rf, rm) = (rmse("fixed.json"), rmse("moved.json"));
    assert!(rm < 0.5 * rf, "moved {rm} against fixed {rf}");
    // The report says so too, among the fitted parameters.
    ok(&d, &["report", "moved.json", "test.csv", "--out", "report"]);
    let html = std::fs::read_to_string(d.join("report/report.html")).unwrap();
    assert!(
        html.contains("16 inducing points moved: bound"),
        "no row for the moved points in report/report.html"
    );
    // On an exact fit there are no inducing points to move, and fit says so.
    simulate_96(&d, 3, "sim.csv");
    let o = run(
        &d,
        &[
            "fit",
            "sim.csv",
            "--method",
            "hybrid",
            "--optimize-inducing",
            "-o",
            "exact.json",
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains(
            "--optimize-inducing applies to a sparse GP, and 96 training rows were fitted exactly"
        ),
        "{err}"
    );
}

#[test]
fn fit_prints_the_vector_parameters_it_saved() {
    let d = scratch("printed_parameters");
    simulate_96_with(&d, 2, "sim.csv", &["--nonlinear", "2e-3"]);
    // The three numbers after `label: ` on the line that has it.
    let printed = |err: &str, label: &str| -> Vec<f64> {
        let line = err
            .lines()
            .find_map(|l| l.trim().strip_prefix(label))
            .unwrap_or_else(|| panic!("no `{label}` in {err}"));
        line.split(" (±")
            .next()
            .unwrap()
            .split(", ")
            .map(|x| x.trim().parse().unwrap())
            .collect()
    };
    let saved = |key: &str| -> Vec<f64> {
        read_json(d.join("m.json"))["params"][key]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    for (method, label, key) in [
        ("ellipsoid", "hard-iron offset b: ", "offset"),
        ("linear9", "scale S: ", "scale"),
        ("cubic", "cubic c: ", "cubic"),
    ] {
        let err = ok_stderr(&d, &["fit", "sim.csv", "--method", method, "-o", "m.json"]);
        let (shown, kept) = (printed(&err, label), saved(key));
        assert_eq!(shown.len(), 3, "{err}");
        for (s, k) in shown.iter().zip(&kept) {
            // Five significant digits: within half a unit of the fifth.
            assert!((s - k).abs() <= 5e-5 * k.abs(), "{method}: {s} vs {k}");
        }
        // And what the parameters' error does to the corrected magnitude over the sphere
        // (the unit tests check the numbers).
        let range: Vec<f64> = err
            .lines()
            .find_map(|l| {
                l.trim()
                    .strip_prefix("their error moves the corrected magnitude by ")
            })
            .and_then(|rest| rest.split(" (1σ) over the sphere").next())
            .unwrap_or_else(|| panic!("no error over the sphere in {err}"))
            .split(" to ")
            .map(|x| x.parse().unwrap())
            .collect();
        assert!(
            range.len() == 2 && 0.0 < range[0] && range[0] <= range[1],
            "{method}: {range:?}"
        );
    }
    let hybrid = ok_stderr(
        &d,
        &[
            "fit",
            "sim.csv",
            "--method",
            "hybrid",
            "--base",
            "ellipsoid",
            "-o",
            "m.json",
        ],
    );
    assert!(
        hybrid.contains("  its ellipsoid base:\n    hard-iron offset b: ")
            && hybrid.contains("    soft-iron matrix A: ["),
        "{hybrid}"
    );
    // Left to choose, the hybrid takes the cubic base on this sensor, and says why.
    let hybrid = ok_stderr(
        &d,
        &["fit", "sim.csv", "--method", "hybrid", "-o", "m.json"],
    );
    assert!(
        hybrid.contains("note: the hybrid's base: cubic, since the sensor has a cubic error")
            && hybrid.contains("  its cubic base:\n    offset z: ")
            && hybrid.contains("    cubic c: "),
        "{hybrid}"
    );
    let gpr = ok_stderr(&d, &["fit", "sim.csv", "-o", "m.json"]);
    assert!(!gpr.contains("offset"), "{gpr}");
}

#[test]
fn show_prints_what_a_model_file_holds() {
    let d = scratch("show");
    simulate_96(&d, 2, "sim.csv");
    // The value and standard error on the row `name` of the section that starts with
    // `section`, as `show` prints them (six significant digits).
    let row = |out: &str, section: &str, name: &str| -> (f64, f64) {
        let rest = &out[out
            .find(section)
            .unwrap_or_else(|| panic!("no {section} in {out}"))..];
        let line = rest
            .lines()
            .find_map(|l| l.trim().strip_prefix(name))
            .unwrap_or_else(|| panic!("no `{name}` in {out}"));
        let (v, se) = line.trim().split_once(" ± ").expect("value ± error");
        (v.parse().unwrap(), se.parse().unwrap())
    };
    let close = |a: f64, b: f64| (a - b).abs() <= 5e-6 * b.abs();
    ok(
        &d,
        &[
            "fit",
            "sim.csv",
            "--method",
            "ellipsoid",
            "--rows",
            ":80",
            "-o",
            "e.json",
            "-q",
        ],
    );
    let out = ok(&d, &["show", "e.json"]);
    let saved = read_json(d.join("e.json"));
    assert!(
        out.starts_with("e.json: ellipsoid model, written by tamcal "),
        "{out}"
    );
    assert!(
        out.contains("trained on 80 rows (rows 0:80) of sim.csv, columns bx,by,bz\n"),
        "{out}"
    );
    for i in 0..3 {
        let (v, se) = row(&out, "parameters", &format!("offset b[{i}]"));
        let p = &saved["params"];
        assert!(close(v, p["offset"][i].as_f64().unwrap()), "{v} in {out}");
        assert!(
            close(se, p["stderr"]["offset"][i].as_f64().unwrap()),
            "{se} in {out}"
        );
    }
    let after: f64 = out
        .lines()
        .find_map(|l| l.strip_prefix("after"))
        .and_then(|l| l.split_whitespace().nth(1))
        .unwrap()
        .parse()
        .unwrap();
    let rmse = saved["training_metrics"]["after"]["rmse"].as_f64().unwrap();
    assert!((after - rmse).abs() <= 5e-5 * rmse, "{after} vs {rmse}");

    // A hybrid shows its GP and then its base's parameters.
    ok(
        &d,
        &[
            "fit",
            "sim.csv",
            "--method",
            "hybrid",
            "--base",
            "ellipsoid",
            "-o",
            "h.json",
            "-q",
        ],
    );
    let out = ok(&d, &["show", "h.json"]);
    let base = &read_json(d.join("h.json"))["params"]["base"];
    // With a reference, the hybrid's default kernel.
    assert!(
        out.starts_with("h.json: hybrid model, kernel rbf+poly3+poly4, exact GP, "),
        "{out}"
    );
    assert!(out.contains("act on unit directions"), "{out}");
    let (v, se) = row(&out, "its ellipsoid base:", "A[1][2]");
    assert!(
        close(v, base["matrix"][1][2].as_f64().unwrap()),
        "{v} in {out}"
    );
    assert!(
        close(se, base["stderr"]["matrix"][1][2].as_f64().unwrap()),
        "{se} in {out}"
    );

    // gpr on a constant reference: the file's warnings, word for word.
    ok(&d, &["fit", "sim.csv", "-o", "g.json", "-q"]);
    let out = ok(&d, &["show", "g.json"]);
    let warnings = read_json(d.join("g.json"))["warnings"].clone();
    let warnings = warnings.as_array().unwrap();
    assert!(!warnings.is_empty());
    for w in warnings {
        assert!(
            out.contains(&format!("  {}\n", w.as_str().unwrap())),
            "{w} in {out}"
        );
    }
    assert!(out.contains("noise bound σ"), "{out}");
    // Its field gauge, with the misfit the file holds.
    let gauge = "field gauge: an ellipsoid fitted on the training rows, misfit ";
    let at = out.find(gauge).unwrap_or_else(|| panic!("{out}")) + gauge.len();
    let shown: f64 = out[at..].split(' ').next().unwrap().parse().unwrap();
    let misfit = read_json(d.join("g.json"))["params"]["field_gauge"]["residual_rms"]
        .as_f64()
        .unwrap();
    assert!(
        (shown / misfit - 1.0).abs() < 1e-4,
        "{shown} against {misfit}"
    );

    // What is not a model file is refused as `apply` refuses it.
    let o = run(&d, &["show", "sim.csv"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("sim.csv: line 1, column 1: not a readable model file"),
        "{err}"
    );
}

#[test]
fn rows_far_from_every_training_attitude_are_named_by_evaluate_apply_and_report() {
    // A sensor recorded over its upper half (true direction's z ≥ 0) and scored on the
    // lower: the band z < −0.5 is more than a cell from any training attitude, the band
    // −0.5 ≤ z < 0 next to one. The readings are seen from the centre of the training
    // readings, within a degree of the true directions on this sensor; so the rows whose
    // true z is below −0.53 must be counted and those above −0.47 not.
    let d = scratch("far_attitudes");
    ok(
        &d,
        &[
            "simulate",
            "--samples",
            "400",
            "--seed",
            "5",
            "-o",
            "sim.csv",
            "-q",
        ],
    );
    let text = std::fs::read_to_string(d.join("sim.csv")).unwrap();
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let header = lines.next().unwrap();
    let (mut upper, mut lower) = (vec![header], vec![header]);
    let (mut surely, mut maybe) = (0, 0);
    for line in lines {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let z = v[6] / (v[4] * v[4] + v[5] * v[5] + v[6] * v[6]).sqrt();
        if z >= 0.0 {
            upper.push(line);
        } else {
            lower.push(line);
            surely += usize::from(z < -0.53);
            maybe += usize::from(z < -0.47);
        }
    }
    std::fs::write(d.join("upper.csv"), upper.join("\n") + "\n").unwrap();
    std::fs::write(d.join("lower.csv"), lower.join("\n") + "\n").unwrap();
    let rows = lower.len() - 1;
    ok(
        &d,
        &[
            "fit",
            "upper.csv",
            "--method",
            "ellipsoid",
            "-o",
            "m.json",
            "-q",
        ],
    );
    // "K of N rows (P %) point 30° or more away": K.
    let counted = |err: &str| -> usize {
        let at = err
            .find(&format!(" of {rows} rows ("))
            .unwrap_or_else(|| panic!("no count in {err}"));
        let before = &err[..at];
        let from = before.rfind(' ').unwrap() + 1;
        assert!(err.contains("point 30° or more away from every attitude of the training rows: the correction is extrapolated there"), "{err}");
        before[from..].parse().unwrap()
    };
    let err = ok_stderr(&d, &["evaluate", "m.json", "lower.csv"]);
    let k = counted(&err);
    assert!(
        surely <= k && k <= maybe && surely > rows / 3,
        "{surely} ≤ {k} ≤ {maybe}"
    );
    let err = ok_stderr(&d, &["apply", "m.json", "lower.csv", "-o", "out.csv"]);
    assert_eq!(counted(&err), k, "{err}");
    ok(&d, &["report", "m.json", "lower.csv", "-o", "rep", "-q"]);
    let html = std::fs::read_to_string(d.join("rep/report.html")).unwrap();
    assert!(
        html.contains(&format!("<p>{k} of {rows} rows (")),
        "no far rows in the report"
    );
    // Its coverage figure tints the far cells: the 8 of the band z < −0.5.
    let svg = std::fs::read_to_string(d.join("rep/coverage.svg")).unwrap();
    assert_eq!(svg.matches("fill=\"#F5D4C8\"").count(), 8);
    assert!(html.contains("cells tinted red lie 30° or more from every training reading"));
    // compare says it of its test file.
    let err = ok_stderr(&d, &["compare", "upper.csv", "--test-file", "lower.csv"]);
    assert_eq!(counted(&err), k, "{err}");
    // Nothing is far on the attitudes the model was fitted on, nor on the whole sphere
    // fitted on the whole sphere.
    for (model, data) in [("m.json", "upper.csv"), ("all.json", "sim.csv")] {
        if model == "all.json" {
            ok(
                &d,
                &["fit", "sim.csv", "--method", "ellipsoid", "-o", model, "-q"],
            );
        }
        let err = ok_stderr(&d, &["evaluate", model, data]);
        assert!(!err.contains("or more away from every attitude"), "{err}");
    }
    ok(&d, &["report", "all.json", "sim.csv", "-o", "all", "-q"]);
    let svg = std::fs::read_to_string(d.join("all/coverage.svg")).unwrap();
    assert!(!svg.contains("#F5D4C8"));
}

#[test]
fn a_gpr_model_applied_in_another_field_is_named_by_its_field_gauge() {
    // The same sensor and attitudes in the training field and at 49 000 nT. The gauge's
    // reading of the field is checked against the simulator's, which knows it.
    let d = scratch("field_shift");
    simulate_96(&d, 1, "at50.csv");
    simulate_96_with(&d, 1, "at49.csv", &["--field", "49000"]);
    let fit = |method: &str, model: &str| {
        ok(
            &d,
            &[
                "fit", "at50.csv", "--method", method, "--rows", ":80", "-o", model, "-q",
            ],
        );
    };
    fit("gpr", "g.json");
    let misfit = read_json(d.join("g.json"))["params"]["field_gauge"]["residual_rms"]
        .as_f64()
        .unwrap();
    assert!(misfit > 0.5 && misfit < 2.0, "{misfit}");
    let named = "rows at attitudes those took in were recorded in a field of";
    let read_field = |err: &str| -> f64 {
        let at = err
            .find(named)
            .unwrap_or_else(|| panic!("no field in {err}"))
            + named.len();
        err[at..]
            .split_whitespace()
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    // The held-out rows in the training field: quiet.
    let err = ok_stderr(&d, &["evaluate", "g.json", "at50.csv", "--rows", "80:"]);
    assert!(!err.contains(named), "{err}");
    // At 49 000: evaluate, apply and report name it, and read the field within the
    // margin of the simulator's.
    let err = ok_stderr(&d, &["evaluate", "g.json", "at49.csv", "--rows", "80:"]);
    assert!((read_field(&err) - 49_000.0).abs() < 5.0 * misfit, "{err}");
    assert!(err.contains("where the training rows' reference was 50000.0: gpr learnt its correction as a function of the reading there"), "{err}");
    let err = ok_stderr(&d, &["apply", "g.json", "at49.csv", "-o", "out.csv"]);
    assert!((read_field(&err) - 49_000.0).abs() < 5.0 * misfit, "{err}");
    // Its summary gives what the gauge read beside the corrected magnitude.
    let gauged = "\n  field gauge:       mean ";
    let at = err.find(gauged).unwrap_or_else(|| panic!("{err}")) + gauged.len();
    let mean: f64 = err[at..].split(',').next().unwrap().parse().unwrap();
    assert!((mean - read_field(&err)).abs() < 0.1, "{err}");
    ok(
        &d,
        &[
            "report", "g.json", "at49.csv", "--rows", "80:", "-o", "rep", "-q",
        ],
    );
    let html = std::fs::read_to_string(d.join("rep/report.html")).unwrap();
    assert!(html.contains("<p><strong>Another field:</strong> Read by the ellipsoid"));
    assert!(html.contains("at 49000.0, outside the training rows' reference of 50000.0: the scores above measure how the calibration transfers"));
    // In the training field the report says what the gauge read, and no transfer.
    ok(
        &d,
        &[
            "report", "g.json", "at50.csv", "--rows", "80:", "-o", "own", "-q",
        ],
    );
    let html = std::fs::read_to_string(d.join("own/report.html")).unwrap();
    assert!(html.contains(
        "within its margin of the training reference, so in the field gpr was trained in"
    ));
    assert!(
        !html.contains("Another field") && !html.contains("outside the training rows' reference")
    );
    assert!(html.contains("cannot be measured here"));
    // The methods that carry to another field have no gauge and say nothing; nor does a
    // gpr model file written before gauges were.
    fit("hybrid", "h.json");
    let err = ok_stderr(&d, &["apply", "h.json", "at49.csv", "-o", "out.csv"]);
    assert!(
        !err.contains(named) && !err.contains("field gauge"),
        "{err}"
    );
    let mut old = read_json(d.join("g.json"));
    old["params"].as_object_mut().unwrap().remove("field_gauge");
    std::fs::write(d.join("old.json"), old.to_string()).unwrap();
    let err = ok_stderr(&d, &["apply", "old.json", "at49.csv", "-o", "out.csv"]);
    assert!(!err.contains(named), "{err}");
}

#[test]
fn vector_methods_write_components_and_parameters() {
    let d = scratch("vector");
    simulate_96(&d, 2, "sim.csv");
    for method in ["ellipsoid", "linear9", "cubic", "hybrid"] {
        ok(
            &d,
            &[
                "fit", "sim.csv", "--method", method, "--rows", ":80", "-o", "m.json",
            ],
        );
        ok(&d, &["apply", "m.json", "sim.csv", "-o", "out.csv"]);
        let text = std::fs::read_to_string(d.join("out.csv")).unwrap();
        let header = text.lines().next().unwrap();
        assert!(
            header.ends_with(",b_corr,b_std,cx,cy,cz"),
            "{method}: {header}"
        );
        let m = read_json(d.join("m.json"));
        match method {
            "ellipsoid" => {
                assert_eq!(m["params"]["offset"].as_array().unwrap().len(), 3);
                assert_eq!(m["params"]["matrix"].as_array().unwrap().len(), 3);
                assert!((m["params"]["field"].as_f64().unwrap() - 50_000.0).abs() < 1e-9);
                assert_eq!(m["kernel"], serde_json::Value::Null);
            }
            "linear9" => {
                for k in ["offset", "scale", "nonorthogonality", "stderr"] {
                    assert!(!m["params"][k].is_null(), "{k}");
                }
            }
            "cubic" => {
                for k in ["offset", "scale", "nonorthogonality", "cubic", "stderr"] {
                    assert!(!m["params"][k].is_null(), "{k}");
                }
                assert_eq!(m["params"]["stderr"]["cubic"].as_array().unwrap().len(), 3);
                assert!(m["params"]["f_statistic"].as_f64().unwrap() >= 0.0);
            }
            _ => assert_eq!(m["params"]["base_method"], "ellipsoid"),
        }
        // The corrected vector's length is the corrected magnitude.
        for l in text.lines().skip(1).take(5) {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            let n = v.len();
            let len = (v[n - 3].powi(2) + v[n - 2].powi(2) + v[n - 1].powi(2)).sqrt();
            let b_corr = v[7];
            assert!((len - b_corr).abs() < 1e-6 * b_corr);
        }
        // A vector model's file from before it held its parameters' covariance corrects
        // as it did, without a b_std.
        if method != "hybrid" {
            let mut old = m.clone();
            old["params"].as_object_mut().unwrap().remove("covariance");
            std::fs::write(d.join("old.json"), old.to_string()).unwrap();
            ok(&d, &["apply", "old.json", "sim.csv", "-o", "old.csv"]);
            let old_text = std::fs::read_to_string(d.join("old.csv")).unwrap();
            let mut old_lines = old_text.lines();
            assert!(old_lines.next().unwrap().ends_with(",b_corr,cx,cy,cz"));
            for (new, old) in text.lines().skip(1).zip(old_lines) {
                let new: Vec<&str> = new.split(',').collect();
                let old: Vec<&str> = old.split(',').collect();
                assert_eq!(old[..8], new[..8], "{method}: b_corr");
                assert_eq!(old[8..], new[9..], "{method}: cx,cy,cz");
            }
        }
    }
}

#[test]
fn compare_lists_every_method_and_kernel() {
    let d = scratch("compare");
    simulate_96(&d, 3, "sim.csv");
    let c = json(
        &d,
        &[
            "compare",
            "sim.csv",
            "--train",
            ":80",
            "--test",
            "80:",
            "--json",
            "--restarts",
            "1",
        ],
    );
    assert_eq!(
        keys(&c),
        sorted(&["train_rows", "test_rows", "before", "results"])
    );
    assert_eq!(c["train_rows"], 80);
    assert_eq!(c["test_rows"], 16);
    let results = c["results"].as_array().unwrap();
    assert_eq!(results.len(), 12);
    for r in results {
        assert_eq!(
            keys(r),
            sorted(&["method", "kernel", "after", "fit_seconds", "lml"])
        );
        let has_kernel = matches!(r["method"].as_str().unwrap(), "gpr" | "hybrid");
        assert_eq!(r["kernel"].is_string(), has_kernel);
        assert_eq!(r["lml"].is_number(), has_kernel);
    }
    // The table marks the fits that warned: every gpr, whose reference is constant here,
    // and no vector method.
    let o = run(
        &d,
        &[
            "compare",
            "sim.csv",
            "--train",
            ":80",
            "--test",
            "80:",
            "--restarts",
            "0",
        ],
    );
    assert!(o.status.success());
    let (table, err) = (
        String::from_utf8_lossy(&o.stdout).to_string(),
        String::from_utf8_lossy(&o.stderr),
    );
    let line = |label: &str| {
        table
            .lines()
            .find(|l| l.starts_with(&format!("{label} ")))
            .unwrap_or_else(|| panic!("no {label} in {table}"))
            .to_string()
    };
    assert!(line("gpr rbf").starts_with("gpr rbf *"), "{table}");
    assert!(!line("ellipsoid").contains('*'), "{table}");
    assert!(table.contains("* the fit gave a warning"), "{table}");
    assert!(
        table.contains("LML: the GP's log marginal likelihood of its own targets"),
        "{table}"
    );
    // The hybrid's rows name the base its `auto` took: the ellipsoid, on a linear sensor.
    assert!(!line("hybrid-ellipsoid rbf").contains('*'), "{table}");
    // A note is advice and marks nothing: this sensor is linear, and on these rows its
    // cubic terms are not told from noise (F statistic 0.77).
    assert!(!line("cubic").contains('*'), "{table}");
    assert!(
        err.contains("note: cubic: the cubic terms are not told from noise (F statistic "),
        "{err}"
    );
    // The last column, the share of test rows within ±2 b_std, is what evaluate finds
    // of the same fit on the same rows; a method without b_std has none.
    let last = |label: &str| line(label).split_whitespace().last().unwrap().to_string();
    ok(
        &d,
        &[
            "fit",
            "sim.csv",
            "--method",
            "ellipsoid",
            "--rows",
            ":80",
            "-o",
            "e.json",
            "-q",
        ],
    );
    let err = ok_stderr(&d, &["evaluate", "e.json", "sim.csv", "--rows", "80:"]);
    let out = ok(&d, &["evaluate", "e.json", "sim.csv", "--rows", "80:"]);
    let share = out
        .split("corrected magnitude on ")
        .nth(1)
        .and_then(|r| r.split(" %").next())
        .unwrap_or_else(|| panic!("no share in {out}{err}"));
    assert_eq!(last("ellipsoid"), share, "{table}");
    assert!(table.contains("±2σ %: the share of test rows"), "{table}");
    // Against another file: the same sensor in a 45 000 nT field.
    simulate_96_with(&d, 3, "f45.csv", &["--field", "45000"]);
    let c = compare_on_file(&d, "sim.csv", "f45.csv", &[]);
    assert_eq!(c["test_rows"], 96);
    let rmse = |m: &str| {
        c["results"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["method"] == m)
            .unwrap()["after"]["rmse"]
            .as_f64()
            .unwrap()
    };
    assert!(rmse("ellipsoid") < 2.0);
    assert!(
        rmse("gpr") > 10.0,
        "gpr learnt the 50 000 nT reference and does not transfer"
    );
}

#[test]
fn simulate_options_shape_the_sensor() {
    let d = scratch("simulate");
    ok(
        &d,
        &[
            "simulate",
            "--samples",
            "50",
            "--seed",
            "4",
            "--noise",
            "0",
            "--offset",
            "1,2,3",
            "--scale",
            "1,1,1",
            "--nonorth",
            "0,0,0",
            "-o",
            "a.csv",
        ],
    );
    let text = std::fs::read_to_string(d.join("a.csv")).unwrap();
    for l in text.lines().skip(2) {
        let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
        for i in 0..3 {
            assert!((v[i] - v[4 + i] - (i + 1) as f64).abs() < 1e-9);
        }
    }
    ok(
        &d,
        &[
            "simulate",
            "--samples",
            "50",
            "--seed",
            "4",
            "--field-range",
            "45000:55000",
            "-o",
            "b.csv",
        ],
    );
    let text = std::fs::read_to_string(d.join("b.csv")).unwrap();
    let refs: Vec<f64> = text
        .lines()
        .skip(2)
        .map(|l| l.split(',').nth(3).unwrap().parse().unwrap())
        .collect();
    assert!(refs.iter().all(|r| (45_000.0..55_000.0).contains(r)));
    assert!(refs.iter().any(|r| (r - refs[0]).abs() > 100.0));

    // The comment line is the command that made the file: run again, with a cubic term
    // and non-default values in every option, it writes the same bytes.
    ok(
        &d,
        &[
            "simulate",
            "--samples",
            "30",
            "--seed",
            "7",
            "--field-range",
            "40000.5:60000",
            "--noise",
            "0.25",
            "--offset",
            "-1.5,2,1e-3",
            "--scale",
            "0.99,1.01,1",
            "--nonorth",
            "0.01,-0.02,0.003",
            "--nonlinear",
            "-0.004",
            "-o",
            "c.csv",
        ],
    );
    let text = std::fs::read_to_string(d.join("c.csv")).unwrap();
    let command = text
        .lines()
        .next()
        .unwrap()
        .strip_prefix("# tamcal ")
        .unwrap();
    let mut again: Vec<&str> = command.split(' ').collect();
    again.extend(["-o", "d.csv"]);
    ok(&d, &again);
    assert_eq!(std::fs::read_to_string(d.join("d.csv")).unwrap(), text);
}

#[test]
fn paper_is_deterministic_and_shows_the_trap() {
    let d = scratch("paper");
    let a = ok(&d, &["paper", "--json", "--seeds", "2", "--restarts", "1"]);
    let b = ok(&d, &["paper", "--json", "--seeds", "2", "--restarts", "1"]);
    let strip = |s: &str| {
        // fit_seconds are timings, everything else must repeat exactly.
        let mut v: serde_json::Value = serde_json::from_str(s).unwrap();
        for r in v["kernels"]["first_seed"]["results"]
            .as_array_mut()
            .unwrap()
        {
            r["fit_seconds"] = 0.into();
        }
        v
    };
    assert!(
        strip(&a) == strip(&b),
        "paper --json differs between two runs with the same seed"
    );
    let v = strip(&a);
    let methods = v["protocol"]["methods"].as_array().unwrap();
    let names: Vec<&str> = methods
        .iter()
        .map(|m| m["method"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "gpr",
            "gpr-unconstrained",
            "ellipsoid",
            "linear9",
            "cubic",
            "hybrid",
            "hybrid-ellipsoid",
            "hybrid-cubic"
        ]
    );
    let text = ok(&d, &["paper", "--seeds", "1", "--restarts", "0"]);
    for needle in [
        "§2.1",
        "§2.2",
        "§3.2",
        "Transfer",
        "1025.1",
        "3.45",
        "41.694",
        "gpr-unconstrained",
    ] {
        assert!(
            text.contains(needle),
            "{needle} missing from the paper tables"
        );
    }
}

#[test]
fn standard_input_and_output_stand_in_for_files() {
    let d = scratch("stdio");
    simulate_96(&d, 4, "sim.csv");
    fit_ellipsoid(&d, "sim.csv", "m.json");
    ok(&d, &["apply", "m.json", "sim.csv", "-o", "file.csv", "-q"]);
    let data = std::fs::read(d.join("sim.csv")).unwrap();
    let piped = run(
        &d,
        &[
            "simulate",
            "--samples",
            "96",
            "--seed",
            "4",
            "-o",
            "-",
            "-q",
        ],
    );
    assert_eq!(piped.stdout, data, "simulate -o - writes the file's bytes");
    // A model written to standard output is the model written to a file.
    let o = run_with_stdin(
        &d,
        &["fit", "-", "--method", "ellipsoid", "-o", "-", "-q"],
        &data,
    );
    std::fs::write(d.join("piped.json"), &o.stdout).unwrap();
    let a = json(&d, &["evaluate", "piped.json", "sim.csv", "--json"]);
    let b = json(&d, &["evaluate", "m.json", "sim.csv", "--json"]);
    assert_eq!(a, b);
    let o = run_with_stdin(&d, &["apply", "m.json", "-", "-o", "-", "-q"], &data);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(o.stdout, std::fs::read(d.join("file.csv")).unwrap());
    assert!(!d.join("-").exists(), "`-` must not become a file");
    let from_file = json(&d, &["evaluate", "m.json", "sim.csv", "--json"]);
    let o = run_with_stdin(&d, &["evaluate", "m.json", "-", "--json"], &data);
    let from_stdin: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(from_stdin, from_file);
    // Errors in piped data name standard input.
    let o = run_with_stdin(
        &d,
        &["apply", "m.json", "-", "-o", "-"],
        b"bx,by,bz\n1,2,x\n",
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("<stdin>:2:3 (column `bz`)"));
}

#[test]
fn compare_without_a_reference_scores_against_the_estimated_field_and_says_so() {
    let d = scratch("compare_no_reference");
    let data = real("sap6-hc.csv");
    let o = run(
        &d,
        &[
            "compare",
            &data,
            "--train",
            ":16",
            "--test",
            "16:",
            "--json",
            "--restarts",
            "0",
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("no reference column and no --field"), "{err}");
    // The GP kernels' shared warning is given once, naming them.
    assert!(err.contains("gpr rbf, gpr matern12"), "{err}");
    assert_eq!(err.matches("the reference is constant").count(), 1, "{err}");
    let c: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // The field compared against is the one the ellipsoid fits without a reference, to
    // the 8 digits the warning gives; so an ellipsoid model fitted on the same rows,
    // evaluated against its own field, scores nearly the same. Not exactly: compare
    // refits the ellipsoid with that field F given as the reference, which minimises
    // Σ(|A(x − b)| − F)² with A's scale free, where the fit without a reference minimises
    // Σ(|A₁(x − b)| − F)² with det A₁ = 1 and F free. Written alike, the first is the
    // second times (F/F′)², F′ its own field, so the two differ at second order in σ/F
    // (σ the residual): by up to 11σ²/F on these rows. A wrong yardstick, such as the raw
    // mean |B| (0.66 µT off), would be 10⁴ times that.
    ok(
        &d,
        &[
            "fit",
            &data,
            "--method",
            "ellipsoid",
            "--rows",
            ":16",
            "-o",
            "e.json",
        ],
    );
    let e = json(
        &d,
        &["evaluate", "e.json", &data, "--rows", "16:", "--json"],
    );
    let ellipsoid = c["results"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["method"] == "ellipsoid")
        .unwrap();
    let model = read_json(d.join("e.json"));
    let (field, sigma) = (
        model["params"]["field"].as_f64().unwrap(),
        model["params"]["residual_rms"].as_f64().unwrap(),
    );
    let stated: f64 = err
        .split("scored against F = ")
        .nth(1)
        .and_then(|t| t.split(',').next())
        .and_then(|f| f.parse().ok())
        .unwrap_or_else(|| panic!("{err}"));
    assert!((stated / field - 1.0).abs() < 1e-7, "{stated} vs {field}");
    let tolerance = 20.0 * sigma * sigma / field;
    for m in ["mae", "rmse", "p2p", "max_abs"] {
        let (a, b) = (
            ellipsoid["after"][m].as_f64().unwrap(),
            e["after"][m].as_f64().unwrap(),
        );
        assert!((a - b).abs() <= tolerance, "{m}: {a} vs {b}");
        assert_eq!(c["before"][m], e["before"][m], "{m}");
    }
}

#[test]
fn a_reader_that_stops_early_ends_the_output_quietly() {
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};
    let d = scratch("closed_pipe");
    // ~1 MB of output: more than a pipe holds, so tamcal is still writing when the
    // reader goes.
    ok(
        &d,
        &[
            "simulate",
            "--samples",
            "5000",
            "--seed",
            "2",
            "-o",
            "big.csv",
            "-q",
        ],
    );
    fit_ellipsoid(&d, "big.csv", "m.json");
    let mut child = Command::new(bin())
        .args(["apply", "m.json", "big.csv", "-o", "-"])
        .current_dir(&d)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    // The reader is dropped here, as `head -1` exits.
    assert!(first.starts_with("bx,by,bz,b_ref"), "{first}");
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(!err.contains("panicked") && !err.contains("error"), "{err}");
}

#[test]
fn apply_in_a_pipe_writes_each_row_while_its_input_is_still_open() {
    use std::io::{BufRead, BufReader, Write};
    use std::process::{Command, Stdio};
    let d = scratch("live_pipe");
    simulate_96(&d, 2, "sim.csv");
    fit_ellipsoid(&d, "sim.csv", "m.json");
    let text = std::fs::read_to_string(d.join("sim.csv")).unwrap();
    let lines: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    // A logger that writes a row, then waits: each corrected row must come out before
    // the next goes in, not when the input ends.
    let mut child = Command::new(bin())
        .args(["apply", "m.json", "-", "-o", "-", "-q"])
        .current_dir(&d)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut input = child.stdin.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let stdout = child.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            if tx.send(line.unwrap()).is_err() {
                break;
            }
        }
    });
    let wait = std::time::Duration::from_secs(10);
    writeln!(input, "{}", lines[0]).unwrap();
    for (i, row) in lines[1..8].iter().enumerate() {
        writeln!(input, "{row}").unwrap();
        input.flush().unwrap();
        if i == 0 {
            let header = rx
                .recv_timeout(wait)
                .expect("no header while the input is open");
            assert!(header.ends_with(",b_corr,b_std,cx,cy,cz"), "{header}");
        }
        let out = rx
            .recv_timeout(wait)
            .unwrap_or_else(|_| panic!("row {i} not written while the input is open"));
        assert!(out.starts_with(row), "{out} is not row {i}, {row}");
    }
    // Then the rest at once, as fast as a file.
    for row in &lines[8..] {
        writeln!(input, "{row}").unwrap();
    }
    drop(input);
    let rest: Vec<String> = rx.iter().collect();
    assert_eq!(rest.len(), lines.len() - 8);
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn the_readme_s_worked_example_runs_as_written() {
    let d = scratch("readme_example");
    let readme =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../README.md")).unwrap();
    // The `tamcal …` lines of the README's worked example, each with what its comment
    // promises: the code block after "A worked example".
    let example = &readme[readme.find("A worked example").expect("the worked example")..];
    let commands: Vec<(Vec<&str>, &str)> = example
        .lines()
        .skip(1)
        .skip_while(|l| l.trim().is_empty())
        .take_while(|l| l.starts_with("    ") || l.trim().is_empty())
        .filter_map(|l| l.strip_prefix("    tamcal "))
        .map(|l| {
            let (command, comment) = l.split_once('#').unwrap_or((l, ""));
            (command.split_whitespace().collect(), comment.trim())
        })
        .collect();
    let names: Vec<&str> = commands.iter().map(|(c, _)| c[0]).collect();
    assert_eq!(
        names,
        ["simulate", "fit", "show", "evaluate", "apply", "compare"],
        "the README's example changed: update this test with it"
    );
    let header = |name: &str| -> String {
        let text = std::fs::read_to_string(d.join(name)).unwrap();
        let line = text.lines().find(|l| !l.starts_with('#')).unwrap();
        line.to_string()
    };
    for (args, comment) in &commands {
        let out = ok(&d, args);
        match args[0] {
            "simulate" => assert_eq!(header("data.csv"), *comment),
            "show" => {
                assert_eq!(*comment, "its rows, scores, parameters");
                assert!(
                    out.contains("trained on 80 rows (rows 0:80) of data.csv"),
                    "{out}"
                );
                assert!(out.contains("\non the training rows:\n"), "{out}");
                assert!(
                    out.contains("\nparameters (value ± standard error):\n"),
                    "{out}"
                );
            }
            "evaluate" => {
                assert!(comment.contains("16 rows"), "{comment}");
                assert!(out.starts_with("16 rows"), "{out}");
            }
            "apply" => {
                let added = comment.trim_start_matches("+ ").replace(", ", ",");
                assert_eq!(
                    header("corrected.csv"),
                    format!("{},{added}", header("data.csv"))
                );
            }
            "compare" => {
                for method in ["gpr rbf", "ellipsoid", "linear9", "hybrid-ellipsoid rbf"] {
                    assert!(out.contains(method), "{method} not in {out}");
                }
            }
            _ => {}
        }
    }
}

#[test]
fn a_given_sensor_noise_bounds_the_gp_noise_and_the_model_records_it() {
    let d = scratch("sensor_noise");
    simulate_96(&d, 1, "sim.csv");
    let fit = |sigma: &str, model: &str| {
        let stderr = ok_stderr(
            &d,
            &[
                "fit",
                "sim.csv",
                "--rows",
                ":80",
                "--sensor-noise",
                sigma,
                "-o",
                model,
            ],
        );
        (read_json(d.join(model))["params"].clone(), stderr)
    };
    let after_rmse = |model: &str| {
        json(
            &d,
            &["evaluate", model, "sim.csv", "--rows", "80:", "--json"],
        )["after"]["rmse"]
            .as_f64()
            .unwrap()
    };
    // σ = 2 nT, twice what the simulated sensor has: the fitted noise sits on the bound.
    let (p, stderr) = fit("2", "two.json");
    assert!(
        stderr.contains(
            "GP noise σ 2.000, bounded below by the sensor noise 2.000 (given), which it reached"
        ),
        "{stderr}"
    );
    assert_eq!(p["sensor_noise"]["sigma"], 2.0);
    assert_eq!(p["sensor_noise"]["source"], "user");
    assert_eq!(p["sensor_noise"]["active"], true);
    let noise = p["noise_std"].as_f64().unwrap();
    assert!((noise - 2.0).abs() < 1e-6, "{noise}");
    // The default estimate is kept beside it, ≈ σ = 1 of the simulation, and so is the
    // ellipsoid's residual, which on this linear sensor is near it too.
    let estimate = p["sensor_noise"]["estimate"].as_f64().unwrap();
    assert!((0.8..1.3).contains(&estimate), "{estimate}");
    assert_eq!(
        p["sensor_noise"]["estimate_source"],
        "residual-by-direction"
    );
    let residual = p["sensor_noise"]["ellipsoid_residual"].as_f64().unwrap();
    assert!((0.8..1.3).contains(&residual), "{residual}");
    // 0 removes the bound: this fit then falls into the trap of the tool's issue, a GP
    // noise far below the sensor's.
    let (p, stderr) = fit("0", "none.json");
    assert!(stderr.contains(", unbounded"), "{stderr}");
    assert_eq!(p["sensor_noise"]["source"], "none");
    assert!(p["sensor_noise"]["sigma"].is_null());
    assert!(p["noise_std"].as_f64().unwrap() < 0.1, "{p}");
    assert!(stderr.contains("far below the sensor noise"), "{stderr}");
    // A σ beyond the spread of the error itself (as one in other units would be) is said
    // to leave nearly everything uncorrected, and does.
    let (_, stderr) = fit("1e9", "huge.json");
    assert!(
        stderr.contains("--sensor-noise 1000000000 is at least the spread"),
        "{stderr}"
    );
    let before = json(
        &d,
        &[
            "evaluate",
            "huge.json",
            "sim.csv",
            "--rows",
            "80:",
            "--json",
        ],
    )["before"]["rmse"]
        .as_f64()
        .unwrap();
    assert!(after_rmse("huge.json") > 0.8 * before);
    assert!(after_rmse("two.json") < 2.0);
}

#[test]
fn fit_says_how_many_repeated_readings_its_gp_counted_once() {
    let d = scratch("repeats");
    simulate_96(&d, 2, "s.csv");
    let text = std::fs::read_to_string(d.join("s.csv")).unwrap();
    // The comment, the header, then rows: the first five rows again at the end.
    let rows: Vec<&str> = text.lines().skip(2).take(5).collect();
    std::fs::write(d.join("r.csv"), text.clone() + &rows.join("\n") + "\n").unwrap();
    for method in ["gpr", "hybrid"] {
        let o = run(&d, &["fit", "r.csv", "--method", method, "-o", "m.json"]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{method}: {err}");
        assert!(
            err.contains(&format!(
                "fitted {method} on 101 rows, 5 of them repeats that its GP counted once"
            )),
            "{method}: {err}"
        );
        assert_eq!(read_json(d.join("m.json"))["params"]["repeated_rows"], 5);
    }
    let o = run(&d, &["fit", "s.csv", "--method", "hybrid", "-o", "m.json"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("fitted hybrid on 96 rows ("));
    assert_eq!(read_json(d.join("m.json"))["params"]["repeated_rows"], 0);
}

#[test]
fn apply_and_evaluate_say_when_a_model_belongs_to_another_session() {
    // The two SAP6 sessions were recorded with hard-iron centres 44 µT apart (z −11.5
    // against +30.8 µT, as their device calibrations and ellipsoid fits agree), so one's
    // model cannot correct the other.
    let d = scratch("other_session");
    fit_ellipsoid(&d, &real("sap6-hc.csv"), "hc.json");
    let stderr = |args: &[&str]| ok_stderr(&d, args);
    let own = stderr(&["apply", "hc.json", &real("sap6-hc.csv"), "-o", "hc.csv"]);
    let other = stderr(&["apply", "hc.json", &real("sap6-jg.csv"), "-o", "jg.csv"]);
    assert!(!own.contains("warning"), "{own}");
    // Its own session: the spread falls from 8.5 µT to the training residual.
    assert!(own.contains("magnitude as read: mean 43.933263, standard deviation 8.5362"));
    assert!(own.contains("corrected:         mean 44.603798, standard deviation 0.033726"));
    assert!(
        other.contains("the corrected magnitude spreads more than the raw one (standard deviation 26.012 against 20.436)"),
        "{other}"
    );
    let own = stderr(&["evaluate", "hc.json", &real("sap6-hc.csv")]);
    let other = stderr(&["evaluate", "hc.json", &real("sap6-jg.csv")]);
    assert!(!own.contains("makes these rows worse"), "{own}");
    assert!(
        other.contains("the model makes these rows worse (RMSE 21.954 before, 29.846 after)"),
        "{other}"
    );
}

#[test]
fn readings_in_other_units_than_the_model_s_are_named_as_such() {
    // The same simulated readings in nT and in µT: a model of the nT rows reads the µT
    // ones a thousand times below anything it was fitted on.
    let d = scratch("other_units");
    simulate_96(&d, 4, "nt.csv");
    let text = std::fs::read_to_string(d.join("nt.csv")).unwrap();
    let mut micro = String::new();
    for line in text.lines() {
        if line.starts_with('#') || line.starts_with("bx") {
            micro += line;
        } else {
            let v: Vec<String> = line
                .split(',')
                .map(|f| (f.parse::<f64>().unwrap() / 1000.0).to_string())
                .collect();
            micro += &v.join(",");
        }
        micro += "\n";
    }
    std::fs::write(d.join("ut.csv"), micro).unwrap();
    let stderr = |args: &[&str]| ok_stderr(&d, args);
    let units = "more than a factor of 3 apart";
    for method in ["gpr", "ellipsoid"] {
        let model = format!("{method}.json");
        stderr(&[
            "fit", "nt.csv", "--method", method, "--rows", ":80", "-o", &model,
        ]);
        let own = stderr(&["apply", &model, "nt.csv", "-o", "own.csv"]);
        assert!(!own.contains("warning"), "{own}");
        let other = stderr(&["apply", &model, "ut.csv", "-o", "other.csv"]);
        assert!(
            other.contains("ut.csv: the readings' magnitude |Bs| averages 50.1"),
            "{other}"
        );
        assert!(other.contains(units), "{other}");
        // Only the units are named: the spread they also make is their consequence.
        assert!(!other.contains("spreads more"), "{other}");
        assert!(!stderr(&["evaluate", &model, "nt.csv", "--rows", "80:"]).contains(units));
        assert!(stderr(&["evaluate", &model, "ut.csv"]).contains(units));
    }
    // compare holds a test file against the training rows.
    let o = run(
        &d,
        &["compare", "nt.csv", "--test-file", "ut.csv", "--json"],
    );
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains(units));
    let o = run(
        &d,
        &["compare", "nt.csv", "--test-file", "nt.csv", "--json"],
    );
    assert!(!String::from_utf8_lossy(&o.stderr).contains(units));
    // A model file written before the training magnitudes were recorded checks nothing.
    let mut old = read_json(d.join("ellipsoid.json"));
    let training = old["training"].as_object_mut().unwrap();
    training.remove("magnitude_min");
    training.remove("magnitude_max");
    std::fs::write(d.join("old.json"), old.to_string()).unwrap();
    assert!(!stderr(&["apply", "old.json", "ut.csv", "-o", "old.csv"]).contains(units));
}

#[test]
fn fit_says_when_the_gp_is_sparse_by_default() {
    // Above 1000 rows in a steady field the hybrid's GP, which reads the direction, is
    // sparse; gpr's stays exact up to 2000.
    let d = scratch("sparse_default");
    ok_stderr(
        &d,
        &[
            "simulate",
            "--samples",
            "1001",
            "--seed",
            "3",
            "-o",
            "s.csv",
        ],
    );
    let stderr = |args: &[&str]| ok_stderr(&d, args);
    let line = "GP sparse, with 256 inducing points (the default above 1000 training rows)";
    let hybrid = stderr(&["fit", "s.csv", "--method", "hybrid", "-o", "h.json"]);
    assert!(hybrid.contains(line), "{hybrid}");
    let gp = &read_json(d.join("h.json"))["params"]["gp"];
    let points = &gp["sparse"]["inducing"]["values"];
    assert_eq!(points.as_array().map(Vec::len), Some(256 * 3));
    let one_fewer = stderr(&[
        "fit", "s.csv", "--method", "hybrid", "--rows", ":1000", "-o", "e.json",
    ]);
    assert!(!one_fewer.contains("GP sparse"), "{one_fewer}");
    assert!(read_json(d.join("e.json"))["params"]["gp"]["exact"].is_object());
    // Chosen with --inducing, the number is the user's and goes unremarked.
    let chosen = stderr(&[
        "fit",
        "s.csv",
        "--method",
        "hybrid",
        "--inducing",
        "32",
        "-o",
        "c.json",
    ]);
    assert!(!chosen.contains("GP sparse"), "{chosen}");
}

#[test]
fn the_hybrid_s_default_kernel_has_polynomial_terms_where_the_rows_have_a_reference() {
    let d = scratch("hybrid_kernel");
    simulate_96(&d, 2, "s.csv");
    let stderr = |args: &[&str]| ok_stderr(&d, args);
    let kernel = |m: &str| read_json(d.join(m))["kernel"].as_str().unwrap().to_string();
    let with = stderr(&["fit", "s.csv", "--method", "hybrid", "-o", "with.json"]);
    assert!(
        with.contains(
            "GP kernel rbf+poly3+poly4, the hybrid's where the training rows have a reference"
        ),
        "{with}"
    );
    assert_eq!(kernel("with.json"), "const*rbf+const*poly3+const*poly4");
    let without = stderr(&[
        "fit",
        &real("sap6-hc.csv"),
        "--method",
        "hybrid",
        "-o",
        "without.json",
    ]);
    assert!(
        without.contains("GP kernel rbf, the hybrid's where the training rows have none"),
        "{without}"
    );
    assert_eq!(kernel("without.json"), "const*rbf");
    // Asked for, a kernel is taken as it is, and nothing is said of it.
    let given = stderr(&[
        "fit",
        "s.csv",
        "--method",
        "hybrid",
        "--kernel",
        "rbf",
        "-o",
        "given.json",
    ]);
    assert!(!given.contains("GP kernel"), "{given}");
    assert_eq!(kernel("given.json"), "const*rbf");
}

#[test]
fn a_reference_column_that_is_not_used_is_not_read() {
    // A scalar magnetometer that logs at a lower rate leaves gaps in `b_ref`. apply
    // needs no reference, and --field replaces it, so they are neither errors nor rows
    // to skip.
    let d = scratch("unread_reference");
    simulate_96(&d, 1, "sim.csv");
    fit_ellipsoid(&d, "sim.csv", "m.json");
    let text = std::fs::read_to_string(d.join("sim.csv")).unwrap();
    let gappy: String = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .enumerate()
        .map(|(i, l)| {
            let mut f: Vec<&str> = l.split(',').collect();
            match i % 3 {
                1 => f[3] = "",
                2 => f[3] = "n/a",
                _ => {}
            }
            f.join(",") + "\n"
        })
        .collect();
    std::fs::write(d.join("gappy.csv"), &gappy).unwrap();
    ok(&d, &["apply", "m.json", "gappy.csv", "-o", "out.csv"]);
    ok(&d, &["apply", "m.json", "sim.csv", "-o", "full.csv"]);
    let out = std::fs::read_to_string(d.join("out.csv")).unwrap();
    let full = std::fs::read_to_string(d.join("full.csv")).unwrap();
    assert_eq!(out.lines().count(), 97);
    for ((o, f), g) in out.lines().zip(full.lines()).zip(gappy.lines()) {
        let (o, f): (Vec<&str>, Vec<&str>) = (o.split(',').collect(), f.split(',').collect());
        // The input fields as they were, gaps included; the same corrections.
        assert_eq!(o[..7].join(","), g);
        assert_eq!(o[7..], f[7..]);
    }
    let field = ["--field", "50000", "--json"];
    assert_eq!(
        json(
            &d,
            &[&["evaluate", "m.json", "gappy.csv"][..], &field].concat()
        ),
        json(
            &d,
            &[&["evaluate", "m.json", "sim.csv"][..], &field].concat()
        )
    );
    // Without --field the gaps are errors again, at their line and column.
    let o = run(&d, &["evaluate", "m.json", "gappy.csv"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("gappy.csv:2:4 (column `b_ref`)"));
}

#[test]
fn bench_times_the_fit_scikit_learn_makes() {
    let d = scratch("bench");
    let b = json(
        &d,
        &[
            "bench",
            "--json",
            "--exact",
            "96",
            "--sparse-n",
            "0",
            "--apply-rows",
            "0",
            "--vector",
            "300",
        ],
    );
    let f = &b["fits"][0];
    assert_eq!(f["n"], 96);
    assert_eq!(f["kind"], "exact");
    // scikit-learn's one start (its kernel's own values), as `bench/run.sh` runs it.
    assert_eq!(f["starts"], 1);
    assert_eq!(f["repeats"], 15);
    // scikit-learn 1.5.2 reached 308.0887462 on these rows (bench/sklearn_bench.py, every
    // run alike); the two optima agree to a few 1e-6, the LML's rounding at this θ.
    let lml = f["lml"].as_f64().unwrap();
    assert!((lml - 308.088_746_2).abs() < 1e-5, "{lml}");
    // The vector fits, on a K3 = 1e-3 sensor with σ = 1 nT: the linear models leave the
    // cubic error (8.7 nT), `cubic` the noise (√(RSS/(n − 12)) over 288 degrees of
    // freedom: 1 ± 0.04).
    let v = b["vector_fits"].as_array().unwrap();
    let methods: Vec<&str> = v.iter().map(|t| t["method"].as_str().unwrap()).collect();
    assert_eq!(methods, ["ellipsoid", "linear9", "cubic"]);
    let residual = |k: usize| v[k]["residual_rms"].as_f64().unwrap();
    assert!(residual(0) > 5.0 && residual(1) > 5.0, "{v:?}");
    assert!((residual(2) - 1.0).abs() < 0.15, "{v:?}");
    assert!(v
        .iter()
        .all(|t| t["n"] == 300 && t["seconds"].as_f64().unwrap() > 0.0));
}

#[test]
fn field_gives_the_world_magnetic_models_field_in_the_datas_unit_for_field() {
    let d = scratch("field");
    let natick = [
        "field",
        "--lat",
        "42.283",
        "--lon",
        "-71.35",
        "--height",
        "1000",
        "--date",
        "2028-07-04",
    ];
    let with = |extra: &[&'static str]| [&natick[..], extra].concat();
    // MATLAB's `wrldmagm` documentation, the same place and day: F = 5.0940e+04 nT,
    // declination −13.6891°, inclination 65.9899°.
    let j = json(&d, &with(&["--json", "--unit", "uT"]));
    assert_eq!(j["model"], "WMM2025");
    assert_eq!(j["unit"], "uT");
    assert_eq!(j["date"], "2028-07-04");
    let total = j["total"].as_f64().unwrap();
    assert!((total - 50.940).abs() < 0.0005, "{j}");
    assert!((j["declination_deg"].as_f64().unwrap() + 13.6891).abs() < 0.001);
    assert!((j["inclination_deg"].as_f64().unwrap() - 65.9899).abs() < 0.001);
    let value = ok(&d, &with(&["--unit", "uT", "--value"]));
    assert_eq!(value, format!("{total:.4}\n"));
    let text = ok(&d, &with(&[]));
    assert!(text.contains("--field 50939.8"), "{text}");

    // What it is for: an ellipsoid fitted on raw counts against it brings the corrected
    // magnitudes to that field, in µT. Their mean lies within a few standard errors of
    // it (RMSE ≈ 1.05 over 347 rows: 0.06); 0.25 is 0.5 % of the field.
    let counts = real("ellipsoid-fit-python-counts.csv");
    let field = value.trim();
    ok(
        &d,
        &[
            "fit",
            &counts,
            "--method",
            "ellipsoid",
            "--field",
            field,
            "-o",
            "m.json",
            "-q",
        ],
    );
    ok(&d, &["apply", "m.json", &counts, "-o", "out.csv", "-q"]);
    let out = std::fs::read_to_string(d.join("out.csv")).unwrap();
    let b_corr: Vec<f64> = out
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(3).unwrap().parse().unwrap())
        .collect();
    assert_eq!(b_corr.len(), 347);
    let mean = b_corr.iter().sum::<f64>() / b_corr.len() as f64;
    assert!((mean - total).abs() < 0.25, "mean {mean} against {total}");

    // Out of the model's reach: the error names the option and what holds.
    for (extra, needles) in [
        (&["--lat", "91"][..], &["--lat 91", "-90"][..]),
        (&["--date", "2031-01-01"], &["2029-12-31", "--field"]),
        (&["--date", "2028-02-30"], &["February 2028 has no day 30"]),
        (&["--unit", "counts"], &["nT, uT, mG or G"]),
        (&["--height", "-2000"], &["-1000 to 850000 m"]),
    ] {
        let mut args = replace_options(&natick, extra);
        args.push("--json");
        let o = run(&d, &args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(o.stdout.is_empty(), "{args:?}");
        for n in needles {
            assert!(err.contains(n), "{args:?}: `{n}` not in: {err}");
        }
    }
}

/// `args` with each option of `extra` (pairs of name and value) set to its value there,
/// added where `args` lacks it.
fn replace_options<'a>(args: &[&'a str], extra: &[&'a str]) -> Vec<&'a str> {
    let mut out = args.to_vec();
    for pair in extra.chunks(2) {
        match out.iter().position(|a| *a == pair[0]) {
            Some(i) => out[i + 1] = pair[1],
            None => out.extend_from_slice(pair),
        }
    }
    out
}
