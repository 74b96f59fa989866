"""The ``touch-bridge`` pipeline: train on visual clouds explored virtually by the cell's skin.

Instead of asking a transfer method to close the gap between what a camera sees and what a
skin feels, the gap is closed by the cell's own physics: every visual cloud is brought to the
table frame and explored virtually by a skin of the cell's layout on the cell's grid
(:mod:`recognition.touch`), so training sees tactile-like clouds; every cloud of either
modality is then described by metric shape features both sensors measure alike
(:mod:`recognition.shape`): extents, area, holes, heights above the table. A z-score of the
source and an RBF SVM classify. No equalization: the touch-like clouds are on the module
lattice already.

The cell's parameters (the skin's module pitch and layout, the exploration grid's step) come
from the geometry sidecars of the tactile clouds (``vtac explore`` writes them) when training
sees them (:func:`adapt_to_targets`), else from the descriptor parameters (default: the
seed's 6 x 6 skin, 5 x 5 cm, on a 1 cm grid). A transfer on top (``--transfer gfk``) is
allowed; the default is none, as measured in docs/generalization.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from recognition.errors import PipelineConfigError
from recognition.geometry import CloudGeometry
from recognition.pipeline import NamedPipeline, PipelineConfig, build_transfer_classifier, register_pipeline

SENSOR_OF_ROLE = {"source": "camera", "target": "skin"}


class BridgeNamedPipeline(NamedPipeline):
    """A named pipeline whose descriptor knows the modality of each role and the cell's skin and grid."""

    def make_descriptor(self, config: PipelineConfig, role: str) -> Any:
        if role not in SENSOR_OF_ROLE:
            raise PipelineConfigError(f"role must be 'source' or 'target', got {role!r}")
        from recognition.descriptors import make_descriptor

        params = dict(config.descriptor_params)
        params["sensor"] = SENSOR_OF_ROLE[role]
        return make_descriptor(config.descriptor, **params)

    def adapt(self, config: PipelineConfig, target_geometries: Sequence[CloudGeometry | None]) -> PipelineConfig:
        return adapt_to_targets(config, target_geometries)


def adapt_to_targets(config: PipelineConfig, target_geometries: Sequence[CloudGeometry | None]) -> PipelineConfig:
    """``config`` with the skin layout and grid step the tactile clouds' geometries agree on.

    Parameters already given explicitly in ``config.descriptor_params`` are kept. When the
    tactile clouds disagree (several grids), the most common value is taken.
    """
    from collections import Counter

    params = dict(config.descriptor_params)
    steps = Counter(round(g.grid_step, 6) for g in target_geometries if g is not None and g.grid_step)
    skins = Counter((g.skin.pitch, g.skin.rows, g.skin.cols) for g in target_geometries if g is not None and g.skin)
    if steps and "grid_step" not in params:
        params["grid_step"] = float(steps.most_common(1)[0][0])
    if skins and not {"pitch", "rows", "cols"} & set(params):
        pitch, rows, cols = skins.most_common(1)[0][0]
        params.update(pitch=float(pitch), rows=int(rows), cols=int(cols))
    return config.replace(descriptor_params=params)


BRIDGE = register_pipeline(
    BridgeNamedPipeline(
        name="touch-bridge",
        summary="table frame -> virtual exploration of visual clouds by the cell's skin -> metric touch-shape features -> "
        "source z-score -> classifier",
        uses_target=False,
        defaults={"descriptor": "touch-shape", "transfer": "none", "classifier": "svm-rbf", "equalize": False},
        build_feature_model=build_transfer_classifier,
    )
)
