"""Imports run one way and cheaply: no cycle among p3d's modules, and starting ``p3d`` loads no numerics.

The cycle check is static (the source's import statements, read with ``ast``): every
``import`` counts, at the top of a module or inside a function, except those under
``if TYPE_CHECKING:``, which never run.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("pipeline", "capture")
#: Loaded by a stage's work, never by starting the program or building its config.
HEAVY = ("numpy", "numba", "cv2", "scipy", "trimesh", "pymeshlab", "embreex")


def module_files() -> dict[str, Path]:
    """Dotted module name → file, for every module of p3d's packages."""
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def imported_names(
    tree: ast.Module, module: str, is_package: bool, modules: set[str] | frozenset[str] = frozenset()
) -> set[str]:
    """Every module ``tree`` imports, TYPE_CHECKING blocks left out.

    ``from a import b`` imports the module ``a.b`` when that is one of ``modules`` (a
    submodule), else a name of ``a``.
    """
    names: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for alias in node.names:
                names.add(f"{source}.{alias.name}" if f"{source}.{alias.name}" in modules else source)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return names


def import_graph() -> dict[str, set[str]]:
    """Module → the p3d modules it imports."""
    files = module_files()
    graph = {}
    for module, path in files.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        names = imported_names(tree, module, path.name == "__init__.py", set(files))
        graph[module] = {n for n in names if n in files and n != module}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (first == last), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state:
            found = visit(start)
            if found:
                return found
    return None


def test_no_import_cycle_among_p3d_modules():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " → ".join(cycle)


def test_the_cycle_finder_finds_a_cycle_and_reads_imports_right():
    # The check itself: a known cycle is found, TYPE_CHECKING imports and relative imports are read right.
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None
    tree = ast.parse(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import x.y\nelse:\n    import z\n"
        "def f():\n    from . import sibling\n    from .sub import thing\n"
    )
    names = imported_names(tree, "pkg.mod", is_package=False, modules={"pkg.sibling", "pkg.sub"})
    assert names == {"typing", "z", "pkg.sibling", "pkg.sub"}
    # The real graph holds the edges it should.
    graph = import_graph()
    assert "pipeline.registry" in graph["pipeline.stages"] and "pipeline.lazy" in graph["pipeline.registry"]


