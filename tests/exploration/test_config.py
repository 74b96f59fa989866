from __future__ import annotations

import re
from pathlib import Path

import pytest

from exploration.config import SessionConfig, config_from_dict, load_config
from exploration.errors import ConfigError


def test_defaults_are_the_papers_settings() -> None:
    config = load_config(None)
    assert config.press.beta == 0.8
    assert config.grid.step == 0.01
    assert config.skin == "sim" and config.arm == "sim"


def test_toml_round_trip_through_recorded_dict(tmp_path: Path) -> None:
    path = tmp_path / "session.toml"
    path.write_text(
        'seed = 4\nskin = "serial:socket://localhost:9"\n[object]\nname = "ruler"\npose = [0.5, 0.0, 1]\n'
        "[grid]\nbbox_min = [0.4, -0.1]\nbbox_max = [0.6, 0.1]\nstep = 0.02\n[press]\nbeta = 1.5\n[table]\nheight = 0.01\n"
    )
    config = load_config(path)
    assert config.seed == 4 and config.object.name == "ruler"
    assert config.object.pose == (0.5, 0.0, 1.0)
    assert config.grid.bbox_min == (0.4, -0.1) and config.grid.step == 0.02
    assert config.press.beta == 1.5 and config.table.height == 0.01
    assert config_from_dict(config.to_dict()) == config


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("[press]\nbta = 1.0\n", "unknown key"),
        ("[press]\nbeta = 'high'\n", "expected a number"),
        ("[grid]\nbbox_min = [0.1]\n", "list of 2"),
        ("[grid]\nbbox_min = [0.1, 0.2]\n", "both grid.bbox_min"),
        ("[press]\nbeta = 50.0\n", "force_limit must exceed"),
        ("seed = 1.5\n", "expected an integer"),
        ("not toml = = 1\n", "not valid TOML"),
    ],
)
def test_bad_files_are_typed_errors_naming_the_problem(tmp_path: Path, text: str, fragment: str) -> None:
    path = tmp_path / "session.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=fragment):
        load_config(path)


def test_replace_changes_sections() -> None:
    config = SessionConfig().replace(seed=3, press__beta=1.2, grid__step=0.02)
    assert (config.seed, config.press.beta, config.grid.step) == (3, 1.2, 0.02)
    assert config.press.force_limit == SessionConfig().press.force_limit


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (b"seed = -5\n", "seed must be a non-negative integer, got -5"),
        (b"[grid]\nstep = inf\n", "grid.step must be a finite number, got inf"),
        (b"[press]\nbeta = nan\n", "press.beta must be a finite number, got nan"),
        (b"[object]\npose = [0.5, nan, 0.0]\n", "object.pose[1] must be a finite number"),
        (bytes(range(128, 256)), "not a TOML text file"),
    ],
)
def test_values_no_range_check_would_see_are_refused(tmp_path: Path, content: bytes, fragment: str) -> None:
    path = tmp_path / "session.toml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=re.escape(fragment)) as info:
        load_config(path)
    assert str(path) in str(info.value)
