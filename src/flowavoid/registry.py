"""Registries by name for every pluggable role (flow backends, detectors, planners, ...).

A registry knows the modules that hold its built-in members and imports them the first time it
is asked for a name, so importing ``flowavoid`` stays free of side effects while
``FLOW_BACKENDS.get("dis")`` still works without the caller importing anything first.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator
from typing import Any, Generic, TypeVar

from flowavoid.errors import ConfigError, UnknownNameError

T = TypeVar("T")

__all__ = ["Registry", "BuiltinImportError", "format_validation_error"]


class BuiltinImportError(ImportError):
    """A registry's built-in module failed to import (a broken installation, not bad input).

    Deliberately not a :class:`~flowavoid.errors.FlowavoidError`: the CLI shows its traceback.
    """


class Registry(Generic[T]):
    """A mapping from names to classes that play one role.

    Parameters
    ----------
    role:
        What the members are, for error messages ("flow backend").
    builtin_modules:
        Modules imported on first lookup; they register the built-in members.
    """

    def __init__(self, role: str, builtin_modules: tuple[str, ...] = ()) -> None:
        self.role = role
        self._builtin_modules = builtin_modules
        self._loaded = False
        self._members: dict[str, type[T]] = {}
        self._aliases: dict[str, str] = {}

    def register(self, name: str, *, aliases: tuple[str, ...] = ()) -> Callable[[type[T]], type[T]]:
        """Class decorator that registers ``cls`` under ``name`` (and ``aliases``)."""

        def decorator(cls: type[T]) -> type[T]:
            for key in (name, *aliases):
                if key in self._members or key in self._aliases:
                    existing = self._members.get(key) or self._members[self._aliases[key]]
                    if existing is not cls:
                        raise ValueError(f"{self.role} name {key!r} is already registered to {existing!r}")
            self._members[name] = cls
            for alias in aliases:
                self._aliases[alias] = name
            cls.registry_name = name  # type: ignore[attr-defined]
            return cls

        return decorator

    def _load(self) -> None:
        if self._loaded:
            return
        for module in self._builtin_modules:
            try:
                importlib.import_module(module)
            except ImportError as exc:
                # A built-in that cannot be imported is a broken installation, never a member
                # that is silently absent (tests would turn into skips, names into "unknown").
                raise BuiltinImportError(
                    f"{self.role} registry: the built-in module {module} failed to import "
                    f"({type(exc).__name__}: {exc}); reinstall flowavoid or fix that module") from exc
        self._loaded = True

    def resolve(self, name: str) -> str:
        """The canonical name for ``name`` (which may be an alias)."""
        self._load()
        if name in self._members:
            return name
        if name in self._aliases:
            return self._aliases[name]
        raise UnknownNameError(self.role, name, self.names())

    def get(self, name: str) -> type[T]:
        """The class registered under ``name``; :class:`UnknownNameError` lists valid names."""
        return self._members[self.resolve(name)]

    def create(self, name: str, params: Any = None, **overrides: Any) -> T:
        """Instantiate the member ``name`` with its settings (a mapping or a settings model)."""
        cls = self.get(name)
        return cls(params, **overrides)  # type: ignore[call-arg]

    def names(self, *, include_aliases: bool = False) -> list[str]:
        """Registered names, sorted; aliases too when asked."""
        self._load()
        names = list(self._members)
        if include_aliases:
            names += list(self._aliases)
        return sorted(names)

    def items(self) -> list[tuple[str, type[T]]]:
        self._load()
        return sorted(self._members.items())

    def __contains__(self, name: object) -> bool:
        self._load()
        return name in self._members or name in self._aliases

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        self._load()
        return len(self._members)

    def __repr__(self) -> str:
        return f"Registry({self.role!r}, {self.names() if self._loaded else '...'})"


def format_validation_error(prefix: str, exc: Exception) -> ConfigError:
    """Turn a pydantic ``ValidationError`` into a :class:`ConfigError` naming the key."""
    errors = getattr(exc, "errors", None)
    if callable(errors):
        first = errors()[0]
        loc = ".".join(str(p) for p in first.get("loc", ()))
        key = f"{prefix}.{loc}" if prefix and loc else (prefix or loc)
        msg = first.get("msg", str(exc))
        if first.get("type") == "extra_forbidden":
            msg = "unknown key"
        value = first.get("input")
        shown = "" if first.get("type") in ("extra_forbidden", "missing") else f" (got {value!r})"
        return ConfigError(f"{key}: {msg}{shown}", key=key)
    return ConfigError(f"{prefix}: {exc}", key=prefix)
