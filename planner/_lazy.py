"""Modules imported on first use, so that a small ``plan`` never loads SciPy.

``scipy.sparse`` costs ~0.35 s and ``scipy.optimize`` ~0.5 s of start-up on a 2-core machine,
against ~0.2 s for Python and NumPy together. The small-roadmap paths (plain BFS, heap Dijkstra,
closed-form 2x2 stage games, HiGHS through ``highspy``) never touch them; the large-roadmap paths
import them at their first attribute access through these stand-ins.
"""

from __future__ import annotations

import importlib

__all__ = ["LazyModule", "optional_module", "sparse", "csgraph", "optimize", "spatial"]


class LazyModule:
    """A stand-in for module ``name`` that imports it when an attribute is first read."""

    __slots__ = ("_name", "_module")

    def __init__(self, name: str):
        self._name = name
        self._module = None

    def __getattr__(self, attr: str):
        mod = self._module
        if mod is None:
            mod = self._module = importlib.import_module(self._name)
        return getattr(mod, attr)

    def __repr__(self) -> str:
        state = "loaded" if self._module is not None else "not loaded"
        return f"<lazy module {self._name!r} ({state})>"


sparse = LazyModule("scipy.sparse")
csgraph = LazyModule("scipy.sparse.csgraph")
optimize = LazyModule("scipy.optimize")
spatial = LazyModule("scipy.spatial")


_OPTIONAL: dict = {}


def optional_module(name: str):
    """Module ``name`` imported at the first call, or None when it is not installed (cached):
    for dependencies with a standard-library or SciPy fallback (msgspec, highspy)."""
    if name not in _OPTIONAL:
        try:
            _OPTIONAL[name] = importlib.import_module(name)
        except ImportError:  # pragma: no cover - exercised only without the package
            _OPTIONAL[name] = None
    return _OPTIONAL[name]
