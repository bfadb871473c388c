"""Typed family parameters (controllers.family_params): a bad preset is one line naming the file,
the setup and the field, whatever is wrong (missing, wrong type, non-finite, out of range, unknown)
and for every family; through load_setups, the tuner's make_setup and the CLI."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import MISSING, fields
from pathlib import Path

import pytest

from controllers.families import FAMILIES
from controllers.family_params import FAMILY_PARAMS, MAX_HP, MAX_N_PID_1PS
from controllers.interface import Setup
from controllers.registry import load_setups
from controllers.sampling import AHEAD_SAMPLES, CONTROL_PERIOD_S

ROOT = Path(__file__).resolve().parents[2]

# One valid setup per family (Table 3 values; p-1 for the baseline).
VALID = {
    "p": {"kp": 0.12},
    "lqr": {"q1": 0.002, "q2": 0.0002, "q3": 0.001, "q4": 0.0002, "n_lqr": 6.158},
    "mfc": {"kp": 0.0, "kd": 3.337, "alpha": 373.2},
    "samfc": {"kp": 0.0, "kd": 4.266, "alpha0": 94.4, "vx0_mps": 2.68, "k_alpha": 10.0},
    "pid": {"kp": 0.16, "kd": 0.03, "ki": 0.0, "n_pid": 8.0},
    "nlmpc": {"hp": 11, "hc": 3, "w_du": 225.0},
}

# Per family and field: (a value just outside its rule, one just inside); None: no bound but finiteness.
N_MAX = MAX_N_PID_1PS
OUT_OF_RANGE = {
    ("lqr", "q1"): (0.0, 1e-9), ("lqr", "q2"): (-1e-9, 0.0), ("lqr", "q3"): (-1.0, 0.0), ("lqr", "q4"): (-1e-9, 0.0),
    ("lqr", "n_lqr"): (0.5, 0.5001),
    ("mfc", "kp"): (-0.1, 0.0), ("mfc", "kd"): (-0.1, 0.0), ("mfc", "alpha"): (0.0, 1e-9), ("mfc", "c"): (0.5, 0.5001),
    ("samfc", "kp"): (-0.1, 0.0), ("samfc", "kd"): (-1.0, 0.0), ("samfc", "alpha0"): (0.0, 1e-9),
    ("samfc", "vx0_mps"): (-0.01, 0.0), ("samfc", "k_alpha"): (-0.01, 0.0), ("samfc", "c"): (0.4, 0.5001),
    ("pid", "kp"): (-0.01, 0.0), ("pid", "ki"): (-0.01, 0.0), ("pid", "kd"): (-0.01, 0.0),
    ("pid", "n_pid"): (N_MAX, N_MAX - 1e-6),
    ("nlmpc", "hp"): (MAX_HP + 1, MAX_HP), ("nlmpc", "hc"): (0, 1), ("nlmpc", "w_du"): (-1.0, 0.0),
    ("p", "kp"): None,
}
FIELDS = [(kind, f.name) for kind, cls in FAMILY_PARAMS.items() for f in fields(cls)]


def _toml(name: str, kind: str, params: dict) -> str:
    def val(v):
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, bool):
            return "true" if v else "false"
        return {math.inf: "inf", -math.inf: "-inf"}.get(v, "nan" if v != v else repr(v))

    body = "\n".join(f"{k} = {val(v)}" for k, v in params.items())
    return f'[{name}]\nkind = "{kind}"\npreview_distance_m = 1.0\npreview_time_s = 0.175\n[{name}.params]\n{body}\n'


def _load_error(tmp_path: Path, kind: str, params: dict) -> str:
    f = tmp_path / "bad.toml"
    f.write_text(_toml(f"{kind}-9", kind, params))
    with pytest.raises(ValueError) as exc:
        load_setups(f)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(f"{f}: setup '{kind}-9': "), msg  # the file, then the setup
    return msg


def test_every_family_has_a_parameter_class_and_a_factory():
    assert set(FAMILY_PARAMS) == set(FAMILIES) == set(VALID)
    assert MAX_HP == AHEAD_SAMPLES - 1 and MAX_N_PID_1PS == pytest.approx(2.0 / CONTROL_PERIOD_S)
    assert set(OUT_OF_RANGE) == set(FIELDS)  # every field of every family is covered below


@pytest.mark.parametrize("kind", sorted(VALID))
def test_a_valid_setup_is_typed(kind):
    s = Setup(f"{kind}-ok", kind, dict(VALID[kind]))
    assert isinstance(s.family_params, FAMILY_PARAMS[kind])
    for k, v in VALID[kind].items():
        assert getattr(s.family_params, k) == v and s.params[k] == v
    if kind == "nlmpc":  # a whole TOML float is a whole number of samples
        s = Setup("n", kind, {**VALID[kind], "hp": 11.0})
        assert s.params["hp"] == 11 and type(s.family_params.hp) is int


@pytest.mark.parametrize("kind,key", [(k, f.name) for k, cls in FAMILY_PARAMS.items() for f in fields(cls)
                                      if f.default is MISSING])
def test_a_missing_field_is_named(tmp_path, kind, key):
    params = {k: v for k, v in VALID[kind].items() if k != key}
    assert f": {key} is missing ({kind} needs " in _load_error(tmp_path, kind, params)


def test_an_optional_field_may_be_left_out():
    assert Setup("m", "mfc", {"kp": 0.0, "kd": 1.0, "alpha": 100.0}).family_params.c == 1.5  # §4.2
    assert Setup("p", "pid", {"kp": 0.1, "kd": 0.0, "n_pid": 8.0}).family_params.ki == 0.0


@pytest.mark.parametrize("kind", sorted(VALID))
def test_an_unknown_field_is_named(tmp_path, kind):
    msg = _load_error(tmp_path, kind, {**VALID[kind], "gain": 1.0})
    assert f": unknown field 'gain' ({kind} takes " in msg


@pytest.mark.parametrize("kind,key", FIELDS)
@pytest.mark.parametrize("bad", ["x", True, math.nan, math.inf, -math.inf], ids=["str", "bool", "nan", "inf", "-inf"])
def test_a_value_of_another_type_or_not_finite_is_named(tmp_path, kind, key, bad):
    msg = _load_error(tmp_path, kind, {**VALID[kind], key: bad})
    assert f": {key} must be a " in msg and f"(got {bad!r})" in msg, msg


@pytest.mark.parametrize("kind,key", [fk for fk, v in OUT_OF_RANGE.items() if v is not None])
def test_a_value_out_of_range_is_named(tmp_path, kind, key):
    bad, inside = OUT_OF_RANGE[(kind, key)]
    params = {**VALID[kind], key: bad}
    if (kind, key) == ("nlmpc", "hp"):
        params["hc"] = 1
    msg = _load_error(tmp_path, kind, params)
    assert f": {key} must be a " in msg and f"(got {bad!r})" in msg, msg
    assert getattr(Setup("ok", kind, {**params, key: inside}).family_params, key) == inside  # the bound is there


def test_the_horizons_relation_and_a_fraction_of_a_sample(tmp_path):
    msg = _load_error(tmp_path, "nlmpc", {"hp": 3, "hc": 4, "w_du": 1.0})
    assert msg.endswith("setup 'nlmpc-9': hc must be a whole number in 1..hp = 3 (got 4)")
    msg = _load_error(tmp_path, "nlmpc", {"hp": 10.5, "hc": 3, "w_du": 1.0})
    assert ": hp must be a whole number in 1..31 (got 10.5)" in msg


def test_the_example_of_the_issue(tmp_path):
    """Issue #13's example, on the shipped presets' own form: one line, file, setup, field, value."""
    f = tmp_path / "presets.toml"
    f.write_text(_toml("lqr-9", "lqr", {**VALID["lqr"], "q1": -1}))
    with pytest.raises(ValueError) as exc:
        load_setups(f)
    assert str(exc.value).startswith(f"{f}: setup 'lqr-9': q1 must be a finite number > 0 (got -1)")


