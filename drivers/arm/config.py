"""Arm configuration and the ``make_arm`` factory (a dict registry with lazy imports)."""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from drivers.arm.base import Arm, ImpedanceParams, SafetyLimits
from drivers.errors import ConfigError


@dataclass(frozen=True)
class ArmConfig:
    """What :func:`make_arm` needs to build an arm.

    ``type`` selects the backend: ``"fri"`` (a KUKA LWR-IV through the Fast Research
    Interface, :class:`drivers.arm.fri.client.FriArm`). The simulated arm is not a
    backend: a simulated cell (:mod:`drivers.sim.cell`) runs it behind the simulated
    KRC, reached with ``"fri"``, or hands it over as an arm object.
    """

    type: str = "fri"
    limits: SafetyLimits = SafetyLimits()
    impedance: ImpedanceParams = ImpedanceParams()
    acceleration: float = 0.5  # m/s^2 of the setpoint profiles
    settle_speed: float = 0.002  # m/s: a move has settled once the TCP is slower than this
    # --- FRI ---
    fri_host: str = "0.0.0.0"  # local address the FRI socket binds to
    fri_port: int = 49938
    connect_timeout: float = 5.0  # s to wait for the first measurement packet
    link_timeout: float = 0.5  # s without a measurement while a motion runs: the link is lost
    max_step: float = 0.0005  # m: command guard, largest setpoint change in one cycle
    max_rotation_step: float = 0.002  # rad per cycle


# type -> "module:function"; the function takes the config and the keyword resources given to make_arm.
ARM_REGISTRY: dict[str, str] = {
    "fri": "drivers.arm.fri.client:make_fri_arm",
}


def make_arm(config: ArmConfig, **resources: Any) -> Arm:
    """Build (not connect) the arm backend named by ``config.type``.

    ``resources`` are live objects a backend needs beside its configuration.
    """
    entry = ARM_REGISTRY.get(config.type)
    if entry is None:
        raise ConfigError(f"unknown arm type {config.type!r}; known: {', '.join(sorted(ARM_REGISTRY))}")
    module_name, function_name = entry.split(":")
    factory = getattr(importlib.import_module(module_name), function_name)
    return factory(config, **resources)
