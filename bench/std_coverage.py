"""Is b_std the error of the corrected magnitude? Held-out rows, seed by seed.

For each seed: `tamcal simulate --samples 600 --seed S [SIMULATE OPTIONS]`, `tamcal fit
--rows :TRAIN` with the method and options given, `tamcal apply`, and on the rows after
TRAIN the share of errors b_corr - b_ref within +-2 b_std (95 % expected where b_std is
right) and the mean of ((b_corr - b_ref) / b_std)^2 (1 expected).

    cargo build --release
    python3 bench/std_coverage.py TRAIN METHOD [FIT OPTIONS ...] [-- SIMULATE OPTIONS ...]

The README's numbers, seeds 1-8: `300 gpr`, `300 hybrid`, `80 gpr`, `80 hybrid`, and each
with `-- --nonlinear 1e-3`. Only the standard library: no venv needed.
"""

import csv
import math
import subprocess
import sys
import tempfile
from pathlib import Path

TAMCAL = Path(__file__).resolve().parent.parent / "target" / "release" / "tamcal"
SEEDS = range(1, 9)


def run(*args):
    subprocess.run([str(TAMCAL), *map(str, args), "-q"], check=True)


def main():
    train, method, rest = int(sys.argv[1]), sys.argv[2], sys.argv[3:]
    cut = rest.index("--") if "--" in rest else len(rest)
    fit_options, simulate_options = rest[:cut], rest[cut + 1 :]
    shares, means = [], []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for seed in SEEDS:
            data, model, out = d / "s.csv", d / "m.json", d / "a.csv"
            run("simulate", "--samples", 600, "--seed", seed, *simulate_options, "-o", data)
            run("fit", data, "--method", method, "--rows", f":{train}", *fit_options, "-o", model)
            run("apply", model, data, "-o", out)
            with open(out, newline="") as f:
                rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
            z = [
                (float(r["b_corr"]) - float(r["b_ref"])) / float(r["b_std"])
                for r in rows[train:]
            ]
            share = sum(abs(v) <= 2 for v in z) / len(z)
            mean_z2 = sum(v * v for v in z) / len(z)
            shares.append(share)
            means.append(mean_z2)
            print(f"seed {seed}: {100 * share:.0f} % within +-2 b_std, mean z^2 {mean_z2:.2f}")
    print(
        f"seeds {SEEDS.start}-{SEEDS.stop - 1}: {100 * min(shares):.0f}-{100 * max(shares):.0f} %"
        f" within +-2 b_std, mean z^2 {min(means):.2f}-{max(means):.2f}"
    )


if __name__ == "__main__":
    main()
