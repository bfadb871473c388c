"""Fuzzing the user-supplied files: path CSVs (Trajectory.from_csv), vehicle TOML
(VehicleParams.from_toml) and presets TOML (controllers.registry.load_setups). Whatever the text,
the result is a valid object or a ValueError/KeyError with a one-line message; nothing else escapes.
"""

from __future__ import annotations

import math
import os
import tempfile
from importlib import resources

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controllers.family_params import MAX_HP
from controllers.registry import load_setups
from controllers.vehicle_params import VehicleParams
from reference.trajectories import (
    CHORD_TOLERANCE,
    MAX_CLOSING_GAP_M,
    MAX_DURATION_S,
    MAX_KAPPA_1PM,
    MAX_LAT_ACCEL_MPS2,
    MAX_SPEED_MPS,
    SpeedLimits,
    Straight,
    Trajectory,
    Turn,
    build_path,
    speed_profile,
)
from sim.faults import COUNTER_MODULUS, MAX_CAN_FRAMES_PER_S, MAX_NMEA_GARBAGE_BYTES, load_faults, parse_fault

SETTINGS = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])

_path = build_path([Straight(10.0), Turn(30.0, 20.0, 4.0), Straight(0.0)], 30.0, spacing_m=2.0)
_TRAJ = Trajectory("fz", "fuzz", _path, speed_profile(_path, SpeedLimits(5.0, 1.0, 1.0, 2.0)),
                   SpeedLimits(5.0, 1.0, 1.0, 2.0))
_fd, _name = tempfile.mkstemp(suffix=".csv")
os.close(_fd)
_TRAJ.to_csv(_name)
with open(_name) as _f:
    VALID_CSV = _f.read()
os.unlink(_name)
VALID_VEHICLE = resources.files("controllers").joinpath("data/vehicle.toml").read_text()
VALID_PRESETS = resources.files("controllers").joinpath("data/presets.toml").read_text()

TOKENS = st.sampled_from(["nan", "inf", "-inf", "", " ", "1e999", "-1", "0", "abc", ",", "#", "=", "\t", "\x00",
                          "closed=1", "origin_lat_deg=95", "name=x y", "s", "1,2", "\n", "\r", "\u2028", "é", "[",
                          "]", "{", "\"", "'''", "true", "[1, 2]", "{a = 1}", "1979-05-27", "-0.0", "1_000"])


def mutate(text: str, edits) -> str:
    out = text
    for pos, cut, token in edits:
        p = int(pos * len(out))
        out = out[:p] + token + out[p + cut:]
    return out


edits = st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 12), TOKENS | st.text(max_size=6)), max_size=6)


def one_line(exc: BaseException) -> bool:
    msg = exc.args[0] if exc.args else str(exc)
    return isinstance(msg, str) and "\n" not in msg and msg.strip() != ""


def _from_file(text: str, suffix: str, reader):
    fd, name = tempfile.mkstemp(suffix=suffix)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", errors="surrogatepass") as f:
            f.write(text)
        return reader(name)
    finally:
        os.unlink(name)


def _check_csv(text: str) -> None:
    try:
        tr = _from_file(text, ".csv", Trajectory.from_csv)
    except (ValueError, KeyError) as exc:
        assert one_line(exc), repr(exc)
        return
    p = tr.path
    assert len(p.s_m) >= 2 and np.all(np.diff(p.s_m) > 0) and np.all(np.isfinite(tr.speed_mps))
    assert np.all(tr.speed_mps >= 0) and math.isfinite(tr.origin_lat_deg) and math.isfinite(tr.origin_lon_deg)
    # issue #17: what loads is drivable (finite time, no jump, a car's curvature, closed = closed)
    assert tr.duration_s <= MAX_DURATION_S and np.abs(p.kappa_1pm).max() <= MAX_KAPPA_1PM
    assert tr.speed_mps.max() <= MAX_SPEED_MPS and np.max(tr.speed_mps**2 * np.abs(p.kappa_1pm)) <= MAX_LAT_ACCEL_MPS2
    ds, chord = np.diff(p.s_m), np.hypot(np.diff(p.x_m), np.diff(p.y_m))
    rel, extra = CHORD_TOLERANCE
    assert np.all(np.abs(chord - ds) <= rel * ds + extra)
    assert not p.closed or math.hypot(p.x_m[-1] - p.x_m[0], p.y_m[-1] - p.y_m[0]) <= MAX_CLOSING_GAP_M


@SETTINGS
@given(edits)
def test_mutated_path_csv_loads_or_fails_in_one_line(e):
    _check_csv(mutate(VALID_CSV, e))


_ROWS = VALID_CSV.splitlines()


@SETTINGS
@given(st.integers(2, len(_ROWS) - 1), st.sampled_from([1, 2, 3, 4, 5]), st.floats(-3.0, 4.0),
       st.booleans(), st.booleans())
def test_a_spike_in_one_cell_is_refused_unless_harmless(row, col, log_size, negative, closed):
    """One cell of x, y, psi, kappa or v moved by +-10^k (the issue's 500 m spike among them), maybe
    with closed=1: either refused in one line or the result is still drivable (_check_csv)."""
    cells = _ROWS[row].split(",")
    cells[col] = repr(float(cells[col]) + (-1.0 if negative else 1.0) * 10.0**log_size)
    rows = [*_ROWS[:row], ",".join(cells), *_ROWS[row + 1:]]
    if closed:
        rows[0] = rows[0].replace("closed=0", "closed=1")
    _check_csv("\n".join(rows) + "\n")


