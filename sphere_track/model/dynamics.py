"""The Euler–Lagrange sphere, M(q) q̈ + N(q, q̇) = E τ (paper eq. 3 / eq. 11).

Generalised coordinates q = [θ, α, q_r, β]:

* θ   shell rolling angle about its axle (v = R θ̇ when it rolls without slip);
* α   absolute pitch of the frame + pendulum assembly, from the vertical;
* q_r absolute lean (roll) of the frame/axle about the forward axis;
* β   pendulum roll relative to the frame (the roll joint).

Body orientations in the local heading frame (x forward, y left, z up):
shell R_x(q_r) R_y(θ), frame R_x(q_r) R_y(α), pendulum R_x(q_r) R_y(α) R_x(β). The shell is
axisymmetric about its axle, so θ is cyclic. Frame and pendulum COMs lie l_f and l_p below the
centre along their body −z.

The centre moves by rolling without slip in both directions, (R θ̇, −R q̇_r, 0) in the heading
frame. We take that frame as inertial, i.e. the yaw rate's share of the kinetic energy is
neglected: yaw enters through the rolling kinematics (eq. 2) at the plant level, and at the
speeds the planner commands (≤ ~1 m/s, |q_r| ≲ 0.3 rad) the yaw rate v tan(q_r)/R stays below
~1 rad/s, whose kinetic energy is small beside the pitch/lean motion it would couple to. With
that choice both constraints are holonomic (x = Rθ, y = −R q_r), so substituting them in the
Lagrangian is exact for the model, and the unforced, undamped model conserves T + U.

Actuation (E, 4×2): τ_v acts between shell and frame/pendulum in pitch (on θ − α), τ_r between
frame and pendulum in roll (on β). Dissipation is viscous: rolling damping on θ, bearing damping
on θ − α and on β, lean damping on q_r (all from ``RobotParams``; zero in the energy test).

Sign of the lean: the Lagrangian is invariant under the lateral mirror (q_r, β, τ_r) →
−(q_r, β, τ_r), so M and N do not depend on whether a positive q_r is read as leaning one way or
the other; the plant reads it as eq. 2 does (positive q_r turns left).
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from sphere_track.model.params import RobotParams

E = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
"""Input matrix of eq. 3: columns τ_v (shell vs frame in pitch), τ_r (frame vs pendulum in roll)."""


def _rot_x(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))


def _rot_y(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))


def _time_derivative(expr: ca.SX, q: ca.SX, qdot: ca.SX) -> ca.SX:
    """d/dt of an expression of q alone (any shape): Σ ∂expr/∂q_i q̇_i."""
    flat = ca.reshape(expr, expr.numel(), 1)
    return ca.reshape(ca.jtimes(flat, q, qdot), expr.shape[0], expr.shape[1])


def _body_rate(Rm: ca.SX, q: ca.SX, qdot: ca.SX) -> ca.SX:
    """Angular velocity in body axes, vee(Rᵀ Ṙ)."""
    W = ca.mtimes(Rm.T, _time_derivative(Rm, q, qdot))
    return ca.vertcat(W[2, 1], W[0, 2], W[1, 0])


def lagrangian_terms(p: RobotParams, q: ca.SX, qdot: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Kinetic and potential energy (T, U) of shell, frame and pendulum as SX expressions.

    U is measured from the pendulum-down rest state, so U ≥ 0 and the energy test's relative
    drift is taken against a meaningful total.
    """
    theta, alpha, q_r, beta = q[0], q[1], q[2], q[3]
    R, g = p.R, p.gravity
    v_centre = ca.vertcat(R * qdot[0], -R * qdot[2], 0)

    R_shell = ca.mtimes(_rot_x(q_r), _rot_y(theta))
    R_frame = ca.mtimes(_rot_x(q_r), _rot_y(alpha))
    R_pend = ca.mtimes(R_frame, _rot_x(beta))

    I_shell = ca.diag(ca.vertcat(p.shell_inertia_transverse, p.shell_inertia_axial, p.shell_inertia_transverse))
    I_frame = ca.diag(ca.vertcat(p.frame_inertia_x, p.frame_inertia_y, p.frame_inertia_z))
    I_pend = ca.diag(ca.vertcat(p.pendulum_inertia_x, p.pendulum_inertia_y, p.pendulum_inertia_z))

    r_frame = ca.mtimes(R_frame, ca.vertcat(0, 0, -p.frame_com_offset))
    r_pend = ca.mtimes(R_pend, ca.vertcat(0, 0, -p.pendulum_com_offset))
    v_frame = v_centre + _time_derivative(r_frame, q, qdot)
    v_pend = v_centre + _time_derivative(r_pend, q, qdot)

    w_shell = _body_rate(R_shell, q, qdot)
    w_frame = _body_rate(R_frame, q, qdot)
    w_pend = _body_rate(R_pend, q, qdot)

    def rigid(m, v, w, I):
        return 0.5 * m * ca.dot(v, v) + 0.5 * ca.dot(w, ca.mtimes(I, w))

    T = (
        rigid(p.shell_mass, v_centre, w_shell, I_shell)
        + rigid(p.frame_mass, v_frame, w_frame, I_frame)
        + rigid(p.pendulum_mass, v_pend, w_pend, I_pend)
    )
    # The shell's COM is the centre, whose height R never changes on flat ground.
    U = g * (p.frame_mass * (r_frame[2] + p.frame_com_offset) + p.pendulum_mass * (r_pend[2] + p.pendulum_com_offset))
    return T, U


