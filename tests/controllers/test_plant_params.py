"""The [plant.*] sections of a vehicle TOML (controllers.plant_params): read into typed effects, each
missing section or key inherited from the shipped car, bad input refused with one line naming it."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import pytest

from controllers.plant_params import PLANT_RANGES, PlantParams, shipped_plant_table
from controllers.vehicle_params import VehicleParams, default_vehicle

SHIPPED = (Path(__file__).resolve().parents[2] / "controllers" / "data" / "vehicle.toml").read_text()
NO_PLANT = SHIPPED[: SHIPPED.index("[plant.")]


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "car.toml"
    path.write_text(text)
    return path


def test_the_shipped_plant_has_every_effect_on_and_inside_its_ranges():
    plant = default_vehicle().plant
    assert not plant.is_ideal and all(plant.effect(n).enabled for n in plant.effect_names())
    table = shipped_plant_table()
    for name in plant.effect_names():
        for key, value in table[name].items():
            if key != "enabled":
                lo, hi = PLANT_RANGES[f"{name}.{key}"]
                assert lo <= value <= hi, (name, key)
    ranged = {f"{n}.{f.name}" for n in plant.effect_names() for f in fields(plant.effect(n)) if f.name != "enabled"}
    assert ranged == set(PLANT_RANGES)
    assert default_vehicle(ideal=True).plant.is_ideal
    assert default_vehicle().ideal().plant == default_vehicle(ideal=True).plant


def test_a_vehicle_without_plant_sections_inherits_the_shipped_effects(tmp_path):
    mine = VehicleParams.from_toml(_write(tmp_path, NO_PLANT))
    assert mine.plant == default_vehicle().plant


def test_one_key_overrides_and_the_rest_is_inherited(tmp_path):
    text = NO_PLANT + "[plant.crosswind]\nenabled = false\n[plant.eps_delay]\ndelay_s = 0.05\n"
    plant = VehicleParams.from_toml(_write(tmp_path, text)).plant
    shipped = default_vehicle().plant
    assert not plant.crosswind.enabled and plant.crosswind.gust_sigma_mps == shipped.crosswind.gust_sigma_mps
    assert plant.eps_delay.delay_s == 0.05 and plant.eps_delay.enabled
    assert plant.road_bank == shipped.road_bank


@pytest.mark.parametrize("extra, words", [
    ("[plant.rain]\nenabled = true\n", "unknown plant effects ['rain']"),
    ("[plant.eps_delay]\ndelay = 0.05\n", "plant.eps_delay: unknown keys ['delay']"),
    ("[plant.eps_delay]\ndelay_s = 2.0\n", "plant.eps_delay.delay_s = 2 is outside the plausible range"),
    ("[plant.eps_delay]\nenabled = 1\n", "plant.eps_delay.enabled must be true or false"),
    ("[plant.road_bank]\ncrossfall_pct = \"2\"\n", "plant.road_bank.crossfall_pct must be a number"),
])
def test_bad_plant_input_is_one_line_naming_it(tmp_path, extra, words):
    with pytest.raises(ValueError) as exc:
        VehicleParams.from_toml(_write(tmp_path, NO_PLANT + extra))
    msg = str(exc.value)
    assert words in msg and "\n" not in msg and msg.startswith("vehicle TOML: "), msg


def test_switched_and_unknown_effect_names():
    plant = default_vehicle().plant
    only = plant.switched({"eps_delay"})
    assert [n for n in only.effect_names() if only.effect(n).enabled] == ["eps_delay"]
    assert only.eps_delay == plant.eps_delay
    with pytest.raises(ValueError, match="unknown plant effect"):
        plant.switched({"rain"})
    assert isinstance(PlantParams.from_table(None), PlantParams)

