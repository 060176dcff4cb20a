"""The ``p3d`` command line: every command, listed in one place.

No algorithm lives here, nor in the command functions (``pipeline.commands``): they parse
options, call plain functions and report. Every :class:`~pipeline.errors.P3dError` becomes
one line on stderr and its exit code; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import os
import sys
from typing import Annotated, Any, Callable

# p3d's models use no pydantic plugin; looking for them scans every installed package's entry
# points (~30 ms of each command's start). A user who sets the variable keeps their choice.
os.environ.setdefault("PYDANTIC_DISABLE_PLUGINS", "__all__")

import typer  # noqa: E402 - after the variable above

from pipeline.commands import (
    batch,
    calibrate,
    capture,
    capture_calibration,
    compare,
    export,
    import_,
    merge,
    report,
    run,
    verify,
)
from pipeline.commands.common import DEBUG
from pipeline.registry import STAGES

app = typer.Typer(
    name="p3d",
    help="Structured-light turntable 3-D profiler: capture a session, then run its stages.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # Click's plain help and usage errors: rich's formatter costs 0.1-0.2 s at every start.
    rich_markup_mode=None,
)


@app.callback()
def _main(debug: Annotated[bool, typer.Option("--debug", help="Show the full traceback on errors.")] = False) -> None:
    """Structured-light turntable 3-D profiler."""
    DEBUG["on"] = debug


#: Command name → its function, in the order ``p3d --help`` lists them. A stage without an
#: entry here gets the generic stage command (``pipeline.commands.run.stage_command``).
COMMANDS: dict[str, Callable[..., Any]] = {
    "calibrate": calibrate.calibrate_command,
    "capture": capture.capture_command,
    "capture-calibration": capture_calibration.capture_calibration_command,
    "export": export.export_command,
    "import": import_.import_command,
    "report": report.report_command,
    "verify": verify.verify_command,
    "compare": compare.compare_command,
    "batch": batch.batch_command,
    "merge": merge.merge_command,
}

for _name, _function in COMMANDS.items():
    app.command(_name)(_function)
for _spec in STAGES.values():
    if _spec.name not in COMMANDS:
        app.command(_spec.name, help=_spec.description)(run.stage_command(_spec.name))
app.command("run")(run.run_command)
app.command("status")(run.status_command)


def main() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
