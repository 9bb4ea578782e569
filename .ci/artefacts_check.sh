#!/usr/bin/env bash
# The built artefacts work: the sdist carries what a packager needs to run the suite, the wheel
# carries the package data (profiles, templates, findings.toml) and installs into a fresh
# environment where a short end-to-end run works, far from the source tree.
# Usage: bash .ci/artefacts_check.sh DIST_DIR VENV_DIR PYTHON
set -euo pipefail
dist="$1" venv="$2" python="$3"
sdist=("$dist"/coalform-*.tar.gz) wheel=("$dist"/coalform-*.whl)
[ -f "${sdist[0]}" ] && [ -f "${wheel[0]}" ] || { echo "no sdist or wheel in $dist" >&2; exit 1; }
listing="$(tar -tzf "${sdist[0]}")"
for need in pyproject.toml README.md mkdocs.yml tests/conftest.py tests/test_ci.py docs/index.md \
    examples/coalform-greedy/pyproject.toml benchmarks src/coalform/experiments/profiles/quick.toml; do
    grep -q "^coalform-[^/]*/$need" <<<"$listing" || { echo "sdist lacks $need" >&2; exit 1; }
done
wlisting="$("$python" -m zipfile -l "${wheel[0]}")"
for need in coalform/experiments/profiles/quick.toml coalform/analysis/findings.toml \
    coalform/analysis/templates/ coalform/py.typed; do
    grep -q "$need" <<<"$wlisting" || { echo "wheel lacks $need" >&2; exit 1; }
done
"$python" -m venv "$venv"
"$venv/bin/pip" install --quiet "${wheel[0]}"
run="$(mktemp -d)"
trap 'rm -rf "$run"' EXIT
cd "$run"  # not the source tree: only the installed wheel can be imported
cat > tiny.toml <<'TOML'
name = "tiny"
base_seed = 3
instances = 1
robots = [10]
percent_tasks = [50]
compositions = [[1, 1], [3, 2]]
time_limit = "30s"

[[algorithms]]
name = "sda-m"

[[algorithms]]
name = "service-flow"
TOML
cf="$venv/bin/coalform"
"$cf" generate --robots 20 --percent-tasks 10 --service-types 3 --services-per-robot 2 \
    --seed 1 -o mission.json
"$cf" solve mission.json --algorithm service-flow --json > solved.json
"$venv/bin/python" -c 'import json,sys; r=json.load(open("solved.json")); sys.exit(0 if r["success"] else 1)'
"$cf" experiment run tiny.toml --db tiny.db
"$cf" report --db tiny.db -o report
test -s report/index.html
echo "wheel: generate, solve, experiment run, report: ok"
