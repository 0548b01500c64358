"""Columnar run logging: rows of numbers buffered per table, encoded as JSON messages in batches.

A :class:`TableSpec` names the numeric columns of one kind of sample (e.g. a control tick: pose,
reference, joints, torques) and the topics each row is published as (its *views*: a
``foxglove.FrameTransform``, a ``foxglove.PoseInFrame``, a scalar series, ...).  The writer keeps
one preallocated numpy buffer per table (:class:`Table`); a row is one copy into it.  A batch of
rows becomes messages in a few vectorised steps:

1. every value a message needs (quaternions from headings, stamps from times, derived series)
   is computed over the whole batch with numpy;
2. all of a batch's numbers are turned into JSON text by one ``orjson.dumps`` of each numpy array
   (shortest round-trip digits, so reading the file gives back every bit; NaN and ±inf come out
   as ``null``, the run log's rule for non-finite numbers);
3. the messages are filled into byte templates with one ``%`` formatting for the batch.

The templates are compiled from the same message builders the writer's one-message-at-a-time
path uses (``message_*`` below), with slot markers in place of the numbers, so both paths give the
same JSON layout, key for key.  Numbers may be spelt differently (``1e-05`` by ``json``,
``0.00001`` by orjson) but are the same floats.
"""

from __future__ import annotations

import json
import operator
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import orjson

from sphere_track.log import schemas as sc
from sphere_track.log import scene

# -- message layouts (shared by both encoding paths) -------------------------------------------


