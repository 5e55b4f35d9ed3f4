//! Bad input: every case gives an error naming the file, line and column where it
//! applies, exit code 1 (bad data) or 2 (bad usage), no panic, and no output file.

mod common;
use common::*;
use std::path::Path;

const GOOD: &str = "bx,by,bz,b_ref\n";

fn good_rows(n: usize) -> String {
    // Readings on a sphere of radius 50 (µT-like), offset, with b_ref.
    let mut s = String::new();
    for i in 0..n {
        let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
        let r = (1.0 - z * z).sqrt();
        let phi = 2.399_963 * i as f64;
        s += &format!(
            "{},{},{},50\n",
            5.0 + 50.0 * r * phi.cos(),
            -3.0 + 50.0 * r * phi.sin(),
            2.0 + 50.0 * z
        );
    }
    s
}

/// Writes `content` to `name` and fits an ellipsoid on it into `model`, insisting on
/// success: the files that must simply work.
fn fit_ok(d: &Path, name: &str, content: &[u8], model: &str) {
    std::fs::write(d.join(name), content).unwrap();
    ok(d, &["fit", name, "--method", "ellipsoid", "-o", model]);
}

/// Runs `fit` on `content` and checks the failure.
fn fit_fails(d: &Path, name: &str, content: &[u8], code: i32, needles: &[&str]) {
    std::fs::write(d.join(name), content).unwrap();
    let out = format!("{name}.model.json");
    let o = run(d, &["fit", name, "--method", "ellipsoid", "-o", &out]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(code), "{name}: {err}");
    assert!(!err.contains("panicked"), "{name} panicked: {err}");
    for n in needles {
        assert!(err.contains(n), "{name}: `{n}` not in: {err}");
    }
    assert!(!d.join(&out).exists(), "{name}: an output file was written");
}

