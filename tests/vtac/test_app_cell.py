"""The application's simulated cell for sessions: imperfect by default, each imperfection switchable off."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drivers.sim.cell import CellOptions, SimulatedCell
from drivers.sim.imperfections import Imperfections
from drivers.sim.skin_forces import ReportedForces
from drivers.skin.base import DEFAULT_T_EE_SKIN, nominal_module_positions
from exploration.config import IMPERFECTIONS, SessionConfig, SimConfig
from vtac.app.cell import cell_options


def test_session_cells_are_imperfect_by_default_and_each_imperfection_switches_off() -> None:
    # The [sim] defaults are the amounts of a real cell, field for field.
    assert {name: getattr(SimConfig(), name) for name in IMPERFECTIONS} == dataclasses.asdict(Imperfections.default())
    assert cell_options(SessionConfig()).imperfections == Imperfections.default()
    assert cell_options(SessionConfig().replace(sim__optics_error=0.0)).imperfections.optics_error == 0.0
    perfect = SessionConfig().replace(**{f"sim__{name}": 0.0 for name in IMPERFECTIONS})
    assert cell_options(perfect).imperfections == Imperfections.perfect()
    assert CellOptions().imperfections == Imperfections.perfect()  # the library's cell: exact unless asked


def test_an_imperfect_cell_carries_one_skin_off_nominal_and_stops_on_reported_forces() -> None:
    imperfect = Imperfections.default()
    options = CellOptions("hairpin", (0.55, 0.0, 0.0), skin_seed=3, arm="inprocess", imperfections=imperfect)
    with SimulatedCell(options) as cell:
        offsets = np.linalg.norm((cell.sim_arm.true_module_positions - nominal_module_positions())[:, :2], axis=1)
        assert 0.2e-3 < offsets.max() <= 2e-3  # within the documented 2 mm, not all at zero
        np.testing.assert_array_equal(cell.sim_arm.true_module_positions, imperfect.true_module_positions(3))
        assert not np.allclose(cell.sim_arm.T_ee_skin, DEFAULT_T_EE_SKIN)
        # the skin device converts off its optics; the unpaced arm's stop sees the same conversion
        assert cell.skin_device.options["factory_error"] == imperfect.optics_error
        load = np.zeros((36, 3))
        load[14] = (0.3, -0.2, -4.0)
        reported = ReportedForces(3, factory_error=imperfect.optics_error)(load)  # what the skin of seed 3 streams
        assert 0.01 < np.abs(reported - load).max() < 1.0
        assert cell.sim_arm.stop_forces is not None
        np.testing.assert_allclose(cell.sim_arm.stop_forces(load), reported)
        assert cell.sim_arm.stop_period_s == pytest.approx(1 / 150)  # ... once per skin sample
