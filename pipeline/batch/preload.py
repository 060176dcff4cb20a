"""Dask worker preload (``dask worker … --preload pipeline.batch.preload``): every stage
imported once, when the worker starts, rather than by its first task.

The preload is needed, not only quicker: a worker that imports the stages on one of its task
threads (numba, then pymeshlab, not on the main thread) damages its heap and aborts when it
exits (``malloc_consolidate(): unaligned fastbin chunk detected``, signal 6; pymeshlab 2025.7
with numba 0.68, reproduced without Dask: ``import numba, pymeshlab`` on a thread). A preload
runs on the worker's main thread, where that does not happen. pymeshlab comes first all the
same, the order that is safe on any thread.
"""

import importlib

import pymeshlab  # noqa: F401  (first: see above)

from pipeline.registry import STAGES

for _spec in STAGES.values():  # every stage's work module, with its numerics
    importlib.import_module(_spec.work.__module__)