/// Runs `fit --header NAMES` on `content` and checks the failure.
fn fit_named_fails(d: &Path, name: &str, content: &[u8], names: &str, code: i32, needles: &[&str]) {
    std::fs::write(d.join(name), content).unwrap();
    let out = format!("{name}.model.json");
    let o = run(
        d,
        &[
            "fit",
            name,
            "--method",
            "ellipsoid",
            "--header",
            names,
            "-o",
            &out,
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(code), "{name}: {err}");
    for n in needles {
        assert!(err.contains(n), "{name}: `{n}` not in: {err}");
    }
    assert!(!d.join(&out).exists(), "{name}: an output file was written");
}

#[test]
fn files_without_a_header_name_the_place_too() {
    let d = scratch("bad_headerless");
    // Without a header line the first data line is line 2 here (after a comment), and
    // with CR LF line ends; the bad value is on line 4, in the third field.
    let rows: String = good_rows(20)
        .lines()
        .map(|l| l.replace(',', "  ") + "\r\n")
        .collect();
    let mut text = "# logged by hand\r\n".to_string() + &rows;
    let mut lines: Vec<String> = text.split_inclusive("\r\n").map(String::from).collect();
    lines[3] = "1  2  x3  50\r\n".into();
    text = lines.concat();
    fit_named_fails(
        &d,
        "bad_value.txt",
        text.as_bytes(),
        "bx,by,bz,b_ref",
        1,
        &["bad_value.txt:4:3 (column `bz`)", "`x3` is not a number"],
    );
    // A row short of a field, and names that miss the vector.
    let mut short = rows.clone();
    short.push_str("1  2  3\r\n");
    fit_named_fails(
        &d,
        "short.txt",
        short.as_bytes(),
        "bx,by,bz,b_ref",
        1,
        &["short.txt:21", "3 fields", "4"],
    );
    fit_named_fails(
        &d,
        "names.txt",
        rows.as_bytes(),
        "x,y,z,b_ref",
        2,
        &["--header x,y,z,b_ref", "no column `bx`"],
    );
    fit_named_fails(
        &d,
        "too_few_names.txt",
        rows.as_bytes(),
        "bx,by,bz",
        1,
        &["too_few_names.txt:1", "4 fields but --header names 3"],
    );
    fit_named_fails(
        &d,
        "comments_only.txt",
        b"# nothing yet\n\n# still nothing\n",
        "bx,by,bz",
        1,
        &["comments_only.txt:3: the file has no data rows"],
    );
    // A headerless file of decimal commas between semicolons: the hint counts its four
    // columns, and the names it suggests read it.
    let decimal = good_rows(20).replace(',', ";").replace('.', ",");
    fit_fails(
        &d,
        "decimal.txt",
        decimal.as_bytes(),
        1,
        &["decimal.txt:1", "holds numbers", "--header bx,by,bz,c4"],
    );
    fit_fails(
        &d,
        "decimal_spaced.txt",
        decimal.replace(';', "  ").as_bytes(),
        1,
        &[
            "decimal_spaced.txt:1",
            "holds numbers",
            "--header bx,by,bz,c4",
        ],
    );
    ok(
        &d,
        &[
            "fit",
            "decimal.txt",
            "--header",
            "bx,by,bz,c4",
            "--field",
            "50",
            "--method",
            "ellipsoid",
            "-o",
            "d.json",
        ],
    );
    // --header for a file that has a header after all.
    let with_header = "# c\nBX,BY,BZ,b_ref\n".to_string() + &good_rows(20);
    fit_named_fails(
        &d,
        "has_one.csv",
        with_header.as_bytes(),
        "bx,by,bz,b_ref",
        1,
        &["has_one.csv:2", "looks like a header", "leave out --header"],
    );
    fit_named_fails(
        &d,
        "twice.txt",
        rows.as_bytes(),
        "bx,by,bx,b_ref",
        2,
        &["`bx` appears twice"],
    );
}

#[test]
fn bad_csv_files_name_the_place() {
    let d = scratch("bad_csv");
    fit_fails(&d, "empty.csv", b"", 1, &["empty.csv:", "no header"]);
    fit_fails(
        &d,
        "nobx.csv",
        b"x,by,bz\n1,2,3\n",
        1,
        &["nobx.csv:1", "no column `bx`"],
    );
    // A file without a header: its first row is taken for one, and the error says so.
    fit_fails(
        &d,
        "numbers.csv",
        b"# logged\n1.5,-2,3e4\n1,2,3\n",
        1,
        &[
            "numbers.csv:2",
            "holds numbers, not column names",
            "bx,by,bz",
        ],
    );
    // Separated by spaces and without a header: the error says how to name the columns.
    fit_fails(
        &d,
        "spaces.txt",
        b"1.5 -2  3e4\n1 2 3\n",
        1,
        &[
            "spaces.txt:1",
            "holds numbers, not column names",
            "--header bx,by,bz",
        ],
    );
    fit_fails(
        &d,
        "dup.csv",
        b"bx,by,bz,by\n1,2,3,4\n",
        1,
        &["dup.csv:1:4 (column `by`)", "appears twice"],
    );
    let mut text = GOOD.to_string() + &good_rows(20);
    text += "1,abc,3,50\n";
    fit_fails(
        &d,
        "word.csv",
        text.as_bytes(),
        1,
        &["word.csv:22:2 (column `by`)", "`abc` is not a number"],
    );
    // A row of units under the header is named as such.
    let text = "t,bx,by,bz,b_ref\ns,uT,uT,uT,uT\n".to_string()
        + &good_rows(20)
            .lines()
            .map(|l| format!("0,{l}\n"))
            .collect::<String>();
    fit_fails(
        &d,
        "units.csv",
        text.as_bytes(),
        1,
        &[
            "units.csv:2:2 (column `bx`)",
            "the first row under the header holds no numbers in bx, by, bz (uT, uT, uT): is it a row of units?",
            "--skip-bad-rows",
        ],
    );
    // A number that f64 holds but whose square it does not (nor the ellipsoid's terms).
    let mut text = GOOD.to_string() + &good_rows(20);
    text += "1,2,3,-4e150\n";
    fit_fails(
        &d,
        "huge.csv",
        text.as_bytes(),
        1,
        &["huge.csv:22:4 (column `b_ref`)", "-4e150 is beyond ±1e100"],
    );
    // Comment and empty lines among the rows (a logger's "# paused"): still the right
    // line, also for the first row after them, where the CSV reader alone is off.
    let rows = good_rows(20);
    let (first, rest) = rows.split_at(rows.find('\n').unwrap() + 1);
    let text = GOOD.to_string() + first + "# paused\n\n" + rest + "\n# resumed\n1,2,3,x\n";
    fit_fails(
        &d,
        "comments_among_rows.csv",
        text.as_bytes(),
        1,
        &[
            "comments_among_rows.csv:26:4 (column `b_ref`)",
            "`x` is not a number",
        ],
    );
    let text = GOOD.to_string() + first + "# paused\n\n1,y,3,50\n" + rest;
    fit_fails(
        &d,
        "first_after_comments.csv",
        text.as_bytes(),
        1,
        &["first_after_comments.csv:5:2 (column `by`)"],
    );
    let text = "# a comment line\n".to_string() + GOOD + "1,2,NaN,50\n";
    fit_fails(
        &d,
        "nan.csv",
        text.as_bytes(),
        1,
        &["nan.csv:3:3 (column `bz`)", "not a finite number"],
    );
    fit_fails(
        &d,
        "inf.csv",
        (GOOD.to_string() + "inf,2,3,50\n").as_bytes(),
        1,
        &["inf.csv:2:1 (column `bx`)", "not a finite"],
    );
    fit_fails(
        &d,
        "big.csv",
        (GOOD.to_string() + "1e400,2,3,50\n").as_bytes(),
        1,
        &["big.csv:2:1", "too large"],
    );
    fit_fails(
        &d,
        "ragged.csv",
        (GOOD.to_string() + "1,2,3,50\n1,2,3\n").as_bytes(),
        1,
        &["ragged.csv:3", "3 fields but the header has 4"],
    );
    fit_fails(
        &d,
        "pipe.csv",
        b"bx|by|bz\n1|2|3\n",
        1,
        &[
            "pipe.csv:1",
            "other than commas, semicolons, tabs or spaces",
        ],
    );
    fit_fails(
        &d,
        // In a file separated by commas, a decimal comma can only come quoted.
        "decimal_comma.csv",
        b"bx,by,bz\n\"1,5\",2,3\n",
        1,
        &[
            "decimal_comma.csv:2:1 (column `bx`)",
            "a point as the decimal separator",
        ],
    );
    fit_fails(
        &d,
        "zero.csv",
        (GOOD.to_string() + "1,2,3,0\n").as_bytes(),
        1,
        &["zero.csv:2:4 (column `b_ref`)", "above zero"],
    );
    fit_fails(
        &d,
        "neg.csv",
        (GOOD.to_string() + "1,2,3,-5\n").as_bytes(),
        1,
        &["neg.csv:2:4"],
    );
    fit_fails(
        &d,
        "header_only.csv",
        ("# c\n".to_string() + GOOD).as_bytes(),
        1,
        &["header_only.csv:2: the file has a header but no data rows"],
    );
    fit_fails(
        &d,
        "grouped.csv",
        b"bx;by;bz;b_ref\n1,5;2;3;50\n1.234,5;2;3;50\n",
        1,
        &["grouped.csv:3:1 (column `bx`)", "grouping separator"],
    );
    fit_fails(
        &d,
        "utf8.csv",
        b"bx,by,bz\n1,\xff\xfe,3\n",
        1,
        &["utf8.csv:2:2 (column `by`): not valid UTF-8", "CSV UTF-8"],
    );
    // In the header, after comment lines: the header's own line.
    fit_fails(
        &d,
        "utf8_header.csv",
        b"# c\n# d\nbx,\xff\xfe,bz\n1,2,3\n",
        1,
        &[
            "utf8_header.csv:3:2: not valid UTF-8",
            "iconv -f WINDOWS-1252 -t UTF-8 utf8_header.csv",
        ],
    );
}

#[test]
fn bom_and_crlf_simply_work() {
    let d = scratch("bom_crlf");
    let text = "\u{feff}# comment\r\n".to_string()
        + &(GOOD.to_string() + &good_rows(40)).replace('\n', "\r\n");
    fit_ok(&d, "bom.csv", text.as_bytes(), "m.json");
    let e = json(&d, &["evaluate", "m.json", "bom.csv", "--json"]);
    assert!(e["after"]["rmse"].as_f64().unwrap() < 1e-6);
}

#[test]
fn column_names_match_in_any_case_unless_ambiguous() {
    let d = scratch("case");
    let rows = good_rows(40);
    let upper = "BX,By,bZ,B_REF\n".to_string() + &rows;
    fit_ok(&d, "upper.csv", upper.as_bytes(), "m.json");
    // Quoted names after a space, as some writers put them, are names too (behind a
    // byte-order mark as well).
    let spaced = rows.replace(',', ", ");
    let quoted = "\u{feff}\"bx\", \"by\", \"bz\", \"b_ref\"\n".to_string() + &spaced;
    fit_ok(&d, "quoted.csv", quoted.as_bytes(), "q.json");
    // B_REF was found too: the reference of 50 is met, with no --field given.
    let e = json(&d, &["evaluate", "m.json", "upper.csv", "--json"]);
    assert!(e["after"]["rmse"].as_f64().unwrap() < 1e-6);
    // Two columns that differ only in case: neither is taken.
    let twice = rows.replace(",50\n", ",50,0\n");
    fit_fails(
        &d,
        "ambiguous.csv",
        ("Bx,by,bz,b_ref,BX\n".to_string() + &twice).as_bytes(),
        1,
        &[
            "ambiguous.csv:1",
            "no column `bx`",
            "Bx and BX differ only in case",
        ],
    );
}

#[test]
fn names_with_units_get_the_columns_option_that_takes_them() {
    let d = scratch("units_in_names");
    let rows = good_rows(40);
    for (header, suggested) in [
        ("bx (uT),by (uT),bz (uT),b_ref", "'bx (uT),by (uT),bz (uT)'"),
        ("Bx[uT],By[uT],Bz[uT],b_ref", "'Bx[uT],By[uT],Bz[uT]'"),
        ("bx uT,by uT,bz uT,b_ref", "'bx uT,by uT,bz uT'"),
    ] {
        let text = format!("{header}\n{rows}");
        let needle = format!("give --columns {suggested}");
        fit_fails(
            &d,
            "units.csv",
            text.as_bytes(),
            1,
            &["units.csv:1", &needle],
        );
        // What the message says to type works (the shell takes the quotes off).
        let columns = suggested.trim_matches('\'');
        ok(
            &d,
            &[
                "fit",
                "units.csv",
                "--method",
                "ellipsoid",
                "--columns",
                columns,
                "-o",
                "m.json",
            ],
        );
    }
    // Names of another pattern, one letter apart (x, y, z): the columns to give, or the
    // choice where two triples look like a vector; the suggestion works as typed.
    fit_fails(
        &d,
        "mag.csv",
        ("mag_x,mag_y,mag_z,b_ref\n".to_string() + &good_rows(30)).as_bytes(),
        1,
        &["to take mag_x,mag_y,mag_z as the vector, give --columns mag_x,mag_y,mag_z)"],
    );
    ok(
        &d,
        &[
            "fit",
            "mag.csv",
            "--method",
            "ellipsoid",
            "--columns",
            "mag_x,mag_y,mag_z",
            "-o",
            "m.json",
        ],
    );
    fit_fails(
        &d,
        "two.csv",
        b"t,MagX,MagY,MagZ,tx,ty,tz\n1,2,3,4,5,6,7\n",
        1,
        &["the columns that look like a vector are MagX,MagY,MagZ and tx,ty,tz"],
    );
    // A reference with a unit is not taken for b_ref, and the warning says how to take it.
    std::fs::write(d.join("ref.csv"), format!("bx,by,bz,b_ref (uT)\n{rows}")).unwrap();
    let fit = |extra: &[&str]| {
        let args = [
            &["fit", "ref.csv", "--method", "ellipsoid", "-o", "r.json"][..],
            extra,
        ]
        .concat();
        ok_stderr(&d, &args)
    };
    let err = fit(&[]);
    assert!(
        err.contains("ref.csv: no column `b_ref`, so no reference; to take 'b_ref (uT)' as the reference, give --reference-column 'b_ref (uT)'"),
        "{err}"
    );
    assert!(read_json(d.join("r.json"))["training"]["reference_column"].is_null());
    // Not with --field, which stands in for any column.
    assert!(!fit(&["--field", "50"]).contains("no column `b_ref`"));
    assert!(!fit(&["--reference-column", "b_ref (uT)"]).contains("no column"));
    assert_eq!(
        read_json(d.join("r.json"))["training"]["reference_column"],
        "b_ref (uT)"
    );
    // Two names that could be the one wanted: no suggestion, the usual hint.
    let text = format!(
        "bx (uT),bx (nT),by,bz,b_ref\n{}",
        rows.replace(",50\n", ",50,0\n")
    );
    fit_fails(
        &d,
        "two.csv",
        text.as_bytes(),
        1,
        &["choose other columns with --columns X,Y,Z"],
    );
}

#[test]
fn a_reference_column_named_by_the_user_must_exist_and_be_unambiguous() {
    let d = scratch("reference_column");
    let rows = good_rows(40);
    let named = "bx,by,bz,F\n".to_string() + &rows;
    std::fs::write(d.join("named.csv"), &named).unwrap();
    let fails = |args: &[&str], code: i32, needles: &[&str]| {
        let o = run(&d, args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(code), "{args:?}: {err}");
        for n in needles {
            assert!(err.contains(n), "{args:?}: `{n}` not in: {err}");
        }
        assert!(!d.join("m.json").exists(), "{args:?}: a model was written");
    };
    let fit = ["fit", "named.csv", "--method", "ellipsoid", "-o", "m.json"];
    let with = |extra: &[&'static str]| [&fit[..], extra].concat();
    fails(
        &with(&["--reference-column", "G"]),
        1,
        &[
            "named.csv:1",
            "no reference column `G`",
            "the header has: bx,by,bz,F",
        ],
    );
    fails(
        &with(&["--reference-column", "by"]),
        1,
        &["named.csv:1:2", "also one of the vector columns"],
    );
    fails(
        &with(&["--reference-column", "F", "--field", "50"]),
        2,
        &["cannot be used with"],
    );
    // Two names for b_ref that differ only in case: no reference is guessed, and
    // --reference-column chooses.
    let twice = rows.replace(",50\n", ",50,49\n");
    std::fs::write(
        d.join("twice.csv"),
        "bx,by,bz,B_ref,B_REF\n".to_string() + &twice,
    )
    .unwrap();
    fails(
        &["fit", "twice.csv", "--method", "ellipsoid", "-o", "m.json"],
        1,
        &[
            "twice.csv:1",
            "B_ref and B_REF differ only in case",
            "--reference-column",
        ],
    );
    ok(
        &d,
        &[
            "fit",
            "twice.csv",
            "--method",
            "ellipsoid",
            "--reference-column",
            "B_REF",
            "-o",
            "m.json",
        ],
    );
    let m = read_json(d.join("m.json"));
    assert_eq!(m["training"]["reference"], "column B_REF");
    assert_eq!(m["training"]["reference_max"], 49.0);
}

#[test]
fn separators_and_line_ends_are_read_and_kept_by_apply() {
    let d = scratch("separators");
    let comma = "# logged\n".to_string() + GOOD + &good_rows(40);
    fit_ok(&d, "comma.csv", comma.as_bytes(), "m.json");
    ok(&d, &["apply", "m.json", "comma.csv", "-o", "comma_out.csv"]);
    let expected = std::fs::read_to_string(d.join("comma_out.csv")).unwrap();
    // The same file with another separator or line end: the output has it too (Windows
    // in, Windows out), and a model fitted on it is the same model.
    for (name, from, to) in [
        ("semi.csv", ",", ";"),
        ("tab.csv", ",", "\t"),
        ("crlf.csv", "\n", "\r\n"),
        ("cr.csv", "\n", "\r"),
    ] {
        fit_ok(&d, name, comma.replace(from, to).as_bytes(), "again.json");
        let e = json(&d, &["evaluate", "again.json", "comma.csv", "--json"]);
        assert!(e["after"]["rmse"].as_f64().unwrap() < 1e-6, "{name}");
        let out = format!("{name}.out");
        ok(&d, &["apply", "m.json", name, "-o", &out]);
        let got = std::fs::read_to_string(d.join(&out)).unwrap();
        assert_eq!(got, expected.replace(from, to), "{name}");
    }
    // Semicolons and decimal commas, as spreadsheets write CSV in much of the world:
    // the same model, and apply's numbers written with decimal commas too; with the
    // header line or without it.
    let decimal = |t: &str| t.replace(',', ";").replace('.', ",");
    fit_ok(&d, "decimal.csv", decimal(&comma).as_bytes(), "again.json");
    let e = json(&d, &["evaluate", "again.json", "comma.csv", "--json"]);
    assert!(e["after"]["rmse"].as_f64().unwrap() < 1e-6);
    ok(&d, &["apply", "m.json", "decimal.csv", "-o", "decimal.out"]);
    let got = std::fs::read_to_string(d.join("decimal.out")).unwrap();
    assert_eq!(got, decimal(&expected));
    // The same between runs of spaces (apply writes one).
    let spaced = comma.replace(',', "   ").replace('.', ",");
    fit_ok(&d, "decimal.txt", spaced.as_bytes(), "again.json");
    let e = json(&d, &["evaluate", "again.json", "comma.csv", "--json"]);
    assert!(e["after"]["rmse"].as_f64().unwrap() < 1e-6);
    ok(
        &d,
        &["apply", "m.json", "decimal.txt", "-o", "decimal_txt.out"],
    );
    let got = std::fs::read_to_string(d.join("decimal_txt.out")).unwrap();
    assert_eq!(got, expected.replace(',', " ").replace('.', ","));
    let rows: String = decimal(&comma)
        .lines()
        .skip(2)
        .map(|l| l.to_string() + "\n")
        .collect();
    std::fs::write(d.join("decimal_rows.csv"), rows).unwrap();
    let names = ["--header", "bx,by,bz,b_ref"];
    ok(
        &d,
        &[
            &["apply", "m.json", "decimal_rows.csv", "-o", "rows.out"][..],
            &names,
        ]
        .concat(),
    );
    let got = std::fs::read_to_string(d.join("rows.out")).unwrap();
    assert_eq!(got, decimal(&expected));
}

#[test]
fn lines_of_spaces_and_rows_of_empty_fields_are_passed_over() {
    let d = scratch("blank_rows");
    let rows: Vec<String> = good_rows(40).lines().map(String::from).collect();
    let clean = GOOD.to_string() + &rows.join("\n") + "\n";
    fit_ok(&d, "clean.csv", clean.as_bytes(), "m.json");
    ok(&d, &["apply", "m.json", "clean.csv", "-o", "clean_out.csv"]);
    let expected = std::fs::read_to_string(d.join("clean_out.csv")).unwrap();
    // Before the header and among the rows: spaces, a tab, spaces before a CR, and the
    // empty rows spreadsheets export (as many fields as the header, or fewer).
    let blank = ["   ", "\t", "  \r", ",,,", " , ,  ,", ","];
    let mut text = format!("{}\n{}\n", blank[0], blank[1]) + GOOD;
    for (i, r) in rows.iter().enumerate() {
        text += &format!("{r}\n");
        if i % 7 == 3 {
            text += &format!("{}\n", blank[i % blank.len()]);
        }
    }
    for (name, end) in [("lf.csv", "\n"), ("crlf.csv", "\r\n")] {
        let content = text.replace('\n', end);
        fit_ok(&d, name, content.as_bytes(), "again.json");
        let e = json(&d, &["evaluate", "again.json", "clean.csv", "--json"]);
        assert!(e["after"]["rmse"].as_f64().unwrap() < 1e-6, "{name}");
        let out = format!("{name}.out");
        ok(&d, &["apply", "m.json", name, "-o", &out]);
        let got = std::fs::read_to_string(d.join(&out)).unwrap();
        assert_eq!(got, expected.replace('\n', end), "{name}");
    }
    // Passed over, they still count as lines; and a row with one value is no empty row.
    fit_fails(
        &d,
        "after_blank.csv",
        b"  \nbx,by,bz,b_ref\n1,2,3,50\n,,,\n \t \n4,5,x,50\n",
        1,
        &["after_blank.csv:6:3 (column `bz`)", "`x` is not a number"],
    );
    fit_fails(
        &d,
        "one_value.csv",
        b"bx,by,bz,b_ref\n1,2,3,50\n,,7,\n",
        1,
        &["one_value.csv:3:1 (column `bx`)", "empty value"],
    );
}

#[test]
fn skip_bad_rows_passes_over_what_cannot_be_read_and_says_so() {
    let d = scratch("skip_bad");
    let rows: Vec<String> = good_rows(40).lines().map(String::from).collect();
    let clean = GOOD.to_string() + &rows.join("\n") + "\n";
    fit_ok(&d, "clean.csv", clean.as_bytes(), "m.json");
    ok(&d, &["apply", "m.json", "clean.csv", "-o", "clean_out.csv"]);
    // A value that is not a number (line 5), a row that is not UTF-8 (8), a short row
    // (11), and a last line cut off by the logger's end (45, no line end).
    let mut text = GOOD.as_bytes().to_vec();
    for (i, r) in rows.iter().enumerate() {
        text.extend_from_slice(format!("{r}\n").as_bytes());
        match i {
            2 => text.extend_from_slice(b"1,2,oops,50\n"),
            4 => text.extend_from_slice(b"1,\xb5,3,50\n"),
            6 => text.extend_from_slice(b"1,2\n"),
            _ => {}
        }
    }
    text.extend_from_slice(b"4.5,6");
    std::fs::write(d.join("glitchy.csv"), &text).unwrap();
    // Without the flag: the first bad row is the error, and the message names the flag.
    fit_fails(
        &d,
        "glitchy.csv",
        &text,
        1,
        &[
            "glitchy.csv:5:3 (column `bz`)",
            "--skip-bad-rows passes over such rows",
        ],
    );
    let fit = [
        "fit",
        "glitchy.csv",
        "--method",
        "ellipsoid",
        "--skip-bad-rows",
        "-o",
        "g.json",
    ];
    let o = run(&d, &fit);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    for needle in [
        "passed over 4 rows of glitchy.csv",
        "glitchy.csv:5:3 (column `bz`): `oops`",
        "glitchy.csv:8:2 (column `by`): not valid UTF-8",
        "glitchy.csv:11: this row has 2 fields",
        "glitchy.csv:45: this row has 2 fields",
    ] {
        assert!(err.contains(needle), "`{needle}` not in {err}");
    }
    // The same model as the clean rows', and apply writes the rows it could read.
    assert_eq!(
        read_json(d.join("g.json"))["params"],
        read_json(d.join("m.json"))["params"]
    );
    let apply = [
        "apply",
        "m.json",
        "glitchy.csv",
        "--skip-bad-rows",
        "-o",
        "g_out.csv",
    ];
    let o = run(&d, &apply);
    assert_eq!(o.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&o.stderr).contains("passed over 4 rows"));
    assert_eq!(
        std::fs::read_to_string(d.join("g_out.csv")).unwrap(),
        std::fs::read_to_string(d.join("clean_out.csv")).unwrap()
    );
    let e = json(
        &d,
        &[
            "evaluate",
            "m.json",
            "glitchy.csv",
            "--skip-bad-rows",
            "--json",
        ],
    );
    assert_eq!(e["rows"], 40);
    // Nothing readable: an error that says so, with the first reason.
    std::fs::write(d.join("none.csv"), "bx,by,bz,b_ref\n1,2\nx,y,z,w\n").unwrap();
    for cmd in [
        vec![
            "fit",
            "none.csv",
            "--method",
            "ellipsoid",
            "--skip-bad-rows",
            "-o",
            "n.json",
        ],
        vec![
            "apply",
            "m.json",
            "none.csv",
            "--skip-bad-rows",
            "-o",
            "n.csv",
        ],
    ] {
        let o = run(&d, &cmd);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{cmd:?}: {err}");
        assert!(
            err.contains("none.csv: none of its 2 rows could be read; the first: none.csv:2"),
            "{cmd:?}: {err}"
        );
    }
    // A header where --header said there is none is no bad row to pass over.
    let o = run(
        &d,
        &[
            "fit",
            "clean.csv",
            "--header",
            "bx,by,bz,b_ref",
            "--skip-bad-rows",
            "--method",
            "ellipsoid",
            "-o",
            "h.json",
        ],
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("leave out --header"));
}

#[test]
fn errors_name_the_right_line_whatever_the_line_ends() {
    // The CSV reader alone reports CR LF records one line early and CR-only records all
    // on line 1: every convention must name line 5 here.
    let d = scratch("line_ends");
    let lines = [
        "# a comment",
        "bx,by,bz,b_ref",
        "1,2,3,50",
        "4,5,6,50",
        "7,x,9,50",
    ];
    for (name, end) in [("lf.csv", "\n"), ("crlf.csv", "\r\n"), ("cr.csv", "\r")] {
        let text = lines.join(end) + end;
        fit_fails(
            &d,
            name,
            text.as_bytes(),
            1,
            &[&format!("{name}:5:2 (column `by`)"), "`x` is not a number"],
        );
    }
}

#[test]
fn unnamed_columns_may_repeat_and_pass_through() {
    let d = scratch("unnamed");
    let rows = good_rows(40).replace('\n', ",,\n");
    let text = "bx,by,bz,b_ref,,\n".to_string() + &rows;
    fit_ok(&d, "trailing.csv", text.as_bytes(), "m.json");
    ok(&d, &["apply", "m.json", "trailing.csv", "-o", "out.csv"]);
    let out = std::fs::read_to_string(d.join("out.csv")).unwrap();
    assert!(out.starts_with("bx,by,bz,b_ref,,,b_corr,"), "{out}");
}

#[test]
fn a_note_spanning_lines_is_passed_through_whole() {
    let d = scratch("quoted_note");
    // The note holds a line that starts with `#` and an empty line: inside quotes they
    // are part of it, not a comment and a blank line to pass over.
    let note = "\"first\n# not a comment\n\nsaid \"\"ok\"\"\"";
    let rows: Vec<String> = good_rows(40).lines().map(String::from).collect();
    let with_notes = |rows: &[String]| {
        let mut text = "bx,by,bz,b_ref,note\n".to_string();
        for (i, r) in rows.iter().enumerate() {
            text += &format!("{r},{}\n", if i == 3 { note } else { "-" });
        }
        text
    };
    fit_ok(&d, "noted.csv", with_notes(&rows).as_bytes(), "m.json");
    ok(&d, &["apply", "m.json", "noted.csv", "-o", "out.csv"]);
    let out = std::fs::read_to_string(d.join("out.csv")).unwrap();
    assert_eq!(
        out.lines()
            .filter(|l| l.ends_with(",-") || l.contains(",-,"))
            .count(),
        39,
        "{out}"
    );
    assert!(out.contains(&format!(",{note},")), "{out}");
    // The note's four lines count: the bad value in the row after it is on line 9.
    let mut bad = rows.clone();
    bad[4] = "1,2,x,50".into();
    fit_fails(
        &d,
        "bad_after_note.csv",
        with_notes(&bad).as_bytes(),
        1,
        &["bad_after_note.csv:9:3 (column `bz`)"],
    );
}

#[test]
fn apply_s_output_reads_back_whole_when_a_first_field_starts_with_a_hash() {
    let d = scratch("hash_first");
    // Quoted in the input, `#7` is a value; written unquoted it would start a comment
    // line, and the output would lose that row when read again.
    let mut text = "id,bx,by,bz,b_ref\n".to_string();
    for (i, r) in good_rows(40).lines().enumerate() {
        text += &format!("\"#{i}\",{r}\n");
    }
    fit_ok(&d, "tagged.csv", text.as_bytes(), "m.json");
    ok(&d, &["apply", "m.json", "tagged.csv", "-o", "out.csv"]);
    let out = std::fs::read_to_string(d.join("out.csv")).unwrap();
    assert!(out.lines().nth(8).unwrap().starts_with("\"#7\","), "{out}");
    let e = json(&d, &["evaluate", "m.json", "out.csv", "--json"]);
    assert_eq!(e["rows"], 40);
}

#[test]
fn usage_errors_exit_2() {
    let d = scratch("usage");
    std::fs::create_dir(d.join("folder")).unwrap();
    std::fs::write(d.join("a.csv"), GOOD.to_string() + &good_rows(40)).unwrap();
    for (args, needle) in [
        (
            vec!["fit", "a.csv", "--rows", "50:60", "-o", "m.json"],
            "outside a.csv, which has 40 data rows",
        ),
        (
            vec!["fit", "a.csv", "--rows", "30:10", "-o", "m.json"],
            "START must come before END",
        ),
        (
            vec!["fit", "a.csv", "--method", "banana", "-o", "m.json"],
            "invalid value",
        ),
        (
            vec![
                "fit", "a.csv", "--method", "hybrid", "--base", "gpr", "-o", "m.json",
            ],
            "[possible values: auto, ellipsoid, linear9, cubic]",
        ),
        (
            vec!["fit", "a.csv", "--kernel", "rbf+banana", "-o", "m.json"],
            "unknown kernel `banana`",
        ),
        (
            vec!["fit", "a.csv", "--field", "-3", "-o", "m.json"],
            "reference field must be a positive number",
        ),
        (
            vec!["simulate", "--scale", "1,0,1", "-o", "m.json"],
            "every scale factor must be non-zero",
        ),
        // Outputs that cannot be written (and see below: found before the fit).
        (
            vec!["fit", "a.csv", "-o", "models/m.json"],
            "models/m.json: there is no folder models: create it first",
        ),
        (
            vec!["fit", "a.csv", "-o", "folder"],
            "folder is a folder: give the output a file name",
        ),
        (
            vec!["paper", "--out", "a.csv"],
            "a.csv is a file, not a folder",
        ),
    ] {
        let o = run(&d, &args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: `{needle}` not in {err}");
        assert!(!d.join("m.json").exists());
    }
    let o = run(&d, &["simulate", "--samples", "10"]);
    assert_eq!(o.status.code(), Some(2));
    let o = run(&d, &["fit", "a.csv", "-o", "models/m.json"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("fitted"), "the fit ran first: {err}");
}

#[test]
fn errors_in_compare_s_test_file_name_its_own_options() {
    let d = scratch("test_file_errors");
    std::fs::write(d.join("a.csv"), GOOD.to_string() + &good_rows(40)).unwrap();
    std::fs::write(d.join("bare.csv"), good_rows(40)).unwrap();
    std::fs::write(
        d.join("renamed.csv"),
        "mx,my,mz,b_ref\n".to_string() + &good_rows(40),
    )
    .unwrap();
    std::fs::write(d.join("short.csv"), "bx,by\n1,2\n").unwrap();
    // The training rows' reference varies, so the test file's cannot be assumed.
    let varying = good_rows(40).replacen(",50\n", ",51\n", 1);
    std::fs::write(d.join("varying.csv"), GOOD.to_string() + &varying).unwrap();
    std::fs::write(
        d.join("no_ref.csv"),
        "bx,by,bz\n".to_string() + &good_rows(40).replace(",50\n", "\n"),
    )
    .unwrap();
    for (data, test, extra, code, needles) in [
        (
            "a.csv",
            "bare.csv",
            &[][..],
            1,
            &["bare.csv:1", "--test-header bx,by,bz,c4"][..],
        ),
        (
            "a.csv",
            "renamed.csv",
            &[],
            1,
            &["renamed.csv:1", "give --test-columns mx,my,mz"],
        ),
        (
            "a.csv",
            "bare.csv",
            &["--test-header", "bx,by,bz"],
            1,
            &[
                "bare.csv:1",
                "this row has 4 fields but --test-header names 3",
            ],
        ),
        (
            "a.csv",
            "a.csv",
            &["--test-header", "bx,by,bz,b_ref"],
            1,
            &["a.csv:1", "the file has one, so leave out --test-header"],
        ),
        (
            "a.csv",
            "short.csv",
            &["--test-header", "bx,bx"],
            2,
            &["`bx` appears twice"],
        ),
        (
            "a.csv",
            "short.csv",
            &["--test-header", "bx,by"],
            2,
            &["--test-header bx,by: no column `bz`"],
        ),
        (
            "varying.csv",
            "no_ref.csv",
            &[],
            2,
            &["no_ref.csv: no reference column", "give --test-field F"],
        ),
        (
            "a.csv",
            "renamed.csv",
            &["--test-columns", "mx,my,mz", "--test-reference-column", "F"],
            1,
            &["renamed.csv:1", "no reference column `F`"],
        ),
    ] {
        let args = [
            &["compare", data, "--test-file", test, "--restarts", "0"][..],
            extra,
        ]
        .concat();
        let o = run(&d, &args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(code), "{args:?}: {err}");
        for n in needles {
            assert!(err.contains(n), "{args:?}: `{n}` not in {err}");
        }
    }
}

#[test]
fn data_that_cannot_support_a_fit_says_what_to_do() {
    let d = scratch("unsupported");
    std::fs::write(d.join("few.csv"), GOOD.to_string() + &good_rows(6)).unwrap();
    fit_fails(
        &d,
        "few.csv",
        (GOOD.to_string() + &good_rows(6)).as_bytes(),
        1,
        &["at least 10 training readings, got 6"],
    );
    let same = GOOD.to_string() + &"1,2,3,50\n".repeat(30);
    fit_fails(
        &d,
        "same.csv",
        same.as_bytes(),
        1,
        &["identical", "rotate it"],
    );
    // Readings near 1e±200 cannot be squared in f64: said as such, not as a flat sphere.
    for (name, scale) in [("huge.csv", "e200"), ("tiny.csv", "e-200")] {
        let rows: String = good_rows(30)
            .lines()
            .map(|l| {
                let v: Vec<String> = l
                    .split(',')
                    .take(3)
                    .map(|x| format!("{x}{scale}"))
                    .collect();
                v.join(",") + ",1" + scale + "\n"
            })
            .collect();
        fit_fails(
            &d,
            name,
            (GOOD.to_string() + &rows).as_bytes(),
            1,
            &["another unit"],
        );
    }
    // gpr without a reference: the way with one, and the methods that need none.
    std::fs::write(
        d.join("no_ref.csv"),
        "bx,by,bz\n".to_string() + &good_rows(30).replace(",50\n", "\n"),
    )
    .unwrap();
    let o = run(
        &d,
        &["fit", "no_ref.csv", "--method", "gpr", "-o", "g.json"],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    for needle in [
        "gpr needs a reference",
        "--field F",
        "--method hybrid or ellipsoid",
    ] {
        assert!(err.contains(needle), "`{needle}` not in {err}");
    }
    let mut plane = GOOD.to_string();
    for i in 0..60 {
        let t = i as f64 * 0.1;
        plane += &format!("{},{},0,50\n", 50.0 * t.cos(), 50.0 * t.sin());
    }
    fit_fails(
        &d,
        "plane.csv",
        plane.as_bytes(),
        1,
        &["one plane", "Rotate the sensor"],
    );
    // A small cap of the sphere: refused, unless --allow-low-coverage asks for the simpler model.
    let mut cap = GOOD.to_string();
    for i in 0..60 {
        let (a, b) = (
            0.25 * ((i % 8) as f64 / 8.0 - 0.5),
            0.25 * ((i / 8) as f64 / 8.0 - 0.5),
        );
        let v = [a, b, 1.0];
        let n = (a * a + b * b + 1.0f64).sqrt();
        cap += &format!(
            "{},{},{},50\n",
            50.0 * v[0] / n,
            50.0 * v[1] / n,
            50.0 * v[2] / n
        );
    }
    fit_fails(
        &d,
        "cap.csv",
        cap.as_bytes(),
        1,
        &["coverage", "% of the sphere", "--allow-low-coverage"],
    );
    let o = run(
        &d,
        &[
            "fit",
            "cap.csv",
            "--method",
            "ellipsoid",
            "--allow-low-coverage",
            "-o",
            "cap.json",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m = read_json(d.join("cap.json"));
    assert_eq!(m["params"]["mode"], "sphere");
    // linear9 and cubic have no simpler form: --allow-low-coverage does not fit them,
    // and the error names what does, rather than the flag just given.
    for args in [
        &["--method", "linear9"][..],
        &["--method", "cubic"],
        &["--method", "hybrid", "--base", "cubic"],
    ] {
        let mut a = vec!["fit", "cap.csv", "--allow-low-coverage", "-o", "cap2.json"];
        a.extend(args);
        let o = run(&d, &a);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
        assert!(
            err.contains("ellipsoid") && err.contains("--allow-low-coverage"),
            "{err}"
        );
        assert!(!err.contains("or pass --allow-low-coverage"), "{err}");
        assert!(!d.join("cap2.json").exists());
    }
    // gpr without any reference.
    let noref = "bx,by,bz\n".to_string()
        + &good_rows(30)
            .lines()
            .map(|l| l.rsplit_once(',').unwrap().0.to_string() + "\n")
            .collect::<String>();
    std::fs::write(d.join("noref.csv"), noref).unwrap();
    let o = run(&d, &["fit", "noref.csv", "--method", "gpr", "-o", "g.json"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--field F"));
}

#[test]
fn bad_model_files_are_refused_and_old_outputs_kept() {
    let d = scratch("bad_model");
    ok(
        &d,
        &[
            "simulate",
            "--samples",
            "40",
            "--seed",
            "5",
            "-o",
            "sim.csv",
        ],
    );
    ok(
        &d,
        &["fit", "sim.csv", "--method", "ellipsoid", "-o", "m.json"],
    );
    let model = std::fs::read_to_string(d.join("m.json")).unwrap();
    std::fs::write(d.join("old.csv"), "precious\n").unwrap();
    let check = |name: &str, text: &str, needle: &str| {
        std::fs::write(d.join(name), text).unwrap();
        for args in [
            vec!["apply", name, "sim.csv", "-o", "old.csv"],
            vec!["evaluate", name, "sim.csv"],
        ] {
            let o = run(&d, &args);
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(1), "{name}: {err}");
            assert!(
                err.contains(name) && err.contains(needle),
                "{name}: `{needle}` not in {err}"
            );
            assert!(!err.contains("panicked"));
        }
        assert_eq!(
            std::fs::read_to_string(d.join("old.csv")).unwrap(),
            "precious\n"
        );
    };
    check("trunc.json", &model[..model.len() / 2], "truncated");
    check(
        "other.json",
        &model.replace("tamcal-model", "other-model"),
        "not a tamcal model",
    );
    check(
        "v2.json",
        &model.replace("\"version\": 1", "\"version\": 2"),
        "version 2",
    );
    check(
        "params.json",
        &model.replace("\"offset\"", "\"offsett\""),
        "params of the ellipsoid model",
    );
    // Parameters no fit gives, as an edit might leave them: refused on loading, where
    // they would otherwise correct every reading to NaN.
    let edited = |text: &str, edit: &dyn Fn(&mut serde_json::Value)| {
        let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
        edit(&mut v["params"]);
        v.to_string()
    };
    check(
        "field0.json",
        &edited(&model, &|p| p["field"] = 0.0.into()),
        "field must be positive, and is 0",
    );
    // A covariance cut short, or with a negative variance, would give b_std and the
    // parameters' error over the sphere from nonsense.
    check(
        "cov-short.json",
        &edited(&model, &|p| {
            p["covariance"].as_array_mut().unwrap().pop();
        }),
        "the covariance must be 9×9",
    );
    check(
        "cov-negative.json",
        &edited(&model, &|p| p["covariance"][0][0] = (-1.0).into()),
        "the covariance is not one",
    );
    // A reading's noise in b_std.
    check(
        "held-out-negative.json",
        &edited(&model, &|p| p["held_out_rms"] = (-1.0).into()),
        "held_out_rms must be a number 0 or above, and is -1",
    );
    for (method, extra) in [("cubic", &[][..]), ("hybrid", &["--base", "cubic"][..])] {
        let name = format!("{method}.json");
        let mut args = vec!["fit", "sim.csv", "--method", method, "-o", &name];
        args.extend(extra);
        ok(&d, &args);
        let text = std::fs::read_to_string(d.join(&name)).unwrap();
        let bad = edited(&text, &|p| {
            let p = if method == "hybrid" {
                &mut p["base"]
            } else {
                p
            };
            p["scale"][1] = (-1.0).into();
        });
        check(
            &format!("bad-{method}.json"),
            &bad,
            "params of the cubic model: scale must be positive, and is -1",
        );
    }
    // Fitted on other columns: the data lack them.
    std::fs::write(
        d.join("renamed.csv"),
        std::fs::read_to_string(d.join("sim.csv"))
            .unwrap()
            .replace("bx,by,bz", "mx,my,mz"),
    )
    .unwrap();
    ok(
        &d,
        &[
            "fit",
            "renamed.csv",
            "--columns",
            "mx,my,mz",
            "--method",
            "ellipsoid",
            "-o",
            "mcols.json",
        ],
    );
    let o = run(&d, &["apply", "mcols.json", "sim.csv", "-o", "old.csv"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        err.contains("no column `mx`") && err.contains("fitted on columns mx,my,mz"),
        "{err}"
    );
    // A bad row in the middle of a file being applied: no output, old file intact.
    let mut text = std::fs::read_to_string(d.join("sim.csv")).unwrap();
    text.push_str("1,2,oops,50000,0,0,0\n");
    std::fs::write(d.join("late.csv"), text).unwrap();
    let o = run(&d, &["apply", "m.json", "late.csv", "-o", "old.csv"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("late.csv:43:3 (column `bz`)"));
    // A header and nothing else, after a comment: an error at the header's line.
    std::fs::write(d.join("empty.csv"), "# c\nbx,by,bz,b_ref,tx,ty,tz\n").unwrap();
    let o = run(&d, &["apply", "m.json", "empty.csv", "-o", "old.csv"]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("empty.csv:2: the file has a header but no data rows"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(d.join("old.csv")).unwrap(),
        "precious\n"
    );
    let leftovers: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty());
}
