"""Fits scikit-learn's GaussianProcessRegressor on the data `tamcal bench --data-dir`
wrote (the same simulated rows tamcal times), with the kernel tamcal's bench mimics:
ConstantKernel() * RBF() + WhiteKernel(), normalize_y=True, the same restarts. Inputs are
min-max scaled with the training minimum and maximum and the target is
e = |Bs| - b_ref, as in tamcal's gpr.

usage: python sklearn_bench.py DATA_DIR TAMCAL_JSON [--restarts N]
Prints JSON: per n, scikit-learn's fit seconds and LML, tamcal's, and the ratios.
"""
import json
import sys
import time

import numpy as np
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel


def load(path):
    rows = np.loadtxt(path, delimiter=",", comments="#", skiprows=2)
    x, ref = rows[:, 0:3], rows[:, 3]
    e = np.linalg.norm(x, axis=1) - ref
    lo, hi = x.min(axis=0), x.max(axis=0)
    return (x - lo) / np.where(hi > lo, hi - lo, 1.0), e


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
        kernel = ConstantKernel() * RBF() + WhiteKernel()
        gpr = GaussianProcessRegressor(kernel=kernel, normalize_y=True, n_restarts_optimizer=restarts, random_state=0)
        t = time.perf_counter()
        gpr.fit(x, e)
        secs = time.perf_counter() - t
        lml = float(gpr.log_marginal_likelihood_value_)
        out["fits"].append({
            "n": n,
            "sklearn_seconds": secs,
            "sklearn_lml": lml,
            "tamcal_seconds": fit["seconds"],
            "tamcal_lml": fit["lml"],
            "speedup": secs / fit["seconds"],
            "lml_difference": fit["lml"] - lml,
            "sklearn_kernel": str(gpr.kernel_),
        })
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
