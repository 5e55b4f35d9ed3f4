"""Which base does the hybrid choose, and what does the choice do in another field?

For each seed k: a random sensor (offset up to 5 % of the field, scale 0.9-1.1,
non-orthogonality up to 0.03, K3 in {0, 0, 1e-3, 5e-3, -3e-3}, sigma in {0.3, 1, 3,
10} nT), simulated by `tamcal simulate` at 50 000 nT or (three times in ten) in
45 000-55 000 nT; 400 test rows of other seeds at 50 000 and at 45 000 nT. It fits
ellipsoid, cubic, hybrid (the base it chooses), hybrid --base ellipsoid and hybrid --base
cubic, and prints, one JSON line per seed, each one's held-out RMSE over sigma in both
fields, the base the hybrid took, and the cubic fit's F and share; then a summary.

    sh bench/venv.sh && cargo build --release
    target/bench-venv/bin/python bench/base_choice.py MODE FIRST COUNT [path/to/tamcal]

MODE: `rows` (40-600 training rows), `few` (20-40 rows), or `robust` (60-600 rows
at 50 000 nT with 1 to n/50 gross errors, a third with t3 noise on top, every fit
--robust). The README's numbers: `rows 1 200`, `rows 201 200`, `few 401 200`,
`robust 1 160`.
"""

import json
import random
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

mode, first, count = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
tamcal = sys.argv[4] if len(sys.argv) > 4 else "target/release/tamcal"
if mode not in ("rows", "few", "robust"):
    sys.exit("MODE is rows, few or robust")
work = Path(tempfile.mkdtemp(prefix="tamcal-base-"))
FIELD = 50000
FITS = [
    ("ellipsoid", ["--method", "ellipsoid"]),
    ("cubic", ["--method", "cubic"]),
    ("hybrid", ["--method", "hybrid"]),
    ("hybrid-ellipsoid", ["--method", "hybrid", "--base", "ellipsoid"]),
    ("hybrid-cubic", ["--method", "hybrid", "--base", "cubic"]),
]


def run(*args):
    return subprocess.run([tamcal, *args], capture_output=True, text=True)


def spoil(path, n, sigma, heavy, rng):
    """Gross errors and, where `heavy`, t3 noise on top, in place."""
    lines = path.read_text().splitlines()
    comments = [l for l in lines if l.startswith("#")]
    body = [l for l in lines if not l.startswith("#")]
    d = np.array([[float(v) for v in l.split(",")] for l in body[1:]])
    if heavy:
        d[:, :3] += sigma * rng.standard_t(3, size=(n, 3))
    spikes = int(rng.integers(1, max(2, n // 50) + 1))
    for i in rng.choice(n, spikes, replace=False):
        kind = rng.integers(0, 5)
        if kind < 4:
            d[i, :3] *= [2, 3, -1, 10][kind]
        else:
            d[i, int(rng.integers(0, 3))] += FIELD * rng.uniform(1, 5)
    rows = [",".join(repr(float(v)) for v in row) for row in d]
    path.write_text("\n".join(comments + [body[0]] + rows) + "\n")
    return spikes


results = []
for k in range(first, first + count):
    r = random.Random(k)
    if mode == "robust":
        n = r.choice([60, 96, 200, 600])
    else:
        n = r.choice([40, 60, 96, 200, 600] if mode == "rows" else [20, 25, 30, 40])
    sigma = r.choice([0.3, 1, 3, 10])
    offset = ",".join(str(round(r.uniform(-0.05, 0.05) * FIELD, 1)) for _ in range(3))
    scale = ",".join(str(round(r.uniform(0.9, 1.1), 4)) for _ in range(3))
    nonorth = ",".join(str(round(r.uniform(-0.03, 0.03), 4)) for _ in range(3))
    k3 = r.choice([0, 0, 1e-3, 5e-3, -3e-3])
    sensor = ["--offset", offset, "--scale", scale, "--nonorth", nonorth]
    sensor += ["--nonlinear", str(k3), "--noise", str(sigma)]
    vary = mode != "robust" and r.random() < 0.3
    field = ["--field-range", "45000:55000"] if vary else ["--field", str(FIELD)]
    train, tests = work / "train.csv", [work / "test50.csv", work / "test45.csv"]
    run("simulate", "--samples", str(n), "--seed", str(k), "-o", str(train), "-q", *sensor, *field)
    for t, (f, s) in zip(tests, [(FIELD, 100000), (45000, 200000)]):
        run("simulate", "--samples", "400", "--seed", str(k + s), "-o", str(t), "-q", *sensor,
            "--field", str(f))
    line = {"k": k, "n": n, "sigma": sigma, "k3": k3, "vary": vary}
    robust = []
    if mode == "robust":
        line["heavy"] = r.random() < 1 / 3
        line["spikes"] = spoil(train, n, sigma, line["heavy"], np.random.default_rng(k))
        robust = ["--robust"]
    model = work / "m.json"
    for name, args in FITS:
        p = run("fit", str(train), "-o", str(model), "-q", *args, *robust)
        if p.returncode != 0:
            line[name] = "error: " + p.stderr.strip()[:150]
            continue
        params = json.loads(model.read_text())["params"]
        if name == "cubic":
            line["F"], line["share"] = params.get("f_statistic"), params.get("cubic_share")
        if name == "hybrid":
            line["base"] = params["base_method"]
        scores = []
        for t in tests:
            q = run("evaluate", str(model), str(t), "--json")
            scores.append(round(json.loads(q.stdout)["after"]["rmse"] / sigma, 3))
        line[name] = scores
    print(json.dumps(line), flush=True)
    results.append(line)

print("\nmedian held-out RMSE / sigma at 50 000 / 45 000 nT (worst), and how often the hybrid took cubic")
for kind in ("linear", "cubic"):
    for field in (False, True):
        group = [x for x in results if (x["k3"] == 0) == (kind == "linear") and x["vary"] == field]
        group = [x for x in group if all(isinstance(x.get(f), list) for f, _ in FITS)]
        if not group:
            continue
        took = sum(x.get("base") == "cubic" for x in group)
        where = "varying field" if field else "steady field"
        print(f"{kind} sensors, {where}: {len(group)}, cubic base on {took}")
        for name, _ in FITS:
            v = [x[name] for x in group]
            a, b = statistics.median(s[0] for s in v), statistics.median(s[1] for s in v)
            print(f"  {name:17} {a:6.2f} / {b:6.2f}  ({max(s[0] for s in v):.2f} / {max(s[1] for s in v):.2f})")
