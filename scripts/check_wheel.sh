#!/usr/bin/env bash
# Check that the package installs cleanly from its wheel: build the wheel, install it (--no-deps)
# into a fresh virtualenv that borrows .venv's dependencies (its site-packages on the path: the
# pinned torch==2.13.0 CPU and the rest, nothing downloaded), then from a folder outside the
# repository check that only `commgen_swarm` was installed (no top-level world/agents/training)
# and that the main command works with the shipped checkpoint and scenarios found as package data.
#
#   bash scripts/check_wheel.sh          # after scripts/install.sh
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$(pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# built from a copy of the files git knows (tracked, or new and not ignored): no stale build/ folder
# and no ignored local file can slip into the wheel
mkdir "$work/src"
git ls-files -z --cached --others --exclude-standard | xargs -0 -I{} sh -c '[ -e "{}" ] && printf "%s\0" "{}"' \
    | tar --null -cf - -T - | tar -xf - -C "$work/src"
.venv/bin/python -m pip wheel --quiet --no-deps --wheel-dir "$work/dist" "$work/src" 2>"$work/build.log" \
    || { cat "$work/build.log" >&2; exit 1; }
wheel=$(ls "$work"/dist/commgen_swarm-*.whl)
python_bin=$(.venv/bin/python -c 'import sys; print(sys._base_executable)')
"$python_bin" -m venv "$work/venv"
site=$("$work/venv/bin/python" -c 'import sysconfig; print(sysconfig.get_path("purelib"))')
deps=$(.venv/bin/python -c 'import sysconfig; print(sysconfig.get_path("purelib"))')
echo "$deps" > "$site/_commgen_check_deps.pth"   # the dependencies, not the editable install
"$work/venv/bin/python" -m pip install --quiet --no-deps --no-index "$wheel"

cd "$work"
py="$work/venv/bin/python"
for top in world agents training checkpoints scenarios; do
    if "$py" -c "import $top" 2>/dev/null; then
        echo "check_wheel: a top-level '$top' is importable from the wheel install" >&2
        exit 1
    fi
done
"$py" - "$repo" <<'PY'
import sys
import commgen_swarm, commgen_swarm.world.launcher, commgen_swarm.agents.adapters, commgen_swarm.training.reproduce
from commgen_swarm.resources import shipped_checkpoint, shipped_scenario
repo = sys.argv[1]
for path in (commgen_swarm.__file__, str(shipped_checkpoint()), str(shipped_scenario("random_4.yaml"))):
    assert not path.startswith(repo) and "site-packages" in path, path
print("check_wheel: installed from", commgen_swarm.__file__)
PY
"$work/venv/bin/commgen-swarm" eval --help > /dev/null
"$work/venv/bin/commgen-swarm" eval scenarios/diagonal_swap_4.yaml --episodes 1 --workers 1 --quiet \
    --json "$work/eval.json"
"$py" -c "import json, sys; rows = json.load(open('$work/eval.json'))['rows']; print('check_wheel: shipped checkpoint, diagonal swap success', rows[0]['success']); sys.exit(rows[0]['success'] != 1.0)"
echo "check_wheel: ok"
