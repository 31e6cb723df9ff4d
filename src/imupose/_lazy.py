"""Package faces that import their names on first use (PEP 562), written once.

A face maps each public name to the module that defines it; the first look-up imports that
module and caches the value in the face, so ``import imupose`` (or one module of a package)
does not import the whole package, and no import cycle can form through a face.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable


def lazy_face(package: str, names: dict[str, str],
              namespace: dict) -> tuple[Callable[[str], object], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for the face ``package`` whose globals are ``namespace``;
    ``names`` maps each lazily imported name to its module."""

    def __getattr__(name: str):
        module = names.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        namespace[name] = value  # later look-ups skip this function
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(namespace.get("__all__", ())))

    return __getattr__, __dir__
