"""Transfer Component Analysis (Pan, Tsang, Kwok, Yang, IEEE TNN 2011)."""

from __future__ import annotations

import numpy as np
import scipy.linalg
from sklearn.metrics.pairwise import linear_kernel, rbf_kernel

from recognition.errors import PipelineConfigError
from recognition.transfer._base import DomainTransfer

KERNELS = ("linear", "rbf")


class TransferComponentAnalysis(DomainTransfer):
    """Unsupervised TCA: a kernel embedding that shrinks the MMD between domains while keeping variance.

    With K the kernel over the n = ns + nt scaled source and target samples,
    e = [1/ns, ..., 1/ns, -1/nt, ..., -1/nt], L = e e^T (so tr(K L) is the
    squared MMD), H = I - 1/n the centring matrix, the transfer components W
    (n x d) are the leading eigenvectors of (K L K + mu I)^-1 K H K (Pan et al.,
    Eq. 6 / Algorithm 1): **mu multiplies the identity**, i.e. it weights the
    regulariser tr(W^T W) against the MMD term tr(W^T K L K W); a larger mu
    means less adaptation. They are solved as the symmetric-definite
    generalised problem K H K w = lambda (K L K + mu I) w. A sample x maps to
    k(x, X_fit) W, training samples to their rows of K W; W is then scaled by one
    scalar so that the embedded fitting samples have unit mean variance per
    component (the eigenvector normalisation fixes no meaningful scale).

    Parameters
    ----------
    n_components : int, default 27
        Number of transfer components (source and target together need d + 1 samples).
    mu : float, default 1.0
        Trade-off, > 0.
    kernel : {"linear", "rbf"}, default "linear"
    gamma : float, optional
        RBF width, 1/m^2. Default 1 / (n_features * variance of the scaled data).
    scaling : str, default "joint"
        See :class:`~recognition.transfer._base.DomainTransfer`.
    """

    _needs_per_domain_samples = False

    def __init__(
        self, n_components: int = 27, mu: float = 1.0, kernel: str = "linear", gamma: float | None = None, scaling: str = "joint"
    ) -> None:
        self.n_components = n_components
        self.mu = mu
        self.kernel = kernel
        self.gamma = gamma
        self.scaling = scaling

    def _kernel(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        if self.kernel == "linear":
            return linear_kernel(A, B)
        return rbf_kernel(A, B, gamma=self.gamma_)

    def _fit(self, Zs: np.ndarray, Zt: np.ndarray) -> None:
        if self.kernel not in KERNELS:
            raise PipelineConfigError(f"TCA kernel must be one of {', '.join(KERNELS)}, got {self.kernel!r}")
        if not self.mu > 0:
            raise PipelineConfigError(f"TCA mu must be > 0, got {self.mu}")
        Z = np.vstack([Zs, Zt])
        ns, nt = len(Zs), len(Zt)
        n = ns + nt
        variance = float(Z.var())
        self.gamma_ = self.gamma if self.gamma is not None else 1.0 / (Z.shape[1] * (variance if variance > 0 else 1.0))
        K = self._kernel(Z, Z)
        e = np.concatenate([np.full(ns, 1.0 / ns), np.full(nt, -1.0 / nt)])
        Ke = K @ e
        mmd_term = np.outer(Ke, Ke)  # K L K with L = e e^T, rank one
        centred = K - K.mean(axis=0, keepdims=True)
        variance_term = centred.T @ centred  # K H K (H is idempotent and symmetric)
        variance_term = 0.5 * (variance_term + variance_term.T)
        eigenvalues, eigenvectors = scipy.linalg.eigh(
            variance_term, mmd_term + self.mu * np.eye(n), subset_by_index=[n - self.n_components, n - 1]
        )
        order = np.argsort(eigenvalues)[::-1]
        components = eigenvectors[:, order]
        pivot = np.argmax(np.abs(components), axis=0)
        signs = np.sign(components[pivot, np.arange(components.shape[1])])
        signs[signs == 0] = 1.0
        components = components * signs
        # The eigenvector normalisation (W^T (K L K + mu I) W = I) gives an arbitrary overall scale that
        # SVMs with a fixed C are sensitive to: rescale isotropically (geometry unchanged) so the embedded
        # fitting samples have unit variance per component on average.
        embedded = K @ components
        spread = float(np.sqrt(embedded.var(axis=0).mean()))
        self.embedding_scale_ = 1.0 / spread if spread > 0 else 1.0
        self.eigenvalues_ = eigenvalues[order]
        self.components_ = components * self.embedding_scale_
        self.X_fit_ = Z
        self.n_components_ = self.n_components

    def _map(self, Z: np.ndarray, domain: str) -> np.ndarray:
        return self._kernel(Z, self.X_fit_) @ self.components_
