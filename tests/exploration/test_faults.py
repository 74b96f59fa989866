"""Fault injection on full simulated sessions: every abort retracts, closes the file, says where."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.sim.objects import ObjectModel, box
from drivers.sim.world import World
from exploration.grid import Box
from exploration.recording_reader import read_session_file
from exploration.session import run_session
from exploration.sessiondir import Progress, read_recorded_session
from exploration.setup import make_plan
from tests.exploration.conftest import session_config
from vtac.app.cell import simulated_cell, simulated_devices


def _events(path: Path) -> list[dict]:
    return read_session_file(path).topic("/exploration/event")


def test_skin_disconnect_mid_session_aborts_retracted_with_a_readable_file(tmp_path: Path) -> None:
    config = session_config("small_tape", press__frame_timeout=0.5)
    assert config.object.name is not None
    devices, cell = simulated_cell(config.object.name, config.object.pose, seed=config.seed)
    with devices:

        def unplug_after_vertex_2(progress: Progress) -> None:
            if progress.vertex == 2:
                cell.skin_device.disconnect()

        result = run_session(config, devices, tmp_path, progress=unplug_after_vertex_2)
        arm_z = devices.arm.state().T_base_ee[2, 3]
    abort = result.abort
    assert abort is not None and abort.reason == "skin" and abort.vertex == 3 and abort.retracted
    assert "vertex 3" in str(abort) and "retracted" in str(abort)
    plan = read_recorded_session(tmp_path).plan
    assert arm_z >= plan.approach_z + 0.035 - 1e-3  # flange 35 mm above the skin at the approach height
    log = read_session_file(result.session)
    assert log.complete  # closed properly: summary and footer written
    assert [e["kind"] for e in _events(result.session)][-1] == "abort"
    assert [p["vertex"] for p in log.topic("/exploration/vertex_done")] == [0, 1, 2]
    assert result.completed == 3 and result.aborts == 1
    assert result.cloud is not None and result.cloud.exists()  # the completed vertices' cloud


def test_unexpected_obstacle_driving_the_force_up_aborts_and_retracts(tmp_path: Path) -> None:
    config = session_config("small_tape").replace(
        grid__bbox_min=(0.50, -0.02), grid__bbox_max=(0.56, 0.02), grid__top_z=0.004, press__retract_lift=0.07
    )
    plan = make_plan(config, Box((0.50, -0.02), (0.56, 0.02), 0.004), table_height=0.0)
    # A tall block the box does not know of, at vertex 3: the skin (compliant along z) climbs onto it on the
    # way from vertex 1 to vertex 2 until the force passes the limit.
    world = World()
    height = plan.approach_z + 0.045
    world.add(ObjectModel("block", [box(0.02, 0.02, height)], "unexpected block"), tuple(plan.vertices[3]), 0.0)
    with simulated_devices(seed=1, world=world) as devices:
        result = run_session(config, devices, tmp_path)
        state = devices.arm.state()
    abort = result.abort
    assert abort is not None and abort.reason == "force" and abort.vertex == 2, abort
    assert abort.retracted and "vertex 2" in str(abort)
    # Retracted above the block, no longer touching anything, not faulted.
    assert state.fault is None and np.linalg.norm(state.wrench[:3]) < 0.5
    assert state.T_base_ee[2, 3] - 0.035 > height
    assert read_session_file(result.session).complete and result.completed == 2


CHILD = textwrap.dedent(
    """
    import sys
    from vtac.app.cell import simulated_cell
    from tests.exploration.conftest import session_config
    from exploration.session import run_session
    config = session_config("small_tape")
    devices, cell = simulated_cell(config.object.name, config.object.pose, seed=config.seed)
    with devices:
        print("devices", devices.arm._process.pid, cell.skin_device._process.pid, flush=True)
        run_session(config, devices, sys.argv[1], progress=lambda p: print("done", p.done, flush=True))
    """
)


@pytest.mark.slow
def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_kill_9_mid_session_keeps_a_readable_resumable_file(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert child.stdout is not None
        device_pids = [int(pid) for pid in child.stdout.readline().split()[1:]]  # the simulated arm and skin
        for line in child.stdout:  # blocks on the child's progress
            if line.split() == ["done", "4"]:
                break
        killed_at = time.monotonic_ns()
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL
    # The device processes end with their host, however it died.
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and any(_alive(pid) for pid in device_pids):
        time.sleep(0.05)
    assert len(device_pids) == 2 and not any(_alive(pid) for pid in device_pids)
    log = read_session_file(tmp_path / "session.mcap")
    assert not log.complete
    done = [p["vertex"] for p in log.topic("/exploration/vertex_done")]
    assert done[:4] == [0, 1, 2, 3]
    lost_s = (killed_at - max(m.log_time_ns for m in log.messages)) / 1e9
    assert lost_s <= 0.100, f"{lost_s * 1000:.0f} ms lost"
    recorded = read_recorded_session(tmp_path)
    assert recorded.completed == len(done) and recorded.aborts == 1  # a killed segment counts as an abort
    config = recorded.config
    assert config.object.name is not None
    with simulated_devices(config.object.name, config.object.pose, seed=config.seed) as devices:
        resumed = run_session(config, devices, tmp_path, resume=True)
    assert resumed.abort is None and resumed.completed == resumed.vertices
    assert [p["vertex"] for p in read_session_file(resumed.segments[-1]).topic("/exploration/vertex_done")][0] == len(done)


CTRL_C_CHILD = textwrap.dedent(
    """
    import json, signal, sys
    # Ctrl-C as an interactive user's: a process started in the background inherits SIGINT ignored
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from vtac.app.cell import simulated_devices
    from tests.exploration.conftest import session_config
    from exploration.session import run_session
    # A 1 cm grid: vertices enough after the second that the signal lands inside the session, however late
    config = session_config("small_tape", grid__step=0.01)
    with simulated_devices(config.object.name, config.object.pose, seed=config.seed) as devices:
        result = run_session(config, devices, sys.argv[1], progress=lambda p: print("done", p.done, flush=True))
        z = float(devices.arm.state().T_base_ee[2, 3])
    abort = result.abort
    print(json.dumps({"reason": abort.reason, "vertex": abort.vertex, "retracted": abort.retracted, "z": z,
                      "message": str(abort)}), flush=True)
    """
)


def test_ctrl_c_anywhere_retracts_and_closes_the_file(tmp_path: Path) -> None:
    import json

    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    child = subprocess.Popen([sys.executable, "-c", CTRL_C_CHILD, str(tmp_path)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert child.stdout is not None
        for line in child.stdout:
            if line.split() == ["done", "2"]:
                break
        child.send_signal(signal.SIGINT)  # lands wherever the controller is: a press, a move, a frame wait
        report = json.loads(child.stdout.readline())
    finally:
        child.wait(timeout=30)
    assert child.returncode == 0
    plan = read_recorded_session(tmp_path).plan
    assert report["reason"] == "interrupted" and report["retracted"] and 2 <= report["vertex"] < len(plan)
    assert "interrupted (Ctrl-C)" in report["message"]
    assert report["z"] >= plan.approach_z + 0.035 - 1e-3
    log = read_session_file(tmp_path / "session.mcap")
    assert log.complete and _events(tmp_path / "session.mcap")[-1]["reason"] == "interrupted"