def _loaded_after(code: str) -> set[str]:
    """The top-level packages loaded by running ``code`` in a fresh interpreter."""
    out = subprocess.run(
        [sys.executable, "-c", code + "\nimport sys\nprint(' '.join(sorted(sys.modules)))"],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    return {name.split(".")[0] for name in out.stdout.split()}


def test_starting_p3d_and_building_the_config_load_no_numerics():
    heavy = set(HEAVY)
    # The command line: not even pydantic (the stage list comes from the registry's plain data).
    cli = _loaded_after("import pipeline.cli")
    assert not cli & (heavy | {"pydantic", "rich"}), cli & (heavy | {"pydantic", "rich"})
    # The config: the params models and pydantic, nothing of the stages' work.
    config = _loaded_after("import pipeline.config\npipeline.config.PipelineConfig()")
    assert not config & heavy, config & heavy
    assert "pydantic" in config  # the check sees what is loaded
    # A stage's work module does load its numerics: the check can fail.
    assert "numpy" in _loaded_after("import pipeline.cloud.stage")


def test_status_of_a_processed_session_loads_no_numerics():
    """``p3d status`` validates the manifest and calibration and reads stamps: plain Python only
    (numpy alone is a third of its start-up), yet it does open the calibration it checks."""
    session = ROOT / "sessions" / "sample-bust"
    loaded = _loaded_after(
        f"from pipeline import actions\nrows = actions.status({str(session)!r})\nassert len(rows) > 8, rows"
    )
    assert not loaded & set(HEAVY), loaded & set(HEAVY)
    # An impossible calibration is still refused on that path (the checks run without numpy).
    code = (
        "import json, shutil, tempfile, pathlib\n"
        f"src = pathlib.Path({str(session)!r})\n"
        "dst = pathlib.Path(tempfile.mkdtemp()) / 's'\n"
        "shutil.copytree(src, dst, ignore=shutil.ignore_patterns('work', 'views', 'exports'))\n"
        "cal = json.loads((dst / 'calibration.json').read_text())\n"
        "cal['projector_from_camera']['R'][0][0] *= 1.5\n"
        "(dst / 'calibration.json').write_text(json.dumps(cal))\n"
        "from pipeline import actions\n"
        "from pipeline.errors import P3dError\n"
        "try:\n    actions.open_session(dst)\nexcept P3dError as exc:\n    print('REFUSED', exc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert "REFUSED" in out.stdout and "not a rotation matrix" in out.stdout, out.stdout + out.stderr


def test_a_ref_imports_its_target_on_first_use_only():
    from pipeline.lazy import Ref, lazy_attribute

    code = (
        "from pipeline.lazy import Ref\nimport sys\nr = Ref('pipeline.cloud.normals:estimate_normals')\n"
        "before = 'pipeline.cloud.normals' in sys.modules\nf = r.resolve()\n"
        "print(before, 'pipeline.cloud.normals' in sys.modules, r.__module__, f.__name__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.split() == ["False", "True", "pipeline.cloud.normals", "estimate_normals"]
    assert Ref("os.path:join")("a", "b") == "a/b"
    try:
        Ref("os.path.join")
    except ValueError as exc:
        assert "package.module:attribute" in str(exc)
    else:
        raise AssertionError("a Ref without ':' was accepted")
    import pipeline.cloud

    assert pipeline.cloud.CloudParams.__name__ == "CloudParams"
    try:
        lazy_attribute("pipeline.cloud", {}, "nothing_here")
    except AttributeError as exc:
        assert "nothing_here" in str(exc)
    else:
        raise AssertionError("an unknown name was found")


def test_every_registered_stage_resolves():
    # Every dotted path in the registry names something that exists (a typo fails here, not in a run).
    from pydantic import BaseModel

    from pipeline.registry import STAGES

    for spec in STAGES.values():
        assert issubclass(spec.params_model, BaseModel), spec.name
        assert callable(spec.work.resolve()), spec.name
        if spec.preflight is not None and hasattr(spec.preflight, "resolve"):
            assert callable(spec.preflight.resolve()), spec.name


def test_no_lazy_name_is_also_a_submodule():
    # Importing a submodule binds its name on the package, hiding a lazy name that is the same.
    import importlib
    import pkgutil

    for package in (
        "pipeline.decode",
        "pipeline.cloud",
        "pipeline.register",
        "pipeline.fuse",
        "pipeline.simplify",
        "pipeline.render",
        "capture.sim",
    ):
        module = importlib.import_module(package)
        submodules = {info.name for info in pkgutil.iter_modules(module.__path__)}
        assert not submodules & set(module._EXPORTS), (package, submodules & set(module._EXPORTS))
        for name, source in module._EXPORTS.items():
            assert source in submodules and hasattr(importlib.import_module(f"{package}.{source}"), name), name


def test_the_config_and_the_command_line_follow_the_registry():
    # One place declares the stages: the config has a section per stage, in order, each its model's
    # defaults, and every stage has a command.
    import typer.main

    from pipeline.cli import app
    from pipeline.config import TOOL_SECTIONS, PipelineConfig
    from pipeline.registry import STAGES

    sections = [name for name in PipelineConfig.model_fields if name != "schema_version"]
    assert sections == list(STAGES) + list(TOOL_SECTIONS)  # the stages in order, then verify, compare
    defaults = PipelineConfig()
    for name, spec in STAGES.items():
        assert type(getattr(defaults, name)) is spec.params_model
        assert getattr(defaults, name) == spec.params_model()
    commands = typer.main.get_command(app).commands
    assert set(STAGES) | {"run", "status"} <= set(commands)
    assert commands["decode"].help == STAGES["decode"].description
