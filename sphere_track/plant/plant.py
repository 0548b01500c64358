"""The simulated sphere: the Euler–Lagrange model (eq. 3) plus the rolling kinematics (eq. 2).

State s = [q (4), q̇ (4), X, Y, φ]. Over one control interval the torque is held (zero-order hold,
as the 50 Hz bottom controllers apply it) and SciPy integrates

    q̈ = M(q)⁻¹ (E τ + Q_extra − N(q, q̇)),
    Ẋ = v cos φ,  Ẏ = v sin φ,  φ̇ = v tan(q_r) / R,   v = R θ̇   (eq. 2).

The right-hand side is one CasADi Function of one stacked vector, built once per plant and bound
to preallocated arrays (``Function.buffer``): at these sizes the per-call overhead, not the
arithmetic, is the cost. The explicit Runge–Kutta methods run through one persistent
``scipy.integrate.ode`` integrator per plant (RK45 → ``dopri5``, the same Dormand–Prince 5(4)
pair; DOP853 → ``dop853``; LSODA → ``lsoda``), restarted at each interval, which avoids
``solve_ivp``'s set-up on every 20 ms step; the implicit ones (Radau, BDF) use ``solve_ivp``.
RK45, the default, calls SciPy's DOPRI5 code directly (``dopri5.py``: the same Fortran and
settings, without the 0.7 s import of ``scipy.integrate``), or ``ode`` where that is not possible.

With a ``Terrain`` (``sphere_track.terrain``) the plant is the paper's *real* model: the
terrain's generalised force enters eq. 11 beside E τ, and its realised kinematics (slip, creep:
the Δδ of eq. 14) replace eq. 2 in the pose rate. Both are folded into the same compiled RHS;
the only per-call input from Python is the terrain's time-indexed disturbance n(t).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import math

import casadi as ca
import numpy as np

from sphere_track.model.dynamics import EulerLagrangeModel, nominal_model
from sphere_track.model.params import RobotParams

if TYPE_CHECKING:
    from sphere_track.terrain.base import Terrain

GeneralizedForce = Callable[[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""Hook (t, pose, q, q̇, τ) -> (4,) generalised force added to E τ (terrain effects)."""

_N_STATE = 11
_N_NOISE = 2  # terrain disturbance channels (sphere_track.terrain.base.N_NOISE)
_N_Z = _N_STATE + 2 + 4 + _N_NOISE  # [s, τ, Q_extra, n]
_ODE_INTEGRATORS = {"RK45": "dopri5", "DOP853": "dop853", "LSODA": "lsoda"}  # Fortran codes, one set-up per plant
_NSTEPS = 100_000  # steps allowed per 20 ms interval: never the limit (a stiff blow-up fails on step size first)


@dataclass(frozen=True)
class PlantState:
    t_s: float
    pose: np.ndarray  # (3,) [X, Y, φ]
    q: np.ndarray  # (4,) [θ, α, q_r, β]
    qdot: np.ndarray  # (4,)
    R: float = 0.4  # shell radius, so that v needs nothing else

    @property
    def v(self) -> float:
        """Forward speed R θ̇ (m/s)."""
        return float(self.R * self.qdot[0])


def rhs_function(model: EulerLagrangeModel, terrain: Terrain | None = None) -> ca.Function:
    """ṡ = f([s, τ, Q_extra, n]) as one SX Function: eq. 2 + eq. 3 (nominal), or with a
    terrain the real eq. 11 (Q_terrain added to E τ) and eq. 14 (realised pose rate)."""
    R = model.params.R
    z = ca.SX.sym("z", _N_Z)
    q, qdot, pose = z[0:4], z[4:8], z[8:11]
    tau, extra, noise = z[11:13], z[13:17], z[17:19]
    if terrain is None:
        v = R * qdot[0]
        phi = pose[2]
        pose_dot = ca.vertcat(v * ca.cos(phi), v * ca.sin(phi), v * ca.tan(q[2]) / R)
    else:
        Q_terrain, pose_dot, _ = terrain.symbolic(pose, q, qdot, tau, noise)
        extra = extra + Q_terrain
    qddot = model.qddot_fn(q, qdot, tau, extra)
    return ca.Function("sphere_rhs", [z], [ca.vertcat(qdot, qddot, pose_dot)], ["z"], ["sdot"])


