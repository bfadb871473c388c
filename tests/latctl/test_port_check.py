"""``latctl port check`` on the shipped ports and on broken ones: one clear line per problem, exit 2.

Each broken file is a shipped port with one thing wrong (or a small port on a DBC of our own where
the check needs one: a GenMsgCycleTime to disagree with, a bound message with overlapping signals),
so the one line the check prints must name that problem and nothing else.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from dbc import contract_path, port_path
from latctl.cli import main

needs_opendbc = pytest.mark.skipif(importlib.util.find_spec("opendbc") is None,
                                   reason="the car ports need opendbc: pip install 'latctl[cars]'")

VW = port_path("vw-mqb").read_text()


def _check(capsys, path: Path | str) -> tuple[int, list[str], str]:
    code = main(["port", "check", str(path)])
    out = capsys.readouterr()
    return code, [line for line in out.err.splitlines() if line.strip()], out.out


@needs_opendbc
@pytest.mark.parametrize("name", ["latctl", "vw-mqb", "toyota"])
def test_shipped_ports_pass(capsys, name: str) -> None:
    code, err, out = _check(capsys, name)
    assert code == 0 and err == [] and ": ok" in out


def _variant(tmp_path: Path, old: str, new: str, text: str = VW) -> Path:
    assert old in text, old  # the mutation must apply, or the test checks nothing
    p = tmp_path / "broken.toml"
    p.write_text(text.replace(old, new, 1))
    return p


LATCTL_IMU_PORT = f"""
[port]
name = "own-imu"
dbc = "{contract_path()}"
[messages.IMU]
period_ms = PERIOD
timeout_ms = 100
integrity = "latctl-crc8"
[inputs]
STEER_STATUS = "latctl"
WHEEL_SPEEDS = "latctl"
POWERTRAIN_STATUS = "latctl"
DRIVER_INPUT = "latctl"
[inputs.IMU]
YAW_RATE_RADPS = {{ message = "IMU", signal = "YAW_RATE_RADPS", unit = "rad/s" }}
ACCEL_LONG_MPS2 = {{ message = "IMU", signal = "ACCEL_LONG_MPS2", unit = "m/s^2" }}
ACCEL_LAT_MPS2 = {{ message = "IMU", signal = "ACCEL_LAT_MPS2", unit = "m/s^2" }}
"""


def test_a_port_on_a_dbc_file_with_cycle_times_passes(capsys, tmp_path: Path) -> None:
    """The reference for the period case below: the same file with the DBC's 10 ms is fine."""
    p = tmp_path / "own.toml"
    p.write_text(LATCTL_IMU_PORT.replace("PERIOD", "10"))
    code, err, _ = _check(capsys, p)
    assert (code, err) == (0, [])


BROKEN = {
    "unknown signal": (("ESP_VL_Radgeschw_02", "ESP_VL_Radgeschw_99"), "unknown signal ESP_19.ESP_VL_Radgeschw_99"),
    "wrong unit": (('signal = "ESP_HL_Radgeschw_02", unit = "Unit_KiloMeterPerHour"',
                    'signal = "ESP_HL_Radgeschw_02", unit = "km/h"'), "wrong unit 'km/h'"),
    "unit of another quantity": (('signal = "ESP_Laengsbeschl", unit = "Unit_MeterPerSeconSquar"',
                                  'signal = "ESP_Laengsbeschl", unit = "Unit_KiloMeterPerHour"'), "wrong unit"),
    "missing input": (('YAW_RATE_RADPS = { message = "ESP_02"', '# YAW_RATE_RADPS = { message = "ESP_02"'),
                      "missing input IMU.YAW_RATE_RADPS"),
    "missing message": (('DRIVER_INPUT = "latctl"\n', ""), "missing input DRIVER_INPUT"),
    "non-strict DBC": (("strict = false", "strict = true"), "loads only non-strictly"),
    "no period": (("[messages.ESP_19]\nperiod_ms = 10\n", "[messages.ESP_19]\n"), "period_ms must be"),
    "short timeout": (("period_ms = 20\ntimeout_ms = 200", "period_ms = 20\ntimeout_ms = 30"), "at least 2 periods"),
    "wrong data ids": (("data_ids = [0xAA]", "data_ids = [0xAA, 0xBB]"), "1 or 16 bytes"),
    "second sender": (('[outputs]\nsteering = "latctl"', '[outputs]\nsteering = { message = "HCA_01" }'),
                      "sent by Frontsensorik in the DBC"),
    "wrong sign": (('signal = "ESP_VR_Radgeschw_02", unit = "Unit_KiloMeterPerHour"',
                    'signal = "ESP_VR_Radgeschw_02", unit = "Unit_KiloMeterPerHour", sign = -1'),
                   "does not overlap WHEEL_SPEEDS.FR_MPS's [0, 80]"),
    "unused message": (("[messages.ESP_19]", "[messages.ESP_20]\nperiod_ms = 10\n[messages.ESP_19]"),
                       "[messages.ESP_20]: no input reads it"),
    "typo": (("timeout_ms = 100\nintegrity = \"none\"", "timeout_ms = 100\nintegrity = \"none\"\nperiod = 3"),
             "unknown key 'period'"),
}


