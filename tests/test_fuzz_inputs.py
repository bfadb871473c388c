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

from controllers.registry import load_setups
from controllers.vehicle_params import VehicleParams
from sim.faults import load_faults
from sim.trajectories import SpeedLimits, Straight, Trajectory, Turn, build_path, speed_profile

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


@SETTINGS
@given(edits)
def test_mutated_path_csv_loads_or_fails_in_one_line(e):
    _check_csv(mutate(VALID_CSV, e))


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
