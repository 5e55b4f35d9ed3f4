"""Fits scikit-learn's GaussianProcessRegressor on the data `tamcal bench --data-dir`
wrote (the same simulated rows tamcal times), with the kernel tamcal's bench mimics:
ConstantKernel() * RBF() + WhiteKernel(), normalize_y=True, the same restarts. Inputs are
min-max scaled with the training minimum and maximum and the target is
e = |Bs| - b_ref, as in tamcal's gpr.

usage: python sklearn_bench.py DATA_DIR TAMCAL_JSON [--restarts N] [--paired ROUNDS TAMCAL]
Each fit is repeated as often as tamcal repeated it (its JSON says), and the medians
are compared. The optimiser is scikit-learn's own (scipy's L-BFGS-B), wrapped only to
count its likelihood evaluations.
With --paired, the small fits (n <= 200) are also timed in ROUNDS alternating rounds:
the TAMCAL binary's `bench` for that n, then the same number of scikit-learn fits, so
that each ratio compares two timings taken within a second or two of each other. On a
shared machine both libraries' times drift by up to 2x between runs minutes apart; a
pair sees the same drift.
Prints JSON: per n, scikit-learn's fit seconds and LML, tamcal's, and the ratios;
scikit-learn's LML at tamcal's optimum, so that both optima are also compared on one
objective; and that objective at both optima in extended precision (and, for n <= 100,
with mpmath), where the double-precision values are too coarse to say which is higher.
"""
import json
import subprocess
import sys
import time

import numpy as np
import scipy.optimize
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel


def load(path):
    rows = np.loadtxt(path, delimiter=",", comments="#", skiprows=2)
    x, ref = rows[:, 0:3], rows[:, 3]
    e = np.linalg.norm(x, axis=1) - ref
    lo, hi = x.min(axis=0), x.max(axis=0)
    return (x - lo) / np.where(hi > lo, hi - lo, 1.0), e


def counting_optimizer(counts):
    """scikit-learn's default optimiser ("fmin_l_bfgs_b" = scipy's L-BFGS-B with the
    same call), recording how many evaluations each start used."""

    def optimizer(obj_func, initial_theta, bounds):
        calls = [0]

        def f(theta):
            calls[0] += 1
            return obj_func(theta, eval_gradient=True)

        r = scipy.optimize.minimize(f, initial_theta, method="L-BFGS-B", jac=True, bounds=bounds)
        counts.append(calls[0])
        return r.x, r.fun

    return optimizer


def lml_extended(x, e, theta, alpha=1e-10):
    """scikit-learn's objective for this kernel (normalize_y, its alpha on the diagonal)
    at theta = ln(const, length, noise), computed in x87 extended precision (eps 1.1e-19
    against double's 2.2e-16). At these optima K's condition number is ~1e8-1e10: in
    double the LML scatters by ~1e-5 at n = 96 and 2e-4 at n = 1 000, more than the two
    optima differ by; in extended precision by ~1e-9 and 3e-8 (at n = 96 it agrees with
    mpmath at 40 digits within 3e-9, `mp_check`)."""
    ld = np.longdouble
    xl, el = x.astype(ld), e.astype(ld)
    centred = el - el.mean()
    y = centred / np.sqrt((centred ** 2).mean())
    c, length, noise = (np.exp(ld(t)) for t in theta)
    d2 = ((xl[:, None, :] - xl[None, :, :]) ** 2).sum(axis=2)
    k = c * np.exp(-d2 / (2 * length * length))
    n = len(y)
    k[np.diag_indices(n)] += noise + ld(alpha)
    low = np.zeros_like(k)
    for j in range(n):
        v = k[j:, j] - low[j:, :j] @ low[j, :j]
        low[j, j] = np.sqrt(v[0])
        low[j + 1:, j] = v[1:] / low[j, j]
    z = y.copy()
    for i in range(n):
        z[i] = (z[i] - low[i, :i] @ z[:i]) / low[i, i]
    return float(-0.5 * (z @ z) - np.log(np.diag(low)).sum() - 0.5 * n * np.log(2 * np.pi * ld(1)))


def extended_difference(x, e, theta_tamcal, theta_sklearn, samples):
    """lml_extended at both optima, each the mean over `samples` evaluations at theta
    moved in its 14th digit: that moves the LML by ~1e-10, and samples the rounding, whose
    scatter (3e-8 at n = 1 000) is of the order of the difference there. Returns the
    means, their difference and its standard error (0 for one sample)."""
    rng = np.random.default_rng(0)

    def mean_and_var(theta):
        theta = np.asarray(theta)
        v = [lml_extended(x, e, theta * (1 + (rng.uniform(-1, 1, theta.shape) * 1e-14 if k else 0)))
             for k in range(samples)]
        return float(np.mean(v)), float(np.var(v, ddof=1)) / samples if samples > 1 else 0.0

    (mt, vt), (ms, vs) = mean_and_var(theta_tamcal), mean_and_var(theta_sklearn)
    return {"tamcal": mt, "sklearn": ms, "difference": mt - ms, "standard_error": float(np.sqrt(vt + vs)),
            "samples": samples}


