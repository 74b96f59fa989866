"""Point-cloud descriptors as scikit-learn transformers, and their registry.

Every descriptor maps a list of ``(N, 3)`` clouds (metres) to an ``(n, dim)``
matrix; ``compute(points)`` gives one ``(dim,)`` vector; ``get_params()`` holds
everything that affects the output.

>>> from recognition.descriptors import make_descriptor
>>> esf = make_descriptor("esf", seed=3)
"""

from __future__ import annotations

from typing import Any

from recognition.descriptors.base import CloudDescriptor, DescriptorError
from recognition.descriptors.clue import CLUE, Concat
from recognition.descriptors.esf import ESF
from recognition.descriptors.modal import ModalConcat, ModalDescriptor
from recognition.descriptors.pfh import FPFH, PFH
from recognition.descriptors.shot import SHOT
from recognition.descriptors.spin import SpinImage
from recognition.descriptors.touch_shape import TouchShape

DESCRIPTORS: dict[str, type[CloudDescriptor]] = {
    "esf": ESF,
    "shot": SHOT,
    "clue": CLUE,
    "concat": Concat,
    "pfh": PFH,
    "fpfh": FPFH,
    "si": SpinImage,
    "touch-shape": TouchShape,
    "modal-clue": ModalDescriptor,
    "modal-concat": ModalConcat,
}


def make_descriptor(name: str, **params: Any) -> CloudDescriptor:
    """Build the descriptor registered as ``name`` with the given parameters.

    Raises
    ------
    DescriptorError
        If ``name`` is not registered or a parameter is unknown.
    """
    try:
        cls = DESCRIPTORS[name]
    except KeyError:
        raise DescriptorError(f"unknown descriptor {name!r}; expected one of {', '.join(sorted(DESCRIPTORS))}") from None
    try:
        return cls(**params)
    except TypeError as exc:
        raise DescriptorError(f"{name}: bad parameters {sorted(params)} ({exc})") from None


__all__ = [
    "CLUE",
    "DESCRIPTORS",
    "ESF",
    "FPFH",
    "PFH",
    "SHOT",
    "CloudDescriptor",
    "Concat",
    "DescriptorError",
    "ModalConcat",
    "ModalDescriptor",
    "SpinImage",
    "TouchShape",
    "make_descriptor",
]
