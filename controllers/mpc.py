"""The "NLMPC" of §4.5 as a linear time-varying MPC, condensed and solved by OSQP.

Each step, Eq. 7 (corrected, controllers.linear_model) is discretized by ZOH at T_s at the current
v_x and used over the whole horizon, as §4.5 describes (the model is LTV in v_x only).

Prediction (i = 0..h_p-1), measured state x0 = [e_y, de_y/dt, e_psi, de_psi/dt] at the CoG from the
Observation (§4.5: all four states measured, not estimated):
    x[i+1] = A x[i] + B_n (u_ff[i] + u_fb[i]) + E kappa[i] + g (kappa[i+1] - kappa[i])
- B_n = B delta_max / R_S: the plant input is the road-wheel angle of Eq. 24's normalized total;
- u_ff[i] of Eq. 25 at the curvature ahead of the preview point (how the loop computes it:
  controllers.geometry.feedforward of kappa at P_p), kappa[i] at the CoG's future position
  (Observation.kappa_ahead_1pm, linear interpolation between its samples); u_ff[0] is the applied one;
- g = [0, 0, 0, -v_x]: the jump of de_psi/dt at a curvature step (see controllers.linear_model).
Output y[i] = e_y + d_p e_psi (linearized lateral error at the preview point, Fig. 2; d_p per setup).

Decision variable (condensing): the h_c moves z = u_fb[0..h_c-1] (normalized), held constant after
h_c (Eq. 20 with the usual control-horizon blocking). Cost (Eqs. 21-23), y_r = 0:
    J = sum_{i=1}^{h_p} y[i]^2 + w_du sum_{i=0}^{h_c-1} (u_fb[i] - u_fb[i-1])^2,
u_fb[-1] being the previous step's applied u_fb: the observed previous command minus the previous
feedforward (controllers.filters.PreviousFeedback; Eq. 23's i = h_c term is zero by the blocking).
Table 3's weight labelled w_u-double-dot is this rate weight, as a MATLAB nlmpc weight: MATLAB's
cost is sum (w du)^2, so the presets hold w_du = w^2 (controllers/data/presets.toml).
Constraints on the h_c moves (i = 0..h_c-1):
    angle: |u_ff[i] + u_fb[i]| <= 1 and |u_fb[i]| <= 1;
    rate:  |(u_ff[i] + u_fb[i]) - (u_ff[i-1] + u_fb[i-1])| <= r(v_x) T_s / delta_max,
the total at i = -1 being the command actually applied at the previous step
(Observation.u_applied_prev: after the loop's limits of controllers.command_limits, or what the loop
sent instead) and r the same limiter's speed-scheduled steering-wheel rate. Both bind the physical
steering wheel, hence the total command. They are always jointly feasible except when the
feedforward alone moves by more than the rate allows while the feedback is at its own +-1 bound;
moves after h_c are not constrained (they are not decisions). The QP has h_c variables and 2 h_c constraints.

Solver. Exact shortcut first: the unconstrained minimiser z* = -P^-1 q of every vehicle (one batched
dense solve; P is positive definite) is checked against all 2 h_c constraints; where it is
feasible it is the QP's optimum (convex QP), exactly, and no iterative solver runs. Only the
vehicles whose z* violates a constraint go to OSQP: one instance per vehicle, set up once with a
fixed sparsity (P dense upper triangle, A = [I; difference matrix], constant); each call updates
P, q, l, u and warm-starts from the shifted previous plan, with an iteration cap. Fallback when
OSQP does not return "solved": apply the shifted previous plan. The applied first move is always
projected onto its bounds, so the constraints hold to machine precision even with an inaccurate
or fallback plan.
Diagnostics: mpc_status (OSQP status_val, 1 = solved; the shortcut counts as solved),
mpc_iterations (0 for the shortcut), mpc_fallback, mpc_shortcut; ``shortcut_fraction`` over the
vehicle-steps since the last reset.
"""

from __future__ import annotations

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp

