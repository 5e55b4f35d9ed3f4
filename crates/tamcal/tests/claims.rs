//! The numbers the issues ask tamcal to show, measured on the simulator and on the real
//! recordings in `../shared/data/real/`.
//!
//! The paper's protocol (96 samples, 80 train / 16 test, seeds 1–10) is judged against
//! the noise floor of those very seeds: the after-RMSE a perfect correction (the
//! simulated sensor's own inverse) leaves on the 16 held-out rows. With 16 rows that
//! floor moves a lot from seed to seed (0.50–1.37 nT here, median 1.148 nT), so a fixed
//! number such as "0.97 nT" only holds for one random stream.

mod common;

use tamcal::calibrate::{
    magnitudes, Correction, Fitted, HybridBase, HybridInputs, Method, Model, TrainingData,
    CUBIC_BLOCK_SIGNIFICANT_F,
};
use tamcal::dataset::{Dataset, VectorColumns};
use tamcal::metrics::Metrics;
use tamcal::ops::FitSpec;
use tamcal::paper::{self, median, PaperOptions};
use tamcal::simulate::{simulate, Field, Sensor};

/// `spec` fitted on `readings` (and `reference`, where given).
fn fitted(spec: &FitSpec, readings: &[[f64; 3]], reference: Option<&[f64]>) -> Fitted {
    spec.fit(
        &TrainingData {
            readings,
            reference,
        },
        &|_, _| {},
    )
    .unwrap()
}

/// Seed `seed` of the paper's protocol for `sensor` (96 rows at 50 000 nT): the readings,
/// the references, and the floor of the 16 held-out rows: the RMS of each one's own
/// radial noise, which no correction removes.
fn protocol_seed(sensor: &Sensor, seed: u64) -> (Vec<[f64; 3]>, Vec<f64>, f64) {
    let s = simulate(sensor, Field::Constant(50_000.0), 96, seed);
    let noise = paper::radial_noise(sensor, &s, seed, 80..96);
    (
        s.iter().map(|p| p.measured).collect(),
        s.iter().map(|p| p.reference).collect(),
        (noise.iter().map(|e| e * e).sum::<f64>() / 16.0).sqrt(),
    )
}

fn rmse_of(m: &paper::MethodSummary) -> f64 {
    m.median_rmse
}

#[test]
fn paper_protocol_transfer_and_survey() {
    let r = paper::run(&PaperOptions::default(), &|_, _, _| {}).unwrap();
    let p = &r.protocol;
    let floor = p.median_noise_floor;
    let get = |name: &str| p.methods.iter().find(|m| m.method == name).unwrap();
    assert!(
        p.median_before_p2p >= 800.0,
        "before p2p {}",
        p.median_before_p2p
    );
    // The parametric methods have 9 parameters for 80 rows: their prediction error is
    // the noise times √(1 + 9/80) ≈ 1.05 at most, and ≈ 1.0 in practice.
    for m in ["ellipsoid", "linear9", "hybrid"] {
        let v = rmse_of(get(m));
        assert!(v <= 1.05 * floor, "{m}: median RMSE {v} vs floor {floor}");
    }
    // gpr, bounded: the paper's ≈ 1 nT, within 15 % of the floor (scikit-learn: 1.05 nT
    // against 0.97, 8 % above, on its own random stream).
    let g = rmse_of(get("gpr"));
    assert!(g <= 1.15 * floor, "gpr median RMSE {g} vs floor {floor}");
    assert!(get("gpr").median_p2p < 6.0);
    // The p2p of 16 residuals is their range: its spread between seeds is wider than the
    // RMSE's, hence a looser margin over the perfect correction's own p2p.
    let floor_p2p = p.median_noise_floor_p2p;
    let gp2p = get("gpr").median_p2p;
    assert!(
        gp2p <= 1.2 * floor_p2p,
        "gpr median p2p {gp2p} vs floor {floor_p2p}"
    );

    // Every method at 80 rows is a real correction: its held-out errors keep each row's
    // noise. The slope over 160 rows has a standard error of the rest of the error
    // (0.35–0.7 nT) over √160 σ, at most 0.06; measured 0.98–1.06.
    for m in &p.methods {
        assert!(
            (0.8..1.25).contains(&m.noise_kept),
            "{}: noise kept {}",
            m.method,
            m.noise_kept
        );
    }
    // So is the bounded fit at every training size (60 held-out rows: a standard error
    // up to 0.2 at 20 training rows, measured 0.98–1.18). An unconstrained fit that
    // scores far below the noise has learnt the reference and keeps none of it.
    for row in &r.training_size.rows {
        assert!(
            row.gpr_noise_kept > 0.6,
            "{} rows: {}",
            row.train_rows,
            row.gpr_noise_kept
        );
        if row.gpr_unconstrained.rmse < 0.1 {
            assert!(
                row.gpr_unconstrained_noise_kept.abs() < 0.1,
                "{} rows: {}",
                row.train_rows,
                row.gpr_unconstrained_noise_kept
            );
        }
    }

    // Transfer: the vector methods keep their error in other fields; gpr does not.
    for m in [
        "ellipsoid",
        "linear9",
        "cubic",
        "hybrid",
        "hybrid-ellipsoid",
        "hybrid-cubic",
    ] {
        let s = get(m);
        let at = |f: f64| s.transfer_rmse.iter().find(|(x, _)| *x == f).unwrap().1;
        for f in [45_000.0, 55_000.0] {
            assert!(
                at(f) <= 1.5 * at(50_000.0),
                "{m} at {f}: {} vs {}",
                at(f),
                at(50_000.0)
            );
        }
    }
    let gpr = get("gpr");
    let at = |f: f64| gpr.transfer_rmse.iter().find(|(x, _)| *x == f).unwrap().1;
    assert!(at(49_000.0) > 3.0 * at(50_000.0) && at(45_000.0) > 10.0 * at(50_000.0));
    // Its field gauge names every one of those fields, on every seed, and none of the
    // held-out rows in the training field; the other methods carry no gauge.
    let seeds = p.seeds.len();
    for m in ["gpr", "gpr-unconstrained"] {
        let warned: Vec<(f64, usize)> = get(m).transfer_gauge_warned.clone();
        let expected: Vec<(f64, usize)> = paper::TRANSFER_FIELDS
            .iter()
            .map(|&f| (f, if f == 50_000.0 { 0 } else { seeds }))
            .collect();
        assert_eq!(warned, expected, "{m}");
    }
    assert!(get("hybrid").transfer_gauge_warned.is_empty());

    // A non-linear sensor where the field varies: the hybrid beats both.
    let survey = |m: &str| r.survey.methods.iter().find(|(n, ..)| n == m).unwrap().1;
    assert!(
        survey("hybrid") < survey("ellipsoid"),
        "{} vs {}",
        survey("hybrid"),
        survey("ellipsoid")
    );
    assert!(survey("hybrid") < survey("gpr"));
    // The sensor's error is a per-axis cubic, which the cubic base carries to every
    // field strength and the GP on the ellipsoid, by direction, cannot (measured: 1.022
    // against 1.275 nT); the hybrid left to choose its base chooses the cubic.
    assert!(
        survey("hybrid-cubic") < 0.9 * survey("hybrid-ellipsoid"),
        "{} vs {}",
        survey("hybrid-cubic"),
        survey("hybrid-ellipsoid")
    );
    assert_eq!(survey("hybrid"), survey("hybrid-cubic"));

    // The kernel comparison ranks real fits: the ranking is sorted and every row scored.
    let ranked = &r.kernels.ranked;
    assert_eq!(ranked.len(), 12);
    assert!(ranked
        .windows(2)
        .all(|w| w[0].median_rmse <= w[1].median_rmse));
    assert!(ranked.iter().all(|k| k.median_rmse.is_finite()));
}

