"""Geodesic Flow Kernel (Gong, Shi, Sha, Grauman, CVPR 2012)."""

from __future__ import annotations

import numpy as np

from recognition.transfer._base import DomainTransfer, pca_basis

#: principal angles whose sine is below this are treated as exactly zero (identical directions)
_ZERO_SINE = 1e-10


def _flow_weights(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrals over t in [0, 1] of cos^2(t theta), cos(t theta) sin(t theta), sin^2(t theta).

    These are Gong et al.'s lambda_1, -lambda_2, lambda_3 (Eq. 7) written in a
    form that stays accurate as theta -> 0, where they tend to (1, 0, 0); the
    reference code's division by max(theta, eps) is not used.
    """
    theta = np.asarray(theta, dtype=np.float64)
    x = 2.0 * theta
    small = x < 1e-3
    safe = np.where(small, 1.0, x)
    # 1 - sin(x)/x, by its Taylor series where the direct form cancels.
    one_minus_sinc = np.where(small, x**2 / 6.0 - x**4 / 120.0 + x**6 / 5040.0, 1.0 - np.sin(safe) / safe)
    cos_cos = 1.0 - 0.5 * one_minus_sinc
    sin_sin = 0.5 * one_minus_sinc
    # integral of cos sin = sin^2(theta) / (2 theta), -> theta / 2 as theta -> 0
    safe_theta = np.where(theta > 0, theta, 1.0)
    cos_sin = np.where(theta > 0, np.sin(theta) ** 2 / (2.0 * safe_theta), 0.0)
    return cos_cos, cos_sin, sin_sin


def geodesic_flow_kernel(source_basis: np.ndarray, target_basis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form GFK between two d-dimensional subspaces of R^D.

    G = integral_0^1 Phi(t) Phi(t)^T dt over the geodesic Phi from span(Ps) to
    span(Pt) on the Grassmannian (Gong et al., Eqs. 4-7). With
    Ps^T Pt = U1 cos(Theta) V^T, A = Ps U1 and E the unit columns of
    (I - Ps Ps^T) Pt V (so Phi(t) = A cos(t Theta) + E sin(t Theta); E = -Rs U2
    in the paper's notation):

        G = [A E] [[L1, C], [C, L3]] [A E]^T,

    L1 = diag(int cos^2), C = diag(int cos sin) = -lambda_2, L3 = diag(int sin^2).

    Parameters
    ----------
    source_basis, target_basis : arrays of shape (D, d)
        Orthonormal columns.

    Returns
    -------
    basis : array (D, k)
        [A E] without the E columns of zero angles (k <= 2d).
    coupling : array (k, k)
        The symmetric positive semi-definite middle matrix; G = basis @ coupling @ basis.T.
    theta : array (d,)
        Principal angles between the subspaces, radians, ascending.
    """
    overlap = source_basis.T @ target_basis
    u1, cosines, vt = np.linalg.svd(overlap)
    v = vt.T
    cosines = np.clip(cosines, -1.0, 1.0)
    a = source_basis @ u1
    target_rotated = target_basis @ v
    residual = target_rotated - source_basis @ (source_basis.T @ target_rotated)
    sines = np.linalg.norm(residual, axis=0)
    # arctan2 of both is accurate at small angles where arccos(cos) is not.
    theta = np.arctan2(sines, cosines)
    moving = sines > _ZERO_SINE
    theta = np.where(moving, theta, 0.0)
    e = residual[:, moving] / sines[moving]
    cos_cos, cos_sin, sin_sin = _flow_weights(theta)
    d, m = len(theta), int(moving.sum())
    coupling = np.zeros((d + m, d + m))
    coupling[:d, :d] = np.diag(cos_cos)
    idx = np.flatnonzero(moving)
    coupling[idx, d + np.arange(m)] = cos_sin[moving]
    coupling[d + np.arange(m), idx] = cos_sin[moving]
    coupling[d:, d:] = np.diag(sin_sin[moving])
    return np.hstack([a, e]), coupling, theta


def kernel_square_root_factor(basis: np.ndarray, coupling: np.ndarray) -> np.ndarray:
    """W of shape (D, r) with W W^T = G = basis @ coupling @ basis.T.

    x W has the inner products and distances of x G^(1/2) (the two differ by an
    isometry of R^r into R^D) in r <= 2d dimensions instead of D.
    Negative eigenvalues from round-off are clipped to zero.
    """
    q, r = np.linalg.qr(basis)
    eigenvalues, eigenvectors = np.linalg.eigh(r @ coupling @ r.T)
    keep = eigenvalues > 1e-12 * max(float(eigenvalues.max(initial=0.0)), 1e-300)
    return (q @ eigenvectors[:, keep]) * np.sqrt(eigenvalues[keep])


class GeodesicFlowKernel(DomainTransfer):
    """Geodesic Flow Kernel between the source and target PCA subspaces.

    Ps and Pt are the first d principal directions of each domain (each
    centred on its own mean). The kernel is <x, z>_G = x G z^T with G from
    :func:`geodesic_flow_kernel`. ``transform`` returns x W with W W^T = G
    (:func:`kernel_square_root_factor`), so that k-NN on the output uses the
    GFK distance (x - z) G (x - z)^T, a linear SVM on the output equals a
    linear SVM on the precomputed kernel X G X^T, and an RBF SVM on the output
    is the RBF of the GFK distance.

    Parameters
    ----------
    n_components : int, default 27
        Subspace dimension d. Each domain needs at least d + 1 samples.
    scaling : str, default "domain"
        Per-domain z-score, as in Gong et al.'s protocol; constant features
        are only centred. See :class:`~recognition.transfer._base.DomainTransfer`.

    Attributes
    ----------
    principal_angles_ : array (d,)
        Angles between the two subspaces, radians.
    factor_ : array (n_features, r)
        W with W W^T = G.
    """

    def __init__(self, n_components: int = 27, scaling: str = "domain") -> None:
        self.n_components = n_components
        self.scaling = scaling

    def _fit(self, Zs: np.ndarray, Zt: np.ndarray) -> None:
        d = self.n_components
        self.source_center_, self.source_basis_ = pca_basis(Zs, d)
        self.target_center_, self.target_basis_ = pca_basis(Zt, d)
        self.basis_, self.coupling_, self.principal_angles_ = geodesic_flow_kernel(self.source_basis_, self.target_basis_)
        self.factor_ = kernel_square_root_factor(self.basis_, self.coupling_)
        self.n_components_ = self.factor_.shape[1]

    @property
    def kernel_matrix_(self) -> np.ndarray:
        """G, shape (n_features, n_features)."""
        return self.basis_ @ self.coupling_ @ self.basis_.T

    def _map(self, Z: np.ndarray, domain: str) -> np.ndarray:
        center = self.source_center_ if domain == "source" else self.target_center_
        return (Z - center) @ self.factor_
