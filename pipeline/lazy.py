"""Imports on use: a function named by dotted path, and a package's names loaded when first asked for.

Starting ``p3d`` must not load numba, OpenCV, scipy or trimesh (a second and 200 MB before
``--help`` prints anything): the stage registry names each stage's work by its dotted path
(:class:`Ref`), and the stage packages' ``__init__`` modules name what they offer without
importing it (:func:`lazy_attribute`).
"""

from __future__ import annotations

import importlib
from typing import Any


class Ref:
    """A callable named ``"package.module:attribute"``, imported on its first use.

    Calling it calls the attribute; :meth:`resolve` gives the attribute itself (a class, say).
    Like a function, it answers ``__module__`` with the module that defines its target, so
    code that asks a stage's functions where they live needs no import to find out.
    """

    def __init__(self, path: str) -> None:
        module, sep, attribute = path.partition(":")
        if not sep or not module or not attribute:
            raise ValueError(f"a Ref names 'package.module:attribute', not {path!r}")
        self.path = path
        self.__module__ = module
        self._target: Any = None

    def resolve(self) -> Any:
        if self._target is None:
            module, _, attribute = self.path.partition(":")
            self._target = getattr(importlib.import_module(module), attribute)
        return self._target

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.resolve()(*args, **kwargs)

    def __repr__(self) -> str:
        return f"Ref({self.path!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Ref) and other.path == self.path

    def __hash__(self) -> int:
        return hash(self.path)


def lazy_attribute(package: str, exports: dict[str, str], name: str) -> Any:
    """What a package's ``__getattr__`` (PEP 562) returns: ``name`` imported from its module on first use.

    exports : public name → the module of ``package`` that defines it (``"build"`` for
        ``package.build``). Usage, in ``package/__init__.py``::

            def __getattr__(name: str) -> Any:
                return lazy_attribute(__name__, _EXPORTS, name)
    """
    module = exports.get(name)
    if module is None:
        raise AttributeError(f"module {package!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{package}.{module}"), name)
