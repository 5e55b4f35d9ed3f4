#!/bin/sh
# Measures tamcal against scikit-learn on this machine, on the same simulated data:
#   bench/run.sh [RESTARTS]
# Installs scikit-learn into target/bench-venv (from bench/requirements.txt), runs
# `tamcal bench`, then bench/sklearn_bench.py; results go to target/bench/.
set -eu
cd "$(dirname "$0")/.."
restarts=${1:-0}
out=target/bench
mkdir -p "$out"
if [ ! -x target/bench-venv/bin/python ]; then
    python3 -m venv target/bench-venv
    target/bench-venv/bin/pip install -q -r bench/requirements.txt
fi
cargo run --release -q -- bench --json --restarts "$restarts" --data-dir "$out/data" > "$out/tamcal.json"
target/bench-venv/bin/python bench/sklearn_bench.py "$out/data" "$out/tamcal.json" --restarts "$restarts" > "$out/sklearn.json"
cat "$out/tamcal.json" "$out/sklearn.json"
