"""Is b_std the error of the corrected magnitude? Held-out rows, seed by seed.

For each seed: `tamcal simulate --samples 600 --seed S [SIMULATE OPTIONS]`, `tamcal fit`
on the training rows with the method and options given, `tamcal apply`, and on the other
rows the share of errors b_corr - b_ref within +-2 b_std (95 % expected where b_std is
right) and the mean of ((b_corr - b_ref) / b_std)^2 (1 expected).

    cargo build --release
    python3 bench/std_coverage.py TRAIN METHOD [FIT OPTIONS ...] [-- SIMULATE OPTIONS ...]

TRAIN is a number of rows (the first TRAIN train, the rest are held out), or `pole:DEG`:
the rows whose true field lies within DEG degrees of the +z axis train, and the rest of
the sphere is held out, as where a sensor was turned through only part of it. TRAIN@F
scores the held-out rows as the same sensor reads them in a field of F (`simulate
--field F` with the same seed: the same attitudes and noise), as a calibration carried
to another place is used.

The README's numbers, seeds 1-8: `300 gpr`, `300 hybrid`, `80 gpr`, `80 hybrid`, and each
with `-- --nonlinear 1e-3`; `pole:60 hybrid`; and for the vector models, `300`, `80`, `40`
and `pole:60` with `ellipsoid`, `linear9` and `cubic`, and with `ellipsoid` and `cubic`
`-- --nonlinear 1e-3`. Only the standard library: no venv needed.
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
    train, method, rest = sys.argv[1], sys.argv[2], sys.argv[3:]
    train, _, test_field = train.partition("@")
    if train.startswith("pole:"):
        cos = math.cos(math.radians(float(train[5:])))

        def trains(_, r):
            t = [float(r[k]) for k in ("tx", "ty", "tz")]
            return t[2] > cos * math.sqrt(sum(v * v for v in t))

    else:

        def trains(i, _):
            return i < int(train)

    cut = rest.index("--") if "--" in rest else len(rest)
    fit_options, simulate_options = rest[:cut], rest[cut + 1 :]
    shares, means = [], []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for seed in SEEDS:
            data, model, out = d / "s.csv", d / "m.json", d / "a.csv"
            run("simulate", "--samples", 600, "--seed", seed, *simulate_options, "-o", data)
            with open(data, newline="") as f:
                lines = [line for line in f if not line.startswith("#")]
            rows = list(csv.DictReader(lines))
            held_out = [not trains(i, r) for i, r in enumerate(rows)]
            training = d / "t.csv"
            training.write_text(lines[0] + "".join(l for l, h in zip(lines[1:], held_out) if not h))
            run("fit", training, "--method", method, *fit_options, "-o", model)
            if test_field:
                data = d / "elsewhere.csv"
                field = ["--field", test_field]
                run("simulate", "--samples", 600, "--seed", seed, *simulate_options, *field, "-o", data)
            run("apply", model, data, "-o", out)
            with open(out, newline="") as f:
                rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
            scored = [r for r, h in zip(rows, held_out) if h]
            errors = [float(r["b_corr"]) - float(r["b_ref"]) for r in scored]
            z = [e / float(r["b_std"]) for e, r in zip(errors, scored)]
            rmse = math.sqrt(sum(e * e for e in errors) / len(errors))
            share = sum(abs(v) <= 2 for v in z) / len(z)
            mean_z2 = sum(v * v for v in z) / len(z)
            shares.append(share)
            means.append(mean_z2)
            print(
                f"seed {seed}: {100 * share:.0f} % within +-2 b_std, mean z^2 {mean_z2:.2f},"
                f" held-out RMSE {rmse:.3g}"
            )
    print(
        f"seeds {SEEDS.start}-{SEEDS.stop - 1}: {100 * min(shares):.0f}-{100 * max(shares):.0f} %"
        f" within +-2 b_std, mean z^2 {min(means):.2f}-{max(means):.2f}"
    )


if __name__ == "__main__":
    main()
