//! Outliers, units, and arbitrary bytes.

mod common;

use proptest::prelude::*;
use tamcal::calibrate::{Correction, Method, TrainingData};
use tamcal::dataset::{DataReader, Dataset, OptionNames, ReferenceColumn, VectorColumns};
use tamcal::metrics::Metrics;
use tamcal::model_file::ModelFile;
use tamcal::ops::FitSpec;
use tamcal::simulate::{simulate, Field, Sensor};

fn after_rmse(spec: &FitSpec, x: &[[f64; 3]], r: &[f64], xt: &[[f64; 3]], rt: &[f64]) -> f64 {
    let f = spec
        .fit(
            &TrainingData {
                readings: x,
                reference: Some(r),
            },
            &|_, _| {},
        )
        .unwrap();
    Metrics::of(&f.model.correct(xt).unwrap().magnitude, rt).rmse
}

#[test]
fn robust_fits_shrug_off_one_percent_spikes() {
    let sensor = Sensor::default();
    for seed in [1, 2] {
        let train = simulate(&sensor, Field::Constant(50_000.0), 200, seed);
        let test = simulate(&sensor, Field::Constant(50_000.0), 100, seed + 100);
        let x: Vec<[f64; 3]> = train.iter().map(|s| s.measured).collect();
        let r: Vec<f64> = train.iter().map(|s| s.reference).collect();
        let xt: Vec<[f64; 3]> = test.iter().map(|s| s.measured).collect();
        let rt: Vec<f64> = test.iter().map(|s| s.reference).collect();
        let mut spiky = x.clone();
        let spikes = [17, 143];
        for &i in &spikes {
            spiky[i][0] += 10_000.0;
        }
        for method in [
            Method::Ellipsoid,
            Method::Linear9,
            Method::Cubic,
            Method::Gpr,
            Method::Hybrid,
        ] {
            let clean = after_rmse(&FitSpec::with_method(method), &x, &r, &xt, &rt);
            let naive = after_rmse(&FitSpec::with_method(method), &spiky, &r, &xt, &rt);
            let mut robust = FitSpec::with_method(method);
            robust.robust = true;
            let fitted = robust
                .fit(
                    &TrainingData {
                        readings: &spiky,
                        reference: Some(&r),
                    },
                    &|_, _| {},
                )
                .unwrap();
            let rob = Metrics::of(&fitted.model.correct(&xt).unwrap().magnitude, &rt).rmse;
            assert!(
                rob <= 1.1 * clean,
                "{method:?} seed {seed}: robust {rob} vs clean {clean}"
            );
            assert!(
                naive > 1.5 * clean,
                "{method:?}: the spikes should hurt a plain fit ({naive} vs {clean})"
            );
            for s in spikes {
                assert!(
                    fitted.rejected_rows.contains(&s),
                    "{method:?}: spike {s} not set aside: {:?}",
                    fitted.rejected_rows
                );
            }
            assert!(
                fitted.rejected_rows.len() <= 6,
                "{method:?}: {:?}",
                fitted.rejected_rows
            );
        }
    }
}

#[test]
fn units_do_not_matter() {
    // The same sensor in nT, µT (÷1000) and "counts" (×0.006, |B| ≈ 300): the relative
    // error after calibration is the same, because everything is scaled internally.
    let s = simulate(&Sensor::default(), Field::Constant(50_000.0), 96, 3);
    for method in [
        Method::Ellipsoid,
        Method::Linear9,
        Method::Cubic,
        Method::Gpr,
        Method::Hybrid,
    ] {
        let mut rel = Vec::new();
        for unit in [1.0, 1e-3, 0.006] {
            let x: Vec<[f64; 3]> = s.iter().map(|p| p.measured.map(|v| v * unit)).collect();
            let r: Vec<f64> = s.iter().map(|p| p.reference * unit).collect();
            rel.push(
                after_rmse(
                    &FitSpec::with_method(method),
                    &x[..80],
                    &r[..80],
                    &x[80..],
                    &r[80..],
                ) / unit,
            );
        }
        for v in &rel[1..] {
            assert!((v / rel[0] - 1.0).abs() < 0.02, "{method:?}: {rel:?}");
        }
    }
}

fn valid_csv() -> String {
    let s = simulate(&Sensor::default(), Field::Constant(50_000.0), 30, 9);
    tamcal::simulate::to_csv(&s, "test")
}

