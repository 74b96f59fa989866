"""Starting the simulated cell for sessions: a session configuration's ``[sim]`` and ``[object]`` as a
:class:`drivers.sim.cell.SimulatedCell`, and the session's devices over it.

Only the application starts a simulated cell; exploration receives what the cell hands over
(:func:`exploration.devices.make_devices` with ``cell=``) and never reads the world's truth.
"""

from __future__ import annotations

from typing import Any

from drivers.sim.cell import CellOptions, SimulatedCell
from drivers.sim.imperfections import Imperfections
from drivers.sim.world import World
from exploration.config import IMPERFECTIONS, SessionConfig
from exploration.devices import Devices, link_options, make_devices, parse_arm, parse_skin


def session_imperfections(config: SessionConfig | None = None) -> Imperfections:
    """The imperfections of the simulated cell a session configuration's ``[sim]`` describes (default: a real cell's)."""
    sim = (config or SessionConfig()).sim
    return Imperfections(**{name: getattr(sim, name) for name in IMPERFECTIONS})


def cell_options(config: SessionConfig, **changes: Any) -> CellOptions:
    """The simulated cell a session configuration describes (its object, seed, pacing, ``[sim]``, link)."""
    sim = config.sim
    options: dict[str, Any] = {
        "object_name": config.object.name,
        "pose": config.object.pose,
        "seed": config.seed,
        "skin_seed": sim.skin_seed,
        "pacing": config.pacing,
        # The simulated table's height: the configured one when the configuration knows it (a known rig), else 0.
        "table_height": config.table.height if config.table.height is not None else 0.0,
        "camera_error": (sim.camera_error_mm * 1e-3, sim.camera_error_deg),
        "pad_stiffness_scale": sim.pad_stiffness_scale,
        "arm": sim.arm_runner,
        "skin_link": link_options(config, "serial"),  # the simulated skin's link: a pty, serial rules
        "imperfections": session_imperfections(config),
    }
    options.update(changes)
    return CellOptions(**options)


def is_simulated(config: SessionConfig) -> bool:
    return parse_skin(config.skin)["type"] == "sim" and parse_arm(config.arm)["type"] == "sim"


def session_devices(config: SessionConfig) -> Devices:
    """The devices of a session: a simulated cell started for ``sim``, else the configured hardware."""
    if not is_simulated(config):
        return make_devices(config)
    return make_devices(config, cell=SimulatedCell(cell_options(config)))


def simulated_cell(
    object_name: str | None = None, pose: tuple[float, float, float] | None = None, *, world: World | None = None,
    **options: Any,
) -> tuple[Devices, SimulatedCell]:
    """Devices over a new simulated cell with ``object_name`` at ``pose`` (or ``world``), and the cell (its truth,
    for tests and scoring); ``options``: :class:`~drivers.sim.cell.CellOptions` fields. The devices own the cell."""
    cell = SimulatedCell(CellOptions(object_name, pose, **options), world=world)
    return make_devices(SessionConfig(), cell=cell), cell


def simulated_devices(
    object_name: str | None = None, pose: tuple[float, float, float] | None = None, *, world: World | None = None,
    **options: Any,
) -> Devices:
    """:func:`simulated_cell`'s devices."""
    return simulated_cell(object_name, pose, world=world, **options)[0]