@needs_opendbc
@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_port_is_one_line_exit_2(capsys, tmp_path: Path, case: str) -> None:
    (old, new), expected = BROKEN[case]
    code, err, _ = _check(capsys, _variant(tmp_path, old, new))
    assert code == 2
    assert len(err) == 1, err
    assert expected in err[0] and err[0].startswith("latctl port check: error: broken.toml: ")


TOYOTA_BROKEN = {
    "output period": (("[messages.STEERING_LTA]\nperiod_ms = 50", "[messages.STEERING_LTA]\nperiod_ms = 20"),
                      "period_ms must be 50"),
    "output enable not a bit": (('enable = ["STEER_REQUEST", "STEER_REQUEST_2"]', 'enable = ["PERCENTAGE"]'),
                                "enable signal STEERING_LTA.PERCENTAGE must be one bit"),
    "output constant too large": (("PERCENTAGE = 100", "PERCENTAGE = 300"), "PERCENTAGE = 300 does not fit"),
    "output unknown signal": (('signal = "STEER_ANGLE_CMD"', 'signal = "STEER_ANGLE_CMD2"'),
                              "unknown signal STEERING_LTA.STEER_ANGLE_CMD2"),
    "our id is the car's": (("[inputs]\nDRIVER_INPUT = \"latctl\"", "[inputs]\nDRIVER_INPUT = \"latctl\"\n"
                             "POWERTRAIN_STATUS = \"latctl\""), "collides with the car's BRAKE_2"),
}


@needs_opendbc
@pytest.mark.parametrize("case", sorted(TOYOTA_BROKEN))
def test_broken_toyota_port_is_one_line_exit_2(capsys, tmp_path: Path, case: str) -> None:
    (old, new), expected = TOYOTA_BROKEN[case]
    text = port_path("toyota").read_text()
    if case == "our id is the car's":  # POWERTRAIN_STATUS left on our contract instead of bound
        for table in ("[inputs.POWERTRAIN_STATUS]", "[messages.SPEED]", "[messages.GEAR_PACKET]"):
            start = text.index(table)
            text = text[:start] + text[text.index("\n\n", start) + 2:]
    code, err, _ = _check(capsys, _variant(tmp_path, old, new, text))
    assert code == 2
    assert len(err) == 1, err
    assert expected in err[0], err


@needs_opendbc
def test_a_steer_key_with_a_car_output_is_one_line(capsys, tmp_path: Path) -> None:
    """SecOC fields exist in our STEER_CMD only: the car's STEERING_LTA cannot carry a MAC."""
    from vehicle_io.secoc import write_key

    key = tmp_path / "steer.key"
    write_key(key)
    assert main(["demo", "--port", "toyota", "--steer-key", str(key), "--max-time", "1", "--no-log"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(err) == 1 and "no SecOC fields" in err[0], err


def test_period_mismatch_with_the_dbc_is_one_line(capsys, tmp_path: Path) -> None:
    p = tmp_path / "own.toml"
    p.write_text(LATCTL_IMU_PORT.replace("PERIOD", "20"))
    code, err, _ = _check(capsys, p)
    assert code == 2 and len(err) == 1
    assert "period mismatch: period_ms = 20, the DBC's GenMsgCycleTime is 10 ms" in err[0]


def test_bound_message_failing_strict_checks_is_refused(capsys, tmp_path: Path) -> None:
    """strict = false accepts a DBC whose other messages overlap, never a bound one that does."""
    dbc = contract_path().read_text().replace(" SG_ ACCEL_LAT_MPS2 : 32|16@1-", " SG_ ACCEL_LAT_MPS2 : 30|16@1-")
    (tmp_path / "overlap.dbc").write_text(dbc)
    text = LATCTL_IMU_PORT.replace("PERIOD", "10").replace(f'dbc = "{contract_path()}"',
                                                           'dbc = "overlap.dbc"\nstrict = false')
    p = tmp_path / "own.toml"
    p.write_text(text)
    code, err, _ = _check(capsys, p)
    assert code == 2 and len(err) == 1 and "IMU fails the DBC's strict checks" in err[0], err


def test_invalid_toml_and_missing_file_are_one_line(capsys, tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("[port\nname = 1")
    for target in (p, tmp_path / "none.toml"):
        code, err, _ = _check(capsys, target)
        assert code == 2 and len(err) == 1, err


@needs_opendbc
def test_show_prints_every_binding(capsys) -> None:
    assert main(["port", "show", "vw-mqb"]) == 0
    out = capsys.readouterr().out
    for row in ("IMU.YAW_RATE_RADPS", "ESP_02.ESP_Gierrate", "autosar-crc8h2f", "POWERTRAIN_STATUS", "(latctl)"):
        assert row in out


def test_without_opendbc_a_car_port_is_one_line_naming_the_extra(capsys, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "opendbc", None)  # import opendbc raises ImportError
    code, err, _ = _check(capsys, "vw-mqb")
    assert code == 2 and len(err) == 1 and "pip install 'latctl[cars]'" in err[0], err
    assert main(["sim", "--port", "toyota", "--max-time", "1"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "latctl[cars]" in err[0], err
