"""Benchmarks: accuracy against the virtual rig's ground truth, and speed (``make bench``)."""
