"""Physical validation of a vehicle TOML (controllers.vehicle_params.validate_vehicle): a value that
is not finite or outside its plausible range is refused with one line naming the key and the value,
through the CLI as a one-line error with a non-zero exit.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import asdict
from importlib import resources
from pathlib import Path

import pytest

from controllers.vehicle_params import PLAUSIBLE_RANGES, VehicleParams, default_vehicle, validate_vehicle

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = resources.files("controllers").joinpath("data/vehicle.toml").read_text()


def _toml(tmp_path: Path, key: str, value: str) -> Path:
    lines = [f"{key} = {value}" if line.split("=")[0].strip() == key else line for line in SHIPPED.splitlines()]
    assert sum(line.startswith(f"{key} = {value}") for line in lines) == 1, key
    path = tmp_path / "vehicle.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _numbers() -> dict:
    """The shipped car's numeric fields (its [plant.*] effects: tests/controllers/test_plant_params.py)."""
    values = asdict(default_vehicle())
    del values["plant"]
    return values


def test_every_field_has_a_range_and_the_shipped_car_is_inside_them():
    values = _numbers()
    assert set(PLAUSIBLE_RANGES) == set(values)
    for key, (lo, hi) in PLAUSIBLE_RANGES.items():
        assert lo < hi and lo <= values[key] <= hi, key


@pytest.mark.parametrize("key, value, words", [
    ("mass_kg", "nan", "mass_kg = nan is not a finite number"),
    ("mass_kg", "-1372.0", "mass_kg = -1372 is outside the plausible range [400, 4000]"),
    ("steering_ratio", "0.0", "steering_ratio = 0 is outside the plausible range"),
    ("max_steering_wheel_angle_rad", "100.0", "max_steering_wheel_angle_rad = 100 is outside"),
    ("max_steering_wheel_rate_radps", "1000.0", "max_steering_wheel_rate_radps = 1000 is outside"),
    ("friction", "inf", "friction = inf is not a finite number"),
    ("kinematic_blend_high_mps", "1.0", "kinematic_blend_low_mps = 1.5 must lie below kinematic_blend_high_mps = 1"),
    ("cornering_stiffness_front_npr", "90000.0", "must lie below peak_cornering_stiffness_npr"),
])
def test_an_implausible_value_is_one_line_naming_key_and_value(tmp_path, key, value, words):
    with pytest.raises(ValueError) as exc:
        VehicleParams.from_toml(_toml(tmp_path, key, value))
    msg = str(exc.value)
    assert words in msg and "\n" not in msg and msg.startswith("vehicle TOML: "), msg


def _range_error(values: dict) -> str:
    try:
        validate_vehicle(values)
    except ValueError as exc:
        return str(exc)
    return ""


@pytest.mark.parametrize("key", sorted(PLAUSIBLE_RANGES))
def test_each_range_end_is_accepted_and_just_beyond_is_refused(key):
    """Only ``key`` changes, so a range error can only name it (cross-field checks may still object
    at an end: those errors say "must lie below", not "outside")."""
    lo, hi = PLAUSIBLE_RANGES[key]
    base = _numbers()
    for v in (lo, hi):
        err = _range_error(dict(base, **{key: v}))
        assert "outside" not in err, err
    for v in (lo - 1e-3 * max(1.0, abs(lo)), hi + 1e-3 * max(1.0, abs(hi))):
        assert _range_error(dict(base, **{key: v})).startswith(f"vehicle TOML: {key} = "), (key, v)


@pytest.mark.slow
def test_the_cli_refuses_it_in_one_line(tmp_path):
    path = _toml(tmp_path, "mass_kg", "-5.0")
    p = subprocess.run([sys.executable, "-m", "latctl.cli", "simulate", "--vehicle", str(path)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode != 0 and "Traceback" not in p.stderr
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "mass_kg = -5 is outside the plausible range" in err[0], p.stderr
