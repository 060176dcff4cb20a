"""The one place that says how the project's compiled kernels are built (numba).

Kernels are small per-point or per-pixel loops that replace chains of whole-array
numpy passes where those passes, not the arithmetic, set the time. Every kernel is
compiled with the same options:

- ``cache=True``: compiled once per checkout (in ``__pycache__``), not per process;
- ``nogil=True``: a kernel on one thread does not stop another thread (reading images,
  another band of rows);
- ``error_model="numpy"``: division by zero gives inf/nan as in numpy, no exception;
- no ``fastmath``: results must match the numpy reference and IEEE rules (certification
  bounds depend on them).

numba's cache notices edits to the file that defines a kernel only, not to kernels it
calls from other files: keep a kernel and the kernels it calls in one module.
"""

from __future__ import annotations

import numba

__all__ = ["kernel"]


def kernel(function=None, **options):
    """Decorator: ``numba.njit`` with the project's options (``@kernel`` or ``@kernel(...)``)."""
    settings = {"cache": True, "nogil": True, "error_model": "numpy", **options}
    if function is None:
        return lambda f: numba.njit(**settings)(f)
    return numba.njit(**settings)(function)
