"""No transfer and the PCA baseline."""

from __future__ import annotations

import numpy as np

from recognition.transfer._base import DomainTransfer, pca_basis


class NoTransfer(DomainTransfer):
    """Identity map after scaling: the source-only (CMR) feature path.

    Parameters
    ----------
    scaling : {"source", "domain", "joint", "none"}, default "source"
        ``"source"`` z-scores both domains with the source statistics, which
        is all a model trained without target data can do; ``"domain"`` is the
        per-domain z-score alone (an ablation that shows how much of a
        transfer method's gain comes from the scaling).
    """

    _needs_per_domain_samples = False

    def __init__(self, scaling: str = "source") -> None:
        self.scaling = scaling

    def _limit(self) -> int | None:
        return None

    def _fit(self, Zs: np.ndarray, Zt: np.ndarray) -> None:
        self.n_components_ = Zs.shape[1]

    def _map(self, Z: np.ndarray, domain: str) -> np.ndarray:
        return Z


class PCATransfer(DomainTransfer):
    """Both domains projected on the first ``d`` principal directions of source and target together.

    The seed's PCA baseline: a common low-dimensional subspace learnt without
    labels from both modalities.

    Parameters
    ----------
    n_components : int, default 27
        Subspace dimension d. Each domain needs at least d + 1 samples.
    scaling : str, default "joint"
        See :class:`~recognition.transfer._base.DomainTransfer`.
    """

    def __init__(self, n_components: int = 27, scaling: str = "joint") -> None:
        self.n_components = n_components
        self.scaling = scaling

    def _fit(self, Zs: np.ndarray, Zt: np.ndarray) -> None:
        both = Zs if Zt is Zs else np.vstack([Zs, Zt])
        self.mean_, self.components_ = pca_basis(both, self.n_components)
        self.n_components_ = self.n_components

    def _map(self, Z: np.ndarray, domain: str) -> np.ndarray:
        return (Z - self.mean_) @ self.components_