from controllers.command_limits import max_rate_radps
from controllers.elementwise import column
from controllers.family_params import NLMPCParams
from controllers.feedback_kernels import warm_up as warm_up_feedback
from controllers.filters import PreviousFeedback
from controllers.geometry import feedforward
from controllers.interface import ControllerBase, Observation, Setup
from controllers.linear_model import generator_terms
from controllers.mpc_kernels import (
    MAX_TABLE_SPEED_MPS,
    MIN_MODEL_SPEED_MPS,
    PHI_TABLE_STEP_MPS,
    build_qp_batch,
    first_move,
    model_batch,
    preview_profile,
    profile_at,
    qp_buffers,
    warm_up,
)
from controllers.sampling import AHEAD_SAMPLES, CONTROL_PERIOD_S
from controllers.vehicle_params import VehicleParams

OSQP_SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
_NONE = np.zeros(0, dtype=np.intp)

DEFAULT_OSQP_SETTINGS = {
    "max_iter": 200,
    "eps_abs": 1e-5,
    "eps_rel": 1e-5,
    "check_termination": 5,
    "polishing": False,
    "warm_starting": True,
    "verbose": False,
}


class QPData:
    """The condensed QP of one step, batched over N vehicles: min 0.5 z'Pz + q'z, l <= A z <= u;
    with the unconstrained minimiser z = -P^-1 q and whether it satisfies every constraint."""

    __slots__ = ("p", "q", "lower", "upper", "y_free", "gamma", "z", "feasible")

    def __init__(self, p, q, lower, upper, y_free, gamma, z, feasible) -> None:
        self.p, self.q, self.lower, self.upper, self.y_free, self.gamma = p, q, lower, upper, y_free, gamma
        self.z, self.feasible = z, feasible


