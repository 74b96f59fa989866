"""The shape of the recognition package: it imports no other package of the project but ``outputs``, and no
import circle runs between its files (the size limits of every package are in tests/test_layout.py; the graph
and the cycle finder are those of tests/test_import_circles.py, which also checks that the finder finds a circle)."""

from __future__ import annotations

from collections import defaultdict

from tests.test_import_circles import _circles, _graph, _modules

PACKAGE = "recognition"
#: the packages recognition may import (docs/architecture.md)
ALLOWED = {PACKAGE, "outputs"}


def _recognition_graph() -> dict[str, set[str]]:
    """The import graph of recognition's files, annotation-only imports included (they are dependencies too)."""
    graph = _graph(_modules(), runtime_only=False)
    return defaultdict(set, {m: set(t) for m, t in graph.items() if m.split(".")[0] == PACKAGE})


def test_recognition_imports_no_other_package_but_outputs() -> None:
    for module, targets in _recognition_graph().items():
        others = {target.split(".")[0] for target in targets} - ALLOWED
        assert not others, (module, others)


def test_no_import_circle_between_files() -> None:
    graph = _recognition_graph()
    inside = defaultdict(set, {m: {t for t in targets if t.split(".")[0] == PACKAGE} for m, targets in graph.items()})
    assert _circles(inside, sorted(m for m in _modules() if m.split(".")[0] == PACKAGE)) == []

