#!/usr/bin/env bash
# The wheel as a user gets it (issue #15): build it from a copy of the checkout, install it
# NON-editable into a fresh venv (dependencies from PyPI), and from a directory outside the
# checkout run --version, a short demo with a log, and every `latctl log VERB` on that log.
# Core install first (no extras: `latctl log plot` must name the plot extra), then [plot].
# LOWEST=1: the dependencies at the lowest versions pyproject.toml declares (uv pip install
# --resolution lowest-direct, uv from PyPI), to check that the declared lower bounds are true.
# PY=python3.X picks the interpreter; KEEP=1 keeps the work directory.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
PY=${PY:-python3}
work=$(mktemp -d "${TMPDIR:-/tmp}/latctl-wheel.XXXXXX")
[ "${KEEP:-0}" = 1 ] || trap 'rm -rf "$work"' EXIT
start=$(date +%s)
step() { echo "== wheel smoke ($(( $(date +%s) - start )) s): $*"; }

# A copy of the tracked and new (not ignored) files: the build writes build/ and *.egg-info, and
# must not see .venv or old build output of the checkout.
step "build the wheel"
mkdir -p "$work/src" "$work/dist" "$work/run"
(cd "$repo" && git ls-files -z --cached --others --exclude-standard | xargs -0 -I{} sh -c '[ -e "{}" ] && echo "{}"' \
  | tar -cf - -T -) | tar -xf - -C "$work/src"
"$PY" -m venv "$work/venv"
V="$work/venv/bin"
"$V/python" -m pip install --quiet --upgrade pip
"$V/python" -m pip wheel --quiet --no-deps --wheel-dir "$work/dist" "$work/src"
# install [EXTRA]: the wheel (with EXTRA), non-editable.
if [ "${LOWEST:-0}" = 1 ]; then
  "$V/python" -m pip install --quiet uv
  # lowest-direct lowers only the requirements named on the command line: so name the declared
  # ones (-r pyproject.toml), then add the wheel itself without resolving again.
  install() {
    "$V/uv" pip install --quiet --python "$V/python" --resolution lowest-direct -r "$repo/pyproject.toml" \
      ${1:+--extra "$1"}
    "$V/uv" pip install --quiet --python "$V/python" --no-deps "$whl"
  }
else
  install() { "$V/python" -m pip install --quiet "$whl${1:+[$1]}"; }
fi
whl=$(ls "$work/dist"/latctl-*.whl)
"$V/python" - "$whl" <<'EOF'
import sys, zipfile
names = set(zipfile.ZipFile(sys.argv[1]).namelist())
need = ["latctl/commands/drive.py", "latctl/commands/log.py", "latctl/logtools/mcap_info.py", "dbc/latctl.dbc",
        "dbc/ports/latctl.toml", "dbc/ports/vw-mqb.toml", "dbc/ports/toyota.toml",
        "controllers/data/presets.toml", "controllers/data/vehicle.toml", "vehicle_io/loop.py", "sim/sim_node.py",
        "reference/trajectories.py"]
missing = [n for n in need if n not in names]
assert not missing, f"wheel lacks {missing}"
assert not any(n.startswith(("tests/", "tools/")) for n in names), "tests/ or tools/ in the wheel"
print(f"{sys.argv[1].rsplit('/', 1)[-1]}: {len(names)} files")
EOF

step "install it (core, non-editable$([ "${LOWEST:-0}" = 1 ] && echo ', lowest versions')) and run from $work/run"
install
rm -rf "$work/src"  # nothing of the checkout is left to import from
cd "$work/run"
"$V/python" -c "import latctl, sys; assert latctl.__file__.startswith(sys.prefix), latctl.__file__"
cmp "$("$V/python" -c 'from dbc import contract_path; print(contract_path())')" "$repo/dbc/latctl.dbc"
for m in pymoo dask distributed matplotlib tqdm; do
  if "$V/python" -c "import $m" 2>/dev/null; then echo "core install pulled in $m"; exit 1; fi
done
"$V/latctl" --version
"$V/python" -m latctl --version

step "latctl demo --max-time 5 --log drive.mcap"
"$V/latctl" demo --max-time 5 --log drive.mcap > demo.txt
info=$("$V/latctl" log info drive.mcap)
echo "$info" | head -4
echo "$info" | grep -q "version: $("$V/python" -c 'import importlib.metadata as m; print(m.version("latctl"))')" \
  || { echo "the log does not record the package version"; exit 1; }

step "latctl simulate: LQR (scipy DARE) and MPC (OSQP), which the demo's PID does not use"
"$V/latctl" simulate --controller lqr-1 -t T1 --no-noise
"$V/latctl" simulate --controller nlmpc-3 -t T1 --no-noise

step "every latctl log verb"
"$V/latctl" log info --json drive.mcap > info.json
"$V/latctl" log csv drive.mcap --topic /control/cycle -o cycle.csv
"$V/latctl" log candump drive.mcap drive.log
"$V/latctl" log decode drive.mcap --message STEER_STATUS -o steer.csv
"$V/latctl" log metrics drive.mcap
"$V/latctl" log recover drive.mcap recovered.mcap
set +e
err=$("$V/latctl" log plot drive.mcap -o plots 2>&1 >/dev/null); rc=$?
set -e
if [ "$rc" -ne 2 ] || [ "$(echo "$err" | wc -l)" -ne 1 ] || ! echo "$err" | grep -q "latctl\[plot\]"; then
  echo "log plot without matplotlib: exit $rc, expected one line naming latctl[plot]: $err"; exit 1
fi
echo "$err"
install plot
"$V/latctl" log plot drive.mcap -o plots

step "car ports: without the cars extra one line naming it, with it (Python < 3.13) a short demo"
"$V/latctl" port check latctl
set +e
err=$("$V/latctl" port check vw-mqb 2>&1 >/dev/null); rc=$?
set -e
if [ "$rc" -ne 2 ] || [ "$(echo "$err" | wc -l)" -ne 1 ] || ! echo "$err" | grep -q "latctl\[cars\]"; then
  echo "port check vw-mqb without opendbc: exit $rc, expected one line naming latctl[cars]: $err"; exit 1
fi
echo "$err"
if "$V/python" -c 'import sys; sys.exit(sys.version_info >= (3, 13))'; then
  install cars
  "$V/latctl" port check vw-mqb
  "$V/latctl" demo --port toyota --max-time 3 --no-log > demo_toyota.txt
fi
for f in cycle.csv drive.log steer.csv recovered.mcap plots/drive_map.png plots/drive_signals.png; do
  [ -s "$f" ] || { echo "$f missing or empty"; exit 1; }
done
[ "${LOWEST:-0}" = 1 ] && "$V/python" -m pip list 2>/dev/null | grep -iE "^(numpy|scipy|osqp|python-can|cantools|crccheck|mcap|zstandard|pynmeagps|pymap3d|pyserial|matplotlib) "
step "passed"
