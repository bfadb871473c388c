"""The five feedback-controller families of §4, by ``Setup.kind``, with their parameter checks.

kind   | class (module)                 | params (units)
lqr    | LQRController (lqr)            | q1..q4 (Eq. 9, SI state units, R = 1 per rad^2), n_lqr (Eq. 10)
mfc    | MFCController (mfc)            | kp [1/s^2], kd [1/s], alpha [m/s^2 per unit u_fb], c (Eq. 15, 1.5)
samfc  | SAMFCController (mfc)          | kp, kd, alpha0, vx0_mps [m/s], k_alpha [(m/s^2)/(m/s)], c
pid    | PIDController (pid)            | kp [1/m], ki [1/(m s)], kd [s/m], n_pid [1/s]
nlmpc  | MPCController (mpc)            | hp, hc [samples], w_du (Eq. 23)

Modules are imported when a family is first built: python-control (LQR) and OSQP (MPC) are slow
to import and most commands need neither.
"""

from __future__ import annotations

from collections.abc import Callable

from controllers.interface import Controller, Setup
from controllers.setup_checks import check_horizons, check_lqr_weights
from controllers.vehicle_params import VehicleParams

# kind -> (required params, optional params)
PARAMS: dict[str, tuple[frozenset[str], frozenset[str]]] = {
    "lqr": (frozenset({"q1", "q2", "q3", "q4", "n_lqr"}), frozenset()),
    "mfc": (frozenset({"kp", "kd", "alpha"}), frozenset({"c"})),
    "samfc": (frozenset({"kp", "kd", "alpha0", "vx0_mps", "k_alpha"}), frozenset({"c"})),
    "pid": (frozenset({"kp", "kd", "n_pid"}), frozenset({"ki"})),
    "nlmpc": (frozenset({"hp", "hc", "w_du"}), frozenset()),
}


def check_params(setup: Setup) -> None:
    """Raise a one-line ValueError for missing, unknown or non-numeric parameters."""
    required, optional = PARAMS[setup.kind]
    given = set(setup.params)
    missing, unknown = sorted(required - given), sorted(given - required - optional)
    if missing or unknown:
        parts = ([f"missing {missing}"] if missing else []) + ([f"unknown {unknown}"] if unknown else [])
        raise ValueError(f"setup {setup.name!r} ({setup.kind}): params " + ", ".join(parts))
    for key, val in setup.params.items():
        if isinstance(val, bool) or not isinstance(val, int | float):
            raise ValueError(f"setup {setup.name!r}: param {key} must be a number (got {val!r})")
    if setup.kind == "nlmpc":
        for key in ("hp", "hc"):
            if float(setup.params[key]) != int(setup.params[key]):
                raise ValueError(f"setup {setup.name!r}: {key} must be a whole number of samples")
        check_horizons(setup.name, int(setup.params["hp"]), int(setup.params["hc"]))
    if setup.kind == "lqr":
        check_lqr_weights(setup.name, [setup.params[k] for k in ("q1", "q2", "q3", "q4")])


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


_BUILDERS: dict[str, Callable[[Setup, VehicleParams, int, float], Controller]] = {
    "lqr": _lqr,
    "mfc": _mfc,
    "samfc": _samfc,
    "pid": _pid,
    "nlmpc": _nlmpc,
}


def _checked(kind: str) -> Callable[[Setup, VehicleParams, int, float], Controller]:
    build = _BUILDERS[kind]

    def factory(setup: Setup, vehicle: VehicleParams, n: int, dt_s: float) -> Controller:
        check_params(setup)
        return build(setup, vehicle, n, dt_s)

    return factory


FAMILIES: dict[str, Callable[[Setup, VehicleParams, int, float], Controller]] = {
    kind: _checked(kind) for kind in _BUILDERS
}
"""kind -> factory(setup, vehicle, n, dt_s), what controllers.registry registers."""
