//! `tamcal paper`: the paper's experiments on simulated data, each beside the paper's own
//! numbers, and what the paper does not show: the fit without a noise bound, other
//! field strengths, and a non-linear sensor in a survey.

use serde::{Deserialize, Serialize};

use crate::calibrate::{
    magnitudes, Correction, HybridBase, Method, Model, SensorNoiseSource, TrainingData,
};
use crate::error::Result;
use crate::linalg::{inverse, mul_vec, norm, sub, Vec3};
use crate::metrics::Metrics;
use crate::ops::{compare, comparison_specs, Comparison, FitSpec};
use crate::simulate::{simulate, Field, Sample, Sensor};

pub use crate::lsq::median;

/// The paper's own numbers, for the tables.
pub mod reference {
    pub const SIM_P2P_BEFORE: f64 = 1025.1;
    pub const SIM_P2P_AFTER: f64 = 3.45;
    /// Kernel comparison on the experiment: (kernel, RMSE, MAE, MAPE %).
    pub const KERNELS: &[(&str, f64, f64, f64)] = &[
        ("rbf", 1.315, 1.145, 0.002),
        ("gamma-exp", 41.694, 33.412, 0.067),
        ("linear", 132.310, 113.221, 0.226),
        ("matern32", 2.871, 2.268, 0.005),
    ];
    /// The experiment, RBF: (before, after) of RMSE, MAE, MAPE, p2p.
    pub const EXPERIMENT: [(&str, f64, f64); 4] = [
        ("rmse", 342.642, 1.3106),
        ("mae", 294.683, 1.1395),
        ("mape", 0.589, 0.002),
        ("p2p", 1168.44, 2.75),
    ];
}

pub const FIELD: f64 = 50_000.0;
pub const TRANSFER_FIELDS: [f64; 5] = [45_000.0, 49_000.0, 50_000.0, 51_000.0, 55_000.0];

#[derive(Clone, Debug)]
pub struct PaperOptions {
    /// First seed; the multi-seed tables use `seed .. seed + seeds`.
    pub seed: u64,
    pub seeds: u64,
    pub restarts: usize,
}

impl Default for PaperOptions {
    fn default() -> Self {
        PaperOptions {
            seed: 1,
            seeds: 10,
            restarts: 2,
        }
    }
}

/// The calibrators every table compares, by label.
fn methods(restarts: usize, seed: u64) -> Vec<(&'static str, FitSpec)> {
    let mut bounded = FitSpec::with_method(Method::Gpr);
    bounded.gp.restarts = Some(restarts);
    bounded.gp.seed = seed;
    let mut free = bounded.clone();
    free.gp.sensor_noise = Some(0.0);
    let mut hybrid = FitSpec::with_method(Method::Hybrid);
    hybrid.gp.restarts = Some(restarts);
    hybrid.gp.seed = seed;
    let on = |base| FitSpec {
        base: HybridBase::Given(base),
        ..hybrid.clone()
    };
    let (hybrid_on_ellipsoid, hybrid_on_cubic) = (on(Method::Ellipsoid), on(Method::Cubic));
    vec![
        ("gpr", bounded),
        ("gpr-unconstrained", free),
        ("ellipsoid", FitSpec::with_method(Method::Ellipsoid)),
        ("linear9", FitSpec::with_method(Method::Linear9)),
        ("cubic", FitSpec::with_method(Method::Cubic)),
        ("hybrid", hybrid),
        ("hybrid-ellipsoid", hybrid_on_ellipsoid),
        ("hybrid-cubic", hybrid_on_cubic),
    ]
}

/// The spec of [`methods`] labelled `label`.
fn spec_of(methods: &[(&str, FitSpec)], label: &str) -> FitSpec {
    methods
        .iter()
        .find(|(l, _)| *l == label)
        .map(|(_, s)| s.clone())
        .expect("a label of `methods`")
}

