"""The ``p3d`` command line: every command, listed in one place.

No algorithm lives here, nor in the command functions (``pipeline.commands``): they parse
options, call plain functions and report. Every :class:`~pipeline.errors.P3dError` becomes
one line on stderr and its exit code; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import os
import sys
from functools import lru_cache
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


def _callback(
    debug: Annotated[bool, typer.Option("--debug", help="Show the full traceback on errors.")] = False,
) -> None:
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


@lru_cache(maxsize=1)
def _all_commands() -> dict[str, tuple[Callable[..., Any], str | None]]:
    """Every command in ``p3d --help`` order: name → (function, help or None for its docstring)."""
    out: dict[str, tuple[Callable[..., Any], str | None]] = {n: (f, None) for n, f in COMMANDS.items()}
    for spec in STAGES.values():
        if spec.name not in out:
            out[spec.name] = (run.stage_command(spec.name), spec.description)
    out["run"] = (run.run_command, None)
    out["status"] = (run.status_command, None)
    return out


def build_app(only: str | None = None) -> typer.Typer:
    """The command line with every command, or with command ``only`` alone (what a start that
    names its command needs: Typer turns each registered command into a Click command on every
    start, about 20 ms for all of them)."""
    cli = typer.Typer(
        name="p3d",
        help="Structured-light turntable 3-D profiler: capture a session, then run its stages.",
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
        # Click's plain help and usage errors: rich's formatter costs 0.1-0.2 s at every start.
        rich_markup_mode=None,
    )
    cli.callback()(_callback)
    for name, (function, help_text) in _all_commands().items():
        if only is None or name == only:
            cli.command(name, help=help_text)(function)
    return cli


def invoked_command(args: list[str]) -> str | None:
    """The command ``args`` (the command line after ``p3d``) names, or None (none, ``--help``
    before it, or an unknown name: the whole command line answers those)."""
    for arg in args:
        if arg in ("--help", "-h"):
            return None
        if not arg.startswith("-"):
            return arg if arg in _all_commands() else None
    return None


#: The whole command line (tests drive it with Typer's runner).
app = build_app()


def main() -> Any:  # pragma: no cover - console entry
    return build_app(invoked_command(sys.argv[1:]))()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
