"""The digest of the code that computes a stage: its modules and every p3d module they import.

Found by static analysis of the source files, not of ``sys.modules``: what a stage *can*
import (top-level, inside functions, under ``TYPE_CHECKING``, or named in a string such as
``"pipeline.cloud.stage"`` for a lazy import) is part of its code whether or not it has been
imported in this process. Importing ``a.b.c`` runs ``a/__init__.py`` and ``a/b/__init__.py``
too, so parent packages count. Only the project's own packages (:data:`PROJECT_PACKAGES`) are
followed; third-party versions are pinned by ``constraints.txt``.

The digest is the sha256 of the sorted (module, sha256 of the file) pairs of the closure and
of the p3d version. Change any line of any module a stage can reach (a constant in
``pipeline/cloud/normals.py``) and the stage's digest changes, so its units are recomputed.
Over-inclusion (a docstring that looks like an import) only costs a recomputation.

Cost: the import statements are pulled out by a line scan and only they are parsed (parsing
whole files costs 0.7 s); each file's digest and imports are then kept in a per-user index
(:func:`index_path`) keyed by the file's size, modification time and inode, as git's index
keeps its files, so a later process re-reads only the files that changed: 34 → 9 ms for the
eight stages' closures on a quiet 2-core machine. A file modified less than
:data:`RACY_SECONDS` before the index was written is read again (its time may not tell a
later edit apart). An index that cannot be read or written is simply not used.
"""

from __future__ import annotations

import ast
import hashlib
import json
import os
import re
import tempfile
import time
from functools import lru_cache
from pathlib import Path
from typing import Iterable

import pipeline

#: Top-level packages whose modules are p3d's own code.
PROJECT_PACKAGES = ("pipeline", "capture")
#: The folder that holds the project's packages.
SOURCE_ROOT = Path(pipeline.__file__).resolve().parent.parent

#: Modules whose module-name strings are not followed: the stage registry names every stage's
#: modules, so following it would tie each stage to all the others' code. Its real imports are
#: followed, and ``StageSpec.code_digest`` adds its text to every stage's key.
STRINGS_NOT_FOLLOWED = frozenset({"pipeline.registry"})

# A line that starts an import statement (its continuation lines are gathered below).
_IMPORT_LINE = re.compile(rb"^[ \t]*(?:from[ \t]+[\w.]+[ \t]+import\b|import[ \t]+\w)", re.M)
# A module named in a string: "pipeline.cloud.stage" or "pipeline.cloud.stage:work".
_MODULE_STRING = re.compile(rb"""["']((?:%s)(?:\.\w+)+)""" % b"|".join(p.encode() for p in PROJECT_PACKAGES))


@lru_cache(maxsize=1)
def _source_files() -> dict[str, str]:
    """Module name → its file (a package's ``__init__.py``), for every project module: one walk."""
    files: dict[str, str] = {}
    for package in PROJECT_PACKAGES:
        top = SOURCE_ROOT / package
        for folder, dirs, names in os.walk(top):
            dirs[:] = [d for d in dirs if d.isidentifier()]  # not __pycache__-like or dotted folders
            parts = Path(folder).relative_to(SOURCE_ROOT).parts
            for name in names:
                if name.endswith(".py") and name[:-3].isidentifier():
                    module = parts if name == "__init__.py" else (*parts, name[:-3])
                    files[".".join(module)] = os.path.join(folder, name)
    return files


def module_file(name: str) -> Path | None:
    """The source file of project module ``name`` (a package's ``__init__.py``), or None."""
    path = _source_files().get(name)
    return None if path is None else Path(path)


def _statements(source: bytes) -> Iterable[str]:
    """The import statements of ``source`` as text, each parseable on its own."""
    for match in _IMPORT_LINE.finditer(source):
        start = match.start()
        end = source.find(b"\n", start)
        end = len(source) if end < 0 else end
        text = source[start:end]
        # Parenthesised names, or backslash continuations, run over several lines.
        while (text.count(b"(") > text.count(b")") or text.rstrip().endswith(b"\\")) and end < len(source):
            nxt = source.find(b"\n", end + 1)
            nxt = len(source) if nxt < 0 else nxt
            text += source[end:nxt]
            end = nxt
        yield text.decode("utf-8", errors="replace").strip()


