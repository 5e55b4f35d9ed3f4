"""Gross errors in a recording: does `fit` say so, and does `fit --robust` survive them?

Writes 60 random files without a reference (60-1 500 rows, full or upper half sphere,
any units, AR(1) noise up to 2 % of the field, a third of them with heavy-tailed noise
on top, linear or cubic sensors), half of them with 1 to n/50 gross errors: readings
doubled, tripled, negated, ten times too large, zero, or moved by 1-5 times the field
on one axis. For each file it fits `--method ellipsoid` and notes whether the warning
about readings far off the ellipsoid was given; for each spiked file it also fits with
`--robust` and scores that model, and the plain fit of the same file without its
spikes, on the clean file (RMSE of |B| against the true field), and prints the ratios.

    sh bench/venv.sh && cargo build --release
    target/bench-venv/bin/python bench/spikes.py SEED [path/to/tamcal]
"""

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

seed = int(sys.argv[1]) if len(sys.argv) > 1 else 1
tamcal = sys.argv[2] if len(sys.argv) > 2 else "target/release/tamcal"
rng = np.random.default_rng(seed)
work = Path(tempfile.mkdtemp(prefix="tamcal-spikes-"))


def run(*args):
    return subprocess.run([tamcal, *args], capture_output=True, text=True)


def write(path, m):
    np.savetxt(path, m, delimiter=",", header="bx,by,bz", comments="")


def rmse(model, data, field):
    out = run("-q", "evaluate", str(model), str(data), "--field", repr(field), "--json")
    return json.loads(out.stdout)["after"]["rmse"]


counts = {}
robust_failed, ratios, clean_refused = [], [], []
for k in range(60):
    n = int(rng.integers(60, 1500))
    rho = float(rng.choice([0.0, 0.5, 0.9]))
    half = rng.random() < 0.5
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    if half:
        d[:, 2] = np.abs(d[:, 2])
    field = float(rng.choice([50000, 48, 0.5, 1000]))
    a = np.eye(3) + 0.1 * rng.normal(size=(3, 3))
    b = 0.3 * field * rng.normal(size=3)
    sigma = field * rng.uniform(1e-4, 2e-2)
    e = np.zeros(3)
    noise = np.zeros((n, 3))
    for i in range(n):
        e = rho * e + np.sqrt(1 - rho**2) * rng.normal(size=3)
        noise[i] = e * sigma
    k3 = float(rng.choice([0, 1e-3, 2e-2]))
    m = (field * d) @ a.T + b + k3 * field * d**3 + noise
    heavy = rng.random() < 0.3
    if heavy:
        m += 3 * sigma * rng.standard_t(3, size=(n, 3))
    spiked = rng.random() < 0.5
    clean = m.copy()
    if spiked:
        for i in rng.choice(n, int(rng.integers(1, max(2, n // 50))), replace=False):
            kind = rng.integers(0, 3)
            if kind == 0:
                m[i] *= rng.choice([2.0, 3.0, -1.0, 10.0])
            elif kind == 1:
                m[i, rng.integers(0, 3)] += rng.choice([-1, 1]) * field * rng.uniform(1, 5)
            else:
                m[i] = 0.0
    data, clean_data = work / "data.csv", work / "clean.csv"
    write(data, m)
    plain = run("fit", str(data), "--method", "ellipsoid", "-o", str(work / "plain.json"))
    warned = "far off the ellipsoid" in plain.stderr
    kind = (f"{'warned' if warned else 'silent'} on {'spiked' if spiked else 'clean'}"
            f"{', heavy-tailed' if heavy else ''}")
    counts[kind] = counts.get(kind, 0) + 1
    if not spiked:
        continue
    robust = run("fit", str(data), "--method", "ellipsoid", "--robust", "-o",
                 str(work / "robust.json"))
    if robust.returncode != 0:
        kept = work / f"failed-{k}.csv"
        write(kept, m)
        robust_failed.append((str(kept), n, "half" if half else "full",
                              robust.stderr.strip()[:120]))
        continue
    write(clean_data, clean)
    plain_clean = run("-q", "fit", str(clean_data), "--method", "ellipsoid", "-o",
                      str(work / "clean.json"))
    if plain_clean.returncode != 0:
        # Nothing to compare with: the file is too noisy for its coverage even unspiked.
        clean_refused.append((k, plain_clean.stderr.strip()[:100]))
        continue
    ratio = rmse(work / "robust.json", clean_data, field) / rmse(
        work / "clean.json", clean_data, field)
    if ratio > 1.5:
        write(work / f"off-{k}.csv", m)
        write(work / f"off-{k}-clean.csv", clean)
        print(f"file {k}: the robust fit scores {ratio:.3g} times the clean one's: {work}/off-{k}.csv")
    ratios.append(ratio)

print(json.dumps(dict(sorted(counts.items()))))
print(f"--robust failed on {len(robust_failed)} of {len(robust_failed) + len(ratios)} spiked files")
for f in robust_failed:
    print("  ", f)
for k, why in clean_refused:
    print(f"file {k}: its plain fit without the spikes was refused: {why}")
print("robust fit's RMSE over the clean file's plain fit:",
      " ".join(f"{r:.3f}" for r in sorted(ratios)))