class MPCController(ControllerBase):
    """Batched LTV MPC (§4.5), parameters controllers.family_params.NLMPCParams.

    It reads the whole curvature profile: kappa at the CoG over steps 0..h_p, and at the preview
    point, d_p / (v_x T_s) samples further (without bound as v_x -> 0; clamped to the last sample)."""

    profile_samples = AHEAD_SAMPLES

    def __init__(
        self,
        setup: Setup,
        vehicle: VehicleParams,
        n: int = 1,
        dt_s: float = CONTROL_PERIOD_S,
        osqp_settings: dict | None = None,
        shortcut: bool = True,
    ) -> None:
        """``shortcut=False`` sends every vehicle to OSQP (for tests and comparisons)."""
        super().__init__(setup, n, dt_s)
        p = setup.params_of(NLMPCParams)  # horizons checked before anything of size hp^2 is allocated
        self.vehicle = vehicle
        self.hp, self.hc, self.w_du = p.hp, p.hc, p.w_du
        self._rate_scale = self.dt_s / vehicle.max_steering_wheel_angle_rad
        self.settings = dict(DEFAULT_OSQP_SETTINGS, **(osqp_settings or {}))
        self.shortcut = shortcut
        hp, hc = self.hp, self.hc
        self._u_scale = vehicle.max_road_wheel_angle_rad
        self._diff = np.eye(hc) - np.eye(hc, k=-1)
        self._ddt = 2.0 * self.w_du * (self._diff.T @ self._diff)
        self._triu = np.triu_indices(hc)
        order = np.lexsort((self._triu[0], self._triu[1]))  # CSC order: by column, then row
        self._triu_csc = (self._triu[0][order], self._triu[1][order])
        self._a_con = sp.csc_matrix(np.vstack([np.eye(hc), self._diff]))
        self._gen_terms = tuple(g * self.dt_s for g in generator_terms(vehicle))
        # ZOH of Eq. 7 on a speed grid, computed once (one batched expm) and interpolated per step:
        # scipy's expm costs milliseconds per call on these small matrices.
        g0, g_inv_v, g_v2 = self._gen_terms
        self._phi_speeds = np.arange(MIN_MODEL_SPEED_MPS, MAX_TABLE_SPEED_MPS + 1e-9, PHI_TABLE_STEP_MPS)
        vs = self._phi_speeds[:, None, None]
        self._phi_table = scipy.linalg.expm(g0 + g_inv_v / vs + g_v2 * vs * vs)
        # (h_p, d_p0, t_p, delta_road_max, w_du, T_s / delta_max): build_qp_batch's constants
        self._consts = np.array([hp, self.preview.d_p0_m, self.preview.t_p_s, self._u_scale, self.w_du,
                                 self._rate_scale])
        self._solvers: list[osqp.OSQP | None] = [None] * n  # built when a vehicle first needs one
        self._steps_total = 0
        self._steps_shortcut = 0
        self.plan = np.zeros((n, hc))
        """Last plan of moves u_fb[0..h_c-1] per vehicle (the solution, or the fallback)."""
        self._u_prev = PreviousFeedback(n)
        self.last_qp: QPData | None = None
        """The QP of the last step (its arrays are reused: valid until the next step)."""
        self._qp = QPData(*qp_buffers(n, hp, hc))
        # compiled or loaded now, not in the first step of a drive: this module's kernels and those of
        # the others that step calls (the u_fb[-1] filter of Eq. 23, Eq. 25 over the horizon, the rate
        # limit at one speed); tests/vehicle_io/test_no_compile_in_cycles.py finds any left out
        warm_up()
        warm_up_feedback()
        feedforward(np.zeros((1, 2)), vehicle.wheelbase_m, vehicle.steering_ratio, vehicle.max_steering_wheel_angle_rad)
        max_rate_radps(vehicle, 1.0)

    def _new_solver(self) -> osqp.OSQP:
        hc = self.hc
        rows, cols = self._triu_csc
        indptr = np.concatenate([[0], np.cumsum(np.arange(1, hc + 1))])
        p0 = sp.csc_matrix((np.where(rows == cols, 1.0, 0.0), rows, indptr), shape=(hc, hc))
        s = osqp.OSQP()
        inf = np.full(2 * hc, np.inf)
        s.setup(p0, np.zeros(hc), self._a_con, -inf, inf, **self.settings)
        return s

    def reset(self) -> None:
        self.plan.fill(0.0)
        self._u_prev.reset()
        self.diagnostics = {}
        # fresh solvers: no warm start from a previous run
        self._solvers = [None] * self.n
        self._steps_total = 0
        self._steps_shortcut = 0

    @property
    def shortcut_fraction(self) -> float:
        """Fraction of vehicle-steps since the last reset solved by the exact shortcut (no OSQP)."""
        return self._steps_shortcut / self._steps_total if self._steps_total else float("nan")

    def discrete_model(self, v_mps: np.ndarray) -> np.ndarray:
        """[[Ad, Bd, Ed], [0, I]] at speeds v (n,), linearly interpolated in the precomputed table
        (grid 0.05 m/s: within 1e-6 of expm, tests/controllers/test_mpc.py); held at the table's ends."""
        return model_batch(self._phi_table, column(v_mps))

    def build_qp(self, obs: Observation, u_fb_prev: np.ndarray | None = None) -> QPData:
        """The condensed QP of Eqs. 20-23 at this step (no solver call, no change of state).
        ``u_fb_prev``: u_fb[-1] of Eq. 23 (default: what ``step`` would use now)."""
        if u_fb_prev is None:
            u_fb_prev = self._u_prev.peek(obs.u_applied_prev, obs.u_ff)
        return self._build(obs, u_fb_prev, self.plan.copy(), QPData(*qp_buffers(self.n, self.hp, self.hc)))

    def _build(self, obs: Observation, u_fb_prev: np.ndarray, plan: np.ndarray, qp: QPData) -> QPData:
        """build_qp into ``qp``'s arrays, writing the feasible unconstrained optima into ``plan``'s rows."""
        n, hp = self.n, self.hp
        v_obs = column(obs.v_x_mps, n)
        ka = obs.kappa_ahead_1pm
        if not (type(ka) is np.ndarray and ka.dtype == np.float64 and ka.flags.c_contiguous):
            ka = np.ascontiguousarray(ka, dtype=np.float64)
        # u_ff of Eq. 25 at the preview point ahead (the loop's controllers.geometry.feedforward),
        # on the profile held to at least h_p + 1 samples
        pv = self.preview
        kappa_pp = preview_profile(ka, v_obs, pv.d_p0_m, pv.t_p_s, self.dt_s, hp, max(ka.shape[1], hp + 1))
        p = self.vehicle
        u_ff = feedforward(kappa_pp, p.wheelbase_m, p.steering_ratio, p.max_steering_wheel_angle_rad)
        # the loop's rate limit (controllers.command_limits)
        rate = np.array([max_rate_radps(p, float(v_obs[0]))]) if n == 1 else max_rate_radps(p, v_obs)
        build_qp_batch(self._phi_table, self._consts, self._ddt, v_obs, column(obs.e_y_cog_m, n),
                       column(obs.e_y_rate_mps, n), column(obs.e_psi_rad, n), column(obs.e_psi_rate_radps, n), ka,
                       u_ff, column(obs.u_ff, n), column(obs.u_applied_prev, n), rate, column(u_fb_prev, n), plan,
                       qp.p, qp.q, qp.lower, qp.upper, qp.y_free, qp.gamma, qp.z, qp.feasible)
        return qp

    def _ahead(self, ka: np.ndarray, shift: np.ndarray, count: int) -> np.ndarray:
        """kappa at fractional sample indices shift + (0..count-1), clamped to the samples given."""
        ka = np.ascontiguousarray(ka, dtype=np.float64)
        return profile_at(ka, column(shift), count, ka.shape[1])

    def step(self, obs: Observation) -> np.ndarray:
        n = self.n
        # the exact shortcut writes its optima into the plan (into a scratch copy without it)
        qp = self._build(obs, self._u_prev.step(obs.u_applied_prev, obs.u_ff),
                         self.plan if self.shortcut else self.plan.copy(), self._qp)
        self.last_qp = qp
        status = np.full(n, OSQP_SOLVED, dtype=np.int64)
        iters = np.zeros(n, dtype=np.int64)
        fallback = np.zeros(n, dtype=bool)
        # a diagnostic, so a copy: it outlives the reused QP buffers
        shortcut = qp.feasible.copy() if self.shortcut else np.zeros(n, dtype=bool)
        need = np.flatnonzero(~shortcut) if n > 1 or not shortcut[0] else _NONE
        self._steps_total += n
        self._steps_shortcut += n - len(need)
        if len(need):
            self._solve_osqp(qp, need, status, iters, fallback)
        u0 = first_move(self.plan, qp.lower, qp.upper, self.hc)
        self.diagnostics = {"mpc_status": status, "mpc_iterations": iters, "mpc_fallback": fallback,
                            "mpc_shortcut": shortcut}
        return u0

    def _solve_osqp(self, qp: QPData, need: np.ndarray, status: np.ndarray, iters: np.ndarray,
                    fallback: np.ndarray) -> None:
        """OSQP on the vehicles ``need`` (their unconstrained optimum is infeasible); writes plan."""
        plan = self.plan
        shifted = np.concatenate([plan[need, 1:], plan[need, -1:]], axis=1)
        rows, cols = self._triu_csc
        p = qp.p[need]
        # scaling the cost leaves the minimiser unchanged and suits ADMM's step better (fewer caps hit)
        scale = self.hc / np.einsum("nii->n", p)
        # OSQP's binding reads raw buffers: every row passed must be C-contiguous (fancy indexing
        # over the last two axes returns a column-major array, whose rows are strided)
        px = np.ascontiguousarray(p[:, rows, cols] * scale[:, None])
        q = np.ascontiguousarray(qp.q[need] * scale[:, None])
        lower, upper = np.ascontiguousarray(qp.lower[need]), np.ascontiguousarray(qp.upper[need])
        for j, i in enumerate(need):
            solver = self._solvers[i]
            if solver is None:
                solver = self._solvers[i] = self._new_solver()
            solver.update(Px=px[j], q=q[j], l=lower[j], u=upper[j])
            solver.warm_start(x=shifted[j])
            res = solver.solve(raise_error=False)
            status[i] = res.info.status_val
            iters[i] = res.info.iter
            if status[i] == OSQP_SOLVED:
                plan[i] = res.x
            else:
                fallback[i] = True
                plan[i] = shifted[j]
