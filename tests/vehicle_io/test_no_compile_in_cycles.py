"""No numba kernel is compiled or loaded from its disk cache inside a cycle of the 20 Hz loop (issue
#18: the start-up cost stays out of the loop and its first drive cycle). Each first call of a
kernel with a new signature costs 2-15 ms even from the cache; NLMPC's first engaged cycle paid
three of them (28 ms in virtual time, 10 ms in the demo) before its warm-up covered the feedback
filter, the feedforward over the horizon and the scalar rate limit.

Each family in a fresh interpreter (a kernel another test compiled earlier in this process would
hide the miss): a virtual-time drive that engages, with numba's Dispatcher._compile_for_args
recorded while ControlLoop.cycle runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # one interpreter and one short drive per family (~5-10 s each)

ROOT = Path(__file__).resolve().parents[2]

PROBE = r"""
import json, sys
from numba.core import dispatcher

inner = dispatcher.Dispatcher._compile_for_args
state = {"cycle": None, "compiled": []}

def recording(self, *args, **kws):
    if state["cycle"] is not None:
        state["compiled"].append([state["cycle"], f"{self.py_func.__module__}.{self.py_func.__name__}"])
    return inner(self, *args, **kws)

dispatcher.Dispatcher._compile_for_args = recording

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.virtual_time import run_virtual_time
from reference.trajectories import get_trajectory

count = [0]

def on_loop(loop):
    cycle = loop.cycle

    def timed(t, jitter):
        state["cycle"] = count[0]
        try:
            return cycle(t, jitter)
        finally:
            state["cycle"] = None
            count[0] += 1

    loop.cycle = timed

run = run_virtual_time(get_trajectory("T1"), get_setup(sys.argv[1]), default_vehicle(), seed=0, t_max_s=2.5,
                       on_loop=on_loop)
print(json.dumps({"cycles": count[0], "engaged": int(run.drive.engaged.sum()), "compiled": state["compiled"]}))
"""


@pytest.mark.parametrize("setup", ["lqr-1", "pid-1", "mfc-1", "samfc-1", "nlmpc-3"])
def test_no_kernel_compiles_inside_a_cycle(setup):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", PROBE, setup], capture_output=True, text=True, env=env, cwd=ROOT,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["cycles"] >= 40 and res["engaged"] >= 20, res  # it drove, and engaged
    assert res["compiled"] == [], f"compiled inside cycles (cycle, kernel): {res['compiled']}"
