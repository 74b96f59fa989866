"""Subspace Alignment (Fernando et al., ICCV 2013)."""

from __future__ import annotations

import numpy as np

from recognition.transfer._base import DomainTransfer, pca_basis


class SubspaceAlignment(DomainTransfer):
    """Align the source PCA basis onto the target PCA basis.

    With Xs, Xt the first d principal directions of each domain (columns), the
    alignment matrix is M = Xs^T Xt (Fernando et al., Eq. 3); a source sample
    maps to (s - mean_s) Xs M and a target sample to (t - mean_t) Xt, each
    domain centred on its own mean.

    Parameters
    ----------
    n_components : int, default 27
        Subspace dimension d. Each domain needs at least d + 1 samples.
    scaling : str, default "domain"
        See :class:`~recognition.transfer._base.DomainTransfer`.
    """

    def __init__(self, n_components: int = 27, scaling: str = "domain") -> None:
        self.n_components = n_components
        self.scaling = scaling

    def _fit(self, Zs: np.ndarray, Zt: np.ndarray) -> None:
        d = self.n_components
        self.source_center_, self.source_basis_ = pca_basis(Zs, d)
        self.target_center_, self.target_basis_ = pca_basis(Zt, d)
        self.alignment_ = self.source_basis_.T @ self.target_basis_
        self.n_components_ = d

    def _map(self, Z: np.ndarray, domain: str) -> np.ndarray:
        if domain == "source":
            return (Z - self.source_center_) @ self.source_basis_ @ self.alignment_
        return (Z - self.target_center_) @ self.target_basis_
