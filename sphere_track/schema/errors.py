"""A pydantic ValidationError as the one line a user reads: the full dotted key first."""

from __future__ import annotations

from collections.abc import Mapping

from pydantic import ValidationError


class ConfigError(ValueError):
    """A config value that is wrong: one line naming the full key (exit code 2 at the CLI)."""


# Union members appear in pydantic's error locations under their tag; the user's key has none.
_TAGS = {"planner": {"mpc", "oracle", "anmpc", "vanmpc", "user"},
         "terrain": {"nominal", "surface", "surfaces", "user"},
         "trajectory": {"sine", "gerono", "user"},
         "uncertainty": {"artificial", "user"},
         "backend": {"sim", "robot", "user"}}
# The key a group's built-in members are told apart by (a `_target_` makes it the user's own).
_TAG_KEYS = {"planner": "kind", "trajectory": "name", "backend": "name"}


def _key(loc: tuple) -> str:
    parts: list[str] = []
    for i, p in enumerate(loc):
        if i == 1 and isinstance(p, str) and p in _TAGS.get(str(loc[0]), ()):
            continue
        if isinstance(p, int):
            parts[-1:] = [f"{parts[-1]}[{p}]"] if parts else [f"[{p}]"]
        else:
            parts.append(str(p))
    return ".".join(parts)


def _shown(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def one_line(exc: ValidationError) -> str:
    """The first error of ``exc``, as ``key: what is wrong (got value)``."""
    e = exc.errors(include_url=False)[0]
    key = _key(tuple(e["loc"]))
    kind, msg = e["type"], e["msg"]
    if kind == "extra_forbidden":
        return f"unknown key '{key}' (see `sphere-track config` for the keys)"
    if kind == "missing":
        return f"{key} is missing"
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        ctx = e.get("ctx") or {}
        field = _TAG_KEYS.get(key)
        where = f"{key}.{field}" if field else key
        got = f"{ctx['tag']!r}" if ctx.get("tag") not in (None, "None") else "nothing"
        tags = ", ".join(t for t in str(ctx.get("expected_tags", "")).replace("'", "").split(", ") if t != "user")
        return f"{where}: {got} is not one of {tags} (or give a _target_ of your own)"
    if kind == "value_error":
        # A model's own validator (a cross-check): its message starts with the key it is about,
        # relative to the model, and says what it got.
        msg = msg.removeprefix("Value error, ")
        return f"{key}.{msg}" if key else msg
    return f"{key}: {msg[:1].lower()}{msg[1:]} (got {_shown(e.get('input'))})"


def check(plain: Mapping):
    """The validated :class:`~sphere_track.schema.run.RunConfig` of a composed config, or
    :class:`ConfigError` with one line."""
    from sphere_track.schema.run import RunConfig

    try:
        return RunConfig.model_validate(dict(plain))
    except ValidationError as exc:
        raise ConfigError(one_line(exc)) from None
