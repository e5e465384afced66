"""Run a function right after a module is first imported, without importing it (a one-shot
import hook): ``import tso_app`` registers the Gymnasium environments this way, so it stays
as light as it was (gymnasium costs 0.1-0.3 s to import) and still serves
``gymnasium.make("tso/Env1-v0")`` whichever of the two is imported first."""

from __future__ import annotations

import importlib.util
import sys
import warnings
from collections.abc import Callable


class _AfterImport:
    """A meta path finder (find_spec only) that wraps the real loader's exec_module."""

    def __init__(self, name: str, then: Callable[[], None]) -> None:
        self.name = name
        self.then = then

    def find_spec(self, fullname, path=None, target=None):
        if fullname != self.name:
            return None
        if self in sys.meta_path:
            sys.meta_path.remove(self)  # one shot; the finders behind us find the module
        spec = importlib.util.find_spec(fullname)
        loader = getattr(spec, "loader", None)
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        exec_module = loader.exec_module

        def exec_then(module) -> None:
            exec_module(module)
            try:
                self.then()
            except Exception as e:  # never break the import that triggered it
                warnings.warn(f"tso_app: after importing {self.name}: {type(e).__name__}: {e}", stacklevel=2)

        loader.exec_module = exec_then
        return spec


def after_import(name: str, then: Callable[[], None]) -> None:
    """``then()`` now if ``name`` is already imported, else right after it is."""
    if name in sys.modules:
        then()
    elif not any(isinstance(f, _AfterImport) and f.name == name for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterImport(name, then))
