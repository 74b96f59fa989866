"""Arm configurations, one registered subclass per backend, and the ``make_arm`` factory.

:class:`FriArmConfig` (``"fri"``: a KUKA LWR-IV through the Fast Research Interface,
:class:`drivers.arm.fri.client.FriArm`) is registered under its type name
(:func:`register_arm_config`, :mod:`drivers.registry`); ``ArmConfig(type=NAME, **fields)`` builds
the one registered under ``NAME`` (``"fri"`` when not given). The simulated arm is not a backend: a
simulated cell (:mod:`drivers.sim.cell`) runs it behind the simulated KRC, reached with ``"fri"``,
or hands it over as an arm object.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import ClassVar

from drivers.arm.base import Arm, ImpedanceParams, SafetyLimits
from drivers.registry import RegisteredConfig, build, register_config


@dataclass(frozen=True)
class ArmConfig(metaclass=RegisteredConfig, family="arm", default_type="fri"):
    """What every arm backend is configured with: its safety envelope, impedance and setpoint profiles."""

    type: ClassVar[str] = ""
    limits: SafetyLimits = SafetyLimits()
    impedance: ImpedanceParams = ImpedanceParams()
    acceleration: float = 0.5  # m/s^2 of the setpoint profiles
    settle_speed: float = 0.002  # m/s: a move has settled once the TCP is slower than this


#: ``@register_arm_config(NAME, "module:attribute")``: register an arm configuration class under the type ``NAME``
#: and the backend it builds (:func:`drivers.registry.register_config`)
register_arm_config = partial(register_config, ArmConfig)


@register_arm_config("fri", "drivers.arm.fri.client:make_fri_arm")
@dataclass(frozen=True)
class FriArmConfig(ArmConfig):
    """The KUKA LWR-IV over FRI: the local address the FRI socket binds to, the link's timeouts (s), the command guard."""

    fri_host: str = "0.0.0.0"  # local address the FRI socket binds to
    fri_port: int = 49938
    connect_timeout: float = 5.0  # s to wait for the first measurement packet
    link_timeout: float = 0.5  # s without a measurement while a motion runs: the link is lost
    max_step: float = 0.0005  # m: command guard, largest setpoint change in one cycle
    max_rotation_step: float = 0.002  # rad per cycle


def make_arm(config: ArmConfig) -> Arm:
    """Build (not connect) the arm backend ``config`` describes."""
    return build(ArmConfig, config)  # type: ignore[no-any-return]