def damping_matrix(p: RobotParams) -> np.ndarray:
    """D of the dissipative generalised force −D q̇ (symmetric, positive semi-definite)."""
    b = p.drive_bearing_damping
    D = np.zeros((4, 4))
    D[0, 0] = p.rolling_damping + b
    D[1, 1] = b
    D[0, 1] = D[1, 0] = -b  # the drive bearing resists the relative rate θ̇ − α̇
    D[2, 2] = p.lean_damping
    D[3, 3] = p.roll_bearing_damping
    return D


class EulerLagrangeModel:
    """Eq. 3 from the Lagrangian L = T − U, differentiated by CasADi once per object.

    M = ∂²T/∂q̇², N = (∂²L/∂q̇∂q) q̇ − ∂L/∂q + D q̇, so that M q̈ + N = E τ (+ extra force).
    The CasADi functions (SX, expanded) are public for the controllers and the plant:
    ``M_fn(q)``, ``N_fn(q, qdot)``, ``qddot_fn(q, qdot, tau, extra)``,
    ``affine_fn(q, qdot) -> (a, B)`` with q̈ = a + B τ, and ``energy_fn(q, qdot)``.
    """

    def __init__(self, params: RobotParams) -> None:
        self.params = params
        q = ca.SX.sym("q", 4)
        qdot = ca.SX.sym("qdot", 4)
        tau = ca.SX.sym("tau", 2)
        extra = ca.SX.sym("extra", 4)

        T, U = lagrangian_terms(params, q, qdot)
        L = T - U
        M = ca.hessian(T, qdot)[0]
        dL_dqdot = ca.gradient(L, qdot)
        N = ca.mtimes(ca.jacobian(dL_dqdot, q), qdot) - ca.gradient(L, q)
        N = N + ca.mtimes(ca.DM(damping_matrix(params)), qdot)
        E_dm = ca.DM(E)
        qddot = ca.solve(M, ca.mtimes(E_dm, tau) + extra - N)
        Minv_E = ca.solve(M, E_dm)
        a = ca.solve(M, -N)

        opts = {"cse": True} if _supports_cse() else {}
        self.M_fn = ca.Function("M", [q], [M], ["q"], ["M"], opts)
        self.N_fn = ca.Function("N", [q, qdot], [N], ["q", "qdot"], ["N"], opts)
        self.qddot_fn = ca.Function("qddot", [q, qdot, tau, extra], [qddot], ["q", "qdot", "tau", "extra"], ["qddot"], opts)
        self.affine_fn = ca.Function("affine", [q, qdot], [a, Minv_E], ["q", "qdot"], ["a", "B"], opts)
        self.energy_fn = ca.Function("energy", [q, qdot], [T + U], ["q", "qdot"], ["E"], opts)
        # Symbols kept so the plant can compose one right-hand side from the same expressions.
        self._sym = {"q": q, "qdot": qdot, "tau": tau, "extra": extra, "qddot": qddot}
        # affine() is on the 50 Hz path, called by both bottom controllers with the same state:
        # evaluate it through bound arrays (no DM conversions) and remember the last state.
        packed = ca.Function("affine_packed", [ca.vertcat(q, qdot)], [ca.densify(ca.vertcat(a, ca.vec(Minv_E)))])
        self._aff_z = np.zeros(8)
        self._aff_out = np.zeros(12)  # a (4), then B column-major (4×2)
        self._aff_fn = packed  # the buffer below must not outlive its Function
        self._aff_buffer, self._aff_eval = packed.buffer()
        self._aff_buffer.set_arg(0, memoryview(self._aff_z))
        self._aff_buffer.set_res(0, memoryview(self._aff_out))
        self._aff_key: bytes | None = None

    # numpy front ----------------------------------------------------------------------------
    def M(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(self.M_fn(np.asarray(q, float)), dtype=float)

    def N(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        return np.asarray(self.N_fn(np.asarray(q, float), np.asarray(qdot, float)), dtype=float).ravel()

    def qddot(self, q: np.ndarray, qdot: np.ndarray, tau: np.ndarray, extra_force: np.ndarray | None = None) -> np.ndarray:
        extra = np.zeros(4) if extra_force is None else np.asarray(extra_force, float)
        out = self.qddot_fn(np.asarray(q, float), np.asarray(qdot, float), np.asarray(tau, float), extra)
        return np.asarray(out, dtype=float).ravel()

    def affine(self, q: np.ndarray, qdot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(a, B) with q̈ = a(q, q̇) + B(q) τ: the control-affine form the SMCs use (fresh arrays)."""
        z = np.concatenate([np.asarray(q, float).ravel(), np.asarray(qdot, float).ravel()])
        key = z.tobytes()
        if key != self._aff_key:
            self._aff_z[:] = z
            self._aff_eval()
            self._aff_key = key
        out = self._aff_out
        return out[:4].copy(), out[4:].reshape(2, 4).T.copy()

    def energy(self, q: np.ndarray, qdot: np.ndarray) -> float:
        return float(self.energy_fn(np.asarray(q, float), np.asarray(qdot, float)))


@functools.lru_cache(maxsize=8)
def nominal_model(params: RobotParams) -> EulerLagrangeModel:
    """The EulerLagrangeModel of ``params``, differentiated once per process: the plant and the
    bottom controllers of a run share it (RobotParams is frozen, so equal parameters are one key)."""
    return EulerLagrangeModel(params)


def _supports_cse() -> bool:
    # Common-subexpression elimination on Function construction exists from CasADi 3.6.
    major, minor = (int(x) for x in ca.__version__.split(".")[:2])
    return (major, minor) >= (3, 6)
