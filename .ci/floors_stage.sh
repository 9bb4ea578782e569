#!/usr/bin/env bash
# The declared floors: a fresh environment with every `>=` bound of pyproject.toml pinned
# (.ci/floors.py, the test and swarm extras included), checked to hold exactly those versions,
# then the whole suite. Run from a copy of the tree, so that it can run beside the other stages.
# Usage: bash .ci/floors_stage.sh WORK_DIR PYTHON
set -euo pipefail
work="$1" python="$2"
"$python" .ci/floors.py test swarm > "$work/floors.txt"
sed 's/^/    /' "$work/floors.txt"
"$python" -m venv "$work/floors"
# shellcheck disable=SC1091
. "$work/floors/bin/activate"
pip install --quiet -c "$work/floors.txt" ".[test,swarm]"
python .ci/floors_check.py "$work/floors.txt"
python -m pytest -q -p no:cacheprovider