def _imported_names(source: bytes, module: str, is_package: bool) -> set[str]:
    """Every module name ``source`` (of ``module``) may import, absolute, parents included."""
    names: set[str] = set()
    package = module if is_package else module.rpartition(".")[0]
    for text in _statements(source):
        try:
            tree = ast.parse(text)
        except SyntaxError:  # a docstring line that looks like an import
            continue
        for node in tree.body:
            if isinstance(node, ast.Import):
                names.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base_parts = package.split(".")
                    base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                    base = ".".join(base_parts + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                names.add(base)
                # ``from pkg import name``: name may be a submodule.
                names.update(f"{base}.{alias.name}" for alias in node.names if alias.name != "*")
    if module not in STRINGS_NOT_FOLLOWED:
        names.update(m.group(1).decode() for m in _MODULE_STRING.finditer(source))
    with_parents: set[str] = set()
    for name in names:
        parts = name.split(".")
        with_parents.update(".".join(parts[:i]) for i in range(1, len(parts) + 1))
    return with_parents


#: Files modified this close to the index's writing are not trusted from it (seconds).
RACY_SECONDS = 2.0


def index_path() -> Path:
    """The per-user index of the source files' digests and imports (one per source tree)."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    tree = hashlib.sha256(str(SOURCE_ROOT).encode()).hexdigest()[:16]
    return base / "p3d" / f"code-index-{tree}.json"


@lru_cache(maxsize=1)
def _index() -> dict:
    """The index as read (``files``: path → [size, mtime_ns, inode, sha256, imports]), empty when
    missing, unreadable, or written by another version of this module's parsing."""
    empty: dict = {"parser": _parser_digest(), "written_ns": 0, "files": {}, "dirty": False}
    try:
        data = json.loads(index_path().read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return empty
    if not isinstance(data, dict) or data.get("parser") != empty["parser"] or not isinstance(data.get("files"), dict):
        return empty
    return {**empty, "written_ns": int(data.get("written_ns", 0)), "files": data["files"]}


@lru_cache(maxsize=1)
def _parser_digest() -> str:
    """This module's own source: a change in how imports are found invalidates the index."""
    with open(__file__, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def _save_index() -> None:
    """Write the index back when it gained entries (temporary name, then renamed; errors ignored)."""
    index = _index()
    if not index["dirty"]:
        return
    path = index_path()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".tmp-")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump({"parser": index["parser"], "written_ns": time.time_ns(), "files": index["files"]}, f)
        os.replace(tmp, path)
        index["dirty"] = False
    except OSError:
        pass


@lru_cache(maxsize=None)
def _module_record(name: str) -> tuple[str, frozenset[str]] | None:
    """(sha256 of the file, the project modules it imports) of module ``name``; None if not ours."""
    files = _source_files()
    path = files.get(name)
    if path is None:
        return None
    st = os.stat(path)
    index = _index()
    signature = [st.st_size, st.st_mtime_ns, st.st_ino]
    entry = index["files"].get(path)
    trusted = st.st_mtime_ns < index["written_ns"] - RACY_SECONDS * 1e9
    if trusted and isinstance(entry, list) and len(entry) == 5 and entry[:3] == signature:
        digest, imports = entry[3], set(entry[4])
    else:
        with open(path, "rb") as f:
            source = f.read()
        digest = hashlib.sha256(source).hexdigest()
        imports = _imported_names(source, name, path.endswith("__init__.py"))
        index["files"][path] = [*signature, digest, sorted(imports)]
        index["dirty"] = True
    return digest, frozenset(m for m in imports if m in files)


def module_closure(roots: Iterable[str]) -> dict[str, str]:
    """Module name → sha256 of its file, for ``roots``, their parents and all they import."""
    seen: dict[str, str] = {}
    todo = []
    for root in roots:
        parts = root.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts) + 1)]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        record = _module_record(name)
        if record is None:
            continue
        seen[name], imports = record
        todo.extend(m for m in imports if m not in seen)
    return seen


@lru_cache(maxsize=None)
def code_digest(roots: tuple[str, ...]) -> str:
    """sha256 of the code reachable from modules ``roots`` and of the p3d version.

    Resolved once per process: the files are taken as they were at the first call.
    """
    closure = module_closure(roots)
    _save_index()
    text = "\n".join(f"{name} {digest}" for name, digest in sorted(closure.items()))
    return hashlib.sha256(f"p3d {pipeline.__version__}\n{text}".encode()).hexdigest()


def clear_cache() -> None:
    """Forget every file read so far (tests that edit a module, then ask again)."""
    _source_files.cache_clear()
    _module_record.cache_clear()
    code_digest.cache_clear()
    _index.cache_clear()
