#!/usr/bin/env bash
# Mutation testing (mutmut 3) of one module against the fast unit tests that exercise it (issue #17).
#
#   tools/mutation.sh vehicle_io/monitors.py tests/vehicle_io/test_monitors.py
#
# mutmut reads its configuration from ./pyproject.toml; to leave the project's pyproject alone (and let
# several modules be tested without sharing one [tool.mutmut] table) each run is done in a fresh scratch
# copy of the worktree, out/mutation/<module>/ (out/ is git-ignored), with its own configuration. The
# mutants are written to out/mutation/<module>/mutants/ and imported from there: mutmut puts that
# directory first on sys.path, ahead of PYTHONPATH and of an editable install of latctl elsewhere.
# The score is (killed + timeout) / (total - skipped), as mutmut's badge computes it.
#
# Environment: MUTMUT (default: .venv/bin/mutmut if there, else mutmut on PATH; `make setup` installs it),
# MUTATION_JOBS (mutants run in parallel, default 1), MUTATION_K (a pytest -k expression: leave out slow tests,
# e.g. "not cli" for the subprocess tests of a test file).
# Afterwards: cd out/mutation/<module> && mutmut show <mutant name> (the diff of one survivor).
set -euo pipefail

if [ "$#" -lt 2 ]; then
    echo "usage: tools/mutation.sh MODULE.py TEST_FILE... (e.g. vehicle_io/monitors.py tests/vehicle_io/test_monitors.py)" >&2
    exit 2
fi
module=$1
shift
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
[ -f "$module" ] || { echo "mutation.sh: no module $module" >&2; exit 2; }
for t in "$@"; do [ -f "$t" ] || { echo "mutation.sh: no test file $t" >&2; exit 2; }; done
default_mutmut=mutmut
[ -x .venv/bin/mutmut ] && default_mutmut=$root/.venv/bin/mutmut
mutmut=${MUTMUT:-$default_mutmut}
jobs=${MUTATION_JOBS:-1}

name=$(echo "${module%.py}" | tr / .)
work=out/mutation/$name
rm -rf "$work"  # mutmut reuses what is already in mutants/: start from the worktree as it is now
mkdir -p "$work"
cp -r controllers reference vehicle_io sim latctl dbc tests "$work"/
find "$work" -name __pycache__ -prune -exec rm -rf {} +

package=${module%%/*}
others=()
for d in controllers reference vehicle_io sim latctl dbc; do [ "$d" = "$package" ] || others+=("\"$d\""); done
tests=$(printf '"%s", ' "$@")
{
    echo "# written by tools/mutation.sh"
    echo "[tool.pytest.ini_options]"
    echo "addopts = \"-q -p no:cacheprovider\""
    echo "[tool.mutmut]"
    echo "source_paths = [\"$package\"]"
    echo "only_mutate = [\"$module\"]"
    echo "also_copy = [$(IFS=,; echo "${others[*]}")]"
    echo "pytest_add_cli_args_test_selection = [${tests%, }]"
    if [ -n "${MUTATION_K:-}" ]; then echo "pytest_add_cli_args = [\"-k\", \"$MUTATION_K\"]"; fi
} >"$work/pyproject.toml"

cd "$work"
# Only the scratch copy on the path: the mutants/ copy is then the one the tests import.
export PYTHONPATH=
"$mutmut" run --max-children "$jobs"
"$mutmut" export-cicd-stats >/dev/null
"$mutmut" results >results.txt || true
python3 - <<'EOF'
import json
s = json.load(open("mutants/mutmut-cicd-stats.json"))
tested = s["total"] - s["skipped"]
score = 100.0 * (s["killed"] + s["timeout"]) / tested if tested else 0.0
print(f"mutation score {score:.1f} % ({s['killed']} killed, {s['timeout']} timeout, {s['survived']} survived, "
      f"{s['no_tests']} without tests, {s['suspicious']} suspicious, {s['segfault']} segfault, of {tested})")
EOF
echo "surviving mutants: $PWD/results.txt"
cat results.txt
