"""Contacts: which modules touch, and where their points are in the base frame.

A module is a contact when the norm of its force, averaged over N skin frames, is at
least beta (the paper's 0.8 N). Its point is the module's position in the end-effector
frame mapped through the **measured** end-effector pose of the arm (what was executed,
not what was commanded): ``p_i = T_base_ee @ p_ee_i``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from calibration.model import SkinCalibration
from drivers.skin.base import DEFAULT_T_EE_SKIN, N_MODULES, nominal_module_positions
from exploration.errors import ExplorationError


def nominal_positions_ee(T_ee_skin: np.ndarray = DEFAULT_T_EE_SKIN) -> np.ndarray:
    """Nominal module centres in the end-effector frame, ``(36, 3)`` metres."""
    skin = nominal_module_positions()
    return skin @ T_ee_skin[:3, :3].T + T_ee_skin[:3, 3]


def module_positions_ee(calibration: SkinCalibration | None, T_ee_skin: np.ndarray = DEFAULT_T_EE_SKIN) -> np.ndarray:
    """Module positions ``(36, 3)`` in the end-effector frame (metres): the calibration's, else the nominal grid."""
    if calibration is None:
        return nominal_positions_ee(T_ee_skin)
    positions = np.asarray(calibration.module_positions_ee, dtype=np.float64)
    if positions.shape != (N_MODULES, 3):  # a calibration of another grid than this skin's 6 x 6
        raise ExplorationError(f"calibration module positions must be (36, 3) metres, got shape {positions.shape}")
    return positions


@dataclass(frozen=True)
class Contacts:
    """The contacts of one press.

    Attributes
    ----------
    vertex : int
        Vertex index in the plan.
    modules : (K,) int
        Module indices (``row * 6 + col``) at or above the threshold.
    points : (K, 3) float64
        Module positions in the base frame, metres.
    forces : (K, 3) float64
        Mean module forces in the skin frame, newtons.
    T_base_ee : (4, 4) float64
        Measured end-effector pose the points were computed from.
    """

    vertex: int
    modules: np.ndarray
    points: np.ndarray
    forces: np.ndarray
    T_base_ee: np.ndarray

    @property
    def force_norms(self) -> np.ndarray:
        return np.linalg.norm(self.forces, axis=1)

    def to_dict(self) -> dict[str, Any]:
        return {
            "vertex": self.vertex,
            "modules": self.modules.tolist(),
            "points": self.points.tolist(),
            "forces": self.forces.tolist(),
            "T_base_ee": self.T_base_ee.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Contacts:
        return cls(
            vertex=int(data["vertex"]),
            modules=np.asarray(data["modules"], dtype=np.int64),
            points=np.asarray(data["points"], dtype=np.float64).reshape(-1, 3),
            forces=np.asarray(data["forces"], dtype=np.float64).reshape(-1, 3),
            T_base_ee=np.asarray(data["T_base_ee"], dtype=np.float64),
        )


def extract_contacts(
    forces: np.ndarray, T_base_ee: np.ndarray, positions_ee: np.ndarray, beta: float, vertex: int = -1
) -> Contacts:
    """Every module whose mean force norm is >= ``beta`` newtons, with its base-frame point.

    Parameters
    ----------
    forces : (36, 3)
        Mean module forces, newtons.
    T_base_ee : (4, 4)
        Measured end-effector pose, metres.
    positions_ee : (36, 3)
        Module positions in the end-effector frame, metres.
    beta : float
        Contact threshold, newtons.
    """
    forces = np.asarray(forces, dtype=np.float64)
    norms = np.linalg.norm(forces, axis=1)
    modules = np.flatnonzero(norms >= beta)
    selected = positions_ee[modules]
    points = selected @ T_base_ee[:3, :3].T + T_base_ee[:3, 3]
    return Contacts(
        vertex=vertex,
        modules=modules.astype(np.int64),
        points=np.ascontiguousarray(points),
        forces=np.ascontiguousarray(forces[modules]),
        T_base_ee=np.array(T_base_ee, dtype=np.float64),
    )
