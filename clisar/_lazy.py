"""Modules imported on first use, so that ``import clisar`` and ``clisar --help`` stay fast."""

from __future__ import annotations

import importlib


class LazyModule:
    """Stands for the module ``name`` and imports it at the first attribute access (trimesh
    costs ~0.2 s to import; most commands never touch a mesh)."""

    def __init__(self, name: str):
        self._name = name

    def __getattr__(self, attr: str):
        module = importlib.import_module(self._name)
        return getattr(module, attr)

    def __repr__(self) -> str:
        return f"<lazy module {self._name!r}>"
