"""p3d: a structured-light turntable 3D profiler.

Stages transform a session folder step by step; ``pipeline.registry`` declares them in
order, ``pipeline.stages`` runs them, ``pipeline.session`` is the folder layout
(``CONTRIBUTING.md`` has the whole layout).
"""

import os

# OpenBLAS's own threads, one place for the whole program (it reads this when numpy
# loads, so only if pipeline is imported first): p3d's BLAS calls are small products
# ((n, 3) @ (3, 3) and less), and the pool's workers spin between them on the cores
# that the reader threads and compiled kernels need (measured on 2 cores: a view's
# decode + cloud 12-15 ms less CPU with one thread). Set it to override.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.3.0"