def message_pose(x: Any, y: Any, qz: Any, qw: Any) -> dict[str, Any]:
    """A pose on the ground: position (x, y, 0) and a yaw-only quaternion (0, 0, qz, qw)."""
    return {"position": {"x": x, "y": y, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": qz, "w": qw}}


def message_pose_in_frame(stamp: Any, frame: str, x: Any, y: Any, qz: Any, qw: Any) -> dict[str, Any]:
    return {"timestamp": stamp, "frame_id": frame, "pose": message_pose(x, y, qz, qw)}


def message_poses_in_frame(stamp: Any, frame: str, poses: Any) -> dict[str, Any]:
    return {"timestamp": stamp, "frame_id": frame, "poses": poses}


def message_frame_transform(stamp: Any, parent: str, child: str, x: Any, y: Any, qz: Any, qw: Any) -> dict[str, Any]:
    return {"timestamp": stamp, "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": x, "y": y, "z": 0.0}, "rotation": {"x": 0.0, "y": 0.0, "z": qz, "w": qw}}


def message_scalars(stamp: Any, fields: Mapping[str, Any]) -> dict[str, Any]:
    """Scalar fields after the stamp (the caller puts ``sim_time_s`` last)."""
    return {"timestamp": stamp, **fields}


# -- templates ----------------------------------------------------------------------------------

_MARK = "\x01"
_SLOT = re.compile(r'"\\u0001(\w+)\\u0001"')  # a marker string as json.dumps writes it


def slot(name: str) -> str:
    """The marker standing for the value ``name`` in a message compiled by :func:`compile_template`."""
    return f"{_MARK}{name}{_MARK}"


STAMP = {"sec": slot("sec"), "nsec": slot("nsec")}
SIM_TIME_FIELD = "sim_time_s"  # simulated time, beside the wall-clock stamp (writer's docstring)


def compile_template(message: Any) -> tuple[bytes, list[str]]:
    """A message with slot markers -> (``%s`` byte template, slot names in template order)."""
    text = json.dumps(message, separators=(",", ":"), allow_nan=False).replace("%", "%%")
    return _SLOT.sub("%s", text).encode("ascii"), _SLOT.findall(text)


def float_tokens(a: np.ndarray) -> list[bytes]:
    """JSON numbers of a float array (row-major): shortest round-trip digits, NaN/±inf as null."""
    a = np.ascontiguousarray(a, dtype=np.float64).reshape(-1)
    if a.size == 0:
        return []
    return orjson.dumps(a, option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",")


def int_tokens(a: np.ndarray) -> list[bytes]:
    """JSON integers of an array of whole numbers; a non-finite entry is null."""
    a = np.asarray(a)
    if a.dtype.kind == "f":
        ok = np.isfinite(a)
        toks = _ints(np.where(ok, a, 0.0).astype(np.int64))
        for i in np.flatnonzero(~ok).tolist():
            toks[i] = b"null"
        return toks
    return _ints(a.astype(np.int64))


def _ints(a: np.ndarray) -> list[bytes]:
    a = np.ascontiguousarray(a).reshape(-1)
    return orjson.dumps(a, option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",") if a.size else []


_TEXT_CACHE: dict[str, bytes] = {}


def text_token(value: str | None) -> bytes:
    """A JSON string (or null), cached: text fields repeat (solver status, region names)."""
    if value is None:
        return b"null"
    tok = _TEXT_CACHE.get(value)
    if tok is None:
        tok = json.dumps(value).encode("ascii")
        if len(_TEXT_CACHE) < 4096:
            _TEXT_CACHE[value] = tok
    return tok


def yaw_quaternion(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(qz, qw) = (sin φ/2, cos φ/2) of the rotation about +z; NaN (written null) where φ is not finite."""
    half = 0.5 * phi
    with np.errstate(invalid="ignore"):
        return np.sin(half), np.cos(half)


def _clean_joint(a: np.ndarray) -> np.ndarray:
    # as the one-message path: an unknown joint angle draws as 0 (and -0.0 as 0.0)
    return np.where(np.isfinite(a), a, 0.0) + 0.0


# -- a batch of rows, as the views see it --------------------------------------------------------


@dataclass
class Batch:
    """The rows taken from a table's buffer: ``t`` (simulated s), ``t_ns`` (log times), and the
    columns by name."""

    t: np.ndarray
    t_ns: np.ndarray
    num: np.ndarray  # (n, columns)
    index: Mapping[str, int]
    texts: Mapping[str, list]
    arrays: Mapping[str, list]

    def col(self, name: str) -> np.ndarray:
        return self.num[:, self.index[name]]

    @property
    def n(self) -> int:
        return len(self.t)


class Ints(np.ndarray):
    """Marks a slot's values as JSON integers (``view(Ints)`` of an int64 array)."""


# A slot's values for a batch: floats (an array), integers (an ``Ints`` array) or ready JSON
# tokens (a list of bytes: strings, pose lists).  The table turns the numbers into tokens all at once.
Tokens = dict[str, Any]


class View:
    """One topic a table's rows are published as."""

    topic: str
    schema_name: str

    def schema(self) -> dict[str, Any]:
        raise NotImplementedError

    def skeleton(self) -> dict[str, Any]:
        """The message with :func:`slot` markers in place of the per-row values."""
        raise NotImplementedError

    def fill(self, b: Batch, tok: Tokens) -> None:
        """Add the tokens of this view's slots (those not already in ``tok``)."""
        raise NotImplementedError

    def columns(self) -> tuple[str, ...]:
        """Numeric columns read (checked against the table)."""
        return ()


def _fill_floats(tok: Tokens, names: Sequence[str], make: Callable[[], Sequence[np.ndarray]]) -> None:
    if all(n in tok for n in names):
        return
    for name, a in zip(names, make()):
        tok[name] = a


@dataclass(frozen=True)
class PoseView(View):
    """``foxglove.PoseInFrame`` from columns x, y, φ (yaw)."""

    topic: str
    x: str
    y: str
    phi: str
    frame: str = "world"
    schema_name: str = sc.POSE_IN_FRAME

    def schema(self) -> dict[str, Any]:
        return sc.pose_in_frame_schema()

    def _names(self) -> tuple[str, ...]:
        return (f"f_{self.x}", f"f_{self.y}", f"qz_{self.phi}", f"qw_{self.phi}")

    def skeleton(self) -> dict[str, Any]:
        return message_pose_in_frame(STAMP, self.frame, *map(slot, self._names()))

    def fill(self, b: Batch, tok: Tokens) -> None:
        fx, fy, qz, qw = self._names()
        _fill_floats(tok, (fx, fy), lambda: (b.col(self.x), b.col(self.y)))
        _fill_floats(tok, (qz, qw), lambda: yaw_quaternion(b.col(self.phi)))

    def columns(self) -> tuple[str, ...]:
        return (self.x, self.y, self.phi)


@dataclass(frozen=True)
class TransformView(PoseView):
    """``foxglove.FrameTransform`` parent → child: the translation (x, y, 0) and the yaw φ."""

    parent: str = "world"
    child: str = "robot"
    schema_name: str = sc.FRAME_TRANSFORM

    def schema(self) -> dict[str, Any]:
        return sc.frame_transform_schema()

    def skeleton(self) -> dict[str, Any]:
        return message_frame_transform(STAMP, self.parent, self.child, *map(slot, self._names()))


@dataclass(frozen=True)
class JointsView(View):
    """``foxglove.FrameTransforms`` robot → body → shell / pendulum from the joint columns
    q = [θ, α, q_r, β] (``sphere_track.log.scene`` for the frames); R is the shell radius."""

    topic: str
    R: float
    theta: str
    alpha: str
    q_r: str
    beta: str
    schema_name: str = sc.FRAME_TRANSFORMS

    def schema(self) -> dict[str, Any]:
        return sc.frame_transforms_schema()

    _NAMES = ("jb_s", "jb_c", "js_s", "js_c", "jp_x", "jp_y", "jp_z", "jp_w")

    def skeleton(self) -> dict[str, Any]:
        bs, bc, ss, sc_, px, py, pz, pw = map(slot, self._NAMES)
        return {"transforms": scene.joint_transforms_q(
            STAMP, self.R, scene.axis_quat_parts("x", bs, bc), scene.axis_quat_parts("y", ss, sc_),
            (px, py, pz, pw))}

    def fill(self, b: Batch, tok: Tokens) -> None:
        def values() -> list[np.ndarray]:
            half = {k: 0.5 * _clean_joint(b.col(c)) for k, c in
                    (("t", self.theta), ("a", self.alpha), ("r", self.q_r), ("b", self.beta))}
            s = {k: np.sin(v) for k, v in half.items()}
            c = {k: np.cos(v) for k, v in half.items()}
            # the same product as the one-message path (scene.quat_mul), element by element
            pend = scene.quat_mul(scene.axis_quat_parts("y", s["a"], c["a"]),
                                  scene.axis_quat_parts("x", s["b"], c["b"]))
            return [s["r"], c["r"], s["t"], c["t"], *pend]

        _fill_floats(tok, self._NAMES, values)

    def columns(self) -> tuple[str, ...]:
        return (self.theta, self.alpha, self.q_r, self.beta)


@dataclass(frozen=True)
class Field:
    """One field of a scalar message: ``kind`` "float", "int" or "str"; its value is the numeric
    column ``source`` (float, int), the text column ``source`` (str), or ``derive(batch)``."""

    name: str
    kind: str = "float"
    source: str | None = None
    derive: Callable[[Batch], np.ndarray] | None = field(default=None, compare=False)

    @property
    def column(self) -> str:
        return self.source or self.name


@dataclass(frozen=True)
class ScalarView(View):
    """A flat message of numeric (or string) fields after the stamp, ``sim_time_s`` last, as the
    writer's ``scalars`` writes it."""

    topic: str
    fields: tuple[Field, ...]
    schema_name_override: str | None = None

    @property
    def schema_name(self) -> str:  # type: ignore[override]
        return self.schema_name_override or sc.scalar_schema_name(self.topic)

    def schema(self) -> dict[str, Any]:
        sample = {f.name: {"float": 0.0, "int": 0, "str": ""}[f.kind] for f in self.fields}
        sample[SIM_TIME_FIELD] = 0.0
        return sc.scalar_schema(self.schema_name, sample)

    def _slot(self, f: Field) -> str:
        if f.derive is not None:
            return f"d_{_ident(self.topic)}_{f.name}"
        return f"{f.kind[0]}_{f.column}"

    def skeleton(self) -> dict[str, Any]:
        fields = {f.name: slot(self._slot(f)) for f in self.fields}
        fields[SIM_TIME_FIELD] = slot("sim_time_s")
        return message_scalars(STAMP, fields)

    def fill(self, b: Batch, tok: Tokens) -> None:
        for f in self.fields:
            name = self._slot(f)
            if name in tok:
                continue
            if f.kind == "str":
                tok[name] = [text_token(v) for v in b.texts[f.column]]
                continue
            values = f.derive(b) if f.derive is not None else b.col(f.column)
            if f.kind == "float":
                tok[name] = values
            elif np.isfinite(values).all():
                tok[name] = values.astype(np.int64).view(Ints)
            else:
                tok[name] = int_tokens(values)

    def columns(self) -> tuple[str, ...]:
        return tuple(f.column for f in self.fields if f.derive is None and f.kind != "str")

    def texts(self) -> tuple[str, ...]:
        return tuple(f.column for f in self.fields if f.kind == "str")


def _ident(topic: str) -> str:
    return re.sub(r"\W", "_", topic).strip("_")


_POSE_TEMPLATE, _POSE_SLOTS = compile_template(message_pose(slot("x"), slot("y"), slot("qz"), slot("qw")))
assert _POSE_SLOTS == ["x", "y", "qz", "qw"]


def pose_list_tokens(arrays: Sequence[np.ndarray]) -> list[bytes]:
    """One JSON array of poses per (m, 3) [x, y, φ] array, all encoded in one batch."""
    if not arrays:
        return []
    counts = [len(a) for a in arrays]
    P = np.concatenate(arrays) if len(arrays) > 1 else arrays[0]
    if len(P) == 0:
        return [b"[]"] * len(arrays)
    qz, qw = yaw_quaternion(P[:, 2])
    flat = float_tokens(np.column_stack((P[:, 0], P[:, 1], qz, qw)))
    poses = ((_POSE_TEMPLATE + b"\n") * len(P) % tuple(flat)).split(b"\n")
    out, at = [], 0
    for c in counts:
        out.append(b"[" + b",".join(poses[at:at + c]) + b"]")
        at += c
    return out


@dataclass(frozen=True)
class PosesView(View):
    """``foxglove.PosesInFrame`` from an array column: one (m, 3) [x, y, φ] array per row."""

    topic: str
    array: str
    frame: str = "world"
    schema_name: str = sc.POSES_IN_FRAME

    def schema(self) -> dict[str, Any]:
        return sc.poses_in_frame_schema()

    def skeleton(self) -> dict[str, Any]:
        return message_poses_in_frame(STAMP, self.frame, slot(f"p_{self.array}"))

    def fill(self, b: Batch, tok: Tokens) -> None:
        name = f"p_{self.array}"
        if name not in tok:
            tok[name] = pose_list_tokens(b.arrays[self.array])


# -- tables --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TableSpec:
    """A kind of row: numeric ``columns``, ``texts`` (one str or None each) and ``arrays`` (one
    (m, 3) pose array each) per row, published as ``views``.  Compared by identity: build each
    once (e.g. ``functools.lru_cache``) and pass the same object with every row."""

    name: str
    columns: tuple[str, ...]
    views: tuple[View, ...]
    texts: tuple[str, ...] = ()
    arrays: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        names = (*self.columns, *self.texts, *self.arrays)
        bad = [n for n in names if not re.fullmatch(r"\w+", n)]
        if bad or len(set(names)) != len(names):
            raise ValueError(f"table {self.name}: column names must be distinct identifiers, got {names}")
        for v in self.views:
            missing = [c for c in v.columns() if c not in self.columns]
            missing += [c for c in getattr(v, "texts", lambda: ())() if c not in self.texts]
            if isinstance(v, PosesView) and v.array not in self.arrays:
                missing.append(v.array)
            if missing:
                raise ValueError(f"table {self.name}: view {v.topic} reads unknown columns {missing}")


_FLOATS, _INTS, _LISTS = 0, 1, 2


def _kind(values: Any) -> int:
    """How a slot's batch values are turned into tokens: a float matrix, an int matrix, or
    ready tokens."""
    if isinstance(values, list):
        return _LISTS
    return _INTS if isinstance(values, Ints) else _FLOATS


# rough JSON size of one number, for sizing batches before the first one is encoded
_FLOAT_BYTES, _INT_BYTES, _POSES_BYTES = 19, 10, 2000


class Table:
    """The preallocated buffer of one :class:`TableSpec` and its compiled templates."""

    def __init__(self, spec: TableSpec, channel_ids: Sequence[int], chunk_size: int) -> None:
        self.spec = spec
        self.channel_ids = np.asarray(channel_ids, dtype=np.int64)
        self.index = {c: i for i, c in enumerate(spec.columns)}
        templates = [compile_template(v.skeleton()) for v in spec.views]
        self.row_template = b"".join(t + b"\n" for t, _ in templates)
        self.slots = [s for _, names in templates for s in names]
        est = len(self.row_template) - 2 * len(self.slots)
        for s in self.slots:
            est += {"p": _POSES_BYTES, "i": _INT_BYTES, "s": _INT_BYTES}.get(s[0], _FLOAT_BYTES)
        self.row_bytes = max(est, 1)
        self.capacity = min(1 << 16, max(16, 2 * int(chunk_size) // self.row_bytes + 2))
        self.t = np.empty(self.capacity)
        self.num = np.empty((self.capacity, len(spec.columns)))
        self._rows = list(self.num)  # one view per row, made once
        self.texts: list[list] = [[] for _ in spec.texts]
        self.arrays: list[list] = [[] for _ in spec.arrays]
        self.n = 0
        self._kinds: tuple[list[str], list[str], list[str]] | None = None
        self._unique = list(dict.fromkeys(self.slots))
        self._signature: tuple[int, ...] | None = None  # each slot's kind in the layout in use

    def add(self, t: float, values: tuple, texts: Sequence, arrays: Sequence) -> None:
        """Copy one row in (checked whole before anything is stored)."""
        n = self.n
        if not (texts or arrays or self.texts or self.arrays):  # numbers only: one copy
            try:
                # concatenating into a new array and copying that is ~2 µs sooner than out=
                self._rows[n][:] = np.concatenate(values)
            except ValueError:
                self._bad_numbers(values)
            self.t[n] = t
            self.n = n + 1
            return
        spec = self.spec
        if len(texts) != len(self.texts) or len(arrays) != len(self.arrays):
            raise ValueError(f"table {spec.name}: a row needs texts {spec.texts} and arrays "
                             f"{spec.arrays}, got {len(texts)} and {len(arrays)}")
        for v in texts:
            if v is not None and not isinstance(v, str):
                raise TypeError(f"table {spec.name}: text column needs str or None, got {type(v).__name__}")
        poses = []
        for a in arrays:
            a = np.array(a, dtype=float)  # a copy: the caller may reuse its array
            if a.ndim != 2 or a.shape[1] != 3:
                raise ValueError(f"poses must have shape (n, 3) [x, y, phi], got {a.shape}")
            poses.append(a)
        try:
            if values or self.index:
                np.concatenate(values, out=self._rows[n])
        except ValueError:
            self._bad_numbers(values)
        for col, v in zip(self.texts, texts):
            col.append(v)
        for col, a in zip(self.arrays, poses):
            col.append(a)
        self.t[n] = t
        self.n = n + 1

    def _bad_numbers(self, values: tuple) -> None:
        spec = self.spec
        raise ValueError(f"table {spec.name}: a row needs {len(spec.columns)} numbers {spec.columns}, "
                         f"got parts of shapes {[np.shape(v) for v in values]}") from None

    def take(self, epoch_ns: int) -> Batch:
        n = self.n
        t = self.t[:n].copy()
        # as the one-message path: epoch + round(t * 1e9), ties to even like Python's round
        t_ns = np.rint(t * 1e9).astype(np.int64) + np.int64(epoch_ns)
        b = Batch(t=t, t_ns=t_ns, num=self.num[:n].copy(), index=self.index,
                  texts=dict(zip(self.spec.texts, self.texts)), arrays=dict(zip(self.spec.arrays, self.arrays)))
        self.texts = [[] for _ in self.spec.texts]
        self.arrays = [[] for _ in self.spec.arrays]
        self.n = 0
        return b

    def encode(self, b: Batch) -> list[bytes]:
        """The batch's messages, row by row and view by view within a row."""
        n = b.n
        sec, nsec = np.divmod(b.t_ns, 1_000_000_000)
        tok: Tokens = {"sec": sec.view(Ints), "nsec": nsec.view(Ints), "sim_time_s": b.t}
        for v in self.spec.views:
            v.fill(b, tok)
        # an int field is an Ints array in a batch of finite values and a token list in one
        # holding a NaN (``ScalarView.fill``): the layout follows each batch's kinds
        signature = tuple(_kind(tok[s]) for s in self._unique)
        if signature != self._signature:
            self._layout(tok)
            self._signature = signature
        floats, ints, lists = self._kinds
        # all numbers of a kind in one (n, k) matrix and one orjson call: tokens row-major
        F = np.empty((n, len(floats)))
        for j, name in enumerate(floats):
            F[:, j] = tok[name]
        every = float_tokens(F)
        if ints:
            I = np.empty((n, len(ints)), dtype=np.int64)
            for j, name in enumerate(ints):
                I[:, j] = tok[name]
            every += _ints(I)
        for name in lists:
            every += tok[name]
        idx = self._base[None, :] + self._per_n[None, :] * n + self._stride[None, :] * np.arange(n)[:, None]
        values = operator.itemgetter(*idx.ravel().tolist())(every)
        if not isinstance(values, tuple):  # itemgetter of one index gives the item itself
            values = (values,)
        blob = (self.row_template * n) % values
        msgs = blob.split(b"\n")
        msgs.pop()  # after the last newline
        self.row_bytes = max(1, (self.row_bytes + len(blob) // max(n, 1)) // 2)  # sizes the next batch
        return msgs

    def _layout(self, tok: Tokens) -> None:
        """Where each slot's token sits in a batch's token list: the floats' matrix, then the
        integers' matrix, then the ready token lists (row i of slot s at base + per_n·n + stride·i)."""
        names = self._unique
        floats = [s for s in names if _kind(tok[s]) == _FLOATS]
        ints = [s for s in names if _kind(tok[s]) == _INTS]
        lists = [s for s in names if _kind(tok[s]) == _LISTS]
        base, per_n, stride = [], [], []
        for s in self.slots:
            if s in floats:
                base.append(floats.index(s)), per_n.append(0), stride.append(len(floats))
            elif s in ints:
                base.append(ints.index(s)), per_n.append(len(floats)), stride.append(len(ints))
            else:
                base.append(0), per_n.append(len(floats) + len(ints) + lists.index(s)), stride.append(1)
        self._base, self._per_n, self._stride = (np.array(a, dtype=np.int64) for a in (base, per_n, stride))
        self._kinds = (floats, ints, lists)