@pytest.mark.parametrize("text,words", [
    ('[a]\nkind = "lqr"\n[a.params]\nq1 = ', "Invalid value"),  # TOML syntax
    ('[a]\nkind = "fuzzy"\n', "setup 'a': unknown controller kind 'fuzzy'"),
    ('[a]\nkind = 3\n', "setup 'a': kind must be a string (got 3)"),
    ('[a]\nkind = "p"\nparams = 3\n', "setup 'a': params must be a table of numbers (got int)"),
    ('[a]\nkind = "p"\ngain = 3\n[a.params]\nkp = 0.1\n', "setup 'a': unknown keys ['gain']"),
    ('[a]\nkind = "p"\npreview_time_s = "0.1"\n[a.params]\nkp = 0.1\n',
     "setup 'a': preview_time_s must be a finite number >= 0 (got '0.1')"),
])
def test_the_setup_level_errors_name_the_file_too(tmp_path, text, words):
    f = tmp_path / "s.toml"
    f.write_text(text)
    with pytest.raises(ValueError) as exc:
        load_setups(f)
    assert str(exc.value).startswith(f"{f}: ") and words in str(exc.value) and "\n" not in str(exc.value)


def test_the_tuner_spaces_lie_inside_the_rules_and_a_bad_vector_is_one_line():
    """Every corner of every tuning box (sim.tuning.PARAM_SPACES, the others at their lower bound) is
    a valid setup, so the rules never refuse a candidate the tuner proposes; a vector outside them
    is refused in one line naming the candidate and the field."""
    from sim.tuning import PARAM_SPACES, make_setup

    for kind, space in PARAM_SPACES.items():
        low = {p.name: p.decode(p.encode_bounds()[0]) for p in space}
        for p in space:
            for end in p.encode_bounds():
                make_setup(kind, {**low, p.name: p.decode(end)}, f"{kind}-corner")
    with pytest.raises(ValueError, match=r"^setup 'pid-g0-i3': n_pid must be a finite number in \(0, 40\) "
                                         r"\(got 45.0\)"):
        make_setup("pid", {"kp": 0.1, "kd": 0.0, "ki": 0.0, "n_pid": 45.0}, "pid-g0-i3")


def test_a_bad_presets_file_through_the_cli_is_one_line_and_nonzero(tmp_path):
    """``latctl simulate --presets bad.toml`` exits non-zero with one line that names the file, the
    setup and the field; the run never starts (the file is read before the setup is looked up)."""
    f = tmp_path / "bad.toml"
    f.write_text(_toml("samfc-9", "samfc", {**VALID["samfc"], "alpha0": -94.4}))
    p = subprocess.run([sys.executable, "-m", "latctl", "simulate", "-t", "T1", "--presets", str(f),
                        "--controller", "mfc-1"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode != 0 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert lines[0] == (f"latctl simulate: error: {f}: setup 'samfc-9': alpha0 must be a finite number > 0 "
                        "(got -94.4)"), lines[0]
    assert p.stdout == ""
