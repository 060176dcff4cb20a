"""Typed pipeline configuration, resolved once and passed one way.

Layers, later wins: ``configs/default.yaml`` < ``configs/<profile>.yaml`` <
``<session>/config.yaml`` < ``--set stage.key=value``. The merged mapping is
validated once as :class:`PipelineConfig` (unknown keys rejected) and each stage
receives only its own section.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pipeline.cloud.params import CloudParams
from pipeline.register.params import RegisterParams
from pipeline.fuse.params import FuseParams
from pipeline.simplify.params import SimplifyParams
from pipeline.mesh.params import MeshParams
from pipeline.export.params import ExportParams
from pipeline.render.params import RenderParams
from pipeline.decode.params import DecodeParams
from pipeline.metrology.params import CompareParams, VerifyParams
from pipeline.errors import ConfigError, validation_problem


class PipelineConfig(BaseModel):
    """Every stage's parameters. Sections are named after the stages."""

    model_config = ConfigDict(extra="forbid")

    schema_version: Literal[1] = Field(1, description="Version of this config layout, for migrating old files.")
    decode: DecodeParams = Field(default_factory=DecodeParams, description="Parameters of the decode stage.")
    cloud: CloudParams = Field(default_factory=CloudParams, description="Parameters of the cloud stage.")
    register: RegisterParams = Field(default_factory=RegisterParams, description="Parameters of the register stage.")
    fuse: FuseParams = Field(default_factory=FuseParams, description="Parameters of the fuse stage.")
    simplify: SimplifyParams = Field(default_factory=SimplifyParams, description="Parameters of the simplify stage.")
    mesh: MeshParams = Field(default_factory=MeshParams, description="Parameters of the mesh stage.")
    export: ExportParams = Field(default_factory=ExportParams, description="Parameters of the export stage.")
    render: RenderParams = Field(default_factory=RenderParams, description="Parameters of the render stage.")
    verify: VerifyParams = Field(default_factory=VerifyParams, description="Parameters of p3d verify (artefacts).")
    compare: CompareParams = Field(default_factory=CompareParams, description="Parameters of p3d compare.")


def configs_dir() -> Path:
    """The folder of shipped config files (``P3D_CONFIGS`` overrides it)."""
    env = os.environ.get("P3D_CONFIGS")
    return Path(env) if env else Path(__file__).resolve().parent.parent / "configs"


def load_yaml_mapping(path: Path) -> dict[str, Any]:
    """A YAML file that must hold a mapping (an empty file is an empty mapping)."""
    if not path.is_file():
        raise ConfigError("config file is missing", path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ConfigError(f"not valid YAML ({exc})", path) from exc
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
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set {assignment!r}: the value is not valid ({exc})") from exc
    tree: dict[str, Any] = {parts[-1]: value}
    for part in reversed(parts[:-1]):
        tree = {part: tree}
    return tree


def _validate(data: dict[str, Any], origin: str) -> PipelineConfig:
    try:
        return PipelineConfig.model_validate(data)
    except ValidationError as exc:
        key, msg = validation_problem(exc)
        raise ConfigError(f"{msg} (from {origin})", key=key) from exc


def resolve_config(profile: str | None = None, session_config: Path | None = None,
                   sets: list[str] | tuple[str, ...] = ()) -> PipelineConfig:
    """Merge the config layers and validate the result once.

    Each layer is validated on its own first, so an unknown key is reported with
    the file it came from.
    """
    layers: list[tuple[str, dict[str, Any]]] = []
    default = configs_dir() / "default.yaml"
    if default.is_file():
        layers.append((str(default), load_yaml_mapping(default)))
    if profile:
        path = configs_dir() / f"{profile}.yaml"
        if not path.is_file():
            known = sorted(p.stem for p in configs_dir().glob("*.yaml") if not p.stem.startswith("rig-"))
            raise ConfigError(f"no such profile {profile!r}; known profiles: {', '.join(known)}", path)
        layers.append((str(path), load_yaml_mapping(path)))
    if session_config is not None and session_config.is_file():
        layers.append((str(session_config), load_yaml_mapping(session_config)))
    for s in sets:
        layers.append((f"--set {s}", parse_set(s)))
    merged: dict[str, Any] = {}
    for origin, data in layers:
        _validate(data, origin)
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

    lines = ["# Defaults of every stage (generated by `python -m pipeline.config`; edit the models, not this).",
             "# Override in configs/<profile>.yaml, SESSION/config.yaml or with --set section.key=value.",
             "schema_version: 1"]
    defaults = PipelineConfig()
    for section, field in PipelineConfig.model_fields.items():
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
