"""``--ideal`` reaches the plant: ``latctl simulate`` runs the shipped car's realistic plant by
default and the paper's ideal one with the flag (docs/plant.md), and the campaign commands take it."""

from __future__ import annotations

import json

import pytest

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.cli import build_parser, main
from reference.trajectories import get_trajectory
from sim.closed_loop import simulate


@pytest.mark.parametrize("ideal", [False, True])
def test_simulate_runs_the_plant_the_flag_asks_for(capsys, ideal):
    argv = ["simulate", "-t", "T3", "--controller", "p-1", "--json"] + (["--ideal"] if ideal else [])
    assert main(argv) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[0])
    want = simulate(get_trajectory("T3"), get_setup("p-1"), vehicle=default_vehicle(ideal), seed=0).metrics()[0]
    other = simulate(get_trajectory("T3"), get_setup("p-1"), vehicle=default_vehicle(not ideal), seed=0).metrics()[0]
    assert row["iae_m"] == want["iae_m"] and row["iae_m"] != other["iae_m"]


@pytest.mark.parametrize("command", [["bench"], ["tune", "--controller", "pid", "-o", "x"],
                                     ["robustness", "--setups", "pid-1"], ["sim"], ["demo"]])
def test_every_simulating_command_takes_ideal(command):
    assert build_parser().parse_args([*command, "--ideal"]).ideal