fn valid_model() -> String {
    let s = simulate(&Sensor::default(), Field::Constant(50_000.0), 30, 9);
    let text = tamcal::simulate::to_csv(&s, "test");
    let ds = Dataset::from_reader(text.as_bytes(), "t.csv", &VectorColumns::default()).unwrap();
    let mut spec = FitSpec::with_method(Method::Hybrid);
    spec.gp.restarts = Some(0);
    tamcal::ops::fit_dataset(&ds, Default::default(), None, &spec, &|_, _| {})
        .unwrap()
        .0
        .to_json()
}

/// `b` with the byte at `pos` set to `byte`, then cut after the byte at `cut`.
fn mutated(
    mut b: Vec<u8>,
    pos: prop::sample::Index,
    byte: u8,
    cut: prop::sample::Index,
) -> Vec<u8> {
    let i = pos.index(b.len());
    b[i] = byte;
    b.truncate(cut.index(b.len()) + 1);
    b
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn csv_reader_never_panics_on_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let _ = Dataset::from_reader(bytes.as_slice(), "fuzz.csv", &VectorColumns::default());
    }

    #[test]
    fn csv_reader_never_panics_on_mutated_files(pos in any::<prop::sample::Index>(), byte in any::<u8>(), cut in any::<prop::sample::Index>()) {
        let b = mutated(valid_csv().into_bytes(), pos, byte, cut);
        if let Ok(ds) = Dataset::from_reader(b.as_slice(), "m.csv", &VectorColumns::default()) {
            prop_assert!(ds.readings.iter().flatten().all(|v| v.is_finite()));
        }
    }

    /// Passing over bad rows reads what the strict reader reads when that succeeds, and
    /// otherwise no more rows than the file has lines for.
    #[test]
    fn skipping_bad_rows_never_panics_and_keeps_good_files_whole(pos in any::<prop::sample::Index>(), byte in any::<u8>(), cut in any::<prop::sample::Index>()) {
        let b = mutated(valid_csv().into_bytes(), pos, byte, cut);
        let skipping = DataReader::new(b.as_slice(), "m.csv", &VectorColumns::default())
            .map(|r| r.skip_bad_rows(true))
            .and_then(Dataset::from_data_reader);
        match (Dataset::from_reader(b.as_slice(), "m.csv", &VectorColumns::default()), skipping) {
            (Ok(strict), got) => {
                let got = got.expect("a file read whole is read whole with skipping");
                prop_assert_eq!(&got.readings, &strict.readings);
                prop_assert_eq!(got.skipped.count, 0);
            }
            (Err(_), Ok(got)) => {
                prop_assert!(got.readings.iter().flatten().all(|v| v.is_finite()));
                // 30 rows, and one changed byte makes at most one more line.
                prop_assert!(got.readings.len() + got.skipped.count <= 31);
            }
            (Err(_), Err(_)) => {}
        }
    }

    #[test]
    fn model_loader_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        let text = String::from_utf8_lossy(&bytes);
        prop_assert!(ModelFile::from_json(&text, "fuzz.json").is_err());
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn model_loader_never_panics_on_mutated_models(pos in any::<prop::sample::Index>(), byte in 32u8..127, cut in any::<prop::sample::Index>()) {
        let model = valid_model();
        let b = mutated(model.into_bytes(), pos, byte, cut);
        let text = String::from_utf8_lossy(&b);
        if let Ok((_, m)) = ModelFile::from_json(&text, "m.json") {
            // A model that loads must correct without panicking (errors are fine).
            let _ = m.correct(&[[30_000.0, 20_000.0, 30_000.0]]);
        }
    }
}

