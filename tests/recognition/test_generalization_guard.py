"""The guard of the default pipeline's generalization: a small frozen benchmark and the figure recorded beside it.

tests/fixtures/generalization-guard holds twelve objects none of the seed's (shapes-b), seen by the simulated
camera and explored once each on a 2 cm grid, with their geometry sidecars, made by the project's commands
(expected.json says which). The default pipeline must stay within 10 points of the accuracy recorded there.
"""

from __future__ import annotations

import json
from pathlib import Path

from recognition.evaluate import DEFAULT_PIPELINE, adapt_config_to_target, describe_config_dataset, evaluate_config
from recognition.pipeline import make_config

GUARD = Path(__file__).resolve().parents[1] / "fixtures" / "generalization-guard"


def test_the_default_pipeline_keeps_its_accuracy_on_the_guard_benchmark() -> None:
    expected = json.loads((GUARD / "expected.json").read_text())
    assert expected["pipeline"] == DEFAULT_PIPELINE
    config = adapt_config_to_target(make_config(DEFAULT_PIPELINE), GUARD / "tactile")
    X_source, y_source = describe_config_dataset(config, GUARD / "visual", "source", workers=1)
    X_target, y_target = describe_config_dataset(config, GUARD / "tactile", "target", workers=1)
    assert len(set(y_source)) == len(set(y_target)) == 12
    result = evaluate_config(config, X_source, y_source, X_target, y_target, resamples=10).results[0]
    assert result.accuracy >= expected["accuracy"] - expected["allowed_drop"], result.summary()
