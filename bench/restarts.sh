#!/bin/sh
# What an exact fit's random restarts find above RESTARTS_LIMIT (500 rows), where tamcal
# makes none by default:
#   bench/restarts.sh            # about 20 minutes on 2 cores
# Every fit runs with --restarts 2, so four starts: the data-driven one, the kernel's own
# values and two random ones. One line per fit: the case, the fit's time, the better log
# likelihood of the two default starts, the best of all four, and each start's. The last
# lines give the largest gain of a random restart over the default starts, over the
# bounded fits and over gpr without a noise bound (--sensor-noise 0). Files go to
# target/bench/restarts/. The hybrids get --inducing 100000, more points than rows, which
# asks for the exact GP: in a steady field a hybrid's GP is sparse above 1000 rows.
set -eu
cd "$(dirname "$0")/.."
cargo build --release -q
tamcal=$PWD/target/release/tamcal
real=$PWD/../shared/data/real
out=target/bench/restarts
mkdir -p "$out"
cd "$out"
: > fits.txt
seconds() { date +%s.%N; }
fit() { # label, then fit's arguments
    label=$1
    shift
    t0=$(seconds)
    "$tamcal" fit "$@" --restarts 2 -o model.json -q
    t1=$(seconds)
    python3 - "$label" "$t0" "$t1" >> fits.txt << 'EOF'
import json, sys
label, t0, t1 = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
gp = json.load(open("model.json"))["params"]["gp"]
lml = (gp.get("exact") or gp["sparse"])["optimization"]["start_lml"]
default = max(v for v in lml[:2] if v is not None)
best = max(v for v in lml if v is not None)
shown = " ".join("-" if v is None else f"{v:.4f}" for v in lml)
print(f"{label} | {t1 - t0:.1f} s | default {default:.4f} all {best:.4f} | {shown}")
EOF
    tail -n 1 fits.txt
}
for n in 500 1000 2000; do
    for k3 in 0 1e-3; do
        for seed in 1 2 3 4 5 6; do
            "$tamcal" simulate --samples "$n" --seed "$seed" --nonlinear "$k3" -o sim.csv -q
            fit "n $n K3 $k3 seed $seed gpr" sim.csv --method gpr
            fit "n $n K3 $k3 seed $seed hybrid" sim.csv --method hybrid --inducing 100000
        done
    done
done
for k3 in 0 1e-3; do
    for seed in 1 2 3; do
        "$tamcal" simulate --samples 1200 --seed "$seed" --nonlinear "$k3" -o sim.csv -q
        for kernel in matern52 rq; do
            fit "n 1200 K3 $k3 seed $seed gpr $kernel" sim.csv --method gpr --kernel "$kernel"
        done
        for kernel in rbf matern32; do
            fit "n 1200 K3 $k3 seed $seed hybrid $kernel" sim.csv --method hybrid --kernel "$kernel" \
                --inducing 100000
        done
        fit "n 1200 K3 $k3 seed $seed gpr unbounded" sim.csv --method gpr --sensor-noise 0
    done
done
for file in hmc5883l-full-sphere hmc5883l-tilt-sphere; do
    for rows in :1500 1500:3000; do
        fit "$file $rows hybrid" "$real/$file.csv" --rows "$rows" --method hybrid --inducing 100000
        fit "$file $rows gpr --field 0.53" "$real/$file.csv" --rows "$rows" --method gpr --field 0.53
    done
done
python3 - << 'EOF'
for unbounded in (False, True):
    gains = []
    for line in open("fits.txt"):
        if ("unbounded" in line) != unbounded:
            continue
        default, best = (float(w) for w in line.split("|")[2].split()[1::2])
        gains.append(best - default)
    higher = sum(g > 0.01 for g in gains)
    kind = "gpr without a noise bound" if unbounded else "bounded gpr and hybrid"
    print(f"{kind}: {len(gains)} fits, largest gain of a restart {max(gains):.4f}, above 0.01 in {higher}")
EOF
