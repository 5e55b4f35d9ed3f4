#!/bin/sh
# Creates target/bench-venv with bench/requirements.txt, and brings it up to date when the
# requirements changed since; run from the repository's root (bench/run.sh and
# bench/protocol.sh source it).
stamp=target/bench-venv/.requirements
if [ ! -x target/bench-venv/bin/python ]; then
    python3 -m venv target/bench-venv
fi
if ! cmp -s bench/requirements.txt "$stamp"; then
    target/bench-venv/bin/pip install -q -r bench/requirements.txt
    cp bench/requirements.txt "$stamp"
fi
