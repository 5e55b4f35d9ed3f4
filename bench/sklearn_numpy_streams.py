"""scikit-learn on the paper's protocol, on rows simulated in numpy rather than by tamcal.

usage: python sklearn_numpy_streams.py FIRST_SEED COUNT

The simulation is tamcal's (Eq. 13 with Table 1, 50 000 nT, sigma = 1 nT per axis,
attitudes uniform on the sphere), written the way one would write it in Python, with two
of numpy's random streams: `default_rng(seed)` and the legacy `RandomState(seed)`. Per
seed: 96 rows, the first 80 train ConstantKernel() * RBF() + WhiteKernel() with
normalize_y=True and 2 restarts on min-max scaled components, target |Bs| - 50000; the
last 16 are corrected. Prints JSON: per stream, the median held-out RMSE over the seeds,
and the median RMSE of a perfect correction (the sensor's own inverse): the noise floor.
It shows how much the medians over ten seeds depend on the stream, not on the method.
"""
import json
import statistics
import sys
import warnings

import numpy as np
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

GAIN = np.array([[1, -0.0088, -0.0031], [0, 1, 0.0171], [0, 0, 1]]) @ np.diag([1.005, 1.005, 0.999])
OFFSET = np.array([40.0, -9.0, 194.0])
FIELD = 50_000.0


def simulate(seed, stream):
    rng = np.random.default_rng(seed) if stream == "default_rng" else np.random.RandomState(seed)
    directions = rng.standard_normal((96, 3))
    noise = rng.standard_normal((96, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return (GAIN @ (FIELD * directions + OFFSET).T).T + noise


def rmse(magnitude):
    return float(np.sqrt(np.mean((magnitude - FIELD) ** 2)))


def main():
    first, count = int(sys.argv[1]), int(sys.argv[2])
    warnings.filterwarnings("ignore")  # bounds reached
    out = {"seeds": [first, first + count - 1]}
    for stream in ["default_rng", "RandomState"]:
        gpr_rmse, floor = [], []
        for seed in range(first, first + count):
            bs = simulate(seed, stream)
            xtr, xte = bs[:80], bs[80:]
            lo, hi = xtr.min(axis=0), xtr.max(axis=0)
            gpr = GaussianProcessRegressor(ConstantKernel() * RBF() + WhiteKernel(), normalize_y=True,
                                           n_restarts_optimizer=2, random_state=seed)
            gpr.fit((xtr - lo) / (hi - lo), np.linalg.norm(xtr, axis=1) - FIELD)
            gpr_rmse.append(rmse(np.linalg.norm(xte, axis=1) - gpr.predict((xte - lo) / (hi - lo))))
            perfect = np.linalg.norm((np.linalg.inv(GAIN) @ xte.T).T - OFFSET, axis=1)
            floor.append(rmse(perfect))
        out[stream] = {"median_rmse": statistics.median(gpr_rmse), "median_floor": statistics.median(floor)}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
