#!/bin/sh
# Creates target/bench-venv with bench/requirements.txt unless it exists; run from the
# repository's root (bench/run.sh and bench/protocol.sh source it).
if [ ! -x target/bench-venv/bin/python ]; then
    python3 -m venv target/bench-venv
    target/bench-venv/bin/pip install -q -r bench/requirements.txt
fi
