"""Typed pipeline configuration, resolved once and passed one way.

Layers, later wins: ``configs/default.yaml`` < ``configs/<profile>.yaml`` <
``<session>/config.yaml`` < ``--set stage.key=value``. The merged mapping is
validated once as :class:`PipelineConfig` (unknown keys rejected) and each stage
receives only its own section.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model

from pipeline.errors import ConfigError, one_line, validation_problem
from pipeline.lazy import Ref
from pipeline.registry import STAGES
from pipeline.textfiles import read_small_text

#: Config sections of commands that are not stages (``p3d verify``, ``p3d compare``), after the
#: stages' sections: name → its params model.
TOOL_SECTIONS = {
    "verify": Ref("pipeline.metrology.params:VerifyParams"),
    "compare": Ref("pipeline.metrology.params:CompareParams"),
}


class ConfigBase(BaseModel):
    """What every config has besides the stage sections."""

    model_config = ConfigDict(extra="forbid")

    schema_version: Literal[1] = Field(1, description="Version of this config layout, for migrating old files.")

    if TYPE_CHECKING:
        # The sections are made from the registry below, so the type checker cannot know their
        # models: a section reads as Any (work functions get theirs typed, StageContext[XParams]).
        def __getattr__(self, stage: str) -> Any: ...


def _sections() -> dict[str, Any]:
    """Stage name → (its params model, a field whose default is that model's defaults)."""
    return {
        name: (
            spec.params_model,
            Field(default_factory=spec.params_model, description=f"Parameters of the {name} stage."),
        )
        for name, spec in STAGES.items()
    } | {
        name: (ref.resolve(), Field(default_factory=ref.resolve(), description=f"Parameters of p3d {name}."))
        for name, ref in TOOL_SECTIONS.items()
    }


if TYPE_CHECKING:
    PipelineConfig = ConfigBase
else:
    #: Every stage's parameters; sections are named after the stages, in pipeline order
    #: (each stage's ``StageSpec.params`` in ``pipeline.registry``).
    PipelineConfig = create_model("PipelineConfig", __base__=ConfigBase, __module__=__name__, **_sections())


def configs_dir() -> Path:
    """The folder of shipped config files (``P3D_CONFIGS`` overrides it)."""
    env = os.environ.get("P3D_CONFIGS")
    return Path(env) if env else Path(__file__).resolve().parent.parent / "configs"


#: Largest config file read; the shipped ones hold a few KB.
MAX_CONFIG_BYTES = 1 << 20
#: Deepest nesting of mappings and lists in a config (the layout needs 3).
MAX_CONFIG_DEPTH = 32


class _ConfigLoader(yaml.SafeLoader):
    """PyYAML's safe loader without aliases (``*name``: nothing in a config needs them, and
    they can make a small file expand enormously) and with a nesting limit, so a hostile
    file fails with a message instead of a RecursionError."""

    _depth = 0

    def compose_node(self, parent, index):  # noqa: D401 - PyYAML's hook
        if self.check_event(yaml.AliasEvent):
            raise yaml.composer.ComposerError(
                None, None, "aliases (*name) are not allowed in a config", self.peek_event().start_mark
            )
        self._depth += 1
        try:
            if self._depth > MAX_CONFIG_DEPTH:
                raise yaml.composer.ComposerError(
                    None, None, f"nested deeper than {MAX_CONFIG_DEPTH} levels", self.peek_event().start_mark
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


_UNSURE = object()
#: Collections nested this deep or deeper go to the checked loader (the layout needs 3).
_FAST_DEPTH = 8


def _load_with_libyaml(text: str) -> Any:
    """The data of a plain config through libyaml's C parser (the pure-Python one takes ~40 ms
    of every command's start on the shipped default.yaml), or :data:`_UNSURE` for anything the
    checked :class:`_ConfigLoader` must judge: an alias, deep nesting, any error (so that its
    messages, which the error catalogue quotes, stay the ones reported)."""
    if not getattr(yaml, "__with_libyaml__", False):
        return _UNSURE
    try:
        depth = 0
        for event in yaml.parse(text, Loader=yaml.CSafeLoader):
            if isinstance(event, yaml.AliasEvent):
                return _UNSURE
            if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
                depth += 1
                if depth >= _FAST_DEPTH:
                    return _UNSURE
            elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                depth -= 1
        return yaml.load(text, Loader=yaml.CSafeLoader)  # noqa: S506 - the safe loader, in C
    except (yaml.YAMLError, ValueError, RecursionError):
        return _UNSURE


def parse_yaml(text: str) -> Any:
    """YAML text → Python data; ValueError with a one-line reason for anything wrong.

    Rejects aliases, nesting beyond :data:`MAX_CONFIG_DEPTH` and integers of more digits
    than Python converts (4 300); :func:`_non_finite` finds NaN and infinities after.
    """
    _check_flow_depth(text)
    fast = _load_with_libyaml(text)
    if fast is not _UNSURE:
        return fast
    try:
        data = yaml.load(text, Loader=_ConfigLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ValueError(f"{one_line(exc.problem or exc.context or 'malformed')}{where}") from None
    except yaml.YAMLError as exc:
        raise ValueError(one_line(exc)) from None
    except (ValueError, RecursionError) as exc:  # int("9" * 5000), a pathological nesting
        raise ValueError(one_line(exc)) from None
    return data


_BRACKET = re.compile(r"[\[\]{}]")
_QUOTED_OR_COMMENT = re.compile(r'"(?:[^"\\\n]|\\.)*"|\'(?:[^\'\n]|\'\')*\'|#[^\n]*')


def _check_flow_depth(text: str) -> None:
    """ValueError when ``[``/``{`` nest deeper than :data:`MAX_CONFIG_DEPTH` (outside quotes and
    comments). PyYAML's scanner is quadratic in that depth (5 000 brackets take seconds, a
    megabyte of them hours), so this linear count runs before it."""
    if text.count("[") + text.count("{") <= MAX_CONFIG_DEPTH:
        return
    bare = _QUOTED_OR_COMMENT.sub(lambda m: " " * len(m.group()), text)
    depth = 0
    for bracket in _BRACKET.finditer(bare):  # only the brackets: linear, and no numpy at start-up
        depth += 1 if bracket.group() in "[{" else -1
        if depth <= MAX_CONFIG_DEPTH:
            continue
        at = bracket.start()
        line = text.count("\n", 0, at)
        column = at - (text.rfind("\n", 0, at) + 1)
        raise ValueError(f"nested deeper than {MAX_CONFIG_DEPTH} levels at line {line + 1}, column {column + 1}")


def _non_finite(data: Any, key: str = "") -> tuple[str, float] | None:
    """(dotted key, value) of the first NaN or infinity in ``data``, else None."""
    if isinstance(data, float) and not math.isfinite(data):
        return key, data
    if isinstance(data, dict):
        items: Iterable[tuple[str, Any]] = data.items()
    elif isinstance(data, list):
        items = ((f"[{i}]", v) for i, v in enumerate(data))
    else:
        return None
    for k, v in items:
        sub = f"{key}{k}" if str(k).startswith("[") else (f"{key}.{k}" if key else str(k))
        found = _non_finite(v, sub)
        if found is not None:
            return found
    return None


def load_yaml_mapping(path: Path) -> dict[str, Any]:
    """A YAML file that must hold a mapping (an empty file is an empty mapping).

    Raises ConfigError naming the file, in one line, when it is missing, a folder, over
    :data:`MAX_CONFIG_BYTES`, not UTF-8, not YAML (see :func:`parse_yaml`) or not a mapping.
    """
    text = read_small_text(
        path, MAX_CONFIG_BYTES, ConfigError, "a config file", missing="config file is missing", folder="a config file"
    )
    try:
        data = parse_yaml(text)
    except ValueError as exc:
        raise ConfigError(f"not valid YAML: {exc}", path) from None
    bad = _non_finite(data)
    if bad is not None:
        raise ConfigError(f"must be a finite number, got {bad[1]!r}", path, bad[0] or None)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError("must hold a mapping of sections (decode:, cloud:, …)", path)
    return data


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` merged into a copy of ``base``; nested mappings merge, other values replace."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def parse_set(assignment: str) -> dict[str, Any]:
    """``"cloud.z_min_mm=2"`` → ``{"cloud": {"z_min_mm": 2}}`` (the value read as YAML)."""
    if "=" not in assignment:
        raise ConfigError(f"--set {assignment!r} must look like section.key=value")
    dotted, raw = assignment.split("=", 1)
    parts = [p for p in dotted.strip().split(".") if p]
    if len(parts) < 2:
        raise ConfigError(f"--set {assignment!r} must name a section and a key, e.g. decode.min_contrast=20")
    try:
        value = parse_yaml(raw) if raw.strip() else ""
    except ValueError as exc:
        raise ConfigError(f"--set {one_line(repr(assignment), 80)}: the value is not valid YAML ({exc})") from None
    # "nan" and "inf" are strings to YAML, which a float field would take as numbers.
    text = value.strip().lower().lstrip("+-.") if isinstance(value, str) else ""
    if _non_finite(value) is not None or text in ("nan", "inf", "infinity"):
        raise ConfigError(
            f"must be a finite number, got {raw.strip()!r} (from --set {one_line(assignment, 80)})", key=".".join(parts)
        )
    tree: dict[str, Any] = {parts[-1]: value}
    for part in reversed(parts[:-1]):
        tree = {part: tree}
    return tree


def _validate(data: dict[str, Any], origin: str, path: Path | None = None) -> PipelineConfig:
    """The config ``data`` validated; ConfigError naming ``path`` (a layer from a file) or
    quoting ``origin`` (a --set option, the merged layers) and the key."""
    try:
        config = PipelineConfig.model_validate(data)
    except ValidationError as exc:
        key, msg = validation_problem(exc)
        if path is not None:
            raise ConfigError(msg, path, key) from None
        raise ConfigError(f"{msg} (from {origin})", key=key) from None
    # A lax float field turns the text "nan" into NaN: no parameter may be non-finite.
    bad = _non_finite(config.model_dump())
    if bad is not None:
        if path is not None:
            raise ConfigError(f"must be a finite number, got {bad[1]!r}", path, bad[0])
        raise ConfigError(f"must be a finite number, got {bad[1]!r} (from {origin})", key=bad[0])
    return config


def resolve_config(
    profile: str | None = None, session_config: Path | None = None, sets: list[str] | tuple[str, ...] = ()
) -> PipelineConfig:
    """Merge the config layers and validate the result once.

    Each layer is validated on its own first, so an unknown key is reported with
    the file it came from.
    """
    layers: list[tuple[str, dict[str, Any], Path | None]] = []
    default = configs_dir() / "default.yaml"
    if default.is_file():
        layers.append((str(default), load_yaml_mapping(default), default))
    if profile:
        path = configs_dir() / f"{profile}.yaml"
        if not path.is_file():
            known = sorted(p.stem for p in configs_dir().glob("*.yaml") if not p.stem.startswith("rig-"))
            raise ConfigError(f"no such profile {profile!r}; known profiles: {', '.join(known)}", path)
        layers.append((str(path), load_yaml_mapping(path), path))
    if session_config is not None and session_config.is_file():
        layers.append((str(session_config), load_yaml_mapping(session_config), Path(session_config)))
    for s in sets:
        layers.append((f"--set {one_line(s, 80)}", parse_set(s), None))
    merged: dict[str, Any] = {}
    for origin, data, layer_path in layers:
        _validate(data, origin, layer_path)
        merged = deep_merge(merged, data)
    return _validate(merged, "the merged config")


def cache_relevant(params: BaseModel) -> dict[str, Any]:
    """The parameters that can change a result: fields marked ``affects_result=False``
    (worker counts, verbosity) are left out of cache keys."""
    data = params.model_dump(mode="json")
    for name, field in type(params).model_fields.items():
        extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
        if extra.get("affects_result") is False:
            data.pop(name, None)
    return data


def render_default_yaml() -> str:
    """``configs/default.yaml`` text: every section's defaults, each key with its help as a comment.

    ``python -m pipeline.config > configs/default.yaml`` regenerates it; a test
    keeps the file and the models in step.
    """
    import textwrap

    lines = [
        "# Defaults of every stage (generated by `python -m pipeline.config`; edit the models, not this).",
        "# Override in configs/<profile>.yaml, SESSION/config.yaml or with --set section.key=value.",
        "schema_version: 1",
    ]
    defaults = PipelineConfig()
    for section in PipelineConfig.model_fields:
        if section == "schema_version":
            continue
        model = getattr(defaults, section)
        lines.append("")
        lines.append(f"{section}:")
        for name, f in type(model).model_fields.items():
            for chunk in textwrap.wrap(f.description or "", 92):
                lines.append(f"  # {chunk}")
            value = yaml.safe_dump({name: getattr(model, name)}, default_flow_style=True).strip()[1:-1]
            lines.append(f"  {value}")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(render_default_yaml(), end="")
