"""``p3d batch``: the units of many sessions on a Dask cluster (``docs/batch.md``).

- :mod:`pipeline.batch.plan` — each session opened, configured, checked and planned (client side);
- :mod:`pipeline.batch.tasks` — what a worker runs: one unit (:func:`pipeline.stages.run_planned_unit`);
- :mod:`pipeline.batch.run` — the cluster, the task graph, the results as they come;
- :mod:`pipeline.batch.summary` — the summary table's rows and ``batch.html``.

Only :mod:`pipeline.batch.run` imports dask, and only when a batch runs.
"""
