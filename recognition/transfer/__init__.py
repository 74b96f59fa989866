"""Transfer learning between the visual (source) and tactile (target) descriptor domains.

Registry of the methods of the seed's tables, by name:

======  ==========================================================  ==================
name    method                                                      default scaling
======  ==========================================================  ==================
none    no transfer (source-only, the CMR path)                     source z-score
pca     common PCA subspace of source and target                    joint z-score
tca     Transfer Component Analysis (Pan et al. 2011)               joint z-score
sa      Subspace Alignment (Fernando et al. 2013)                   per-domain z-score
gfk     Geodesic Flow Kernel (Gong et al. 2012)                     per-domain z-score
======  ==========================================================  ==================
"""

from __future__ import annotations

from typing import Any

from recognition.errors import PipelineConfigError, UnknownNameError
from recognition.transfer._base import SCALINGS, DomainTransfer
from recognition.transfer.gfk import GeodesicFlowKernel, geodesic_flow_kernel, kernel_square_root_factor
from recognition.transfer.pca import NoTransfer, PCATransfer
from recognition.transfer.sa import SubspaceAlignment
from recognition.transfer.tca import TransferComponentAnalysis

TRANSFERS: dict[str, type[DomainTransfer]] = {
    "none": NoTransfer,
    "pca": PCATransfer,
    "tca": TransferComponentAnalysis,
    "sa": SubspaceAlignment,
    "gfk": GeodesicFlowKernel,
}


def canonical_transfer_name(name: str) -> str:
    key = name.strip().lower()
    if key not in TRANSFERS:
        raise UnknownNameError(f"unknown transfer method {name!r}; choose from {', '.join(TRANSFERS)}")
    return key


def make_transfer(name: str, **params: Any) -> DomainTransfer:
    """Build a transfer transformer by registry name with its parameters."""
    cls = TRANSFERS[canonical_transfer_name(name)]
    try:
        return cls(**params)
    except TypeError as exc:
        raise PipelineConfigError(f"transfer {name!r}: {exc}") from None


__all__ = [
    "SCALINGS",
    "TRANSFERS",
    "DomainTransfer",
    "GeodesicFlowKernel",
    "NoTransfer",
    "PCATransfer",
    "SubspaceAlignment",
    "TransferComponentAnalysis",
    "canonical_transfer_name",
    "geodesic_flow_kernel",
    "kernel_square_root_factor",
    "make_transfer",
]
