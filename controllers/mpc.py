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
from controllers.family_params import NLMPCParams
from controllers.filters import PreviousFeedback
from controllers.geometry import feedforward
from controllers.interface import ControllerBase, Observation, Setup
from controllers.linear_model import generator_terms
from controllers.sampling import AHEAD_SAMPLES, CONTROL_PERIOD_S
from controllers.vehicle_params import VehicleParams

OSQP_SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
MIN_MODEL_SPEED_MPS = 1.0
MAX_TABLE_SPEED_MPS = 50.0
PHI_TABLE_STEP_MPS = 0.05
"""Eq. 7 divides by v_x: below this speed the model of this speed is used."""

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
    """The condensed QP of one step, batched over N vehicles: min 0.5 z'Pz + q'z, l <= A z <= u."""

    __slots__ = ("p", "q", "lower", "upper", "y_free", "gamma")

    def __init__(self, p, q, lower, upper, y_free, gamma) -> None:
        self.p, self.q, self.lower, self.upper, self.y_free, self.gamma = p, q, lower, upper, y_free, gamma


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
        # Lower-triangular Toeplitz index: T[r, j] = a[r - j] for r >= j, else the zero pad a[hp].
        r, j = np.meshgrid(np.arange(hp), np.arange(hp), indexing="ij")
        self._toeplitz_idx = np.where(r >= j, r - j, hp)
        # y_free[r] = sum_j w[j, r - j], w[j, m] = inputs[j] . (c A^m [B_n, E, g]): w is stored in rows of
        # 2 hp (zero beyond m = hp - 1), so w[j, r - j] is element j (2 hp - 1) + r of the flat rows
        # (r < j lands in the previous row's zero tail): a strided view, summed over j.
        self._conv = np.zeros((n, hp, 2 * hp))
        self._ones_hp = np.ones(hp)
        # Gamma (Eq. 20 with blocking u_fb[i] = z[min(i, hc-1)]): column j < hc-1 is the impulse
        # response delayed by j, the last one the step response (cumulative sum) delayed by hc-1;
        # index hp is a zero pad of both.
        self._gamma_idx = self._toeplitz_idx[:, : hc - 1]
        self._gamma_last_idx = self._toeplitz_idx[:, hc - 1]
        self._impulse = np.zeros((n, hp + 1))
        self._step_resp = np.zeros((n, hp + 1))
        self._diff = np.eye(hc) - np.eye(hc, k=-1)
        self._ddt = 2.0 * self.w_du * (self._diff.T @ self._diff)
        self._triu = np.triu_indices(hc)
        order = np.lexsort((self._triu[0], self._triu[1]))  # CSC order: by column, then row
        self._triu_csc = (self._triu[0][order], self._triu[1][order])
        self._a_con = sp.csc_matrix(np.vstack([np.eye(hc), self._diff]))
        self._steps = np.arange(hp)
        self._gen_terms = tuple(g * self.dt_s for g in generator_terms(vehicle))
        # ZOH of Eq. 7 on a speed grid, computed once (one batched expm) and interpolated per step:
        # scipy's expm costs milliseconds per call on these small matrices.
        g0, g_inv_v, g_v2 = self._gen_terms
        self._phi_speeds = np.arange(MIN_MODEL_SPEED_MPS, MAX_TABLE_SPEED_MPS + 1e-9, PHI_TABLE_STEP_MPS)
        vs = self._phi_speeds[:, None, None]
        self._phi_table = scipy.linalg.expm(g0 + g_inv_v / vs + g_v2 * vs * vs)
        self._x0 = np.zeros((n, 4))
        self._s_rows = np.zeros((n, 1 << int(np.ceil(np.log2(hp + 1))), 4))
        self._s_rows[:, 0, 0] = 1.0
        self._cols = np.zeros((n, 4, 3))
        self._markov = np.zeros((n, hp + 1, 3))
        self._inputs = np.zeros((n, hp, 3))
        self._rows = np.arange(n)[:, None]
        self._solvers: list[osqp.OSQP | None] = [None] * n  # built when a vehicle first needs one
        self._steps_total = 0
        self._steps_shortcut = 0
        self.plan = np.zeros((n, hc))
        """Last plan of moves u_fb[0..h_c-1] per vehicle (the solution, or the fallback)."""
        self._u_prev = PreviousFeedback(n)
        self.last_qp: QPData | None = None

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

    def unconstrained_optimum(self, qp: QPData) -> tuple[np.ndarray, np.ndarray]:
        """z* = -P^-1 q per vehicle and whether it satisfies every constraint (then it is the QP's
        optimum). A batch whose P cannot be factorized reports no vehicle feasible."""
        try:
            z = -np.linalg.solve(qp.p, qp.q[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return np.zeros_like(qp.q), np.zeros(len(qp.q), dtype=bool)
        hc = self.hc
        lo, hi = qp.lower, qp.upper
        dz = np.empty_like(z)  # rows of the difference matrix: z0, z1 - z0, ...
        dz[:, 0] = z[:, 0]
        np.subtract(z[:, 1:], z[:, :-1], out=dz[:, 1:])
        ok = ((z >= lo[:, :hc]) & (z <= hi[:, :hc]) & (dz >= lo[:, hc:]) & (dz <= hi[:, hc:])).all(axis=1)
        return z, ok & np.isfinite(z).all(axis=1)

    def discrete_model(self, v_mps: np.ndarray) -> np.ndarray:
        """[[Ad, Bd, Ed], [0, I]] at speeds v (n,), linearly interpolated in the precomputed table
        (grid 0.05 m/s: within 1e-6 of expm, tests/controllers/test_mpc.py); held at the table's ends."""
        x = (np.clip(v_mps, MIN_MODEL_SPEED_MPS, MAX_TABLE_SPEED_MPS) - MIN_MODEL_SPEED_MPS) / PHI_TABLE_STEP_MPS
        i = np.minimum(x.astype(int), len(self._phi_speeds) - 2)
        w = (x - i)[:, None, None]
        return (1.0 - w) * self._phi_table[i] + w * self._phi_table[i + 1]

    def build_qp(self, obs: Observation, u_fb_prev: np.ndarray | None = None) -> QPData:
        """The condensed QP of Eqs. 20-23 at this step (no solver call, no change of state).
        ``u_fb_prev``: u_fb[-1] of Eq. 23 (default: what ``step`` would use now)."""
        if u_fb_prev is None:
            u_fb_prev = self._u_prev.peek(obs.u_applied_prev, obs.u_ff)
        hp, hc, n = self.hp, self.hc, self.n
        v_obs = np.asarray(obs.v_x_mps, dtype=float)
        v = np.maximum(v_obs, MIN_MODEL_SPEED_MPS)
        phi = self.discrete_model(v)  # ZOH of Eq. 7: [[Ad, Bd, Ed], [0, I]]
        d_p = self.preview.distance_m(v_obs)
        # rows S[m] = c A^m (c = [1, 0, d_p, 0]), m = 0..hp, by doubling: log2(hp) batched products
        s_rows = self._s_rows
        s_rows[:, 0, 2] = d_p
        a_pow = phi[:, :4, :4]
        m = 1
        while m < hp + 1:
            np.matmul(s_rows[:, :m], a_pow, out=s_rows[:, m : 2 * m])
            m *= 2
            if m < hp + 1:
                a_pow = a_pow @ a_pow
        cols = self._cols  # [B_n, E, g] per vehicle, (n, 4, 3)
        np.multiply(phi[:, :4, 4], self._u_scale, out=cols[:, :, 0])
        cols[:, :, 1] = phi[:, :4, 5]
        np.negative(v, out=cols[:, 3, 2])
        markov = self._markov  # c A^m [B_n, E, g], m = 0..hp-1; row hp stays zero
        np.matmul(s_rows[:, :hp], cols, out=markov[:, :hp])

        ka = np.asarray(obs.kappa_ahead_1pm, dtype=float)
        if ka.shape[1] < hp + 1:  # too short a profile: hold its last sample
            ka = np.concatenate([ka, np.repeat(ka[:, -1:], hp + 1 - ka.shape[1], axis=1)], axis=1)
        kappa = ka[:, : hp + 1]
        shift = d_p / (v * self.dt_s)  # samples between the CoG and the preview point
        kappa_pp = self._ahead(ka, shift, hp)
        p = self.vehicle
        u_ff = feedforward(kappa_pp, p.wheelbase_m, p.steering_ratio, p.max_steering_wheel_angle_rad)
        u_ff[:, 0] = obs.u_ff

        x0 = self._x0
        x0[:, 0] = obs.e_y_cog_m
        x0[:, 1] = obs.e_y_rate_mps
        x0[:, 2] = obs.e_psi_rad
        x0[:, 3] = obs.e_psi_rate_radps
        inputs = self._inputs  # (n, hp, 3): u_ff, kappa, kappa step
        inputs[:, :, 0] = u_ff
        inputs[:, :, 1] = kappa[:, :hp]
        np.subtract(kappa[:, 1:], kappa[:, :hp], out=inputs[:, :, 2])
        conv = self._conv
        markov_t = np.ascontiguousarray(np.swapaxes(markov[:, :hp], 1, 2))  # matmul is fastest on contiguous
        np.matmul(inputs, markov_t, out=conv[:, :, :hp])
        diag = conv.reshape(n, 2 * hp * hp)[:, : hp * (2 * hp - 1)].reshape(n, hp, 2 * hp - 1)[:, :, :hp]
        y_free = (s_rows[:, 1 : hp + 1] @ x0[:, :, None])[:, :, 0]
        y_free += self._ones_hp @ diag  # sum over j (a reduction over a middle axis is slower)
        imp, stp = self._impulse, self._step_resp  # their index hp stays zero (the pad)
        imp[:, :hp] = markov_t[:, 0]
        np.cumsum(imp[:, :hp], axis=1, out=stp[:, :hp])
        gamma = np.empty((n, hp, hc))
        gamma[:, :, : hc - 1] = imp[:, self._gamma_idx]
        gamma[:, :, hc - 1] = stp[:, self._gamma_last_idx]
        gt = np.ascontiguousarray(np.swapaxes(gamma, 1, 2))
        p_mat = 2.0 * (gt @ gamma) + self._ddt
        q = 2.0 * (gt @ y_free[:, :, None])[:, :, 0]
        q[:, 0] -= 2.0 * self.w_du * u_fb_prev

        # largest change of the normalized total command in one sample (the loop's rate limit)
        r = (max_rate_radps(self.vehicle, v_obs) * self._rate_scale)[:, None]
        ff = u_ff[:, :hc]
        # change of u_ff per move; the first is relative to the applied total (its u_fb part is in z)
        d_ff = np.empty((n, hc))
        d_ff[:, 0] = ff[:, 0] - obs.u_applied_prev
        np.subtract(ff[:, 1:], ff[:, :-1], out=d_ff[:, 1:])
        lower = np.concatenate([np.maximum(-1.0 - ff, -1.0), -d_ff - r], axis=1)
        upper = np.concatenate([np.minimum(1.0 - ff, 1.0), -d_ff + r], axis=1)
        return QPData(p_mat, q, lower, upper, y_free, gamma)

    def _ahead(self, ka: np.ndarray, shift: np.ndarray, count: int) -> np.ndarray:
        """kappa at fractional sample indices shift + (0..count-1), clamped to the samples given."""
        k = ka.shape[1]
        pos = shift[:, None] + self._steps[None, :count]
        np.minimum(np.maximum(pos, 0.0, out=pos), k - 1, out=pos)
        i0 = np.minimum(pos.astype(np.intp), k - 2)
        pos -= i0  # weight of the upper neighbour (1 at the clamped end)
        i0 += self._rows * k  # flat indices into the (n, k) profile
        flat = ka.reshape(-1)
        lo = flat[i0]
        return lo + pos * (flat[i0 + 1] - lo)

    def step(self, obs: Observation) -> np.ndarray:
        qp = self.build_qp(obs, self._u_prev.step(obs.u_applied_prev, obs.u_ff))
        self.last_qp = qp
        n, hc = self.n, self.hc
        status = np.full(n, OSQP_SOLVED, dtype=np.int64)
        iters = np.zeros(n, dtype=np.int64)
        fallback = np.zeros(n, dtype=bool)
        if self.shortcut:
            z, shortcut = self.unconstrained_optimum(qp)
        else:
            z, shortcut = qp.q, np.zeros(n, dtype=bool)
        self.plan[shortcut] = z[shortcut]
        need = np.flatnonzero(~shortcut)
        self._steps_total += n
        self._steps_shortcut += n - len(need)
        if len(need):
            self._solve_osqp(qp, need, status, iters, fallback)
        # project the applied move onto its bounds (angle rows win if the two are disjoint)
        lo = np.maximum(qp.lower[:, 0], qp.lower[:, hc])
        hi = np.minimum(qp.upper[:, 0], qp.upper[:, hc])
        u0 = np.minimum(np.maximum(self.plan[:, 0], lo), hi)
        u0 = np.minimum(np.maximum(u0, qp.lower[:, 0]), qp.upper[:, 0])
        self.plan[:, 0] = u0
        self.diagnostics = {"mpc_status": status, "mpc_iterations": iters, "mpc_fallback": fallback,
                            "mpc_shortcut": shortcut}
        return u0.copy()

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
