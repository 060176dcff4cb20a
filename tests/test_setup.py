"""The set-up promises: the README's commands install everything they need, from pinned versions.

- every dependency pyproject.toml names (extras included) is pinned in constraints.txt, and the
  environment the tests run in is exactly that lock (so a green run means the lock works);
- the targets of the README's first code block pull in every prerequisite of their work: the
  system packages through ``system-deps``, the venv through ``.venv/.installed``;
- ``system-deps`` without root or sudo fails with one line naming the missing packages;
- ``.ci/run`` calls only what the README says.
"""

from __future__ import annotations

import os
import re
import stat
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parent.parent


def lock_pins() -> dict[str, str]:
    """constraints.txt as {canonical name: version}."""
    pins = {}
    for line in (ROOT / "constraints.txt").read_text(encoding="utf-8").splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        name, _, version = line.partition("==")
        assert version, f"constraints.txt: {line!r} is not pinned with =="
        pins[canonicalize_name(name)] = version
    return pins


def project_requirements() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for name, extra in project.get("optional-dependencies", {}).items():
        if name in ("test", "lint"):  # the extras `make setup` installs
            reqs += [Requirement(r) for r in extra]
    return reqs


def test_every_dependency_is_pinned_within_its_range():
    pins = lock_pins()
    for req in project_requirements():
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} is in pyproject.toml but not pinned in constraints.txt (make lock)"
        assert req.specifier.contains(pins[name], prereleases=True), (req, pins[name])


def test_the_tests_run_in_the_locked_environment():
    # Every installed distribution (p3d itself aside) is pinned, at the pinned version.
    pins = lock_pins()
    off = {}
    for dist in metadata.distributions():
        name = canonicalize_name(dist.metadata["Name"])
        if name == "p3d":
            continue
        if pins.get(name) != dist.version:
            off[name] = (dist.version, pins.get(name))
    assert not off, f"installed vs constraints.txt: {off}"


def test_the_locked_environment_is_consistent():
    result = subprocess.run([sys.executable, "-m", "pip", "check"], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def make_database() -> str:
    """``make -pn`` of the Makefile: every rule with its prerequisites, nothing run."""
    result = subprocess.run(["make", "-pnq", "-f", "Makefile", "help"], cwd=ROOT, capture_output=True, text=True)
    return result.stdout


def prerequisites(target: str) -> set[str]:
    """Direct and indirect prerequisites of ``target`` as make sees them."""
    database = make_database()
    rules = {}
    for line in database.splitlines():
        m = re.match(r"^([^\s#:=][^:=]*?):(?!=)\s*(.*)$", line)
        if m and not line.startswith("\t"):
            rules.setdefault(m.group(1).strip(), set()).update(m.group(2).replace("|", " ").split())
    seen: set[str] = set()
    todo = [target]
    while todo:
        for dep in rules.get(todo.pop(), ()):
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return seen


def readme_targets() -> list[str]:
    """The make targets of the README's first code block."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"```sh\n(.*?)```", text, re.S).group(1)
    return re.findall(r"^make (\S+)", block, re.M)


def test_the_readme_opens_with_scan_and_test():
    assert readme_targets()[:2] == ["scan", "test"]


def test_readme_targets_pull_in_their_prerequisites():
    # `test` reads exports back with assimp and opens the report in Chromium: it needs the system
    # packages. Both need the pinned venv. (`scan` needs no system package: no test reader, no browser.)
    needs_system = {"test"}
    for target in readme_targets():
        deps = prerequisites(target)
        assert ".venv/.installed" in deps, f"make {target} does not build the venv first"
        if target in needs_system:
            assert "system-deps" in deps, f"make {target} does not install its system packages first"


def test_ci_runs_only_what_the_readme_says():
    calls = re.findall(r"^\s*make (\S+)", (ROOT / ".ci/run").read_text(encoding="utf-8"), re.M)
    assert "test" in calls
    allowed = set(readme_targets()) | {"lint"}
    assert set(calls) <= allowed, calls


def test_system_deps_without_root_or_sudo_names_what_is_missing(tmp_path):
    # A state where the packages are reported missing and nobody may install them: not root, and
    # a sudo that refuses. One clear line, non-zero exit, nothing installed.
    fake = tmp_path / "bin"
    fake.mkdir()
    for name, body in {"id": "echo 1000", "sudo": "exit 1"}.items():
        path = fake / name
        path.write_text(f"#!/bin/sh\n{body}\n")
        path.chmod(path.stat().st_mode | stat.S_IEXEC)
    env = dict(os.environ, PATH=f"{fake}:{os.environ['PATH']}")
    result = subprocess.run(
        ["make", "-s", "system-deps", "SYSTEM_PACKAGES=p3d-no-such-package"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
    )
    assert result.returncode != 0
    lines = [line for line in result.stderr.splitlines() if "p3d-no-such-package" in line]
    assert len(lines) == 1 and "sudo apt-get install p3d-no-such-package" in lines[0], result.stderr


@pytest.mark.skipif(os.geteuid() != 0, reason="installing Debian packages needs root")
def test_system_deps_is_idempotent_when_everything_is_there():
    result = subprocess.run(["make", "-s", "system-deps"], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0 and "installing" not in result.stdout, result.stdout + result.stderr