class SpherePlant:
    """Integrates the sphere over control intervals with the torque held."""

    def __init__(
        self,
        params: RobotParams,
        rtol: float = 1e-6,
        atol: float = 1e-8,
        method: str = "RK45",
        generalized_force: GeneralizedForce | None = None,
        terrain: Terrain | None = None,
        compiled: bool = False,
    ) -> None:
        """``method``: a ``scipy.integrate.solve_ivp`` method; ``rtol``, ``atol`` > 0 (a config's
        are checked by sphere_track.schema.backend.Sim, where a user's mistake is one line).
        ``compiled``: evaluate the right-hand side as compiled C (``sphere_track.compiled``,
        cached on disk; the simulated backend's default) instead of CasADi's interpreter: the
        same function, ~10x cheaper per call. SciPy integrates it either way."""
        self.params = params
        self._R = params.R
        self.rtol, self.atol, self.method = float(rtol), float(atol), method
        self.generalized_force = generalized_force
        self.terrain = terrain
        self._library = None  # the compiled RHS's library, when there is one
        self._rhs = (self._compiled_rhs() if compiled else None) or rhs_function(self.model, terrain)
        self._z = np.zeros(_N_Z)  # input buffer [s, τ, Q_extra, n], bound to the Function below
        # the terrain's disturbance n(t), or None: without one n stays the zeros it starts as
        self._noise = None if terrain is None or getattr(terrain, "disturbance", True) is None else terrain.noise
        self._sdot = np.zeros(_N_STATE)  # output buffer
        # The buffer object must outlive every call: keep it as an attribute.
        self._rhs_buffer, self._rhs_eval = self._rhs.buffer()
        self._rhs_buffer.set_arg(0, memoryview(self._z))
        self._rhs_buffer.set_res(0, memoryview(self._sdot))
        self._ode = None
        if method in _ODE_INTEGRATORS:
            from sphere_track.plant import dopri5

            runner = dopri5.load() if method == "RK45" else None
            if runner is not None:
                self._ode = dopri5.Dopri5(runner, self._fast_derivative() or self._derivative, self.rtol, self.atol,
                                          _NSTEPS)
            else:
                from scipy.integrate import ode

                self._ode = ode(self._derivative).set_integrator(
                    _ODE_INTEGRATORS[method], rtol=self.rtol, atol=self.atol, nsteps=_NSTEPS
                )
        self._t = 0.0
        self._s = np.zeros(_N_STATE)
        self._ode_at_state = False  # whether the ode integrator's (t, y) is this plant's state

    @property
    def model(self) -> EulerLagrangeModel:
        """The nominal Euler–Lagrange model (differentiated on first use: a compiled plant whose
        library is cached never needs it)."""
        return nominal_model(self.params)

    def _compiled_rhs(self) -> ca.Function | None:
        """The RHS as compiled C, keyed by the robot's parameters and the terrain's description
        (a terrain without one, e.g. a user's, is keyed by its generated code)."""
        import dataclasses
        import hashlib

        from sphere_track import compiled

        terrain = self.terrain
        key: dict = {"robot": dataclasses.asdict(self.params)}
        if terrain is not None:
            described = getattr(terrain, "cache_key", None)
            if described is None:
                gen = ca.CodeGenerator("sphere_rhs.c")
                gen.add(rhs_function(self.model, terrain))
                described = {"code": hashlib.sha256(gen.dump().encode()).hexdigest()}
            key["terrain"] = described
        sources = ("sphere_track.plant.plant", "sphere_track.model.dynamics", "sphere_track.terrain.base",
                   "sphere_track.terrain.effects", "sphere_track.terrain.heightfield", "sphere_track.terrain.regions",
                   "sphere_track.terrain.surface")
        got = compiled.load("sphere_rhs", key, sources, lambda: rhs_function(self.model, terrain))
        if got is None:
            return None
        self._library = got[1]
        return got[0]

    def _fast_derivative(self):
        """``_derivative`` as a C callable (``rhs_shim.py``), where it would do nothing but copy the
        state in, read the terrain's own disturbance and evaluate the compiled RHS. None otherwise
        (a hook, a disturbance of another kind, an interpreted RHS)."""
        from sphere_track.terrain.disturbance import OUDisturbance

        noise = None if self._noise is None else self.terrain.disturbance
        if self._library is None or self.generalized_force is not None or not (
                noise is None or (type(noise) is OUDisturbance and noise.channels == _N_NOISE)):
            return None
        from sphere_track.plant import rhs_shim

        return rhs_shim.callable_rhs(self._library, "sphere_rhs", self._z, _N_STATE, self._sdot, owner=self,
                                     noise=noise, noise_at=_N_Z - _N_NOISE)

    # ---------------------------------------------------------------------------------------
    @property
    def state(self) -> PlantState:
        # views, not copies: every step and reset makes a new state array, and none is written after
        s = self._s
        return PlantState(self._t, s[8:11], s[0:4], s[4:8], self._R)

    def reset(self, pose: np.ndarray, q0: np.ndarray | None = None, qdot0: np.ndarray | None = None) -> PlantState:
        """Start at ``pose`` = [X, Y, φ]; joints default to the pendulum-down rest state."""
        s = np.zeros(_N_STATE)
        s[8:11] = _vector(pose, 3, "pose")
        if q0 is not None:
            s[0:4] = _vector(q0, 4, "q0")
        if qdot0 is not None:
            s[4:8] = _vector(qdot0, 4, "qdot0")
        self._t, self._s = 0.0, s
        self._ode_at_state = False
        return self.state

    def step(self, tau: np.ndarray, dt_s: float) -> PlantState:
        """Advance by ``dt_s`` seconds with ``tau`` = [τ_v, τ_r] held constant."""
        tau = np.asarray(tau, dtype=float).reshape(-1)
        if tau.shape != (2,):
            raise ValueError(f"tau must have shape (2,) (got {tau.shape})")
        if not (math.isfinite(tau[0]) and math.isfinite(tau[1])):  # two floats: no numpy call
            raise FloatingPointError(f"non-finite torque {tau.tolist()} at t = {self._t:.3f} s")
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be finite and > 0 (got {dt_s!r})")
        t0 = self._t
        self._z[11:13] = tau  # held over the interval (zero-order hold)
        if self._ode is not None:
            # Each integrate() is a fresh call of the Fortran code from the integrator's current
            # (t, y), so continuing from the last interval's end is the same integration as
            # set_initial_value(state, t0) without re-allocating its work arrays every 20 ms;
            # after a reset (or a failed interval) the integrator is set up again.
            if not self._ode_at_state:
                self._ode.set_initial_value(self._s, t0)
                self._ode_at_state = True
            s = np.array(self._ode.set_f_params(tau).integrate(t0 + dt_s))
            if not self._ode.successful():
                self._ode_at_state = False
                raise FloatingPointError(f"plant integration failed at t = {t0:.3f} s "
                                         f"({self.method}, status {self._ode.get_return_code()})")
        else:
            from scipy.integrate import solve_ivp

            sol = solve_ivp(self._derivative, (t0, t0 + dt_s), self._s, method=self.method,
                            args=(tau,), rtol=self.rtol, atol=self.atol)
            if sol.status != 0:
                raise FloatingPointError(f"plant integration failed at t = {t0:.3f} s: {sol.message}")
            s = sol.y[:, -1]
        # One check per interval: a non-finite derivative makes the end state non-finite too.
        if not math.isfinite(s @ s):  # any NaN/inf makes it non-finite (|s| ≪ 1e150 here); cheaper than a sum
            raise FloatingPointError(f"plant state became non-finite at t = {t0 + dt_s:.3f} s")
        self._t, self._s = t0 + float(dt_s), s
        return self.state

    # ---------------------------------------------------------------------------------------
    def _derivative(self, t: float, s: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """ṡ at (t, s) with τ held; called ~14 times per interval, so it does only what changes:
        τ is written into the input buffer once per interval (``step``), Q_extra stays zero
        unless a ``generalized_force`` hook is set."""
        z = self._z
        z[0:_N_STATE] = s
        if self.generalized_force is not None:
            extra = np.asarray(self.generalized_force(t, s[8:11], s[0:4], s[4:8], tau), dtype=float).reshape(-1)
            if extra.shape != (4,):
                raise ValueError(f"generalized_force must return shape (4,) (got {extra.shape})")
            z[13:17] = extra
        if self._noise is not None:
            z[17:19] = self._noise(t)  # a function of t alone: same for any step sequence
        self._rhs_eval()
        # dopri5/dop853/lsoda copy the values into their own work arrays; solve_ivp's methods keep
        # references (RK23's stored f, BDF's Jacobian differences), so they get a fresh array.
        return self._sdot if self._ode is not None else self._sdot.copy()


def _vector(x, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},) (got {a.shape})")
    if not np.all(np.isfinite(a)):
        raise FloatingPointError(f"{name} is not finite: {a.tolist()}")
    return a
