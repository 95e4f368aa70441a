"""Typed settings shared by every pluggable component.

Each pluggable class (flow backend, detector, planner, ...) declares a nested ``Settings``
pydantic model.  The CLI's ``backends`` listing, the TOML config file and the error messages
are all generated from those fields, never from docstrings.

A field that the tuning script (``benchmarks/tune.py``) may search declares its range beside
its default with :func:`tunable`; :func:`search_space` reads the ranges back:

>>> class Example(Settings):
...     k: float = tunable(2.0, low=1.0, high=6.0, ge=0, description="threshold factor")
...     size: int = tunable(5, low=3, high=9)
>>> space = search_space(Example)
>>> space["k"].kind, space["k"].low, space["k"].high, space["size"].kind
('float', 1.0, 6.0, 'int')
>>> Example().k
2.0
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from flowavoid.errors import ConfigError
from flowavoid.registry import format_validation_error

__all__ = ["Settings", "Configurable", "describe_settings", "SearchDim", "tunable", "search_space"]

#: Key of the search range in a field's JSON-schema extras.
SEARCH_KEY = "search_space"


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
    """Rows ``(name, type, default, description)`` for every field of ``model``.

    A tunable field's description ends with its search range (``[tuned over 1 to 6]``).
    """
    rows = []
    space = search_space(model)
    for name, field in model.model_fields.items():
        annotation = field.annotation
        type_name = getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")
        default = field.get_default(call_default_factory=True)
        text = field.description or ""
        if name in space:
            text = f"{text} [tuned over {space[name].describe()}]".strip()
        rows.append((name, type_name, default, text))
    return rows


@dataclass(frozen=True)
class SearchDim:
    """The range a tuning search may draw one setting from.

    ``kind`` is ``"float"`` (uniform in ``[low, high]``, or log-uniform with ``log``), ``"int"``
    (integers from ``low`` to ``high``) or ``"choice"`` (one of ``choices``).
    """

    kind: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    choices: tuple[Any, ...] = ()

    def sample(self, rng: Any) -> Any:
        """One value drawn with ``rng`` (a :class:`numpy.random.Generator`)."""
        if self.kind == "choice":
            return self.choices[int(rng.integers(len(self.choices)))]
        assert self.low is not None and self.high is not None  # set by tunable() for numeric kinds
        if self.kind == "int":
            return int(rng.integers(int(self.low), int(self.high) + 1))
        if self.log:
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        return float(rng.uniform(self.low, self.high))

    def describe(self) -> str:
        if self.kind == "choice":
            return ", ".join(str(c) for c in self.choices)
        return f"{self.low:g} to {self.high:g}" + (", log scale" if self.log else "")

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "low": self.low, "high": self.high, "log": self.log, "choices": list(self.choices)}


def tunable(default: Any, *, low: float | None = None, high: float | None = None, log: bool = False,
            choices: Sequence[Any] | None = None, description: str = "", **constraints: Any) -> Any:
    """A pydantic ``Field`` whose search range for tuning sits beside its default.

    Numbers need ``low`` and ``high`` (an ``int`` default searches integers; ``log`` searches
    a float on a log scale); a ``bool`` default searches both values; anything else needs
    ``choices``.  ``constraints`` (``ge``, ``le``, ``gt``, ``lt``) are the field's validation,
    as for ``Field``.
    """
    if choices is not None:
        dim = SearchDim("choice", choices=tuple(choices))
    elif isinstance(default, bool):
        dim = SearchDim("choice", choices=(False, True))
    elif isinstance(default, (int, float)):
        if low is None or high is None or not low < high:
            raise ConfigError(f"tunable({default!r}): expected low < high, got low={low}, high={high}")
        if log and low <= 0:
            raise ConfigError(f"tunable({default!r}): a log-scale range needs low > 0, got {low}")
        dim = SearchDim("int" if isinstance(default, int) else "float", float(low), float(high), bool(log))
    else:
        raise ConfigError(f"tunable({default!r}): expected a number, a bool or choices=")
    return Field(default, description=description, json_schema_extra={SEARCH_KEY: dim.as_dict()}, **constraints)


def search_space(model: type[BaseModel]) -> dict[str, SearchDim]:
    """``{field name: SearchDim}`` of the fields of ``model`` declared with :func:`tunable`."""
    out = {}
    for name, field in model.model_fields.items():
        extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
        spec = extra.get(SEARCH_KEY)
        if isinstance(spec, dict):
            out[name] = SearchDim(spec["kind"], spec.get("low"), spec.get("high"), bool(spec.get("log")),
                                  tuple(spec.get("choices") or ()))
    return out
