"""The controller families of §4 (and the baseline P), by ``Setup.kind``: kind -> constructor.

kind   | class (module)                 | parameters (controllers.family_params, units there)
p      | ProportionalController (proportional) | PParams: kp
lqr    | LQRController (lqr)            | LQRParams: q1..q4 (Eq. 9), n_lqr (Eq. 10)
mfc    | MFCController (mfc)            | MFCParams: kp, kd, alpha, c (Eqs. 12-16)
samfc  | SAMFCController (mfc)          | SAMFCParams: kp, kd, alpha0, vx0_mps, k_alpha, c (Eq. 17)
pid    | PIDController (pid)            | PIDParams: kp, ki, kd, n_pid (Eq. 19)
nlmpc  | MPCController (mpc)            | NLMPCParams: hp, hc, w_du (Eqs. 20-23)

The parameters are checked when the Setup is made, not here. Modules are imported when a family
is first built: python-control (LQR) and OSQP (MPC) are slow to import and most commands need neither.
"""

from __future__ import annotations

from collections.abc import Callable

from controllers.interface import Controller, Setup
from controllers.vehicle_params import VehicleParams

Factory = Callable[[Setup, VehicleParams, int, float], Controller]


def _p(setup: Setup, vehicle: VehicleParams, n: int, dt_s: float) -> Controller:
    from controllers.proportional import ProportionalController

    return ProportionalController(setup, n, dt_s)


def _lqr(setup: Setup, vehicle: VehicleParams, n: int, dt_s: float) -> Controller:
    from controllers.lqr import LQRController

    return LQRController(setup, vehicle, n, dt_s)


def _mfc(setup: Setup, vehicle: VehicleParams, n: int, dt_s: float) -> Controller:
    from controllers.mfc import MFCController

    return MFCController(setup, vehicle, n, dt_s)


def _samfc(setup: Setup, vehicle: VehicleParams, n: int, dt_s: float) -> Controller:
    from controllers.mfc import SAMFCController

    return SAMFCController(setup, vehicle, n, dt_s)


def _pid(setup: Setup, vehicle: VehicleParams, n: int, dt_s: float) -> Controller:
    from controllers.pid import PIDController

    return PIDController(setup, n, dt_s)


def _nlmpc(setup: Setup, vehicle: VehicleParams, n: int, dt_s: float) -> Controller:
    from controllers.mpc import MPCController

    return MPCController(setup, vehicle, n, dt_s)


FAMILIES: dict[str, Factory] = {"p": _p, "lqr": _lqr, "mfc": _mfc, "samfc": _samfc, "pid": _pid, "nlmpc": _nlmpc}
"""kind -> factory(setup, vehicle, n, dt_s), what controllers.registry.make_controller calls."""
