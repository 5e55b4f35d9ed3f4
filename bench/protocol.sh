#!/bin/sh
# scikit-learn's GaussianProcessRegressor on the paper's protocol, on exactly the rows
# `tamcal paper` uses: `tamcal simulate --samples 96 --seed S` for S in FIRST ..
# FIRST + COUNT − 1, first 80 rows train, last 16 test.
#   bench/protocol.sh [FIRST [COUNT]]      (default: seeds 1-10, as `tamcal paper`)
# Prints scikit-learn's median held-out RMSE, to set beside the `gpr` rows of
# `cargo run --release -- paper --seed FIRST --seeds COUNT`.
set -eu
cd "$(dirname "$0")/.."
. bench/venv.sh
cargo build --release -q
target/bench-venv/bin/python bench/sklearn_protocol.py target/release/tamcal "${1:-1}" "${2:-10}"
