"""The ``p3d`` commands: one module per command, each a plain function whose typed
parameters are its options (Typer reads them); ``pipeline.cli`` lists them all.

- :mod:`.run`: ``run``, ``status`` and one command per stage (from the registry);
- :mod:`.capture`, :mod:`.capture_calibration`, :mod:`.calibrate`, :mod:`.import_`,
  :mod:`.export` (the export stage with its own options), :mod:`.report`;
- :mod:`.common`: the options every command shares, and error reporting;
- :mod:`.terminal`: progress bars and result tables.

A command module imports only Typer and these at the top; everything else is imported when
the command runs, so ``p3d --help`` starts in a fraction of a second.
"""
