from __future__ import annotations

import pytest

from drivers.arm.config import ArmConfig
from drivers.sim.cell import resolve_object
from drivers.skin.config import SkinConfig
from exploration.config import SessionConfig
from exploration.devices import make_devices, parse_arm, parse_skin
from exploration.errors import ConfigError


def test_device_specs_become_driver_configs() -> None:
    assert SkinConfig(**parse_skin("serial:/dev/ttyACM0")).url == "/dev/ttyACM0"
    assert SkinConfig(**parse_skin("serial:socket://10.0.0.2:7000")).url == "socket://10.0.0.2:7000"
    can = SkinConfig(**parse_skin("can:socketcan:can0"))
    assert (can.type, can.interface, can.channel) == ("can", "socketcan", "can0")
    fri = ArmConfig(**parse_arm("fri:192.168.0.10:49938"))
    assert (fri.type, fri.fri_host, fri.fri_port) == ("fri", "192.168.0.10", 49938)
    assert parse_skin("sim") == {"type": "sim"} and parse_arm("sim") == {"type": "sim"}
    for bad in ("serial", "can:socketcan", "usb:1"):
        with pytest.raises(ConfigError):
            parse_skin(bad)
    for bad in ("fri:host", "fri:host:port", "kuka"):
        with pytest.raises(ConfigError):
            parse_arm(bad)


def test_object_and_pose_are_random_for_the_seed_and_reproducible() -> None:
    first = resolve_object(None, None, seed=4)
    assert first == resolve_object(None, None, seed=4)
    assert 0.5 <= first[1][0] <= 0.6
    assert {resolve_object(None, None, seed=s)[0] for s in range(12)} != {first[0]}  # the seed picks
    assert resolve_object("ruler", (0.5, 0.0, 0.0), seed=4) == ("ruler", (0.5, 0.0, 0.0))


def test_sim_devices_need_a_cell_started_by_the_application() -> None:
    with pytest.raises(ConfigError, match="simulated cell"):
        make_devices(SessionConfig())
    with pytest.raises(ConfigError, match="simulated arm"):
        make_devices(SessionConfig(skin="sim", arm="fri:127.0.0.1:49938"))


@pytest.mark.parametrize(("transport", "scale"), [("pty", 4.0), ("can", 1.0)])
def test_unpaced_simulated_skin_runs_time_compressed_in_its_own_process_only(transport: str, scale: float) -> None:
    from drivers.sim.cell import UNPACED_SKIN_CLOCK_SCALE
    from vtac.app.cell import simulated_devices

    assert UNPACED_SKIN_CLOCK_SCALE == 4.0
    with simulated_devices("hairpin", (0.55, 0.02, 0.3), seed=5, skin_transport=transport) as devices:
        assert devices.skin_clock_scale == scale == devices.description["skin"]["clock_scale"]
        frames = devices.skin.wait_frames(5, timeout=5.0)
    # Compressed or not, the frames keep the device's own spacing (150 Hz of device time).
    assert {b.device_time_us - a.device_time_us for a, b in zip(frames, frames[1:], strict=False)} <= {6666, 6667}
