#!/bin/sh
# What moving the sparse GP's inducing points (`fit --optimize-inducing`) buys, on
# simulated non-linear sensors in a varying field, scored on rows it was not fitted on:
#   bench/inducing.sh
# Prints one line per case: training rows, seed, inducing points, held-out RMSE with the
# points fixed and moved, and the two fit times. Files go to target/bench/inducing/.
set -eu
cd "$(dirname "$0")/.."
cargo build --release -q
tamcal=$PWD/target/release/tamcal
out=target/bench/inducing
mkdir -p "$out"
cd "$out"
sensor="--nonlinear 0.02 --field-range 45000:55000"
sim() { "$tamcal" simulate --samples "$1" --seed "$2" $sensor -o "$3" 2> /dev/null; }
rmse() {
    "$tamcal" evaluate "$1" "$2" --json |
        sed -n '/"after"/,/}/s/.*"rmse": \([^,]*\),.*/\1/p'
}
seconds() { date +%s.%N; }
elapsed() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.3f", b - a }'; }
case_() { # rows seed inducing test-file
    sim "$1" "$2" train.csv
    t0=$(seconds)
    "$tamcal" fit train.csv --method gpr --inducing "$3" -o fixed.json 2> /dev/null
    t1=$(seconds)
    "$tamcal" fit train.csv --method gpr --inducing "$3" --optimize-inducing -o moved.json 2> /dev/null
    t2=$(seconds)
    echo "rows $1 seed $2 m $3: RMSE $(rmse fixed.json "$4") -> $(rmse moved.json "$4"), fit $(elapsed "$t0" "$t1") s -> $(elapsed "$t1" "$t2") s"
}
sim 400 6 test.csv
for seed in 5 7 9; do case_ 1000 "$seed" 16 test.csv; done
case_ 3000 11 16 test.csv
case_ 3000 11 64 test.csv
sim 20000 22 test_large.csv
case_ 100000 21 256 test_large.csv
