"""Extra ``p3d`` commands, one module each (calibrate, import, render, …).

Each module defines ``add_to(app)``, which registers its Typer command(s);
:func:`add_all` finds them, so adding a command never means editing ``cli.py``.
A stage with a module of its own here (export, say) gets that command instead of
the generic stage command.
"""

from __future__ import annotations

import importlib
import pkgutil

import typer

_SKIP = {"common"}


def add_all(app: typer.Typer) -> None:
    """Register every command module's commands on ``app``, in name order."""
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name in _SKIP or info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        module.add_to(app)
