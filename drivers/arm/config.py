"""Arm configuration and the ``make_arm`` factory (a dict registry with lazy imports)."""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.arm.base import Arm, ImpedanceParams, SafetyLimits
from drivers.errors import ConfigError


@dataclass(frozen=True)
class ArmConfig:
    """What :func:`make_arm` needs to build an arm.

    ``type`` selects the backend: ``"sim"`` (the simulated arm over a simulated
    world, :class:`drivers.sim.arm.SimArm`) or ``"fri"`` (a KUKA LWR-IV through the
    Fast Research Interface, :class:`drivers.arm.fri.client.FriArm`). Fields a
    backend does not use are ignored by it.
    """

    type: str = "sim"
    limits: SafetyLimits = SafetyLimits()
    impedance: ImpedanceParams = ImpedanceParams()
    # Where a simulated arm starts (TCP position, tool down), metres.
    start_position: tuple[float, float, float] = (0.55, 0.0, 0.25)
    acceleration: float = 0.5  # m/s^2 of the setpoint profiles
    settle_speed: float = 0.002  # m/s: a move has settled once the TCP is slower than this
    # --- simulation ---
    world: Any = field(default=None, compare=False)  # drivers.sim.world.World; None: an empty table
    true_module_positions: np.ndarray | None = field(default=None, compare=False)  # (36, 3) skin frame; None: nominal
    T_ee_skin: np.ndarray | None = field(default=None, compare=False)  # (4, 4); None: DEFAULT_T_EE_SKIN
    pads: Any = None  # drivers.sim.pads.PadParams; None: defaults
    seed: int = 0
    pacing: bool = False  # pace the simulation to the wall clock (real time)
    wrench_noise_std: tuple[float, float] = (0.0, 0.0)  # N, N m: white noise on the measured wrench
    coasting: bool = True  # unpaced: integrate free-space stretches many cycles at a time (drivers.sim.coasting)
    # --- FRI ---
    fri_host: str = "0.0.0.0"  # local address the FRI socket binds to
    fri_port: int = 49938
    connect_timeout: float = 5.0  # s to wait for the first measurement packet
    link_timeout: float = 0.5  # s without a measurement while a motion runs: the link is lost
    max_step: float = 0.0005  # m: command guard, largest setpoint change in one cycle
    max_rotation_step: float = 0.002  # rad per cycle


# type -> "module:function"; the function takes the config and the keyword resources given to make_arm.
ARM_REGISTRY: dict[str, str] = {
    "sim": "drivers.sim.arm:make_sim_arm",
    "fri": "drivers.arm.fri.client:make_fri_arm",
}


def make_arm(config: ArmConfig, **resources: Any) -> Arm:
    """Build (not connect) the arm backend named by ``config.type``.

    ``resources`` are live objects a backend needs beside its configuration, e.g.
    ``world=`` for the simulated arm (overrides ``config.world``).
    """
    entry = ARM_REGISTRY.get(config.type)
    if entry is None:
        raise ConfigError(f"unknown arm type {config.type!r}; known: {', '.join(sorted(ARM_REGISTRY))}")
    module_name, function_name = entry.split(":")
    factory = getattr(importlib.import_module(module_name), function_name)
    return factory(config, **resources)