#[test]
fn the_issue_s_targets_hold_on_rows_whose_noise_floor_is_the_issue_s() {
    // The issue's "floor ≈ 0.97 nT" is that of another random stream than tamcal's, whose
    // seeds 1–10 have a floor of 1.148 nT. numpy's default_rng gives 0.966 on its seeds
    // 1–10: these rows, written by `bench/sklearn_numpy_streams.py 1 10 --write-rows`
    // from the same Table 1 sensor (where scikit-learn scores 1.085 nT, p2p 3.81 nT).
    // There tamcal's gpr, as `fit` runs it, has to meet the issue's numbers themselves.
    let text = include_str!("data/numpy-default-rng-seeds-1-10.csv");
    let ds = Dataset::from_reader(text.as_bytes(), "numpy.csv", &VectorColumns::default()).unwrap();
    assert_eq!(ds.len(), 960);
    let reference = ds.b_ref.as_ref().unwrap();
    let sensor = Sensor::default();
    let gain_inverse = tamcal::linalg::inverse(&sensor.gain()).unwrap();
    let (mut rmse, mut p2p, mut before_p2p, mut floor) = (vec![], vec![], vec![], vec![]);
    for seed in 0..10 {
        let rows = seed * 96..(seed + 1) * 96;
        let (x, r) = (&ds.readings[rows.clone()], &reference[rows]);
        let f = fitted(&FitSpec::default(), &x[..80], Some(&r[..80]));
        let after = Metrics::of(&f.model.correct(&x[80..]).unwrap().magnitude, &r[80..]);
        rmse.push(after.rmse);
        p2p.push(after.p2p);
        before_p2p.push(Metrics::of(&magnitudes(&x[80..]), &r[80..]).p2p);
        let perfect: Vec<f64> = x[80..]
            .iter()
            .map(|v| {
                let t = tamcal::linalg::mul_vec(&gain_inverse, v);
                tamcal::linalg::norm(&tamcal::linalg::sub(&t, &sensor.offset))
            })
            .collect();
        floor.push(Metrics::of(&perfect, &r[80..]).rmse);
    }
    let floor = median(&floor);
    assert!((floor - 0.966).abs() < 0.001, "floor {floor}");
    let (rmse, p2p) = (median(&rmse), median(&p2p));
    assert!(rmse <= 1.10, "gpr median RMSE {rmse}");
    assert!(p2p <= 3.9, "gpr median p2p {p2p}");
    assert!(median(&before_p2p) >= 800.0);
}

#[test]
fn polynomial_terms_let_the_hybrid_follow_a_cubic_sensor_from_80_rows() {
    // A cubic error per axis changes the magnitude by a polynomial of degree 4 in the
    // direction, which the ellipsoid cannot take (8.7 nT left at K3 = 1e-3). An rbf alone
    // builds it from too few rows poorly; poly3 and poly4 span it. Judged against the
    // floor: the RMS of each held-out row's own radial noise, which no correction removes.
    let sensor = Sensor {
        k3: 1e-3,
        ..Sensor::default()
    };
    let (mut floor, mut rbf, mut poly, mut gpr) = (vec![], vec![], vec![], vec![]);
    for seed in 1..=10 {
        let (x, r, seed_floor) = protocol_seed(&sensor, seed);
        floor.push(seed_floor);
        let score = |spec: FitSpec| {
            let m = fitted(&spec, &x[..80], Some(&r[..80])).model;
            Metrics::of(&m.correct(&x[80..]).unwrap().magnitude, &r[80..]).rmse
        };
        // On the ellipsoid: the hybrid left to choose takes the cubic base here.
        let hybrid = |k: &str| FitSpec {
            base: HybridBase::Given(Method::Ellipsoid),
            ..FitSpec::with_method(Method::Hybrid).with_kernel(k)
        };
        rbf.push(score(hybrid("rbf")));
        poly.push(score(hybrid("rbf+poly3+poly4")));
        gpr.push(score(FitSpec::with_method(Method::Gpr)));
    }
    let (floor, rbf, poly, gpr) = (median(&floor), median(&rbf), median(&poly), median(&gpr));
    // Measured: floor 1.153, with the poly terms 1.165, rbf alone 1.919, gpr 1.429 nT. A
    // model of 25 coefficients fitted on 80 rows would be expected at √(1 + 25/80) ≈ 1.15
    // times the floor at most.
    assert!(
        poly <= 1.15 * floor,
        "hybrid rbf+poly3+poly4 {poly}, floor {floor}"
    );
    assert!(
        poly < 0.85 * rbf && poly < gpr,
        "poly {poly}, rbf {rbf}, gpr {gpr}"
    );
}

