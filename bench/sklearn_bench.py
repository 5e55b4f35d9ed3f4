"""Fits scikit-learn's GaussianProcessRegressor on the data `tamcal bench --data-dir`
wrote (the same simulated rows tamcal times), with the kernel tamcal's bench mimics:
ConstantKernel() * RBF() + WhiteKernel(), normalize_y=True, the same restarts. Inputs are
min-max scaled with the training minimum and maximum and the target is
e = |Bs| - b_ref, as in tamcal's gpr.

usage: python sklearn_bench.py DATA_DIR TAMCAL_JSON [--restarts N]
Each fit is repeated as often as tamcal repeated it (its JSON says), and the medians
are compared. The optimiser is scikit-learn's own (scipy's L-BFGS-B), wrapped only to
count its likelihood evaluations.
Prints JSON: per n, scikit-learn's fit seconds and LML, tamcal's, and the ratios; and
scikit-learn's LML at tamcal's optimum, so that both optima are also compared on one
objective.
"""
import json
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


def main():
    data_dir, tamcal_json = sys.argv[1], sys.argv[2]
    restarts = int(sys.argv[sys.argv.index("--restarts") + 1]) if "--restarts" in sys.argv else 0
    ours = json.load(open(tamcal_json))
    out = {"restarts": restarts, "fits": []}
    for fit in ours["fits"]:
        if fit["kind"] != "exact":
            continue
        n = fit["n"]
        x, e = load(f"{data_dir}/fit_{n}.csv")
        times = []
        for _ in range(fit.get("repeats", 1)):
            counts = []
            kernel = ConstantKernel() * RBF() + WhiteKernel()
            gpr = GaussianProcessRegressor(kernel=kernel, normalize_y=True, n_restarts_optimizer=restarts,
                                           random_state=0, optimizer=counting_optimizer(counts))
            t = time.perf_counter()
            gpr.fit(x, e)
            times.append(time.perf_counter() - t)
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
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
