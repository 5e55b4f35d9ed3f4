//! `cargo bench -p gp`: the timings recorded in `crates/gp/BENCHMARKS.md`.

#[path = "../tests/common/mod.rs"]
mod common;
use common::data;
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use faer::linalg::solvers::DenseSolveCore;
use gp::{GaussianProcess, GpSettings, Kernel};
use std::hint::black_box;
use std::time::Duration;

fn settings() -> GpSettings {
    GpSettings {
        kernel: Kernel::from_spec("rbf").unwrap(),
        ..GpSettings::default()
    }
}

fn likelihood(c: &mut Criterion) {
    for n in [96, 1000] {
        likelihood_at(c, n);
    }
}

/// One evaluation against the dense linear algebra it cannot avoid, done by faer: the
/// factorisation (the yardstick) and the inverse that the gradient needs. The
/// evaluation itself uses faer above `dense::SMALL_MAX` (200) and the crate's own
/// routines below, so at n = 96 the faer rows show what those replaced.
fn likelihood_at(c: &mut Criterion, n: usize) {
    let (x, y) = data(n, 1);
    let model = GaussianProcess::fit(
        &x,
        &y,
        &GpSettings {
            optimize: false,
            ..settings()
        },
    )
    .unwrap();
    let theta = model.theta();
    let mut g = c.benchmark_group(format!("n{n}"));
    g.sample_size(20);
    g.bench_function("lml_and_gradient", |b| {
        b.iter(|| black_box(model.log_marginal_likelihood_at(&theta).unwrap()))
    });
    let kernel = model.kernel().clone();
    let xs = model.scaler().transform(&x);
    let mut k = kernel.matrix(&xs);
    for i in 0..n {
        k[(i, i)] += model.noise_variance();
    }
    // Threads only slow faer down at the small size (measured: 77 µs against 19 µs for
    // the factorisation at n = 96), and the likelihood runs it on one thread there.
    let threads = faer::get_global_parallelism();
    if n < 300 {
        faer::set_global_parallelism(faer::Par::Seq);
    }
    g.bench_function("cholesky", |b| {
        b.iter(|| black_box(k.llt(faer::Side::Lower).unwrap()))
    });
    g.bench_function("cholesky_and_inverse", |b| {
        b.iter(|| black_box(k.llt(faer::Side::Lower).unwrap().inverse()))
    });
    faer::set_global_parallelism(threads);
    g.finish();
}

fn fit(c: &mut Criterion) {
    let mut g = c.benchmark_group("fit_rbf_3d");
    g.sample_size(10);
    g.measurement_time(Duration::from_secs(20));
    for n in [100, 1000, 2000] {
        let (x, y) = data(n, 2);
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| black_box(GaussianProcess::fit(&x, &y, &settings()).unwrap()))
        });
    }
    g.finish();
}

fn predict(c: &mut Criterion) {
    let (x, y) = data(100, 3);
    let model = GaussianProcess::fit(&x, &y, &settings()).unwrap();
    let (q, _) = data(100_000, 4);
    let mut g = c.benchmark_group("predict_100k_n100");
    g.sample_size(20);
    g.bench_function("mean_and_variance", |b| {
        b.iter(|| black_box(model.predict(&q, true).unwrap()))
    });
    g.bench_function("mean", |b| {
        b.iter(|| black_box(model.predict(&q, false).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, likelihood, fit, predict);
criterion_main!(benches);