/// §2.1 on the first seed: every row's magnitude before and after, for the figures.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Simulation {
    pub seed: u64,
    pub samples: usize,
    pub train_rows: usize,
    /// Metrics on the 16 held-out rows.
    pub test_before: Metrics,
    pub test_after: Metrics,
    pub test_after_unconstrained: Metrics,
    /// Over all 96 rows (the paper's Fig. 1 shows every attitude).
    pub all_before: Metrics,
    pub all_after: Metrics,
    pub reference: Vec<f64>,
    pub before: Vec<f64>,
    pub after: Vec<f64>,
    pub after_std: Vec<f64>,
    pub lml_bounded: f64,
    pub lml_unconstrained: f64,
    pub sensor_noise_bound: Option<f64>,
    /// Where the bound came from.
    pub sensor_noise_source: Option<SensorNoiseSource>,
}

/// One method over the seeds: medians, and at other field strengths.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MethodSummary {
    pub method: String,
    /// Median over seeds of the after-RMSE, after-p2p on the 16 held-out rows.
    pub median_rmse: f64,
    pub median_p2p: f64,
    pub median_mae: f64,
    /// Per seed, the after-RMSE.
    pub rmse_by_seed: Vec<f64>,
    /// Median log marginal likelihood (GP methods).
    pub median_lml: Option<f64>,
    /// The share of each held-out row's noise left in its error, over all seeds
    /// ([`noise_kept`]): about 1 for a real correction, about 0 in the trap.
    #[serde(default)]
    pub noise_kept: f64,
    /// Median after-RMSE on the same held-out attitudes of the same sensor simulated in
    /// each of [`TRANSFER_FIELDS`].
    pub transfer_rmse: Vec<(f64, f64)>,
    /// In each of [`TRANSFER_FIELDS`], on how many seeds the model's field gauge read
    /// those rows as recorded in another field than the training one, as `apply` warns
    /// of it ([`crate::ops::rows_field_shift`]); empty for methods without a gauge.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub transfer_gauge_warned: Vec<(f64, usize)>,
}

