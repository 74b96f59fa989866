"""The ``touch-bridge`` pipeline: train on visual clouds explored virtually by the cell's skin.

Instead of asking a transfer method to close the gap between what a camera sees and what a
skin feels, the gap is closed by the cell's own physics: every visual cloud is brought to the
table frame and explored virtually by a skin of the cell's layout on the cell's grid
(:mod:`recognition.touch`), so training sees tactile-like clouds; every cloud of either
modality is then described by metric shape features both sensors measure alike
(:mod:`recognition.shape`): extents, area, holes, heights above the table. A z-score of the
source and an RBF SVM classify. No equalization: the touch-like clouds are on the module
lattice already.

The cell's parameters (the skin's module pitch and layout, its contact threshold, the press
policy, the exploration grid's step) come from the geometry sidecars of the tactile clouds
(``vtac explore`` writes them) when training sees them (:func:`adapt_to_targets`), else from
the descriptor parameters (default: the seed's 6 x 6 skin, 5 x 5 cm, 0.8 N, pressed to 30 N
or 4 N on a module, on a 1 cm grid). The pads' stiffness is not a parameter a user must know:
each visual cloud is explored with one drawn from x0.5 to x2 the nominal. A transfer on top (``--transfer gfk``) is
allowed; the default is none, as measured in docs/generalization.md.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Sequence

from recognition.composition import NamedPipeline, PipelineConfig, build_transfer_classifier
from recognition.geometry import CloudGeometry


def adapt_to_targets(config: PipelineConfig, target_geometries: Sequence[CloudGeometry | None]) -> PipelineConfig:
    """``config`` with the skin layout, contact threshold, press policy and grid step the tactile clouds' geometries give.

    Parameters already given explicitly in ``config.descriptor_params`` are kept. When the
    tactile clouds disagree (several grids), the most common value is taken.
    """
    params = dict(config.descriptor_params)
    steps = Counter(round(g.grid_step, 6) for g in target_geometries if g is not None and g.grid_step)
    skins = Counter((g.skin.pitch, g.skin.rows, g.skin.cols) for g in target_geometries if g is not None and g.skin)
    if steps and "grid_step" not in params:
        params["grid_step"] = float(steps.most_common(1)[0][0])
    if skins and not {"pitch", "rows", "cols"} & set(params):
        pitch, rows, cols = skins.most_common(1)[0][0]
        params.update(pitch=float(pitch), rows=int(rows), cols=int(cols))
    betas = Counter(round(g.skin.beta, 6) for g in target_geometries if g is not None and g.skin)
    if betas and "beta" not in params:
        params["beta"] = float(betas.most_common(1)[0][0])
    presses = Counter(
        (g.press.total_force, g.press.module_force_max, g.press.extra_depth, g.press.stiffness_z)
        for g in target_geometries if g is not None and g.press is not None
    )
    if presses and not {"total_force", "module_force_max", "extra_depth", "stiffness_z"} & set(params):
        total, module, depth, stiffness = presses.most_common(1)[0][0]
        params.update(total_force=total, module_force_max=module, extra_depth=depth, stiffness_z=stiffness)
    transfer_params = dict(config.transfer_params)
    if config.transfer != "none" and "n_components" not in transfer_params:
        transfer_params["n_components"] = max(2, min(GFK_DIMENSION, len(target_geometries) - 1))
    return config.replace(descriptor_params=params, transfer_params=transfer_params)


#: subspace dimension of a transfer on touch-shape features (44 values), bounded by the tactile clouds there are
GFK_DIMENSION = 10


BRIDGE = NamedPipeline(
    name="touch-bridge",
    summary="table frame -> virtual exploration of visual clouds by the cell's skin -> metric touch-shape features -> "
    "source z-score -> classifier",
    uses_target=False,
    defaults={"descriptor": "touch-shape", "transfer": "none", "classifier": "svm-rbf", "equalize": False},
    build_feature_model=build_transfer_classifier,
    role_aware=True,
    roles_required=True,
    adapter=adapt_to_targets,
)

#: the same with a geodesic flow kernel fitted on the visual and the unlabelled tactile features (d = GFK_DIMENSION)
BRIDGE_GFK = dataclasses.replace(
    BRIDGE,
    name="touch-bridge-gfk",
    summary="touch-bridge with a GFK transfer (d = 10) on top, fitted with the unlabelled tactile clouds",
    uses_target=True,
    defaults={**BRIDGE.defaults, "transfer": "gfk"},
)