@SETTINGS
@given(st.text(max_size=400))
def test_random_text_as_path_csv_fails_in_one_line(text):
    _check_csv(text)


@SETTINGS
@given(st.lists(st.lists(TOKENS | st.floats(allow_nan=True).map(repr), min_size=1, max_size=9), max_size=6))
def test_csv_rows_of_random_cells_under_a_valid_header(rows):
    _check_csv("s,x,y,psi,kappa,v\n" + "\n".join(",".join(r) for r in rows))


def _check_vehicle(text: str) -> None:
    try:
        p = _from_file(text, ".toml", VehicleParams.from_toml)
    except (ValueError, KeyError) as exc:
        assert one_line(exc), repr(exc)
        return
    assert isinstance(p, VehicleParams)


@SETTINGS
@given(edits)
def test_mutated_vehicle_toml_loads_or_fails_in_one_line(e):
    _check_vehicle(mutate(VALID_VEHICLE, e))


toml_values = st.sampled_from(['"abc"', "[1, 2]", "{ a = 1 }", "true", "nan", "inf", "-1.0", "1979-05-27",
                               '""', "[]", "0"])


@SETTINGS
@given(st.integers(0, 200), toml_values)
def test_vehicle_toml_with_a_value_of_another_type(which, value):
    lines = VALID_VEHICLE.splitlines()
    keyed = [i for i, ln in enumerate(lines) if "=" in ln and not ln.lstrip().startswith("#")]
    i = keyed[which % len(keyed)]
    key = lines[i].split("=", 1)[0]
    lines[i] = f"{key}= {value}"
    _check_vehicle("\n".join(lines))


def _check_presets(text: str) -> None:
    try:
        setups = _from_file(text, ".toml", load_setups)
    except (ValueError, KeyError) as exc:
        assert one_line(exc), repr(exc)
        return
    for s in setups.values():
        assert isinstance(s.params, dict) and isinstance(s.preview_distance_m, float)
        # issue #17: no NaN gain or preview, no horizon beyond what the Observation carries
        assert math.isfinite(s.preview_distance_m) and math.isfinite(s.preview_time_s)
        assert all(math.isfinite(v) for v in s.params.values() if isinstance(v, int | float))
        assert s.kind != "nlmpc" or 1 <= s.params["hp"] <= MAX_HP


@SETTINGS
@given(st.sampled_from(list(load_setups())), st.sampled_from(["nan", "inf", "-inf", "-1.0", "0", "1e9", "32",
                                                              "100000", "0.5"]), st.integers(0, 10))
def test_a_preset_value_replaced_loads_or_fails_in_one_line(name, value, which):
    """Any one value of a shipped preset (gain, horizon, preview) replaced by a hostile number."""
    lines = VALID_PRESETS.splitlines()
    start = lines.index(f"[{name}]")
    keyed = [i for i in range(start + 1, min(start + 14, len(lines)))
             if "=" in lines[i] and not lines[i].startswith(("kind", "#"))]
    i = keyed[which % len(keyed)]
    lines[i] = f"{lines[i].split('=', 1)[0]}= {value}"
    _check_presets("\n".join(lines))


@SETTINGS
@given(edits)
def test_mutated_presets_toml_loads_or_fails_in_one_line(e):
    _check_presets(mutate(VALID_PRESETS[:1500], e))


@SETTINGS
@given(st.sampled_from(["kind", "preview_distance_m", "preview_time_s", "params"]), toml_values)
def test_presets_with_a_value_of_another_type(key, value):
    _check_presets(f'[x]\nkind = "pid"\n{key} = {value}\n')


@SETTINGS
@given(edits)
def test_mutated_fault_files_load_or_fail_in_one_line(e):
    text = mutate('[[fault]]\nkind = "can_loss"\nstart = "12s"\nduration = "2s"\nmsg = "IMU"\np = 30\n', e)
    try:
        faults = _from_file(text, ".toml", load_faults)
    except (ValueError, KeyError) as exc:
        assert one_line(exc), repr(exc)
        return
    assert all(f.kind for f in faults)


@SETTINGS
@given(st.sampled_from(["can_garbage:rate", "can_counter_skip:by", "nmea_garbage:bytes"]),
       st.floats(allow_nan=True, allow_infinity=True) | st.integers(-40, 40))
def test_fault_counts_parse_within_their_bounds_or_fail_in_one_line(key, value):
    """Rates, skips and byte counts: a parsed fault is within what the bus, the 4-bit counter or
    the serial line can carry (sim.faults); anything else is a one-line error."""
    try:
        spec = parse_fault(f"{key}={value!r}@1s")
    except ValueError as exc:
        assert one_line(exc), repr(exc)
        return
    v = spec.params[key.split(":")[1]]
    if key.endswith("rate"):
        assert 0 < v <= MAX_CAN_FRAMES_PER_S
    elif key.endswith("by"):
        assert isinstance(v, int) and 1 <= v < COUNTER_MODULUS
    else:
        assert 0 < v <= MAX_NMEA_GARBAGE_BYTES
