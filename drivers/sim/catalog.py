"""Objects by name: the fifteen built-in objects (:mod:`drivers.sim.objects`) and the procedural sets'
(:mod:`drivers.sim.object_sets`, ``set/object``). Apart from both, which it imports, so that neither imports the
other back."""

from __future__ import annotations

from drivers.errors import ConfigError
from drivers.sim.object_sets import OBJECT_SETS, set_object
from drivers.sim.objects import BUILTIN_OBJECTS, ObjectModel


def builtin_object(name: str) -> ObjectModel:
    """One of the fifteen built-in objects by name (see :data:`BUILTIN_OBJECTS`), or ``set/object`` of a procedural set.

    The procedural sets (:mod:`drivers.sim.object_sets`) hold the generalization benchmarks' objects.
    """
    if name in BUILTIN_OBJECTS:
        return BUILTIN_OBJECTS[name]()
    if "/" in name:
        return set_object(name)
    raise ConfigError(
        f"unknown object {name!r}; built-in objects: {', '.join(BUILTIN_OBJECTS)} (or set/object, see vtac objects)"
    )


def is_object_name(name: str) -> bool:
    """Whether ``name`` is a built-in object or an object of a procedural set."""
    if name in BUILTIN_OBJECTS:
        return True
    set_name, _, member = name.partition("/")
    return member in OBJECT_SETS.get(set_name, {})
