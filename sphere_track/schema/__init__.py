"""One typed schema per config group (pydantic v2 models, checked at the build boundary).

``RunConfig.model_validate(plain)`` checks a composed config (``OmegaConf.to_container``) in one
pass: unknown keys, wrong types, missing values and bad ranges are errors naming the full key; the
physics cross-checks that no field type can express are the few named validators of
:mod:`sphere_track.schema.run`. Validating builds nothing (no NLP, model or plant).

:func:`check` is the entry point the CLI and the loop share; it raises :class:`ConfigError` with
one line.
"""

from sphere_track.schema.errors import ConfigError, check
from sphere_track.schema.run import RunConfig

__all__ = ["ConfigError", "RunConfig", "check"]
