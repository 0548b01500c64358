"""A component the user brings (``_target_: my_module.MyPlanner``): its keys are checked against
the target's own signature (sphere_track.targets) instead of a schema of ours."""

from __future__ import annotations

from typing import ClassVar

from pydantic import BaseModel, ConfigDict, Field, model_validator

from sphere_track.schema.types import Name


class _UserComponent(BaseModel):
    model_config = ConfigDict(extra="allow", frozen=True, populate_by_name=True)
    group: ClassVar[str] = ""  # set by each subclass

    target: str = Field(alias="_target_", min_length=1)
    name: Name
    description: str = ""

    @model_validator(mode="after")
    def _signature(self):
        from sphere_track.targets import check_arguments, check_name, resolve

        check_name({"name": self.name}, self.group, key="name")  # before the import: refused without running user code
        check_arguments(resolve(self.target), dict(self.model_extra or {}), self.group)
        return self

    def extra(self, key: str, default=None):
        return (self.model_extra or {}).get(key, default)


class UserPlanner(_UserComponent):
    group: ClassVar[str] = "planner"


class UserTrajectory(_UserComponent):
    group: ClassVar[str] = "trajectory"


class UserTerrain(_UserComponent):
    group: ClassVar[str] = "terrain"


class UserUncertainty(_UserComponent):
    group: ClassVar[str] = "uncertainty"


class UserBackend(_UserComponent):
    group: ClassVar[str] = "backend"


def tag_by(key: str):
    """A union's discriminator: a ``_target_`` makes the config the user's own ("user"), else the
    built-in member named by ``key``."""
    def tag(v):
        if isinstance(v, dict):
            return "user" if "_target_" in v else v.get(key)
        return "user" if isinstance(v, _UserComponent) else getattr(v, key)
    return tag
