"""Typed settings shared by every pluggable component.

Each pluggable class (flow backend, detector, planner, ...) declares a nested ``Settings``
pydantic model.  The CLI's ``backends`` listing, the TOML config file and the error messages
are all generated from those fields, never from docstrings.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, ValidationError

from flowavoid.registry import format_validation_error

__all__ = ["Settings", "Configurable", "describe_settings"]


class Settings(BaseModel):
    """Base of every settings model: unknown keys are errors, values are validated."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class Configurable:
    """Mixin for classes built from a :class:`Settings` model.

    ``cls(settings=None, **overrides)`` accepts a settings instance, a mapping or nothing
    (the defaults), plus keyword overrides; bad values raise
    :class:`~flowavoid.errors.ConfigError` naming the field.
    """

    Settings: ClassVar[type[Settings]] = Settings
    registry_name: ClassVar[str] = ""

    def __init__(self, settings: Settings | Mapping[str, Any] | None = None, **overrides: Any) -> None:
        self.settings = self.make_settings(settings, **overrides)

    @classmethod
    def make_settings(cls, settings: Settings | Mapping[str, Any] | None = None, **overrides: Any) -> Any:
        model = cls.Settings
        if isinstance(settings, model):
            data = settings.model_dump()
        elif settings is None:
            data = {}
        elif isinstance(settings, Mapping):
            data = dict(settings)
        else:
            raise TypeError(f"{cls.__name__} settings: expected {model.__name__} or a mapping, got {type(settings).__name__}")
        data.update(overrides)
        try:
            return model.model_validate(data)
        except ValidationError as exc:
            raise format_validation_error(cls.registry_name or cls.__name__, exc) from None


def describe_settings(model: type[BaseModel]) -> list[tuple[str, str, Any, str]]:
    """Rows ``(name, type, default, description)`` for every field of ``model``."""
    rows = []
    for name, field in model.model_fields.items():
        annotation = field.annotation
        type_name = getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")
        default = field.get_default(call_default_factory=True)
        rows.append((name, type_name, default, field.description or ""))
    return rows