#[test]
fn a_cubic_model_carries_a_cubic_sensor_s_correction_to_other_fields() {
    // A per-axis cubic's relative error grows as the square of the field: the hybrid's
    // GP, which learns it by direction in one field, is off in another, where the cubic
    // model has the sensor's coefficient. Trained on 80 rows at 50 000 nT; scored on the
    // same 16 held-out attitudes, with the same noise, at 45 000 and 55 000 nT.
    let sensor = Sensor {
        k3: 1e-3,
        ..Sensor::default()
    };
    let fields = [45_000.0, 55_000.0];
    let (mut floor, mut scores) = (vec![], vec![vec![vec![]; fields.len()]; 4]);
    for seed in 1..=10 {
        let (x, r, seed_floor) = protocol_seed(&sensor, seed);
        floor.push(seed_floor);
        let hybrid = |base| FitSpec {
            base,
            ..FitSpec::with_method(Method::Hybrid)
        };
        let specs = [
            FitSpec::with_method(Method::Cubic),
            hybrid(HybridBase::Given(Method::Cubic)),
            hybrid(HybridBase::Given(Method::Ellipsoid)),
            hybrid(HybridBase::Auto),
        ];
        for (k, spec) in specs.iter().enumerate() {
            let f = fitted(spec, &x[..80], Some(&r[..80]));
            // The hybrid on the ellipsoid says what it cannot carry to another field; the
            // hybrid left to choose its base chooses cubic, and says why.
            assert_eq!(
                f.notes.iter().any(|n| n.contains("--base cubic")),
                k == 2,
                "{:?}",
                f.notes
            );
            assert_eq!(
                f.notes
                    .iter()
                    .any(|n| n.starts_with("the hybrid's base: cubic, since")),
                k == 3,
                "{:?}",
                f.notes
            );
            let m = f.model;
            for (j, &f) in fields.iter().enumerate() {
                let elsewhere = simulate(&sensor, Field::Constant(f), 96, seed);
                let xf: Vec<[f64; 3]> = elsewhere[80..].iter().map(|p| p.measured).collect();
                let c = m.correct(&xf).unwrap().magnitude;
                scores[k][j].push(Metrics::of(&c, &[f; 16]).rmse);
            }
        }
    }
    let floor = median(&floor);
    let at = |k: usize, j: usize| median(&scores[k][j]);
    for (j, f) in fields.iter().enumerate() {
        // Measured: 1.121 and 1.184 nT at 45 000 and 55 000 nT against a floor of 1.153
        // (over seeds 1–30, 1.07 and 1.17 against 0.97). Twelve parameters from 80 rows
        // leave √(1 + 12/80) = 1.07 times the floor in the field they were fitted in, and
        // an error in c grows with the field's square away from it.
        assert!(
            at(0, j) <= 1.3 * floor,
            "cubic at {f}: {}, floor {floor}",
            at(0, j)
        );
        assert!(
            at(1, j) <= 1.3 * floor,
            "hybrid on cubic at {f}: {}",
            at(1, j)
        );
        // The hybrid on the ellipsoid: 5.30 and 7.13 nT.
        assert!(at(2, j) >= 3.0 * floor, "hybrid at {f}: {}", at(2, j));
        assert!(
            at(3, j) <= 1.3 * floor,
            "hybrid on the base it chose at {f}: {}",
            at(3, j)
        );
    }
}

#[test]
fn linear9_recovers_table_1_over_seeds() {
    let sensor = Sensor::default();
    for seed in 1..=5 {
        let s = simulate(&sensor, Field::Constant(50_000.0), 96, seed);
        let x: Vec<[f64; 3]> = s.iter().map(|p| p.measured).collect();
        let refs = vec![50_000.0; x.len()];
        let f = fitted(&FitSpec::with_method(Method::Linear9), &x, Some(&refs));
        let Model::Linear9(m) = f.model else { panic!() };
        let n = [
            m.nonorthogonality[0][1],
            m.nonorthogonality[0][2],
            m.nonorthogonality[1][2],
        ];
        for i in 0..3 {
            assert!(
                (m.offset[i] - sensor.offset[i]).abs() < 2.0,
                "seed {seed} z{i}"
            );
            assert!(
                (m.scale[i] - sensor.scale[i]).abs() < 2e-4,
                "seed {seed} s{i}"
            );
            assert!(
                (n[i] - sensor.nonorthogonality[i]).abs() < 2e-4,
                "seed {seed} n{i}"
            );
        }
    }
}

fn fit_real(name: &str, method: Method) -> (Dataset, Model) {
    fit_real_columns(name, &VectorColumns::default(), method)
}

/// As [`fit_real`], with the vector read from `columns`.
fn fit_real_columns(name: &str, columns: &VectorColumns, method: Method) -> (Dataset, Model) {
    let ds = Dataset::load(&common::real(name), columns).unwrap();
    let f = fitted(&FitSpec::with_method(method), &ds.readings, None);
    (ds, f.model)
}

#[test]
fn sap6_ellipsoid_centre_matches_the_device_calibration() {
    for (name, json) in [
        ("sap6-hc.csv", "sap6-hc.device-calibration.json"),
        ("sap6-jg.csv", "sap6-jg.device-calibration.json"),
    ] {
        let (_, model) = fit_real(name, Method::Ellipsoid);
        let Model::Ellipsoid(m) = model else { panic!() };
        let dev = common::read_json(common::real(json));
        let mag = &dev["calib"]["mag"];
        assert_eq!(mag["axes"], "+X+Y-Z");
        // The device reads its z axis reversed (axes +X+Y−Z): flip our z before comparing.
        let sign = [1.0, 1.0, -1.0];
        for i in 0..3 {
            let c = mag["centre"][i].as_f64().unwrap();
            assert!(
                (sign[i] * m.offset[i] - c).abs() < 0.01,
                "{name} axis {i}: {} vs {c}",
                sign[i] * m.offset[i]
            );
        }
    }
}

#[test]
fn hmc5883l_full_sphere_magnitude_spread_falls() {
    let (ds, model) = fit_real("hmc5883l-full-sphere.csv", Method::Ellipsoid);
    let rel_std = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt() / m
    };
    let before = rel_std(&magnitudes(&ds.readings));
    let after = rel_std(&model.correct(&ds.readings).unwrap().magnitude);
    assert!((before - 0.136).abs() < 0.001, "raw {before}");
    assert!(after <= 0.0047, "after {after}");
}