/// Log likelihoods closer than this are one optimum: the optimiser stops within about
/// 2e-6 of it (scipy's relative tolerance, 2.2e-9, at an LML of about 240). Where the
/// noise bound is inactive the bounded and unconstrained fits end on the same optimum,
/// and a count of which is higher by less would count rounding: it went from 4 to 6 of
/// 10 seeds when the bound moved by 1e-10 relative.
pub const LML_TIE: f64 = 1e-3;

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Protocol {
    pub seeds: Vec<u64>,
    pub median_before_p2p: f64,
    pub median_before_rmse: f64,
    /// Median after-RMSE of a perfect correction (the simulated sensor's own inverse):
    /// what the noise alone leaves on the 16 held-out rows.
    pub median_noise_floor: f64,
    /// Median p2p of the same perfect correction's magnitudes on the held-out rows.
    pub median_noise_floor_p2p: f64,
    pub methods: Vec<MethodSummary>,
    /// Seeds on which the unconstrained fit reached a higher likelihood than the bounded,
    /// by more than [`LML_TIE`].
    pub unconstrained_higher_lml: usize,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SizeRow {
    pub train_rows: usize,
    /// Bounded gpr, unconstrained gpr, hybrid on the same 60 held-out rows.
    pub gpr: Metrics,
    pub gpr_unconstrained: Metrics,
    /// [`noise_kept`] of the two gpr fits.
    #[serde(default)]
    pub gpr_noise_kept: f64,
    #[serde(default)]
    pub gpr_unconstrained_noise_kept: f64,
    pub hybrid: Metrics,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainingSize {
    pub samples: usize,
    pub test_rows: usize,
    pub rows: Vec<SizeRow>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct KernelRow {
    pub method: Method,
    pub kernel: Option<String>,
    pub median_rmse: f64,
    pub median_mae: f64,
    pub median_mape: f64,
    pub median_p2p: f64,
    /// The paper's (RMSE, MAE, MAPE) for this kernel, where it has one.
    pub paper: Option<(f64, f64, f64)>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Kernels {
    /// The first seed's comparison, as `compare` prints it.
    pub first_seed: Comparison,
    /// Medians over all seeds, ranked by median RMSE.
    pub ranked: Vec<KernelRow>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Survey {
    pub k3: f64,
    pub train_samples: usize,
    pub test_rows: usize,
    pub field_range: (f64, f64),
    /// (method, median after-RMSE over seeds, per seed)
    pub methods: Vec<(String, f64, Vec<f64>)>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PaperResults {
    pub simulation: Simulation,
    pub protocol: Protocol,
    pub training_size: TrainingSize,
    pub kernels: Kernels,
    pub survey: Survey,
}

/// Per method, over seeds: held-out metrics, likelihoods, RMSE in each transfer field,
/// Σ error·noise and Σ noise² over the held-out rows ([`noise_kept`]), and in each
/// transfer field the seeds the field gauge warned on (`None` without a gauge).
type PerMethod = (
    Vec<Metrics>,
    Vec<f64>,
    Vec<Vec<f64>>,
    (f64, f64),
    Option<Vec<usize>>,
);

/// What each reading's noise did to its magnitude, for `rows` of `samples`, which
/// `simulate(sensor, Field::Constant(FIELD), samples.len(), seed)` made: |Bs| less the
/// |Bs| of the same attitude without noise (the simulation draws the same attitudes and
/// noise whatever the noise's size).
pub fn radial_noise(
    sensor: &Sensor,
    samples: &[Sample],
    seed: u64,
    rows: std::ops::Range<usize>,
) -> Vec<f64> {
    let quiet = Sensor {
        noise: 0.0,
        ..sensor.clone()
    };
    let clean = simulate(&quiet, Field::Constant(FIELD), samples.len(), seed);
    rows.map(|i| norm(&samples[i].measured) - norm(&clean[i].measured))
        .collect()
}

/// Σ error·noise and Σ noise² of a corrected magnitude's errors against the rows' noise;
/// sums over several sets of rows add up to their pooled [`noise_kept`].
pub fn noise_sums(
    model: &dyn Correction,
    readings: &[Vec3],
    reference: &[f64],
    noise: &[f64],
) -> Result<(f64, f64)> {
    let corrected = model.correct(readings)?.magnitude;
    Ok(corrected
        .iter()
        .zip(reference)
        .zip(noise)
        .fold((0.0, 0.0), |(en, nn), ((c, r), n)| {
            (en + (c - r) * n, nn + n * n)
        }))
}

/// What the protocol table's LML column compares, and what it does not.
pub const PROTOCOL_LML_MEANING: &str = "LML: the median over seeds of each GP's log marginal likelihood of its own normalised targets; gpr's compares with gpr-unconstrained's, but the hybrid's with neither, for its GP models the relative error its base leaves, which on this linear sensor is little beyond noise (white noise scores -(n/2)(1 + ln 2π) = -113.5 on 80 rows)";

/// What [`noise_kept`] means, for the tables and the report.
pub const NOISE_KEPT_MEANING: &str = "noise kept: the slope of the held-out errors on each row's own noise, over all seeds; a real correction cannot remove noise and keeps about 1, a model that maps every reading to the training field keeps about 0";

/// The slope of a correction's errors on its rows' radial noise, from [`noise_sums`]. A
/// correction cannot remove noise, so a real one leaves about all of it (1); a model in
/// the trap of the paper's formulation maps every reading to the training field, its
/// noise included, and leaves about none (0). Unlike the transfer table this needs no
/// second field, only the simulation's noise-free readings.
pub fn noise_kept((en, nn): (f64, f64)) -> f64 {
    en / nn
}

fn split(samples: &[Sample]) -> (Vec<Vec3>, Vec<f64>) {
    (
        samples.iter().map(|s| s.measured).collect(),
        samples.iter().map(|s| s.reference).collect(),
    )
}

fn fit_on(spec: &FitSpec, readings: &[Vec3], reference: &[f64]) -> Result<Model> {
    Ok(spec
        .fit(
            &TrainingData {
                readings,
                reference: Some(reference),
            },
            &|_, _| {},
        )?
        .model)
}

fn score(model: &Model, readings: &[Vec3], reference: &[f64]) -> Result<Metrics> {
    Ok(Metrics::of(&model.correct(readings)?.magnitude, reference))
}

/// Runs every experiment. `progress(step, steps, what)` is called between steps.
pub fn run(
    options: &PaperOptions,
    progress: &(dyn Fn(usize, usize, &str) + Sync),
) -> Result<PaperResults> {
    let sensor = Sensor::default();
    let seeds: Vec<u64> = (options.seed..options.seed + options.seeds.max(1)).collect();
    let steps = 2 * seeds.len() + 2;
    let mut step = 0;
    let mut tick = |what: &str| {
        step += 1;
        progress(step, steps, what);
    };

    // §2.1 and the protocol over seeds, with the transfer fields.
    let labels = methods(options.restarts, options.seed);
    let mut per_method: Vec<PerMethod> = labels
        .iter()
        .map(|_| {
            (
                Vec::new(),
                Vec::new(),
                vec![Vec::new(); TRANSFER_FIELDS.len()],
                (0.0, 0.0),
                None,
            )
        })
        .collect();
    let mut before_p2p = Vec::new();
    let mut before_rmse = Vec::new();
    let mut floor = Vec::new();
    let mut floor_p2p = Vec::new();
    let truth_inverse = inverse(&sensor.gain()).expect("the simulated gain is invertible");
    let mut higher = 0;
    let mut simulation = None;
    for &seed in &seeds {
        let all = simulate(&sensor, Field::Constant(FIELD), 96, seed);
        let (x, r) = split(&all);
        let (xtr, rtr, xte, rte) = (&x[..80], &r[..80], &x[80..], &r[80..]);
        let noise = radial_noise(&sensor, &all, seed, 80..96);
        before_p2p.push(Metrics::of(&magnitudes(xte), rte).p2p);
        before_rmse.push(Metrics::of(&magnitudes(xte), rte).rmse);
        let perfect: Vec<f64> = xte
            .iter()
            .map(|v| norm(&sub(&mul_vec(&truth_inverse, v), &sensor.offset)))
            .collect();
        let perfect_metrics = Metrics::of(&perfect, rte);
        floor.push(perfect_metrics.rmse);
        floor_p2p.push(perfect_metrics.p2p);
        let elsewhere: Vec<(Vec<Vec3>, Vec<f64>)> = TRANSFER_FIELDS
            .iter()
            .map(|&f| {
                let s = simulate(&sensor, Field::Constant(f), 96, seed);
                let (x, r) = split(&s[80..]);
                (x, r)
            })
            .collect();
        let coverage = crate::coverage::coverage(xtr, None);
        let mut lmls = [f64::NAN; 2];
        let mut models = Vec::new();
        for (k, (_, spec)) in labels.iter().enumerate() {
            let mut spec = spec.clone();
            spec.gp.seed = seed;
            let model = fit_on(&spec, xtr, rtr)?;
            let m = score(&model, xte, rte)?;
            per_method[k].0.push(m);
            let (en, nn) = noise_sums(&model, xte, rte, &noise)?;
            per_method[k].3 .0 += en;
            per_method[k].3 .1 += nn;
            if let Some(l) = model.lml() {
                per_method[k].1.push(l);
                if k < 2 {
                    lmls[k] = l;
                }
            }
            for (j, (xf, rf)) in elsewhere.iter().enumerate() {
                per_method[k].2[j].push(score(&model, xf, rf)?.rmse);
                if model.field_gauge().is_some() {
                    let shift =
                        crate::ops::rows_field_shift(&model, &coverage, Some((FIELD, FIELD)), xf);
                    let warned = per_method[k]
                        .4
                        .get_or_insert_with(|| vec![0; TRANSFER_FIELDS.len()]);
                    warned[j] += usize::from(shift.is_some());
                }
            }
            models.push(model);
        }
        if lmls[1] > lmls[0] + LML_TIE {
            higher += 1;
        }
        if simulation.is_none() {
            let bounded = &models[0];
            let c = bounded.correct(&x)?;
            let (noise, noise_source) = match bounded {
                Model::Gpr(m) => (m.sensor_noise.sigma, Some(m.sensor_noise.source)),
                _ => (None, None),
            };
            simulation = Some(Simulation {
                seed,
                samples: 96,
                train_rows: 80,
                test_before: Metrics::of(&magnitudes(xte), rte),
                test_after: per_method[0].0[0],
                test_after_unconstrained: per_method[1].0[0],
                all_before: Metrics::of(&magnitudes(&x), &r),
                all_after: Metrics::of(&c.magnitude, &r),
                reference: r.clone(),
                before: magnitudes(&x),
                after: c.magnitude,
                after_std: c.std.unwrap_or_default(),
                lml_bounded: lmls[0],
                lml_unconstrained: lmls[1],
                sensor_noise_bound: noise,
                sensor_noise_source: noise_source,
            });
        }
        tick("protocol and transfer");
    }
    let protocol = Protocol {
        seeds: seeds.clone(),
        median_before_p2p: median(&before_p2p),
        median_before_rmse: median(&before_rmse),
        median_noise_floor: median(&floor),
        median_noise_floor_p2p: median(&floor_p2p),
        methods: labels
            .iter()
            .zip(&per_method)
            .map(|((label, _), (m, l, t, kept, warned))| MethodSummary {
                method: label.to_string(),
                median_rmse: median(&m.iter().map(|m| m.rmse).collect::<Vec<_>>()),
                median_p2p: median(&m.iter().map(|m| m.p2p).collect::<Vec<_>>()),
                median_mae: median(&m.iter().map(|m| m.mae).collect::<Vec<_>>()),
                rmse_by_seed: m.iter().map(|m| m.rmse).collect(),
                median_lml: (!l.is_empty()).then(|| median(l)),
                noise_kept: noise_kept(*kept),
                transfer_rmse: TRANSFER_FIELDS
                    .iter()
                    .zip(t)
                    .map(|(f, v)| (*f, median(v)))
                    .collect(),
                transfer_gauge_warned: warned
                    .iter()
                    .flat_map(|w| TRANSFER_FIELDS.iter().copied().zip(w.iter().copied()))
                    .collect(),
            })
            .collect(),
        unconstrained_higher_lml: higher,
    };

    // §2.2: training-set size, 600 samples, the same last 60 held out.
    let all = simulate(&sensor, Field::Constant(FIELD), 600, options.seed);
    let (x, r) = split(&all);
    let (xte, rte) = (&x[540..], &r[540..]);
    let noise = radial_noise(&sensor, &all, options.seed, 540..600);
    let mut rows = Vec::new();
    for n in (20..=300).step_by(40) {
        let s = methods(options.restarts, options.seed);
        let bounded = fit_on(&s[0].1, &x[..n], &r[..n])?;
        let unconstrained = fit_on(&s[1].1, &x[..n], &r[..n])?;
        rows.push(SizeRow {
            train_rows: n,
            gpr: score(&bounded, xte, rte)?,
            gpr_unconstrained: score(&unconstrained, xte, rte)?,
            gpr_noise_kept: noise_kept(noise_sums(&bounded, xte, rte, &noise)?),
            gpr_unconstrained_noise_kept: noise_kept(noise_sums(&unconstrained, xte, rte, &noise)?),
            hybrid: score(&fit_on(&spec_of(&s, "hybrid"), &x[..n], &r[..n])?, xte, rte)?,
        });
    }
    let training_size = TrainingSize {
        samples: 600,
        test_rows: 60,
        rows,
    };
    tick("training-set size");

    // §3.2: kernels and methods on the 96-sample experiment, over the seeds.
    let mut base = FitSpec::default();
    base.gp.restarts = Some(options.restarts);
    let specs = comparison_specs(&base);
    let mut first = None;
    let mut by_spec: Vec<Vec<Metrics>> = vec![Vec::new(); specs.len()];
    for &seed in &seeds {
        let all = simulate(&sensor, Field::Constant(FIELD), 96, seed);
        let (x, r) = split(&all);
        let specs: Vec<FitSpec> = specs
            .iter()
            .map(|s| {
                let mut s = s.clone();
                s.gp.seed = seed;
                s
            })
            .collect();
        let (cmp, _) = compare(
            &specs,
            TrainingData {
                readings: &x[..80],
                reference: Some(&r[..80]),
            },
            &x[80..],
            &r[80..],
            &|_, _| {},
        )?;
        for (k, res) in cmp.results.iter().enumerate() {
            by_spec[k].push(res.after);
        }
        if first.is_none() {
            first = Some(cmp);
        }
        tick("kernel comparison");
    }
    let first = first.expect("at least one seed");
    let mut ranked: Vec<KernelRow> = first
        .results
        .iter()
        .zip(&by_spec)
        .map(|(res, m)| {
            let med = |f: fn(&Metrics) -> f64| median(&m.iter().map(f).collect::<Vec<_>>());
            KernelRow {
                method: res.method,
                kernel: res.kernel.clone(),
                median_rmse: med(|m| m.rmse),
                median_mae: med(|m| m.mae),
                median_mape: med(|m| m.mape),
                median_p2p: med(|m| m.p2p),
                paper: (res.method == Method::Gpr)
                    .then(|| {
                        let k = res.kernel.as_deref().unwrap_or("");
                        reference::KERNELS
                            .iter()
                            .find(|(name, ..)| k == format!("const*{name}"))
                            .map(|&(_, a, b, c)| (a, b, c))
                    })
                    .flatten(),
            }
        })
        .collect();
    ranked.sort_by(|a, b| a.median_rmse.total_cmp(&b.median_rmse));
    let kernels = Kernels {
        first_seed: first,
        ranked,
    };

    // A non-linear sensor in a survey: trained at 50 000 nT, used where the field varies.
    let k3 = 2e-4;
    let nonlinear = Sensor {
        k3,
        ..Sensor::default()
    };
    let range = (45_000.0, 55_000.0);
    let survey_methods: Vec<(&str, FitSpec)> = methods(options.restarts, options.seed)
        .into_iter()
        .filter(|(l, _)| *l != "gpr-unconstrained")
        .collect();
    let mut results: Vec<Vec<f64>> = vec![Vec::new(); survey_methods.len()];
    for &seed in &seeds {
        let (xtr, rtr) = split(&simulate(&nonlinear, Field::Constant(FIELD), 200, seed));
        let (xte, rte) = split(&simulate(
            &nonlinear,
            Field::Uniform(range.0, range.1),
            100,
            seed + 10_000,
        ));
        for (k, (_, spec)) in survey_methods.iter().enumerate() {
            let mut spec = spec.clone();
            spec.gp.seed = seed;
            results[k].push(score(&fit_on(&spec, &xtr, &rtr)?, &xte, &rte)?.rmse);
        }
    }
    let survey = Survey {
        k3,
        train_samples: 200,
        test_rows: 100,
        field_range: range,
        methods: survey_methods
            .iter()
            .zip(results)
            .map(|((l, _), v)| (l.to_string(), median(&v), v))
            .collect(),
    };
    tick("survey");

    Ok(PaperResults {
        simulation: simulation.expect("at least one seed"),
        protocol,
        training_size,
        kernels,
        survey,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::{Corrected, EllipsoidMode, Linear9Model};

    /// A model that answers a fixed magnitude for every reading, as one in the trap does
    /// for the field it was trained in.
    struct Constant(f64);

    impl Correction for Constant {
        fn correct(&self, readings: &[Vec3]) -> Result<Corrected> {
            Ok(Corrected {
                magnitude: vec![self.0; readings.len()],
                std: None,
                vector: None,
            })
        }
    }

    #[test]
    fn noise_kept_is_one_for_the_sensors_own_inverse_and_zero_in_the_trap() {
        let sensor = Sensor::default();
        let rows = simulate(&sensor, Field::Constant(FIELD), 600, 5);
        let (x, r) = split(&rows);
        let noise = radial_noise(&sensor, &rows, 5, 0..600);
        // What the simulation added, σ = 1 nT along each axis: its radial part is about
        // N(0, 1), whose RMS over 600 rows has a standard error of 1/√1200 ≈ 0.029;
        // 1 ± 0.09 is three of them.
        let rms = (noise.iter().map(|n| n * n).sum::<f64>() / 600.0).sqrt();
        assert!((0.91..1.09).contains(&rms), "{rms}");
        let [xy, xz, yz] = sensor.nonorthogonality;
        let perfect = Linear9Model {
            offset: sensor.offset,
            scale: sensor.scale,
            nonorthogonality: [[1.0, xy, xz], [0.0, 1.0, yz], [0.0, 0.0, 1.0]],
            stderr: None,
            mode: EllipsoidMode::Reference,
            field: FIELD,
            residual_rms: 0.0,
            covariance: None,
            held_out_rms: None,
        };
        // The sensor's own inverse leaves each row's noise, divided by a gain within
        // 0.5 % of 1 (Table 1's scale factors): a slope within 1 % of 1.
        let kept = noise_kept(noise_sums(&perfect, &x, &r, &noise).unwrap());
        assert!((0.99..1.01).contains(&kept), "{kept}");
        let trapped = noise_kept(noise_sums(&Constant(FIELD), &x, &r, &noise).unwrap());
        assert_eq!(trapped, 0.0);
    }
}
