"""The adaptation of one AN-MPC / VAN-MPC step (Algorithms 1–2, everything before the solve) as
one CasADi function of the planner's state and the step's measurements.

The math is the pure functions of ``rbfnn.py`` and ``adaptive.py`` applied to symbols: the
network input and its MaxAbs (eq. 23), for VAN-MPC the level ζ_k (eq. 28), the replay buffer
(eq. 29) and Γ (eq. 30), the basis (eq. 20), the errors and the weight update (eq. 25–26), the
estimate Δû (eq. 18) and the CLF's ẋ̂_[−1] (eq. 27). Why one function: on vectors of 2 to 22
numbers a step spent about 0.25 ms in numpy's per-call overhead; the same expressions evaluated
as one SX function through preallocated buffers take about 15 µs interpreted, and about 2 µs
compiled (``compiled.py``, keyed by every setting the expressions hold, like the NLP).

State in and out (one flat vector, ``LawLayout``): Ŵ (row-major (2m+1, 2)), Δû, Γ, ζ̄, the MaxAbs
scale, the windowed normaliser's ring of |raw| (robust option) and its count, the ζ ring and its
count. Per step in: x_A = x_k (pose when the last plan was made), x_i (pose now), x(1|k−1),
u_i (measured input), u(0|k−1), u(1|k−1), x_ref(k) (heading aligned), ẋ_ref(k). Out besides the
state: E_e, E_r, ẋ̂_[−1] and the number of clip events.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from sphere_track.model.kinematics import f_adaptive, f_hat_u
from sphere_track.planners import rbfnn


def slices(names_sizes) -> dict[str, slice]:
    """Consecutive slices of one flat vector, by name, for (name, size) pairs in order."""
    out, at = {}, 0
    for name, n in names_sizes:
        out[name] = slice(at, at + n)
        at += n
    return out


@dataclass(frozen=True)
class LawLayout:
    """Slices of the law's flat input ``z`` (state, then the step's inputs) and output ``y``
    (the new state in the same layout, then the CLF terms and the clip count)."""

    m: int
    window: int  # the windowed normaliser's length in steps (0: MaxAbs over the whole run)
    buffer_length: int

    @property
    def state(self) -> dict[str, slice]:
        return slices([("W", 2 * (2 * self.m + 1)), ("du", 2), ("Gamma", 2), ("zeta_bar", 2), ("scale", 4),
                        ("recent", 4 * self.window), ("recent_n", 1), ("ring", 2 * self.buffer_length),
                        ("ring_n", 1)])

    @property
    def n_state(self) -> int:
        return max(s.stop for s in self.state.values())

    @property
    def inputs(self) -> dict[str, slice]:
        n = self.n_state
        rel = slices([("x_A", 3), ("x_i", 3), ("x_C", 3), ("u_i", 2), ("u0", 2), ("u1", 2), ("x_ref", 3),
                      ("xdot_ref", 3), ("du_lo", 2), ("du_hi", 2)])
        return {k: slice(v.start + n, v.stop + n) for k, v in rel.items()}

    @property
    def outputs(self) -> dict[str, slice]:
        n = self.n_state
        rel = slices([("E_e", 3), ("E_r", 3), ("xdot_prev", 3), ("clipped", 1)])
        return {k: slice(v.start + n, v.stop + n) for k, v in rel.items()}


def law_function(adaptive, step_size, R: float, dt_s: float, window: int) -> tuple[ca.Function, LawLayout]:
    """The SX function y = law(z) of one adaptive step (module docstring), for these settings
    (``AdaptiveSettings``, ``ConstantStepSize`` or ``VariableStepSize``). Δû's plausible set
    (``du_bounds``, the robust projection's box) is an input: it moves with the input bounds of
    16d, which a calibration varies, and an input needs no new library."""
    from sphere_track.planners.adaptive import (VariableStepSize, composite_error, integrate_weights, pose_error,
                                                project_with_anti_windup, variable_step_size, weight_rate)

    m = adaptive.m
    lay = LawLayout(m, window, adaptive.buffer_length)
    st, inp = lay.state, lay.inputs
    z = ca.SX.sym("z", max(s.stop for s in inp.values()))
    W = ca.reshape(z[st["W"]], 2, 2 * m + 1).T  # row-major (2m+1, 2) in the buffer
    du_prev, Gamma, zeta_bar, scale = z[st["du"]], z[st["Gamma"]], z[st["zeta_bar"]], z[st["scale"]]
    recent = ca.reshape(z[st["recent"]], 4, window).T if window else None
    recent_n, ring_n = z[st["recent_n"]], z[st["ring_n"]]
    ring = ca.reshape(z[st["ring"]], 2, adaptive.buffer_length).T
    x_A, x_i, x_C = z[inp["x_A"]], z[inp["x_i"]], z[inp["x_C"]]
    u_i, u0, u1 = z[inp["u_i"]], z[inp["u0"]], z[inp["u1"]]
    C, O = rbfnn.centres(m), rbfnn.metric_diagonals(adaptive.o0, adaptive.o1)

    # 1. network input from the last interval (eq. 23) and, for VAN-MPC, Γ (eq. 28–30)
    raw, clipped = rbfnn.finite_or_zero(rbfnn.network_input_raw(x_A, x_i, x_C, u_i, u0, du_prev))
    if window:
        recent, recent_n = rbfnn.ring_push(recent, recent_n, ca.fabs(raw))
        scale = rbfnn.windowed_scale(recent, adaptive.norm_floor)
        chi = raw / scale
    else:
        chi, scale = rbfnn.maxabs(raw, scale)
    if isinstance(step_size, VariableStepSize):
        ring, ring_n = rbfnn.ring_push(ring, ring_n, rbfnn.uncertainty_level(chi, C, O, m))
        zeta_bar = rbfnn.ring_mean(ring, ring_n)
        Gamma = variable_step_size(zeta_bar, step_size.a, step_size.b, step_size.c)
    h = rbfnn.basis(chi, C, O, adaptive.b)
    # 2. errors and the weight update BEFORE the estimate (Algorithm 1, line 4)
    E_e, E_r = pose_error(x_i, x_C), pose_error(x_i, z[inp["x_ref"]])
    E_c = composite_error(E_e, E_r, adaptive.gamma)
    W_new, n = integrate_weights(W, weight_rate(E_c, f_hat_u(x_i, u_i, R), h, Gamma), dt_s, adaptive.W_clip)
    clipped += n
    # 3. the estimate (projected onto its plausible set, robust option)
    if adaptive.robust.project_du:
        W_new, du, held = project_with_anti_windup(W, W_new, h, Gamma, z[inp["du_lo"]], z[inp["du_hi"]])
        clipped += held
    else:
        du = rbfnn.du_hat(h, W_new, Gamma)
    finite = ca.logic_and(ca.fabs(du[0]) < ca.inf, ca.fabs(du[1]) < ca.inf)
    du = ca.if_else(finite, du, du_prev)  # a non-finite estimate keeps the last one
    clipped += 1 - finite
    xdot_prev = f_adaptive(x_C, u1, du_prev, R)  # ẋ̂_[−1] with the estimate the last plan used

    y = ca.vertcat(
        ca.vec(W_new.T), du, Gamma, zeta_bar, scale,
        ca.vec(recent.T) if window else ca.SX(0, 1), recent_n, ca.vec(ring.T), ring_n,
        E_e, E_r, xdot_prev, clipped,
    )
    return ca.Function("adaptive_law", [z], [y]), lay


SOURCES = ("sphere_track.planners.adaptive_law", "sphere_track.planners.adaptive", "sphere_track.planners.rbfnn",
           "sphere_track.model.kinematics")


def _plain(v):
    """A settings value as JSON-able numbers, for the cache key (every number exact: the key's
    JSON would print a numpy array through ``str``, to 8 digits)."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    if hasattr(v, "__dataclass_fields__"):
        return {k: _plain(getattr(v, k)) for k in v.__dataclass_fields__}
    return v


def law_key(adaptive, step_size, R: float, dt_s: float, window: int) -> dict:
    """Every constant the law's expressions hold, exactly: the compiled library's cache key."""
    return {"adaptive": _plain(adaptive), "step_size": {type(step_size).__name__: _plain(step_size)},
            "R": float(R), "dt_s": float(dt_s), "window": int(window)}


class AdaptiveLaw:
    """The law of one planner with its state, evaluated through preallocated buffers; compiled
    (``compiled=True``, from the cache, or built in the background on a miss) or interpreted."""

    def __init__(self, adaptive, step_size, R: float, dt_s: float, du_box, window: int, Gamma0: np.ndarray,
                 compiled: bool = True) -> None:
        # The SX function (~25 ms to build) is the interpreted fallback and the source the
        # libraries are generated from: built only when one of those is needed (sx_function).
        self._settings = (adaptive, step_size, R, dt_s, window)
        self._sx = None
        lay = LawLayout(adaptive.m, window, adaptive.buffer_length)
        self.layout = lay
        self.key = law_key(adaptive, step_size, R, dt_s, window)
        self.du_box = tuple(np.asarray(b, dtype=float) for b in du_box)
        got = None
        if compiled:
            from sphere_track import compiled as cache

            got = cache.load("adaptive_law", self.key, SOURCES, lambda: self.sx_function()[0])
        fn = self.sx_function()[0] if got is None else got[0]
        self._fn = fn
        self._floor = np.asarray(adaptive.norm_floor, dtype=float)
        self._Gamma0 = np.asarray(Gamma0, dtype=float)
        self._st, self._in, self._out, self._ns = lay.state, lay.inputs, lay.outputs, lay.n_state
        self._z = np.zeros(self._fn.size1_in(0))
        self._y = np.zeros(self._fn.size1_out(0))
        # The buffer object must outlive every call: keep it as an attribute.
        self._buffer, self._eval = self._fn.buffer()
        self._buffer.set_arg(0, memoryview(self._z))
        self._buffer.set_res(0, memoryview(self._y))
        self._m = adaptive.m
        self._du_view, self._Gamma_view, self._zeta_view = (self._z[self._st[k]] for k in ("du", "Gamma", "zeta_bar"))
        du, zeta = self._st["du"], self._st["zeta_bar"]
        assert self._st["Gamma"].start == du.stop and zeta.start == self._st["Gamma"].stop  # one block
        self._reported = self._z[du.start : zeta.stop]
        self.reset()

    def reset(self) -> None:
        """Ŵ = 0, Δû = 0, ζ̄ = 0, empty rings, the MaxAbs scale at its floor, Γ at its start."""
        self._z[:] = 0.0
        self._z[self._st["Gamma"]] = self._Gamma0
        self._z[self._st["scale"]] = self._floor
        self._z[self._in["du_lo"]], self._z[self._in["du_hi"]] = self.du_box

    def advance(self, x_A, x_i, x_C, u_i, u0, u1, x_ref, xdot_ref) -> int:
        """One step of the law: the state moves on; returns the step's clip events."""
        z, i = self._z, self._in
        z[i["x_A"]], z[i["x_i"]], z[i["x_C"]] = x_A, x_i, x_C
        z[i["u_i"]], z[i["u0"]], z[i["u1"]] = u_i, u0, u1
        z[i["x_ref"]], z[i["xdot_ref"]] = x_ref, xdot_ref
        self._eval()
        z[: self._ns] = self._y[: self._ns]
        return int(self._y[self._out["clipped"]][0])

    def sx_function(self) -> tuple[ca.Function, LawLayout]:
        """The law as an SX function and its layout (what a fused step is generated from)."""
        if self._sx is None:
            self._sx, _ = law_function(*self._settings)
        return self._sx, self.layout

    def state_buffer(self) -> np.ndarray:
        """The state's part of the input buffer (a view: a fused step reads it in place)."""
        return self._z[: self._ns]

    def commit(self, state: np.ndarray) -> None:
        """Take ``state`` (the law's new state, computed elsewhere: a fused step) as the state."""
        self._z[: self._ns] = state

    def reported(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Δû, Γ, ζ̄) now, as copies (one copy of their block: views of one fresh array)."""
        r = self._reported.copy()
        return r[0:2], r[2:4], r[4:6]

    def _state(self, name: str) -> np.ndarray:
        return self._z[self._st[name]]

    @property
    def W_hat(self) -> np.ndarray:
        return self._state("W").reshape(2 * self._m + 1, 2)

    # Δû, Γ and ζ̄ as views of the state buffer made once (the buffer is never reallocated): each
    # planner step reads them, and a view a step costs more than the attribute
    @property
    def du_hat(self) -> np.ndarray:
        return self._du_view

    @property
    def Gamma(self) -> np.ndarray:
        return self._Gamma_view

    @property
    def zeta_bar(self) -> np.ndarray:
        return self._zeta_view

    @property
    def scale(self) -> np.ndarray:
        return self._state("scale")

    def clf_inputs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(E_e, E_r, ẋ̂_[−1]) of the last ``advance`` (views, valid until the next one)."""
        y, o = self._y, self._out
        return y[o["E_e"]], y[o["E_r"]], y[o["xdot_prev"]]
