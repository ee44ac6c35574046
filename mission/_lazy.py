"""Lazy package exports (PEP 562): a room's ``__init__`` names what it offers without importing
it, so ``secure-route plan`` never loads pymavlink, the embedded vehicle or rerun."""

from __future__ import annotations

import importlib
from typing import Any, Callable


def lazy(package: str, exports: dict[str, str]) -> tuple[Callable[[str], Any], Callable[[], list]]:
    """``(__getattr__, __dir__)`` for ``package``: ``exports`` maps a name to the module (relative
    to the package, e.g. ``".connection"``) that defines it."""

    def __getattr__(name: str) -> Any:
        mod = exports.get(name)
        if mod is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(mod, package), name)
        return value

    def __dir__() -> list:
        return sorted(exports)

    return __getattr__, __dir__
