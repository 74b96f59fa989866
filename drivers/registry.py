"""Registered configuration classes, one per backend of a device family, and the factory they share.

A family's configuration base (``SkinConfig``, ``ArmConfig``) uses :class:`RegisteredConfig` as
its metaclass and declares the family's registries; each backend's configuration class is
registered under its type name with :func:`register_config`, which also names the backend
(``"module:attribute"``, imported on first use by :func:`build`, so that e.g. python-can loads
only for CAN skins). ``Base(type=NAME, **fields)`` builds the class registered under ``NAME``
(a configuration read from a file or a command line stays one call); a field that backend does
not have is a :class:`~drivers.errors.ConfigError`. A backend's class is also built directly,
``SerialSkinConfig(url=...)``.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from typing import Any, TypeVar

from drivers.errors import ConfigError

_C = TypeVar("_C", bound=type)


class RegisteredConfig(type):
    """Metaclass of a family's configuration base: calling the base builds the registered subclass.

    The base names its family and default type as class keywords
    (``class ArmConfig(metaclass=RegisteredConfig, family="arm", default_type="fri")``); the
    metaclass gives it its two registries, type name -> configuration class and type name ->
    ``"module:attribute"`` of the backend.
    """

    family: str
    default_type: str
    configs: dict[str, type]
    backends: dict[str, str]

    def __new__(mcs, name: str, bases: tuple[type, ...], namespace: dict[str, Any], **family: str) -> RegisteredConfig:
        cls = super().__new__(mcs, name, bases, namespace)
        if family:  # a family's base
            cls.family, cls.default_type = family["family"], family["default_type"]
            cls.configs, cls.backends = {}, {}
        return cls

    def __call__(cls, *args: Any, **fields: Any) -> Any:
        if "configs" not in vars(cls):  # a backend's own class
            own = getattr(cls, "type", "")
            if fields.get("type", own) != own:
                raise ConfigError(f"{cls.__name__} is the configuration of {own!r} {cls.family}s, not {fields['type']!r}")
            fields.pop("type", None)
            return super().__call__(*args, **fields)
        name = fields.pop("type", cls.default_type)
        subclass = cls.configs.get(name)
        if subclass is None:
            raise ConfigError(f"unknown {cls.family} type {name!r}; known: {', '.join(sorted(cls.configs))}")
        known = {f.name for f in dataclasses.fields(subclass)}
        wrong = sorted(set(fields) - known)
        if wrong:
            raise ConfigError(f"{name} {cls.family}s have no {', '.join(wrong)} (fields: {', '.join(sorted(known))})")
        return subclass(*args, **fields)


def register_config(base: RegisteredConfig, name: str, backend: str) -> Callable[[_C], _C]:
    """Register a configuration class of ``base``'s family under ``name``; ``backend``: the ``"module:attribute"`` it builds."""

    def register(cls: _C) -> _C:
        if name in base.configs:
            raise ConfigError(f"{base.family} type {name!r} is registered twice")
        cls.type = name  # type: ignore[attr-defined]
        base.configs[name] = cls
        base.backends[name] = backend
        return cls

    return register


def build(base: RegisteredConfig, config: Any, **resources: Any) -> Any:
    """Import the backend registered for ``config.type`` and call it with ``config`` and ``resources``."""
    entry = base.backends.get(config.type)
    if entry is None:
        raise ConfigError(f"unknown {base.family} type {config.type!r}; known: {', '.join(sorted(base.backends))}")
    module_name, name = entry.split(":")
    return getattr(importlib.import_module(module_name), name)(config, **resources)
