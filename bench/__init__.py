"""Benchmarks: accuracy against the virtual rig's ground truth, and speed (``make bench``)."""

import pipeline  # noqa: F401  (first: it sets the process's BLAS threads before numpy loads)
