"""scikit-learn and tamcal on the paper's protocol, on rows simulated in numpy rather than by
tamcal.

usage: python sklearn_numpy_streams.py FIRST_SEED COUNT [--tamcal PATH] [--write-rows CSV]

The simulation is tamcal's (Eq. 13 with Table 1, 50 000 nT, sigma = 1 nT per axis,
attitudes uniform on the sphere), written the way one would write it in Python, with two
of numpy's random streams: `default_rng(seed)` and the legacy `RandomState(seed)`. Per
seed: 96 rows, the first 80 train ConstantKernel() * RBF() + WhiteKernel() with
normalize_y=True and 2 restarts on min-max scaled components, target |Bs| - 50000; the
last 16 are corrected. Prints JSON: per stream, the median held-out RMSE and p2p over the
seeds, and those of a perfect correction (the sensor's own inverse): the noise floor.
With --tamcal (the path of a built `tamcal`), each seed's rows are also written to a CSV
and corrected by `tamcal fit --method gpr --rows :80` then `tamcal evaluate --rows 80:`,
its defaults unchanged. It shows how much the medians over ten seeds depend on the
stream, not on the method. --write-rows writes the default_rng rows of every seed to one
CSV (seed,bx,by,bz,b_ref,tx,ty,tz; tx,ty,tz the true field) and fits nothing: that is how
crates/tamcal/tests/data/numpy-default-rng-seeds-1-10.csv was made (`1 10 --write-rows`).
"""
import argparse
import json
import os
import statistics
import subprocess
import tempfile
import warnings

import numpy as np
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

GAIN = np.array([[1, -0.0088, -0.0031], [0, 1, 0.0171], [0, 0, 1]]) @ np.diag([1.005, 1.005, 0.999])
OFFSET = np.array([40.0, -9.0, 194.0])
FIELD = 50_000.0


def simulate_with_truth(seed, stream):
    """The 96 readings of a seed, and the true field vectors they were read in."""
    rng = np.random.default_rng(seed) if stream == "default_rng" else np.random.RandomState(seed)
    directions = rng.standard_normal((96, 3))
    noise = rng.standard_normal((96, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    truth = FIELD * directions
    return (GAIN @ (truth + OFFSET).T).T + noise, truth


def simulate(seed, stream):
    return simulate_with_truth(seed, stream)[0]


def write_rows(path, seeds):
    with open(path, "w") as f:
        f.write(f"# numpy default_rng, seeds {seeds[0]}-{seeds[-1]}, 96 rows each: "
                "bench/sklearn_numpy_streams.py (Table 1 sensor, 50 000 nT, 1 nT per axis)\n")
        f.write("seed,bx,by,bz,b_ref,tx,ty,tz\n")
        for seed in seeds:
            bs, truth = simulate_with_truth(seed, "default_rng")
            for b, t in zip(bs, truth):
                f.write(",".join([str(seed)] + [repr(float(v)) for v in (*b, FIELD, *t)]) + "\n")


def rmse(magnitude):
    return float(np.sqrt(np.mean((magnitude - FIELD) ** 2)))


def p2p(magnitude):
    return float(np.max(magnitude) - np.min(magnitude))


def tamcal_scores(tamcal, bs, workdir):
    """`tamcal fit` on the first 80 rows and `tamcal evaluate` on the rest: RMSE and p2p."""
    data, model = os.path.join(workdir, "rows.csv"), os.path.join(workdir, "model.json")
    with open(data, "w") as f:
        f.write("bx,by,bz,b_ref\n")
        for b in bs:
            f.write(",".join(repr(float(v)) for v in (*b, FIELD)) + "\n")
    run = lambda *a: subprocess.run([tamcal, "-q", *a], check=True, capture_output=True, text=True)
    run("fit", data, "--method", "gpr", "--rows", ":80", "-o", model)
    after = json.loads(run("evaluate", model, data, "--rows", "80:", "--json").stdout)["after"]
    return after["rmse"], after["p2p"]


def main():
    args = argparse.ArgumentParser()
    args.add_argument("first", type=int)
    args.add_argument("count", type=int)
    args.add_argument("--tamcal")
    args.add_argument("--write-rows")
    args = args.parse_args()
    first, count, tamcal = args.first, args.count, args.tamcal
    if args.write_rows:
        write_rows(args.write_rows, range(first, first + count))
        return
    warnings.filterwarnings("ignore")  # bounds reached
    workdir = tempfile.mkdtemp()
    out = {"seeds": [first, first + count - 1]}
    for stream in ["default_rng", "RandomState"]:
        gpr_rmse, gpr_p2p, floor, floor_p2p, tam_rmse, tam_p2p = [], [], [], [], [], []
        for seed in range(first, first + count):
            bs = simulate(seed, stream)
            xtr, xte = bs[:80], bs[80:]
            lo, hi = xtr.min(axis=0), xtr.max(axis=0)
            gpr = GaussianProcessRegressor(ConstantKernel() * RBF() + WhiteKernel(), normalize_y=True,
                                           n_restarts_optimizer=2, random_state=seed)
            gpr.fit((xtr - lo) / (hi - lo), np.linalg.norm(xtr, axis=1) - FIELD)
            corrected = np.linalg.norm(xte, axis=1) - gpr.predict((xte - lo) / (hi - lo))
            gpr_rmse.append(rmse(corrected))
            gpr_p2p.append(p2p(corrected))
            perfect = np.linalg.norm((np.linalg.inv(GAIN) @ xte.T).T - OFFSET, axis=1)
            floor.append(rmse(perfect))
            floor_p2p.append(p2p(perfect))
            if tamcal:
                r, p = tamcal_scores(tamcal, bs, workdir)
                tam_rmse.append(r)
                tam_p2p.append(p)
        med = statistics.median
        out[stream] = {"median_rmse": med(gpr_rmse), "median_p2p": med(gpr_p2p),
                       "median_floor": med(floor), "median_floor_p2p": med(floor_p2p)}
        if tamcal:
            out[stream]["tamcal_median_rmse"] = med(tam_rmse)
            out[stream]["tamcal_median_p2p"] = med(tam_p2p)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