def mp_check(x, e, theta, alpha=1e-10, digits=40):
    """lml_extended's value again with mpmath at `digits` digits (seconds at n = 96)."""
    import mpmath as mp
    mp.mp.dps = digits
    n = len(e)
    ev = [mp.mpf(float(v)) for v in e]
    mean = sum(ev) / n
    sd = mp.sqrt(sum((v - mean) ** 2 for v in ev) / n)
    y = [(v - mean) / sd for v in ev]
    c, length, noise = (mp.exp(mp.mpf(float(t))) for t in theta)
    pts = [[mp.mpf(float(v)) for v in row] for row in x]
    k = mp.matrix(n, n)
    for i in range(n):
        for j in range(i + 1):
            d2 = sum((pts[i][q] - pts[j][q]) ** 2 for q in range(len(pts[i])))
            k[i, j] = k[j, i] = c * mp.exp(-d2 / (2 * length * length))
        k[i, i] += noise + mp.mpf(alpha)
    low = mp.cholesky(k)
    z = [mp.mpf(0)] * n
    for i in range(n):
        z[i] = (y[i] - sum(low[i, q] * z[q] for q in range(i))) / low[i, i]
    return float(-sum(v * v for v in z) / 2 - sum(mp.log(low[i, i]) for i in range(n))
                 - n * mp.log(2 * mp.pi) / 2)


def sklearn_fit_times(x, e, restarts, repeats):
    """Seconds of each of `repeats` fits, the last fitted model, and its evaluations."""
    times = []
    for _ in range(repeats):
        counts = []
        kernel = ConstantKernel() * RBF() + WhiteKernel()
        gpr = GaussianProcessRegressor(kernel=kernel, normalize_y=True, n_restarts_optimizer=restarts,
                                       random_state=0, optimizer=counting_optimizer(counts))
        t = time.perf_counter()
        gpr.fit(x, e)
        times.append(time.perf_counter() - t)
    return times, gpr, counts


def paired_rounds(tamcal, n, x, e, restarts, rounds):
    """Alternates tamcal's timing of the n-point fit (its own median over its repeats)
    with scikit-learn's (the median over as many fits)."""
    out = []
    for _ in range(rounds):
        run = subprocess.run([tamcal, "bench", "--json", "--quiet", "--exact", str(n), "--sparse-n", "0",
                              "--apply-rows", "0", "--restarts", str(restarts)],
                             check=True, capture_output=True, text=True)
        ours = json.loads(run.stdout)["fits"][0]
        times, _, _ = sklearn_fit_times(x, e, restarts, ours["repeats"])
        theirs = float(np.median(times))
        out.append({"tamcal_seconds": ours["seconds"], "sklearn_seconds": theirs,
                    "speedup": theirs / ours["seconds"]})
    return out


def main():
    data_dir, tamcal_json = sys.argv[1], sys.argv[2]
    restarts = int(sys.argv[sys.argv.index("--restarts") + 1]) if "--restarts" in sys.argv else 0
    paired = None
    if "--paired" in sys.argv:
        i = sys.argv.index("--paired")
        paired = (int(sys.argv[i + 1]), sys.argv[i + 2])
    ours = json.load(open(tamcal_json))
    out = {"restarts": restarts, "fits": []}
    for fit in ours["fits"]:
        if fit["kind"] != "exact":
            continue
        n = fit["n"]
        x, e = load(f"{data_dir}/fit_{n}.csv")
        times, gpr, counts = sklearn_fit_times(x, e, restarts, fit.get("repeats", 1))
        secs = float(np.median(times))
        lml = float(gpr.log_marginal_likelihood_value_)
        # tamcal's optimum scored by scikit-learn's own LML: where the two optima are
        # within the LML's rounding error (K is near singular at these optima), the two
        # libraries' values at one and the same theta differ by more than the optima do.
        # tamcal's noise includes scikit-learn's alpha (1e-10, bench.rs SKLEARN_ALPHA).
        h = fit["hyperparameters"]
        theta = np.log([h["const.value"], h["rbf.length"], h["noise_variance"] - 1e-10])
        lml_at_tamcal = float(gpr.log_marginal_likelihood(theta))
        out["fits"].append({
            "n": n,
            "repeats": len(times),
            "sklearn_seconds": secs,
            "sklearn_seconds_min": min(times),
            "sklearn_evaluations": sum(counts),
            "tamcal_evaluations": fit["evaluations"],
            "sklearn_lml": lml,
            "tamcal_seconds": fit["seconds"],
            "tamcal_lml": fit["lml"],
            "speedup": secs / fit["seconds"],
            # Ratio of the fastest runs: the least disturbed by this shared machine.
            "speedup_min": min(times) / fit.get("seconds_min", fit["seconds"]),
            "lml_difference": fit["lml"] - lml,
            "sklearn_lml_at_tamcal_optimum": lml_at_tamcal,
            # Both optima scored by scikit-learn's objective.
            "lml_difference_sklearn_objective": lml_at_tamcal - lml,
            # The two objectives' disagreement at tamcal's optimum.
            "lml_disagreement_at_tamcal_optimum": fit["lml"] - lml_at_tamcal,
            "sklearn_kernel": str(gpr.kernel_),
        })
        # Which optimum is higher, with the objective computed precisely enough to tell.
        if n <= 2000:
            out["fits"][-1]["lml_extended_precision"] = extended_difference(
                x, e, theta, gpr.kernel_.theta, 5 if n <= 1000 else 1)
            if n <= 100:
                mp_t, mp_s = mp_check(x, e, theta), mp_check(x, e, gpr.kernel_.theta)
                out["fits"][-1]["lml_mpmath_40_digits"] = {
                    "tamcal": mp_t, "sklearn": mp_s, "difference": mp_t - mp_s}
        if paired and n <= 200:
            rounds = paired_rounds(paired[1], n, x, e, restarts, paired[0])
            ratios = sorted(r["speedup"] for r in rounds)
            out["fits"][-1]["paired"] = {
                "rounds": rounds,
                "median_speedup": float(np.median(ratios)),
                "min_speedup": ratios[0],
                "max_speedup": ratios[-1],
            }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
