"""Reference trajectories: the sine wave (eq. 35) and the Lemniscate of Gerono (eq. 36).

Each trajectory gives the reference pose x_ref = [X, Y, φ], its derivative ẋ_ref, and reference
inputs u_ref = [v_ref, q_ref] consistent with the kinematics of eq. 2:
v_ref = ‖(Ẋ, Ẏ)‖, and q_ref from the reference yaw rate, φ̇ = v tan(q_r)/R ⇒ q_ref = atan(R φ̇ / v).

The heading is atan2(Ẏ, Ẋ), unwrapped along the path so that φ − φ_ref never jumps by 2π.
For eq. 36 this equals the paper's atan2(cos(t/8)/cos(t/16)·S, S), S = sgn(cos(t/16)):
multiplying both arguments by |cos(t/16)| > 0 gives atan2(cos(t/8), cos(t/16)) = atan2(Ẏ, Ẋ).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_GRID_DT_S = 0.005  # reference sampled on a fine grid once; planner samples interpolate it


@dataclass(frozen=True)
class Trajectory:
    """A sampled reference. Times outside [0, t_end] hold the end values (the robot is told to
    stay on the last point, with zero reference speed after t_end)."""

    name: str
    t_end: float
    t: np.ndarray  # (n,)
    pos: np.ndarray  # (n, 2) X, Y
    vel: np.ndarray  # (n, 2) Ẋ, Ẏ
    acc: np.ndarray  # (n, 2) Ẍ, Ÿ
    phi: np.ndarray  # (n,) unwrapped heading
    R: float  # sphere radius used for q_ref (eq. 2)

    @property
    def _pose_grid(self) -> np.ndarray:
        """[X, Y, φ] on the grid, (n, 3), stacked once (the 50 Hz scalar query reads rows of it)."""
        g = self.__dict__.get("_grid3")
        if g is None:
            g = np.column_stack([self.pos[:, 0], self.pos[:, 1], self.phi])
            object.__setattr__(self, "_grid3", g)  # a cache of fields, not a field: frozen stays true
        return g

    def _interp(self, t, values: np.ndarray) -> np.ndarray:
        tq = np.clip(np.asarray(t, dtype=float), 0.0, self.t_end)
        if values.ndim == 1:
            return np.interp(tq, self.t, values)
        return np.stack([np.interp(tq, self.t, values[:, i]) for i in range(values.shape[1])], -1)

    def x_ref(self, t) -> np.ndarray:
        """Reference pose [X, Y, φ] at time(s) t: shape (3,) or (n, 3)."""
        if isinstance(t, float):  # the loop's 50 Hz scalar query: index the uniform grid directly
            u = min(max(t, 0.0), self.t_end) / _GRID_DT_S
            i = min(int(u), self.t.size - 2)
            w = u - i
            g = self._pose_grid
            a = g[i]
            return a + w * (g[i + 1] - a)
        xy = self._interp(t, self.pos)
        phi = self._interp(t, self.phi)
        return np.concatenate([xy, np.asarray(phi)[..., None]], axis=-1)

    def x_ref_ticks(self, t: np.ndarray) -> np.ndarray:
        """``x_ref(float(t_j))`` for every t_j of ``t`` (n, 3): the scalar query's arithmetic
        (clamp, grid index, linear blend) elementwise, so each row is that call's bits (the
        vectorised ``x_ref`` interpolates with np.interp, equal to ~1e-14 m)."""
        u = np.minimum(np.maximum(np.asarray(t, dtype=float), 0.0), self.t_end) / _GRID_DT_S
        i = np.minimum(u.astype(np.int64), self.t.size - 2)
        w = u - i
        g = self._pose_grid
        a = g[i]
        return a + w[:, None] * (g[i + 1] - a)

    def xdot_ref(self, t) -> np.ndarray:
        """ẋ_ref = [Ẋ, Ẏ, φ̇] (zero after t_end)."""
        vel = self._interp(t, self.vel)
        acc = self._interp(t, self.acc)
        speed2 = np.maximum(np.sum(vel**2, axis=-1), 1e-12)
        phidot = (vel[..., 0] * acc[..., 1] - vel[..., 1] * acc[..., 0]) / speed2
        out = np.concatenate([vel, np.asarray(phidot)[..., None]], axis=-1)
        after = np.asarray(t, dtype=float) > self.t_end
        return np.where(np.asarray(after)[..., None], 0.0, out)

    def u_ref(self, t) -> np.ndarray:
        """u_ref = [v_ref, q_ref] with q_ref = atan(R φ̇_ref / v_ref) (eq. 2 solved for q_r)."""
        xd = self.xdot_ref(t)
        v = np.hypot(xd[..., 0], xd[..., 1])
        q = np.arctan2(self.R * xd[..., 2], np.maximum(v, 1e-9))
        return np.stack([v, np.where(v > 1e-9, q, 0.0)], axis=-1)


def sampled(name: str, t_end: float, R: float, pos_fn) -> Trajectory:
    """A reference from ``pos_fn(t) -> (pos, vel, acc)``, each (n, 2), sampled once on a fine grid:
    what a user's own trajectory (a ``_target_`` function) returns too."""
    t = np.arange(0.0, t_end + _GRID_DT_S / 2, _GRID_DT_S)
    pos, vel, acc = pos_fn(t)
    phi = np.unwrap(np.arctan2(vel[:, 1], vel[:, 0]))
    return Trajectory(name=name, t_end=float(t_end), t=t, pos=pos, vel=vel, acc=acc, phi=phi, R=R)


def sine(speed: float, amplitude: float, omega: float, t_end: float, R: float) -> Trajectory:
    """Eq. 35: X = speed·t, Y = amplitude·sin(omega·t); paper values (0.5, 2, 0.25), t ∈ [0, 12π]."""

    def pos_fn(t):
        s, c = np.sin(omega * t), np.cos(omega * t)
        pos = np.stack([speed * t, amplitude * s], -1)
        vel = np.stack([np.full_like(t, speed), amplitude * omega * c], -1)
        acc = np.stack([np.zeros_like(t), -amplitude * omega**2 * s], -1)
        return pos, vel, acc

    return sampled("sine", t_end, R, pos_fn)


def gerono(scale: float, rate: float, t_end: float, R: float) -> Trajectory:
    """Eq. 36: X = scale·sin(rate·t), Y = scale·sin(rate·t)cos(rate·t); paper (8, 1/16), t ∈ [0, 32π]."""

    def pos_fn(t):
        a = rate * t
        pos = np.stack([scale * np.sin(a), 0.5 * scale * np.sin(2 * a)], -1)
        vel = np.stack([scale * rate * np.cos(a), scale * rate * np.cos(2 * a)], -1)
        acc = np.stack([-scale * rate**2 * np.sin(a), -2 * scale * rate**2 * np.sin(2 * a)], -1)
        return pos, vel, acc

    return sampled("gerono", t_end, R, pos_fn)


_BUILDERS = {
    "sine": lambda cfg, R: sine(cfg["speed"], cfg["amplitude"], cfg["omega"], cfg["t_end"], R),
    "gerono": lambda cfg, R: gerono(cfg["scale"], cfg["rate"], cfg["t_end"], R),
}


def make_trajectory(cfg, R: float) -> Trajectory:
    """Build the trajectory named by ``cfg.name`` from its config group values. The names are
    those sphere_track.schema.trajectory admits (a user's mistake is its one-line error)."""
    return _BUILDERS[cfg["name"]](cfg, R)