#[test]
fn the_two_hmc5883l_recordings_differ_by_a_swap_of_their_y_and_z_columns() {
    // One sensor made both recordings, so the ellipsoid's matrix (its scale factors and
    // axis misalignment, a property of the sensor) should be the same in both; the offset
    // (hard iron near the sensor) may move between sessions. Read in their own column
    // order, the matrices differ by ~0.19: the y and z scale factors (0.92 and 1.11) trade
    // places, and so do the xy and xz terms. With the tilt file read as bx,bz,by they
    // agree about twenty times better. The swap is in the files, not in tamcal; the
    // HMC5883L's output registers come in X, Z, Y order, which may be how one file got it.
    let matrix = |name: &str, columns: &str| {
        let (_, model) = fit_real_columns(name, &columns.parse().unwrap(), Method::Ellipsoid);
        let Model::Ellipsoid(m) = model else { panic!() };
        m.matrix
    };
    let largest_difference = |a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]| {
        (0..9).fold(0.0f64, |d, k| {
            d.max((a[k / 3][k % 3] - b[k / 3][k % 3]).abs())
        })
    };
    let full = matrix("hmc5883l-full-sphere.csv", "bx,by,bz");
    let own = largest_difference(&full, &matrix("hmc5883l-tilt-sphere.csv", "bx,by,bz"));
    let swapped = largest_difference(&full, &matrix("hmc5883l-tilt-sphere.csv", "bx,bz,by"));
    assert!(own > 0.1, "own order: {own}");
    assert!(swapped < 0.1 * own, "swapped: {swapped} against {own}");
}

#[test]
fn the_hmc5883l_rows_are_correlated_and_their_cubic_terms_not_told_from_noise() {
    // Rows logged at 75 Hz repeat each other's errors. Taken as independent, the 8 190
    // full-sphere rows gave the cubic terms ± 0.001 and F = 172 (the tilt file, y and z
    // swapped back: ± 0.002, F = 18), and the two files' c seemed to disagree; from
    // 20 blocks of consecutive rows the errors are 5–7 times wider and F is that of noise.
    for (name, columns) in [
        ("hmc5883l-full-sphere.csv", "bx,by,bz"),
        ("hmc5883l-tilt-sphere.csv", "bx,bz,by"),
    ] {
        let (_, model) = fit_real_columns(name, &columns.parse().unwrap(), Method::Cubic);
        let correlated = model.correlated_rows().expect(name);
        assert!(
            correlated.lag1_autocorrelation > 0.5,
            "{name}: {correlated:?}"
        );
        assert_eq!(correlated.blocks, Some(tamcal::lsq::BLOCKS));
        let Model::Cubic(m) = model else { panic!() };
        let f = m.f_statistic.unwrap();
        assert!(f < CUBIC_BLOCK_SIGNIFICANT_F, "{name}: F = {f}");
        let se = m.stderr.unwrap().cubic;
        assert!(se.iter().all(|s| *s > 0.004), "{name}: ± {se:?}");
    }
}

