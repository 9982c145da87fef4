#!/usr/bin/env bash
# Set up commgen-swarm on a fresh machine: a virtualenv in .venv with the package (editable),
# its dependencies, the test tools, PettingZoo/Gymnasium (the `env` extra) and the SA-CADRL expert.
# Safe to run again.
#
#   bash scripts/install.sh            # then: .venv/bin/commgen-swarm --help
#
# The expert comes from gym-collision-avoidance==0.0.3, whose declared requirements (TensorFlow,
# moviepy, an old imageio) we do not need: it is installed with --no-deps next to gym==0.26.2
# (listed in pyproject.toml).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}
if ! "$PYTHON" -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else 1)'; then
    echo "commgen-swarm needs Python 3.11 (found $("$PYTHON" --version 2>&1)); set PYTHON=/path/to/python3.11" >&2
    exit 1
fi
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e ".[dev,env]"
.venv/bin/python -m pip install --quiet --no-deps gym-collision-avoidance==0.0.3
# The package writes a small pickle into its own folder on first load: do it now, not mid-run.
.venv/bin/python -c "from commgen_swarm.policies.cadrl import load_value_network; load_value_network()"
echo "commgen-swarm installed in .venv ($(.venv/bin/python -c 'import torch, zenoh, rerun; print("torch", torch.__version__, "| rerun", rerun.__version__)'))"
