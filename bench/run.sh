#!/bin/sh
# Measures tamcal against scikit-learn on this machine, on the same simulated data:
#   bench/run.sh [RESTARTS]
# Installs scikit-learn into target/bench-venv (from bench/requirements.txt), runs
# `tamcal bench` for the exact fits, bench/sklearn_bench.py on the same data (and the
# paired n = 96 rounds), then `tamcal bench` for the sparse fit and apply; results go to
# target/bench/.
set -eu
cd "$(dirname "$0")/.."
restarts=${1:-0}
out=target/bench
mkdir -p "$out"
. bench/venv.sh
# The exact fits on both sides first, then the sparse fit and the apply timings: apply
# writes ~700 MB, and scikit-learn timed while the disk flushes them ran 1.6x slower.
# Built first and then run directly, so that nothing of cargo's runs beside the timings.
cargo build --release -q
tamcal=target/release/tamcal
"$tamcal" bench --json --restarts "$restarts" --data-dir "$out/data" \
    --sparse-n 0 --apply-rows 0 > "$out/tamcal.json"
# scikit-learn on the same data; then n = 96 again in seven alternating rounds (tamcal,
# scikit-learn, tamcal, ...): the machine's speed drifts by up to 2x over minutes, and a
# ratio of two timings taken seconds apart sees the same drift on both sides.
target/bench-venv/bin/python bench/sklearn_bench.py "$out/data" "$out/tamcal.json" --restarts "$restarts" \
    --paired 7 "$tamcal" > "$out/sklearn.json"
"$tamcal" bench --json --exact 0 > "$out/tamcal-sparse-apply.json"
cat "$out/tamcal.json" "$out/sklearn.json" "$out/tamcal-sparse-apply.json"
