#!/usr/bin/env bash
# Create (or reuse) a scratch virtual environment with ANDES for bench/andes_baseline.py.
#
#   bash bench/andes_setup.sh [VENV_DIR]     # default VENV_DIR: a new mktemp -d directory
#   "$(bash bench/andes_setup.sh DIR | tail -n 1)" bench/andes_baseline.py
#
# Installs the pinned ANDES from PyPI (about 30 s and 750 MB with its dependencies) and runs
# ANDES's one-off code generation (`andes prepare -i`, about 5 s the first time; it writes
# $HOME/.andes/pycode, which is where ANDES looks first). Keep VENV_DIR outside the repo.
# Progress goes to stderr; the last line on stdout is the venv's python.
set -euo pipefail

ANDES_VERSION="${ANDES_VERSION:-2.0.0}"
PYTHON="${PYTHON:-python3}"
VENV="${1:-$(mktemp -d -t andes-venv.XXXXXX)}"

if [[ ! -x "$VENV/bin/python" ]]; then
    echo "creating venv in $VENV" >&2
    "$PYTHON" -m venv "$VENV"
fi

have="$("$VENV/bin/python" -c 'import andes; print(andes.__version__)' 2>/dev/null || true)"
if [[ "$have" != "$ANDES_VERSION" ]]; then
    echo "installing andes==$ANDES_VERSION (found: ${have:-none})" >&2
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check \
        "andes==$ANDES_VERSION" >&2
fi

# Incremental codegen: regenerates only missing or stale models, about 1 s when up to date.
"$VENV/bin/andes" prepare -i >&2

echo "$VENV/bin/python"