#[test]
fn hybrid_on_real_data_holds_out_blocks() {
    // Train on all but one block of consecutive rows, test on that block, for 4 blocks.
    for name in [
        "hmc5883l-full-sphere.csv",
        "ellipsoid-fit-python-counts.csv",
    ] {
        let ds = Dataset::load(&common::real(name), &VectorColumns::default()).unwrap();
        let n = ds.len();
        let mut ratios = Vec::new();
        for b in 0..4 {
            let (lo, hi) = (b * n / 4, (b + 1) * n / 4);
            let step = (n / 600).max(1); // thin the 8190-row file to keep the GP small
            let train: Vec<[f64; 3]> = (0..n)
                .filter(|i| (*i < lo || *i >= hi) && i % step == 0)
                .map(|i| ds.readings[i])
                .collect();
            let test = &ds.readings[lo..hi];
            let fit = |m: Method| fitted(&FitSpec::with_method(m), &train, None).model;
            let (e, h) = (fit(Method::Ellipsoid), fit(Method::Hybrid));
            let spread = |m: &Model| {
                let v = m.correct(test).unwrap().magnitude;
                let mean = v.iter().sum::<f64>() / v.len() as f64;
                (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
            };
            ratios.push(spread(&h) / spread(&e));
        }
        // The hybrid may not help on a given file, but it must not make things worse.
        assert!(
            median(&ratios) < 1.05,
            "{name}: hybrid/ellipsoid spread {ratios:?}"
        );
    }
}

#[test]
fn on_correlated_real_rows_b_std_holds_what_held_out_blocks_miss() {
    // The hybrid fitted on the first 70 % of the full-sphere HMC5883L recording (lag-1
    // autocorrelation 0.58), scored on the rest against the field strength it fitted. Its
    // likelihood's noise, which takes the rows as independent, is 0.31 % of the field,
    // and held 86 % of the errors within ±2 b_std; what it missed on held-out blocks of
    // consecutive rows, 0.42 %, holds 93 %. Rows recorded later also share errors the
    // earlier ones do not show, which is why not 95 %.
    let ds = Dataset::load(
        &common::real("hmc5883l-full-sphere.csv"),
        &VectorColumns::default(),
    )
    .unwrap();
    let cut = ds.len() * 7 / 10;
    let f = fitted(
        &FitSpec::with_method(Method::Hybrid),
        &ds.readings[..cut],
        None,
    );
    let Model::Hybrid(h) = &f.model else { panic!() };
    let blocks = h.block_validation.as_ref().expect("correlated rows");
    assert_eq!(h.reading_noise(), blocks.held_out_rms().unwrap());
    let field = vec![h.base_field().unwrap(); ds.len() - cut];
    let (_, within) = standardised_errors(&f.model, &ds.readings[cut..], &field);
    assert!(within >= 0.90, "{within} within ±2σ");
    // The ellipsoid alone, on the same rows: its residual RMS held 86 % of the errors;
    // what refits missed on held-out blocks, 1.24 times that, holds 92 %.
    let f = fitted(
        &FitSpec::with_method(Method::Ellipsoid),
        &ds.readings[..cut],
        None,
    );
    let Model::Ellipsoid(e) = &f.model else {
        panic!()
    };
    let held_out = e.held_out_rms.expect("correlated rows");
    assert!(
        (1.1..1.4).contains(&(held_out / e.residual_rms)),
        "held out {held_out}, residual {}",
        e.residual_rms
    );
    let field = vec![e.field; ds.len() - cut];
    let (_, within) = standardised_errors(&f.model, &ds.readings[cut..], &field);
    assert!(within >= 0.90, "ellipsoid: {within} within ±2σ");
}

#[test]
fn the_noise_b_std_takes_from_held_out_blocks_is_what_refits_miss() {
    // The fit takes it by one Gauss–Newton step from its solution on all the rows, for
    // each block; here each block's rows are scored by a model fitted anew, as `fit`
    // fits one, on the rows outside the block and its margin. Exact for a model linear
    // in its parameters; these are not, but near their solution nearly so: measured
    // within 0.1 % (the full-sphere file's ellipsoid, 0.0028404 against 0.0028401; the
    // tilt file's cubic, 0.0050725 against 0.0050727). The bound leaves ten times that.
    use tamcal::lsq::{block_margin, BLOCKS};
    for (file, method) in [
        ("hmc5883l-full-sphere.csv", Method::Ellipsoid),
        ("hmc5883l-tilt-sphere.csv", Method::Cubic),
    ] {
        let ds = Dataset::load(&common::real(file), &VectorColumns::default()).unwrap();
        let x = &ds.readings[..ds.len() * 7 / 10];
        let n = x.len();
        let spec = FitSpec::with_method(method);
        let model = fitted(&spec, x, None).model;
        let held_out = model.as_vector_model().unwrap().held_out_rms().unwrap();
        let lag1 = model.correlated_rows().unwrap().lag1_autocorrelation;
        let margin = block_margin(lag1, n);
        let mut ss = 0.0;
        for b in 0..BLOCKS {
            let block = b * n / BLOCKS..(b + 1) * n / BLOCKS;
            let outside: Vec<[f64; 3]> = (0..n)
                .filter(|&i| i + margin < block.start || i >= block.end + margin)
                .map(|i| x[i])
                .collect();
            let refit = fitted(&spec, &outside, None).model;
            let field = refit.fitted_field().unwrap();
            let corrected = refit.correct(&x[block]).unwrap().magnitude;
            ss += corrected.iter().map(|m| (m - field).powi(2)).sum::<f64>();
        }
        let refits = (ss / n as f64).sqrt();
        assert!(
            (held_out / refits - 1.0).abs() < 0.01,
            "{file}, {method:?}: {held_out} from the fit, {refits} from refits"
        );
    }
}

#[test]
fn sparse_gpr_on_2000_rows_is_within_5_percent_of_exact() {
    // A survey-like set: the same sensor in a field that varies, so that gpr's target is
    // not an exact function of its input and both fits have something real to learn.
    let sensor = Sensor {
        k3: 2e-4,
        ..Sensor::default()
    };
    let train = simulate(&sensor, Field::Uniform(49_000.0, 51_000.0), 2000, 7);
    let test = simulate(&sensor, Field::Uniform(49_000.0, 51_000.0), 400, 8);
    let x: Vec<[f64; 3]> = train.iter().map(|s| s.measured).collect();
    let r: Vec<f64> = train.iter().map(|s| s.reference).collect();
    let xt: Vec<[f64; 3]> = test.iter().map(|s| s.measured).collect();
    let rt: Vec<f64> = test.iter().map(|s| s.reference).collect();
    let rmse = |inducing: Option<usize>, method: Method| {
        let mut spec = FitSpec::with_method(method);
        spec.gp.restarts = Some(0);
        spec.gp.inducing = inducing;
        let f = fitted(&spec, &x, Some(&r));
        let m = tamcal::metrics::Metrics::of(&f.model.correct(&xt).unwrap().magnitude, &rt);
        (m.rmse, f.model)
    };
    for method in [Method::Gpr, Method::Hybrid] {
        // As many inducing points as rows: the exact GP, whatever the default.
        let (exact, model) = rmse(Some(x.len()), method);
        assert!(model.inducing().is_none());
        let (sparse, model) = rmse(Some(256), method);
        let inducing = match &model {
            Model::Gpr(m) => m.gp.inducing(),
            Model::Hybrid(m) => m.gp.inducing(),
            _ => None,
        };
        assert_eq!(inducing, Some(256));
        assert!(
            sparse <= 1.05 * exact,
            "{method:?}: sparse {sparse} vs exact {exact}"
        );
    }
}

#[test]
fn a_hybrid_trained_in_a_varying_field_follows_an_error_that_grows_with_the_field() {
    // K3 = 0.02: a cubic error of up to 1 000 nT, whose size relative to the field grows
    // as the field squared, so that the direction alone cannot tell it. Trained where the
    // field varies by ±10 % (a survey with a scalar reference), the hybrid's GP also
    // reads the field strength (B̂/F); trained in one field, only the direction.
    let sensor = Sensor {
        k3: 0.02,
        ..Sensor::default()
    };
    let survey = Field::Uniform(45_000.0, 55_000.0);
    let train = simulate(&sensor, survey, 500, 21);
    let test = simulate(&sensor, survey, 2000, 22);
    let xt: Vec<[f64; 3]> = test.iter().map(|s| s.measured).collect();
    let rt: Vec<f64> = test.iter().map(|s| s.reference).collect();
    let fit_spec = |spec: FitSpec, rows: &[tamcal::simulate::Sample]| {
        let x: Vec<[f64; 3]> = rows.iter().map(|s| s.measured).collect();
        let r: Vec<f64> = rows.iter().map(|s| s.reference).collect();
        let f = fitted(&spec, &x, Some(&r));
        let corrected = f.model.correct(&xt).unwrap().magnitude;
        let rmse = tamcal::metrics::Metrics::of(&corrected, &rt).rmse;
        (rmse, f.model, f.warnings)
    };
    let fit =
        |method, rows: &[tamcal::simulate::Sample]| fit_spec(FitSpec::with_method(method), rows);
    // The GP on the ellipsoid, which has the whole cubic error to follow: left to choose,
    // the hybrid takes the cubic base here.
    let on_ellipsoid = FitSpec {
        base: HybridBase::Given(Method::Ellipsoid),
        ..FitSpec::with_method(Method::Hybrid)
    };
    let inputs = |m: &Model| match m {
        Model::Hybrid(h) => h.gp_inputs,
        _ => unreachable!(),
    };
    let (hybrid, model, _) = fit_spec(on_ellipsoid.clone(), &train);
    assert_eq!(inputs(&model), HybridInputs::VectorOverField);
    let (ellipsoid, _, _) = fit(Method::Ellipsoid, &train);
    let (gpr, model, warnings) = fit(Method::Gpr, &train);
    // With a reference that varies, gpr's target is no function of its input, so the trap
    // is closed, and with its noise bounded by the sensor's noise rather than by the
    // ellipsoid's residual (about 190 nT on such rows, mostly the cubic error) it follows
    // the error too, without a warning.
    let Model::Gpr(g) = &model else {
        unreachable!()
    };
    assert_eq!(
        g.sensor_noise.source,
        tamcal::calibrate::SensorNoiseSource::ResidualByDirection
    );
    assert!(warnings.is_empty(), "{warnings:?}");
    // Measured: hybrid 1.33 nT (noise σ = 1 nT; 1.77 with the rbf kernel alone), gpr
    // 1.36 nT (18.1 nT when its bound was the ellipsoid's residual), ellipsoid 194 nT;
    // the hybrid on the direction alone, 76.4 nT.
    assert!(hybrid < 2.5 && gpr < 2.5, "hybrid {hybrid}, gpr {gpr}");
    assert!(
        hybrid < 0.02 * ellipsoid && gpr < 0.02 * ellipsoid,
        "hybrid {hybrid}, gpr {gpr}, ellipsoid {ellipsoid}"
    );
    // The sensor's error is the cubic that `cubic` models: it leaves the noise, whose RMS
    // over 2 000 rows is 1 ± 0.016 nT, and twelve parameters fitted on 500 rows add 1 %
    // to it. Measured: 0.956 nT.
    let (cubic, _, _) = fit(Method::Cubic, &train);
    assert!(cubic < 1.1, "cubic {cubic}");
    // The same attitudes in one field: the reference is constant, and the direction it
    // is (from |B̂|/F the GP could learn its own target).
    let one_field = simulate(&sensor, Field::Constant(50_000.0), 500, 21);
    let (_, model, _) = fit_spec(on_ellipsoid, &one_field);
    assert_eq!(inputs(&model), HybridInputs::Direction);
}

#[test]
fn the_hybrid_s_gp_smooths_and_says_when_it_has_not() {
    // On a linear sensor the ellipsoid leaves only noise. Free to take length scales far
    // below the rows' spacing, the GP made each row independent and threaded every one
    // on most seeds (59 of 100); bounded at hybrid::MIN_LENGTH it takes the noise for
    // noise. With a cubic error of K3 = 1e-3 there is a smooth function to learn, and it
    // learns it without a warning. The in-sample / leave-one-out check still catches a
    // fit that threads its rows, as the rbf kernel alone does on seed 49 at K3 = 2e-4
    // (the one of 100 there).
    let fit_with = |kernel: &str, k3: f64, seed: u64| {
        let sensor = Sensor {
            k3,
            ..Sensor::default()
        };
        let s = simulate(&sensor, Field::Constant(50_000.0), 80, seed);
        let x: Vec<[f64; 3]> = s.iter().map(|p| p.measured).collect();
        let r: Vec<f64> = s.iter().map(|p| p.reference).collect();
        let data = TrainingData {
            readings: &x,
            reference: Some(&r),
        };
        // On the ellipsoid, which leaves the cubic error to the GP.
        let fitted = FitSpec {
            base: HybridBase::Given(Method::Ellipsoid),
            ..FitSpec::with_method(Method::Hybrid).with_kernel(kernel)
        }
        .fit(&data, &|_, _| {})
        .unwrap();
        let warned = fitted.warnings.iter().any(|w| w.contains("leave-one-out"));
        let c = fitted.model.correct(&x).unwrap().magnitude;
        let in_sample = tamcal::metrics::Metrics::of(&c, &r).rmse;
        (warned, in_sample / sensor.noise)
    };
    let fit = |k3, seed| fit_with(tamcal::calibrate::HYBRID_AUTO_KERNEL, k3, seed);
    for seed in 1..=6 {
        let (warned, in_sample) = fit(0.0, seed);
        assert!(!warned, "linear sensor, seed {seed}: warned");
        // 80 rows and 9 parameters leave about √(1 − 9/80) ≈ 0.94 σ in sample, give or
        // take 1/√(2 · 71) ≈ 0.08 (measured 0.81–0.96 on these seeds); a GP that threads
        // the rows leaves next to nothing.
        assert!(in_sample > 0.7, "linear sensor, seed {seed}: {in_sample} σ");
        let (warned, _) = fit(1e-3, seed);
        assert!(
            !warned,
            "K3 = 1e-3, seed {seed}: a smooth fit was called noise"
        );
    }
    let (warned, in_sample) = fit_with("rbf", 2e-4, 49);
    assert!(
        warned,
        "K3 = 2e-4, seed 49: {in_sample} σ in sample, not warned"
    );
    // Not a false alarm: no real correction reproduces its rows below the noise.
    assert!(in_sample < 0.5, "K3 = 2e-4, seed 49: {in_sample} σ");
    // The default kernel's polynomial terms describe the cubic error as it is, and the
    // same rows are then fitted, not threaded.
    let (warned, in_sample) = fit(2e-4, 49);
    assert!(!warned && in_sample > 0.7, "default kernel: {in_sample} σ");
}

#[test]
fn repeated_readings_count_once_in_a_gp_fit() {
    // A quantised sensor held still repeats its reading exactly. Ten rows repeated at the
    // end (and one twice) leave the GP's fit as it is without them: the same rows, in the
    // same order, the same likelihood. Counted as observations, each repeat would say
    // the noise is zero, and the likelihood would reward the noise's lower bound.
    let s = simulate(&Sensor::default(), Field::Constant(50_000.0), 60, 3);
    let x: Vec<[f64; 3]> = s.iter().map(|p| p.measured).collect();
    let r: Vec<f64> = s.iter().map(|p| p.reference).collect();
    let mut xr = x.clone();
    let mut rr = r.clone();
    for i in (0..10).chain([4]) {
        xr.push(x[i]);
        rr.push(r[i]);
    }
    let fit = |x: &[[f64; 3]], r: &[f64], method: Method| {
        let mut spec = FitSpec::with_method(method);
        // The noise bound gpr estimates comes from fits of every row, repeats
        // included; a given one keeps the two fits comparable.
        spec.gp.sensor_noise = Some(1.0);
        let data = TrainingData {
            readings: x,
            reference: Some(r),
        };
        match spec.fit(&data, &|_, _| {}).unwrap().model {
            Model::Gpr(m) => (
                m.log_marginal_likelihood,
                m.hyperparameters,
                m.repeated_rows,
            ),
            other => panic!("{:?}", other.method()),
        }
    };
    let (lml, theta, repeated) = fit(&x, &r, Method::Gpr);
    assert_eq!(repeated, 0);
    let (lml_r, theta_r, repeated_r) = fit(&xr, &rr, Method::Gpr);
    assert_eq!(repeated_r, 11);
    assert_eq!(lml_r, lml);
    assert_eq!(theta_r, theta);
    // The same reading with another reference is another observation.
    rr[60] += 1.0;
    assert_eq!(fit(&xr, &rr, Method::Gpr).2, 10);
}

#[test]
fn gpr_bounds_its_noise_by_the_sensor_noise_also_where_the_sensor_is_non_linear() {
    // σ = 1 nT. The ellipsoid's residual holds the noise and the cubic error the ellipsoid
    // cannot describe: 8.5 nT at K3 = 1e-3, 42 nT at 5e-3 (medians over seeds 1–30). gpr's
    // default takes the part of it that varies by direction out first. One seed's estimate
    // scatters by about 1/√(2·dof), 8–14 % with 25–70 residual degrees of freedom, so
    // the median of ten by about 5 %; measured over 30 seeds: 0.97, 1.06, 1.10 (`cargo
    // run --release --example noise_estimate`), so [0.85, 1.2] leaves two such widths.
    for (k3, ellipsoid_at_least) in [(0.0, 0.9), (1e-3, 5.0), (5e-3, 25.0)] {
        let sensor = Sensor {
            k3,
            ..Sensor::default()
        };
        let (mut estimates, mut residuals) = (Vec::new(), Vec::new());
        for seed in 1..=10 {
            let s = simulate(&sensor, Field::Constant(50_000.0), 80, seed);
            let x: Vec<[f64; 3]> = s.iter().map(|p| p.measured).collect();
            let r: Vec<f64> = s.iter().map(|p| p.reference).collect();
            let f = fitted(&FitSpec::with_method(Method::Gpr), &x, Some(&r));
            let Model::Gpr(m) = &f.model else {
                unreachable!()
            };
            assert_eq!(
                m.sensor_noise.source,
                tamcal::calibrate::SensorNoiseSource::ResidualByDirection
            );
            estimates.push(m.sensor_noise.sigma.unwrap());
            residuals.push(m.sensor_noise.ellipsoid_residual.unwrap());
        }
        let (estimate, residual) = (median(&estimates), median(&residuals));
        assert!(
            (0.85..=1.2).contains(&estimate),
            "K3 = {k3}: estimate {estimate}"
        );
        assert!(
            residual >= ellipsoid_at_least,
            "K3 = {k3}: ellipsoid residual {residual}"
        );
    }
}

#[test]
fn the_standard_deviation_of_a_corrected_magnitude_is_its_error_s() {
    // Held-out rows of the sensor the model was fitted on: the corrected magnitude
    // misses the reference by the error of the fitted correction (the GP's; for the
    // hybrid, its base's too; for a vector model, its parameters') and by the reading's
    // own noise (with, for the ellipsoid of the cubic sensor, the misfit its residual
    // shows), so b_std must hold them all. If it is right, (error / b_std)² averages 1
    // (over 300 Gaussian errors its mean has a standard deviation of √(2/300) = 0.08)
    // and 95.4 % of errors lie within ±2 b_std (binomial sd 1.2 %). The bounds leave
    // about 4 of those standard deviations for sampling and for what a model does not
    // know about itself (measured over seeds 1–8 with `bench/std_coverage.py` for these
    // cases: mean z² 0.77–1.25, 91–99 %, but for two gpr fits that learnt the constant
    // reference, seeds 4 and 6 of the cubic sensor, which sit far inside their b_std:
    // 0.18 and 0.24; the least share, 91 % on seed 3, is the ellipsoid's of the cubic
    // sensor, whose errors are a pattern over directions more than Gaussian noise, with
    // a mean z² of 1.19). The latent function's uncertainty alone held 39–45 % of gpr's
    // errors and 0–1 % of the hybrid's; without its base's error the hybrid on 80 rows
    // scored mean z² 1.44 and 1.55 on seed 3.
    for seed in 1..=3 {
        for k3 in [0.0, 1e-3] {
            let sensor = Sensor {
                k3,
                ..Sensor::default()
            };
            let s = simulate(&sensor, Field::Constant(50_000.0), 600, seed);
            let readings: Vec<[f64; 3]> = s.iter().map(|p| p.measured).collect();
            let reference: Vec<f64> = s.iter().map(|p| p.reference).collect();
            for (method, train) in [
                (Method::Gpr, 300),
                (Method::Hybrid, 300),
                (Method::Hybrid, 80),
                (Method::Ellipsoid, 80),
                (Method::Cubic, 80),
            ] {
                let f = fitted(
                    &FitSpec::with_method(method),
                    &readings[..train],
                    Some(&reference[..train]),
                );
                let (mean_z2, within) =
                    standardised_errors(&f.model, &readings[train..], &reference[train..]);
                let what = format!("{method:?} on {train} rows, seed {seed}, K3 = {k3}");
                assert!((0.7..=1.35).contains(&mean_z2), "{what}: mean z² {mean_z2}");
                assert!(
                    (0.90..=0.99).contains(&within),
                    "{what}: {within} within ±2σ"
                );
            }
        }
    }
}

/// Of `model`'s corrected magnitudes of `readings`, standardised by their b_std: the mean
/// of (error / b_std)² and the share within ±2.
fn standardised_errors(model: &Model, readings: &[[f64; 3]], reference: &[f64]) -> (f64, f64) {
    let c = model.correct(readings).unwrap();
    let std = c.std.expect("the model has a standard deviation");
    let z: Vec<f64> = c
        .magnitude
        .iter()
        .zip(reference)
        .zip(&std)
        .map(|((m, r), s)| (m - r) / s)
        .collect();
    let mean_z2 = z.iter().map(|z| z * z).sum::<f64>() / z.len() as f64;
    let within = z.iter().filter(|z| z.abs() <= 2.0).count() as f64 / z.len() as f64;
    (mean_z2, within)
}

#[test]
fn far_from_its_training_attitudes_the_hybrid_s_b_std_holds_its_base_s_error() {
    // Trained on the attitudes within 60° of one pole (a quarter of the sphere, about 150
    // of 600 rows), the base's fitted parameters move the magnitude elsewhere by several
    // times the noise: the held-out RMSE is 3–15 nT. That error is one draw of the
    // parameters' error, shared by every held-out row of a seed, so the mean z² of one
    // seed is one draw too: 0.43–1.40 on seeds 1–7 (96–100 % of errors within ±2σ), and
    // 4.31 on seed 8 (39 %), whose offset along z came out 2.2 of its standard errors
    // off. Over seeds it averages 1 where b_std is right (1.24 measured), with a standard
    // error of about 0.45 over eight, of which the bounds leave twice. Taking the base's
    // error as its mean over the training attitudes, as a model file without the base's
    // covariance does, held 22–53 % of errors, and a mean z² of 10–60.
    let (mut mean_z2s, mut shares) = (Vec::new(), Vec::new());
    for seed in 1..=8 {
        let s = simulate(&Sensor::default(), Field::Constant(50_000.0), 600, seed);
        let (cap, rest): (Vec<_>, Vec<_>) = s.iter().partition(|p| p.truth[2] > 25_000.0);
        let split = |rows: &[&tamcal::simulate::Sample]| -> (Vec<[f64; 3]>, Vec<f64>) {
            rows.iter().map(|p| (p.measured, p.reference)).unzip()
        };
        let ((x, r), (x_out, r_out)) = (split(&cap), split(&rest));
        let f = fitted(&FitSpec::with_method(Method::Hybrid), &x, Some(&r));
        let (mean_z2, within) = standardised_errors(&f.model, &x_out, &r_out);
        mean_z2s.push(mean_z2);
        shares.push(within);
    }
    let pooled = mean_z2s.iter().sum::<f64>() / mean_z2s.len() as f64;
    assert!((0.5..=2.0).contains(&pooled), "mean z² {mean_z2s:?}");
    assert!(median(&shares) >= 0.93, "within ±2σ: {shares:?}");
}

#[test]
fn the_vector_models_standard_errors_are_the_spread_of_their_estimates() {
    // Over 40 seeds of 96 rows each, (estimate − truth) / standard error has an RMS of 1
    // where the standard errors are right: to ±0.11 for one parameter (1/√80), to ±0.04
    // over the twelve pooled, of which nine are independent (the ellipsoid's offsets move
    // with linear9's). The bounds are 3 of those each side (measured: 0.79–1.14 for each
    // here, 0.97–1.09 over 150 seeds; 1.03 pooled). The truths: Table 1 for
    // linear9; for the ellipsoid, whose offset b is where the readings centre, b = N·S·z.
    let sensor = Sensor::default();
    let b = tamcal::linalg::mul_vec(&sensor.gain(), &sensor.offset);
    let mut z: Vec<Vec<f64>> = vec![Vec::new(); 12];
    for seed in 1..=40 {
        let s = simulate(&sensor, Field::Constant(50_000.0), 96, seed);
        let x: Vec<[f64; 3]> = s.iter().map(|p| p.measured).collect();
        let refs = vec![50_000.0; x.len()];
        let f = fitted(&FitSpec::with_method(Method::Linear9), &x, Some(&refs));
        let Model::Linear9(m) = f.model else { panic!() };
        let se = m.stderr.expect("linear9 has standard errors");
        for (i, (a, c)) in [(0, 1), (0, 2), (1, 2)].into_iter().enumerate() {
            z[i].push((m.offset[i] - sensor.offset[i]) / se.offset[i]);
            z[3 + i].push((m.scale[i] - sensor.scale[i]) / se.scale[i]);
            z[6 + i].push(
                (m.nonorthogonality[a][c] - sensor.nonorthogonality[i]) / se.nonorthogonality[a][c],
            );
        }
        let f = fitted(&FitSpec::with_method(Method::Ellipsoid), &x, Some(&refs));
        let Model::Ellipsoid(m) = f.model else {
            panic!()
        };
        let se = m.stderr.expect("the ellipsoid has standard errors");
        for i in 0..3 {
            z[9 + i].push((m.offset[i] - b[i]) / se.offset[i]);
        }
    }
    let rms = |v: &[f64]| (v.iter().map(|z| z * z).sum::<f64>() / v.len() as f64).sqrt();
    for (k, v) in z.iter().enumerate() {
        let r = rms(v);
        assert!((0.67..=1.33).contains(&r), "parameter {k}: RMS z {r}");
    }
    let pooled = rms(&z.concat());
    assert!((0.88..=1.12).contains(&pooled), "pooled RMS z {pooled}");
}

#[test]
fn the_corrected_vector_is_the_field_s_in_the_frame_each_model_assumes() {
    // A magnitude reference says nothing of a rotation: a model's corrected vectors are
    // the field's up to one, fixed by how the model is written. linear9 and cubic write
    // N upper triangular, as the simulator does, so their vectors are the true ones.
    // The ellipsoid's A is symmetric, so A·(Bs − b) = A·N·S·Bg is the field turned by
    // Q = A·N·S, a rotation (0.56° for Table 1), and the hybrid on it inherits that.
    // Held-out rows, 300 trained; the bound is 1.3 × the √3·σ of three noisy axes.
    use tamcal::linalg::{mul, mul_vec, sub, transpose};
    let sensor = Sensor::default();
    let ns = sensor.gain();
    let bound = 1.3 * 3f64.sqrt() * sensor.noise;
    for seed in 1..=3 {
        let s = simulate(&sensor, Field::Constant(50_000.0), 600, seed);
        let readings: Vec<[f64; 3]> = s.iter().map(|p| p.measured).collect();
        let reference: Vec<f64> = s.iter().map(|p| p.reference).collect();
        let truth: Vec<[f64; 3]> = s[300..].iter().map(|p| p.truth).collect();
        let rms = |a: &[[f64; 3]], b: &[[f64; 3]]| {
            let sq: f64 = a
                .iter()
                .zip(b)
                .map(|(x, y)| sub(x, y).iter().map(|d| d * d).sum::<f64>())
                .sum();
            (sq / a.len() as f64).sqrt()
        };
        let vectors = |method: Method| -> (Model, Vec<[f64; 3]>) {
            let f = fitted(
                &FitSpec::with_method(method),
                &readings[..300],
                Some(&reference[..300]),
            );
            let v = f.model.correct(&readings[300..]).unwrap().vector.unwrap();
            (f.model, v)
        };
        for method in [Method::Linear9, Method::Cubic] {
            let (_, v) = vectors(method);
            let e = rms(&v, &truth);
            assert!(e < bound, "{method:?}, seed {seed}: {e}");
        }
        let (Model::Ellipsoid(m), ellipsoid) = vectors(Method::Ellipsoid) else {
            panic!()
        };
        let q = mul(&m.matrix, &ns);
        let qtq = mul(&transpose(&q), &q);
        for (i, row) in qtq.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 1e-4, "seed {seed}: QᵀQ[{i}][{j}] = {v}");
            }
        }
        let angle = ((q[0][0] + q[1][1] + q[2][2] - 1.0) / 2.0)
            .acos()
            .to_degrees();
        assert!((0.5..0.62).contains(&angle), "seed {seed}: {angle}°");
        let turned: Vec<[f64; 3]> = truth.iter().map(|t| mul_vec(&q, t)).collect();
        assert!(rms(&ellipsoid, &truth) > 100.0);
        let e = rms(&ellipsoid, &turned);
        assert!(e < bound, "ellipsoid, seed {seed}: {e}");
        let (_, hybrid) = vectors(Method::Hybrid);
        let e = rms(&hybrid, &turned);
        assert!(e < bound, "hybrid, seed {seed}: {e}");
    }
}
