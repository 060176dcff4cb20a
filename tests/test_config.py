"""Config layering and validation."""

from pathlib import Path

import pytest
import yaml

from pipeline.config import PipelineConfig, configs_dir, parse_set, render_default_yaml, resolve_config
from pipeline.errors import ConfigError


def test_default_yaml_matches_model_defaults():
    # configs/default.yaml documents the defaults; it must not drift from the models.
    text = (configs_dir() / "default.yaml").read_text()
    assert PipelineConfig.model_validate(yaml.safe_load(text)) == PipelineConfig()
    assert text == render_default_yaml(), "regenerate: python -m pipeline.config > configs/default.yaml"


def test_precedence_default_profile_session_set(tmp_path: Path):
    session_cfg = tmp_path / "config.yaml"
    session_cfg.write_text("decode:\n  min_contrast: 31\ncloud:\n  z_min_mm: 3.0\n")
    cfg = resolve_config(None, session_cfg, ["cloud.z_min_mm=4.5"])
    assert cfg.decode.min_contrast == 31  # session over default
    assert cfg.cloud.z_min_mm == 4.5  # --set over session
    assert cfg.decode.subpixel == PipelineConfig().decode.subpixel  # untouched keys keep defaults


def test_profile_layer_applies(tmp_path: Path, monkeypatch):
    (tmp_path / "default.yaml").write_text("decode:\n  min_contrast: 10\n")
    (tmp_path / "strict.yaml").write_text("decode:\n  min_contrast: 40\n")
    monkeypatch.setenv("P3D_CONFIGS", str(tmp_path))
    assert resolve_config("strict").decode.min_contrast == 40
    assert resolve_config(None).decode.min_contrast == 10
    with pytest.raises(ConfigError, match="no such profile 'nope'.*strict"):
        resolve_config("nope")


def test_unknown_key_names_file_and_key(tmp_path: Path):
    bad = tmp_path / "config.yaml"
    bad.write_text("decode:\n  min_contrats: 20\n")
    with pytest.raises(ConfigError) as err:
        resolve_config(None, bad)
    assert "decode.min_contrats" in str(err.value) and "unknown key" in str(err.value)
    assert str(bad) in str(err.value)


def test_unknown_section_and_bad_type_via_set():
    with pytest.raises(ConfigError, match="unknown key"):
        resolve_config(None, None, ["decod.min_contrast=3"])
    with pytest.raises(ConfigError, match="decode.min_contrast"):
        resolve_config(None, None, ["decode.min_contrast=lots"])


def test_parse_set_reads_yaml_scalars():
    assert parse_set("a.b=2") == {"a": {"b": 2}}
    assert parse_set("a.b=gaussian3") == {"a": {"b": "gaussian3"}}
    assert parse_set("a.b.c=1.5") == {"a": {"b": {"c": 1.5}}}
    for bad in ("nokey", "a=1"):
        with pytest.raises(ConfigError):
            parse_set(bad)


def test_malformed_yaml_is_reported(tmp_path: Path):
    bad = tmp_path / "config.yaml"
    bad.write_text("decode: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        resolve_config(None, bad)


def test_the_fast_yaml_path_reads_every_shipped_config_as_the_checked_loader_does():
    """Plain configs go through libyaml (start-up time); the result must be the checked loader's,
    and what that loader refuses (aliases, deep nesting) must still reach it."""
    from pipeline import config as cfg

    shipped = sorted(cfg.configs_dir().glob("*.yaml"))
    assert len(shipped) >= 3
    for path in shipped:
        text = path.read_text(encoding="utf-8")
        assert cfg.parse_yaml(text) == yaml.load(text, Loader=cfg._ConfigLoader), path  # noqa: S506
    assert cfg._load_with_libyaml("a: &x 1\nb: *x\n") is cfg._UNSURE
    deep = "a:\n" + "".join("  " * i + f"  k{i}:\n" for i in range(10)) + "  " * 10 + "  v: 1\n"
    assert cfg._load_with_libyaml(deep) is cfg._UNSURE
    with pytest.raises(ValueError, match="aliases"):
        cfg.parse_yaml("a: &x 1\nb: *x\n")
