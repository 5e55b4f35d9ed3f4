"""scikit-learn on the paper's protocol, on tamcal's simulated rows.

usage: python sklearn_protocol.py TAMCAL_BINARY FIRST_SEED COUNT

For each seed, `tamcal simulate --samples 96 --seed S` writes the rows; the first 80
train ConstantKernel() * RBF() + WhiteKernel() with normalize_y=True and 2 restarts
(tamcal's default), on the three components min-max scaled with the training minimum
and maximum, target e = |Bs| - b_ref. The corrected magnitude of the last 16 rows is
|Bs| - e_hat. Prints JSON: per-seed RMSE and p2p, and their medians.
"""
import json
import statistics
import subprocess
import sys
import tempfile
import warnings

import numpy as np
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel


def main():
    binary, first, count = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    warnings.filterwarnings("ignore")  # bounds reached: reported by tamcal's own fits
    rmse, p2p = [], []
    with tempfile.TemporaryDirectory() as tmp:
        path = f"{tmp}/sim.csv"
        for seed in range(first, first + count):
            subprocess.run([binary, "simulate", "--samples", "96", "--seed", str(seed), "-o", path, "-q"],
                           check=True)
            rows = np.loadtxt(path, delimiter=",", comments="#", skiprows=2)
            x, ref = rows[:, :3], rows[:, 3]
            xtr, xte, rtr, rte = x[:80], x[80:], ref[:80], ref[80:]
            lo, hi = xtr.min(axis=0), xtr.max(axis=0)
            scale = np.where(hi > lo, hi - lo, 1.0)
            gpr = GaussianProcessRegressor(ConstantKernel() * RBF() + WhiteKernel(), normalize_y=True,
                                           n_restarts_optimizer=2, random_state=seed)
            gpr.fit((xtr - lo) / scale, np.linalg.norm(xtr, axis=1) - rtr)
            corrected = np.linalg.norm(xte, axis=1) - gpr.predict((xte - lo) / scale)
            rmse.append(float(np.sqrt(np.mean((corrected - rte) ** 2))))
            p2p.append(float(corrected.max() - corrected.min()))
    print(json.dumps({
        "seeds": [first, first + count - 1],
        "median_rmse": statistics.median(rmse),
        "median_p2p": statistics.median(p2p),
        "rmse": rmse,
        "p2p": p2p,
    }, indent=2))


if __name__ == "__main__":
    main()