/// The readings of `text` read through `names` (a file without a header line).
fn read_named(text: &str, names: &[&str]) -> tamcal::error::Result<Dataset> {
    let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
    Dataset::from_data_reader(DataReader::with_options(
        text.as_bytes(),
        "n.txt",
        &VectorColumns::default(),
        ReferenceColumn::default(),
        Some(&names),
        OptionNames::DATA,
    )?)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    /// A file written with runs of spaces between fields, with or without its header
    /// line, and with comment and empty lines among its rows, holds the same readings as
    /// the same rows written with commas, and each reading's line is its line.
    #[test]
    fn space_separated_files_read_as_their_csv(
        rows in proptest::collection::vec(proptest::array::uniform4(-1e6f64..1e6), 1..12),
        gaps in proptest::collection::vec(1usize..5, 64),
        extra in proptest::collection::vec(0usize..4, 12),
        crlf in any::<bool>(),
    ) {
        let end = if crlf { "\r\n" } else { "\n" };
        let mut gap = gaps.iter().cycle();
        let mut spaced_line = |fields: &[String]| -> String {
            let mut line = " ".repeat(*gap.next().unwrap() - 1);
            for (i, f) in fields.iter().enumerate() {
                if i > 0 {
                    line += &" ".repeat(*gap.next().unwrap());
                }
                line += f;
            }
            line + &" ".repeat(*gap.next().unwrap() - 1) + end
        };
        let header = ["bx", "t", "by", "bz"].map(String::from);
        let records: Vec<Vec<String>> = rows
            .iter()
            .map(|r| r.iter().map(|v| v.to_string()).collect())
            .collect();
        let csv: String = std::iter::once(header.join(","))
            .chain(records.iter().map(|r| r.join(",")))
            .map(|l| l + end)
            .collect();
        // Before each row: 0 to 3 lines that are comments, empty, or spaces only.
        let filler = ["# a  comment", "", "   ", "#"];
        let mut spaced = format!("# a comment  with  spaces{end}{}", spaced_line(&header));
        let mut headerless = format!("# a comment{end}");
        let (mut line_spaced, mut line_headerless) = (2u64, 1u64);
        let (mut want_spaced, mut want_headerless) = (Vec::new(), Vec::new());
        for (r, &k) in records.iter().zip(extra.iter().cycle()) {
            for f in &filler[..k] {
                spaced += &format!("{f}{end}");
                headerless += &format!("{f}{end}");
            }
            let l = spaced_line(r);
            spaced += &l;
            headerless += &l;
            line_spaced += k as u64 + 1;
            line_headerless += k as u64 + 1;
            want_spaced.push(line_spaced);
            want_headerless.push(line_headerless);
        }
        let want = Dataset::from_reader(csv.as_bytes(), "c.csv", &VectorColumns::default()).unwrap();
        let got = Dataset::from_reader(spaced.as_bytes(), "s.txt", &VectorColumns::default()).unwrap();
        prop_assert_eq!(&got.readings, &want.readings);
        prop_assert_eq!(&got.lines, &want_spaced);
        let named = read_named(&headerless, &["bx", "t", "by", "bz"]).unwrap();
        prop_assert_eq!(&named.readings, &want.readings);
        prop_assert_eq!(&named.lines, &want_headerless);
    }

    /// Lines of spaces or tabs and rows of empty fields, before the header and among the
    /// rows of a comma file, are passed over, and each reading keeps its own line.
    #[test]
    fn blank_lines_and_empty_rows_are_passed_over(
        rows in proptest::collection::vec(proptest::array::uniform4(-1e6f64..1e6), 1..12),
        blanks in proptest::collection::vec(0usize..8, 13),
        crlf in any::<bool>(),
    ) {
        let end = if crlf { "\r\n" } else { "\n" };
        let filler = ["", "   ", "\t", ",,,", " , ,\t,", ",", "# c", " "];
        let records: Vec<String> = rows
            .iter()
            .map(|r| r.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(","))
            .collect();
        let csv: String = std::iter::once("bx,t,by,bz".to_string())
            .chain(records.iter().cloned())
            .map(|l| l + end)
            .collect();
        let mut text = String::new();
        let mut line = 0u64;
        let mut want_lines = Vec::new();
        for (i, &b) in blanks.iter().enumerate().take(records.len() + 1) {
            for f in &filler[..b] {
                text += &format!("{f}{end}");
                line += 1;
            }
            text += &if i == 0 { "bx,t,by,bz".to_string() } else { records[i - 1].clone() };
            text += end;
            line += 1;
            if i > 0 {
                want_lines.push(line);
            }
        }
        let want = Dataset::from_reader(csv.as_bytes(), "c.csv", &VectorColumns::default()).unwrap();
        let got = Dataset::from_reader(text.as_bytes(), "b.csv", &VectorColumns::default()).unwrap();
        prop_assert_eq!(&got.readings, &want.readings);
        prop_assert_eq!(&got.lines, &want_lines);
    }

    #[test]
    fn files_named_by_the_caller_never_panic_when_mutated(pos in any::<prop::sample::Index>(), byte in any::<u8>(), cut in any::<prop::sample::Index>(), spaces in any::<bool>()) {
        let text = valid_csv();
        let body: String = text.lines().skip(2).map(|l| l.to_string() + "\n").collect();
        let b = if spaces { body.replace(',', "  ") } else { body }.into_bytes();
        let b = mutated(b, pos, byte, cut);
        let text = String::from_utf8_lossy(&b);
        if let Ok(ds) = read_named(&text, &["bx", "by", "bz", "b_ref", "tx", "ty", "tz"]) {
            prop_assert!(ds.readings.iter().flatten().all(|v| v.is_finite()));
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// Any linear sensor, noise-free, is inverted exactly by the vector models: whatever
    /// its offset (hard iron up to ten times the field), its gains (up to 4 : 1 between
    /// axes), its axes' misalignment and the unit, in a constant field or in one that
    /// changes from row to row. Table 1's sensor is a mild one; a method tuned to it would
    /// fail here.
    #[test]
    fn vector_models_invert_any_noise_free_linear_sensor(
        offset in prop::array::uniform3(-10.0f64..10.0),
        scale in prop::array::uniform3(0.5f64..2.0),
        nonorthogonality in prop::array::uniform3(-0.5f64..0.5),
        field in prop::sample::select(vec![0.5, 50.0, 1000.0, 50_000.0]),
        k3 in -5e-3f64..5e-3,
        seed in 0u64..1000,
    ) {
        let sensor = Sensor {
            offset: offset.map(|o| o * field),
            scale,
            nonorthogonality,
            noise: 0.0,
            k3: 0.0,
        };
        // Noise-free and an exact model: what is left is rounding, measured at ~1e-16
        // relative; 1e-12 leaves room for a solver stopping at its tolerance.
        let tolerance = 1e-12;
        let survey = simulate(&sensor, Field::Uniform(0.8 * field, 1.2 * field), 60, seed);
        let x: Vec<[f64; 3]> = survey.iter().map(|p| p.measured).collect();
        let r: Vec<f64> = survey.iter().map(|p| p.reference).collect();
        for method in [Method::Ellipsoid, Method::Linear9, Method::Cubic] {
            let rmse = after_rmse(&FitSpec::with_method(method), &x[..48], &r[..48], &x[48..], &r[48..]);
            prop_assert!(rmse < tolerance * field, "{:?}: RMSE {} in a field of {}", method, rmse, field);
        }
        // And `cubic` any such sensor with a cubic error per axis (K3 up to 5e-3: 250 nT
        // at 50 000 nT; defined at 50 000 nT, so it all but vanishes in the smaller units).
        let cubic = Sensor { k3, ..sensor.clone() };
        let survey = simulate(&cubic, Field::Uniform(0.8 * field, 1.2 * field), 60, seed);
        let x: Vec<[f64; 3]> = survey.iter().map(|p| p.measured).collect();
        let r: Vec<f64> = survey.iter().map(|p| p.reference).collect();
        let rmse = after_rmse(&FitSpec::with_method(Method::Cubic), &x[..48], &r[..48], &x[48..], &r[48..]);
        prop_assert!(rmse < tolerance * field, "cubic, K3 {}: RMSE {} in a field of {}", k3, rmse, field);
        // Without a reference the field's strength is not observable, only its constancy:
        // in a constant field, the corrected magnitude is the same on every held-out row.
        let constant = simulate(&sensor, Field::Constant(field), 60, seed);
        let x: Vec<[f64; 3]> = constant.iter().map(|p| p.measured).collect();
        let fitted = FitSpec::with_method(Method::Ellipsoid)
            .fit(&TrainingData { readings: &x[..48], reference: None }, &|_, _| {})
            .unwrap();
        let estimated = fitted.model.fitted_field().unwrap();
        let m = fitted.model.correct(&x[48..]).unwrap().magnitude;
        let off = Metrics::of(&m, &vec![estimated; m.len()]).max_abs;
        prop_assert!(off < tolerance * estimated, "no reference: {} off {}", off, estimated);
    }
}
