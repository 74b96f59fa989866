"""A poisoned descriptor-cache entry under ``vtac train``: one warning line, the entry recomputed, the same model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from recognition.model_io import load_model
from tests.recognition.test_pipeline import write_dataset
from vtac.cli import main


def test_train_reports_and_recomputes_a_poisoned_cache_entry(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    visual = write_dataset(tmp_path / "visual", "visual", 3, seed=0)
    argv = ["train", "--source", str(visual), "--pipeline", "cmr", "--classifier", "1nn", "--descriptor", "esf",
            "--no-equalize", "--workers", "1"]  # fmt: skip
    assert main([*argv, "-o", str(tmp_path / "first.npz")]) == 0
    assert capsys.readouterr().err == ""
    entries = sorted((tmp_path / "xdg" / "vtac" / "descriptors").rglob("*.npy"))
    assert entries
    poisoned = entries[0]
    np.save(poisoned, np.zeros_like(np.load(poisoned)))  # values replaced by zeros, a well-formed .npy
    assert main([*argv, "-o", str(tmp_path / "second.npz")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("vtac train: warning: descriptor cache entry ")
    assert str(poisoned) in err[0] and "recomputed" in err[0]
    first, second = load_model(tmp_path / "first.npz"), load_model(tmp_path / "second.npz")
    np.testing.assert_array_equal(first.X_source, second.X_source)
    assert not np.array_equal(np.load(poisoned), np.zeros_like(np.load(poisoned)))  # rewritten with the true values
