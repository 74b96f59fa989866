"""CLUE (Falco et al. 2019): ESF and SHOT fused by the principal direction of their two columns.

The 640x2 matrix ``M = [ESF, SHOT padded with 288 zeros]`` is centred column by
column; CLUE is ``sigma_1 u_1`` of its SVD, i.e. ``M v_1`` with ``v_1`` the leading
eigenvector of the 2x2 Gram matrix of the columns: a linear combination of the
centred ESF and SHOT whose mixing follows their norms and correlation.

Column scaling (``scaling`` and ``shot_weight``). ESF sums to 1 (its centred
column has an L2 norm of about 0.05-0.1) while SHOT has unit norm, so as
published (``scaling="none"``) the SHOT column dominates and CLUE is SHOT with a
trace of ESF. ``scaling="unit"`` brings both centred columns to unit norm first;
``shot_weight`` then scales the SHOT column. With equal weights (1.0) the two
eigenvalues nearly tie (the columns are almost uncorrelated, |rho| < 0.11 on the
fixtures) and the leading direction jumps between ``ESF + SHOT`` and
``ESF - SHOT`` with the sign of a near-zero correlation; with ``shot_weight`` < 1
ESF leads stably and SHOT enters with a coefficient of about
``w^2 rho / (1 - w^2)``: ESF enriched with SHOT. The default is
``scaling="unit", shot_weight=0.7``; the evaluation harness can switch the
variants through these parameters.

Sign: ``u_1`` is oriented so that its projection on the (scaled, centred) ESF
column is positive.

``Concat`` is the seed's ``d_c``: ESF followed by SHOT (992 values).
"""

from __future__ import annotations

import numpy as np

from recognition.descriptors.base import CloudDescriptor, DescriptorError, finite_or_raise
from recognition.descriptors.esf import ESF
from recognition.descriptors.shot import SHOT

SCALINGS = ("none", "unit")


def clue_from(esf: np.ndarray, shot: np.ndarray, scaling: str = "unit", shot_weight: float = 0.7) -> np.ndarray:
    """CLUE (640) of an ESF (640) and a SHOT (352) vector; see the module docstring."""
    if scaling not in SCALINGS:
        raise DescriptorError(f"clue: unknown scaling {scaling!r}; expected one of {', '.join(SCALINGS)}")
    if not (np.isfinite(shot_weight) and shot_weight > 0):
        raise DescriptorError(f"clue: shot_weight must be positive, got {shot_weight}")
    columns = np.zeros((len(esf), 2))
    columns[:, 0] = esf
    columns[: len(shot), 1] = shot
    columns -= columns.mean(axis=0)
    if scaling == "unit":
        norms = np.linalg.norm(columns, axis=0)
        if not (norms > 0).all():
            raise DescriptorError("clue: a descriptor column is constant; the scaling is undefined")
        columns /= norms
    columns[:, 1] *= shot_weight
    u, singular, _ = np.linalg.svd(columns, full_matrices=False)
    leading = u[:, 0] * singular[0]
    if leading @ columns[:, 0] < 0:
        leading = -leading
    return leading


def esf_and_shot(descriptor: CLUE | Concat, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ESF and SHOT parts of a fused descriptor, with its parameters."""
    esf = ESF(seed=descriptor.seed).compute(points)
    shot = SHOT(
        shot_radius=descriptor.shot_radius,
        normal_radius=descriptor.normal_radius,
        normal_orientation=descriptor.normal_orientation,
        viewpoint=descriptor.viewpoint,
    ).compute(points)
    return esf, shot


class CLUE(CloudDescriptor):
    """CLUE (640): ESF and global SHOT fused by the SVD of their centred columns.

    Parameters
    ----------
    seed : int or None
        ESF sampler seed.
    shot_radius, normal_radius, normal_orientation, viewpoint
        SHOT parameters (see :class:`~recognition.descriptors.shot.SHOT`).
    scaling : {"unit", "none"}
        Column scaling before the SVD: ``"unit"`` (both centred columns to unit norm) or
        ``"none"`` (the seed as published, dominated by SHOT).
    shot_weight : float
        Factor on the SHOT column after scaling (``< 1`` keeps ESF the leading column).
    """

    name = "clue"
    dim = 640

    def __init__(
        self,
        seed: int | None = 0,
        shot_radius: float | None = None,
        normal_radius: float = 0.01,
        normal_orientation: str = "centroid",
        viewpoint: tuple[float, float, float] = (0.0, 0.0, 0.0),
        scaling: str = "unit",
        shot_weight: float = 0.7,
    ) -> None:
        self.seed = seed
        self.shot_radius = shot_radius
        self.normal_radius = normal_radius
        self.normal_orientation = normal_orientation
        self.viewpoint = viewpoint
        self.scaling = scaling
        self.shot_weight = shot_weight

    def compute(self, points: np.ndarray) -> np.ndarray:
        esf, shot = esf_and_shot(self, points)
        return finite_or_raise(clue_from(esf, shot, self.scaling, self.shot_weight), self.name)


class Concat(CloudDescriptor):
    """The seed's concatenated descriptor d_c: ESF (640) followed by SHOT (352)."""

    name = "concat"
    dim = 992

    def __init__(
        self,
        seed: int | None = 0,
        shot_radius: float | None = None,
        normal_radius: float = 0.01,
        normal_orientation: str = "centroid",
        viewpoint: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.seed = seed
        self.shot_radius = shot_radius
        self.normal_radius = normal_radius
        self.normal_orientation = normal_orientation
        self.viewpoint = viewpoint

    def compute(self, points: np.ndarray) -> np.ndarray:
        esf, shot = esf_and_shot(self, points)
        return finite_or_raise(np.concatenate([esf, shot]), self.name)
