"""The CAN skin driver against the simulated skin on python-can's virtual bus."""

from __future__ import annotations

import itertools
import os
from typing import Any

import can
import numpy as np
import pytest

from calibration.skin_forces import CalibratedSkin
from drivers.errors import ConfigError, DeviceDisconnected, DeviceError, DeviceTimeout
from drivers.sim.skin_driver import open_simulated_skin
from drivers.skin import SkinConfig, make_skin
from drivers.skin.base import Skin
from drivers.skin.can_codec import CAN_COMMAND_ID
from drivers.skin.can_skin import CanSkin
from drivers.skin.frames import STATUS_MODULE_FAULT

_channels = itertools.count()


def channel() -> str:
    return f"test-skin-{os.getpid()}-{next(_channels)}"


def constant_forces() -> np.ndarray:
    forces = np.zeros((36, 3))
    forces[0] = (0.2, 0.1, -3.0)
    forces[35] = (-0.4, 0.0, -6.0)
    return forces


_DEVICE_OPTIONS = {"noise_counts", "seed", "dead_modules", "clock_scale"}


def sim_skin(force_source: Any = None, channel_name: str | None = None, **kwargs: Any) -> Any:
    """The simulated skin on a virtual CAN channel, read by the CAN driver: ``(skin, device)``."""
    device = {k: v for k, v in kwargs.items() if k in _DEVICE_OPTIONS}
    link = {k: v for k, v in kwargs.items() if k not in _DEVICE_OPTIONS}
    link["channel"] = channel_name or channel()
    return open_simulated_skin(force_source, transport="can", link=link, **device)


def test_environment_is_clean() -> None:
    # tests/conftest.py clears CAN_* so that python-can cannot fill in bus settings behind the driver's back
    assert not [k for k in os.environ if k.startswith("CAN_")]


def test_frames_identity_and_counts() -> None:
    with sim_skin(constant_forces, noise_counts=0.0, seed=9) as (skin, device):
        assert isinstance(skin, CanSkin) and isinstance(skin, Skin) and device is not None
        identity = skin.identify()
        assert identity.serial_number == "SK-5C000009" and identity.n_modules == 36
        frames = skin.wait_frames(10, timeout=5.0)
        expected = device.model.force_to_counts(constant_forces())
        assert all(np.array_equal(f.counts, expected) for f in frames)
        assert {b.device_time_us - a.device_time_us for a, b in zip(frames, frames[1:], strict=False)} == {10_000}
        assert frames[-1].forces is None  # CAN carries counts only; the host's calibration converts them
        (frame,) = CalibratedSkin(skin, factory=device.model).wait_frames(1, timeout=5.0)
        assert frame.forces is not None
        np.testing.assert_allclose(frame.forces, constant_forces(), atol=0.03)


def test_foreign_traffic_and_rate_command() -> None:
    name = channel()
    with sim_skin(rate_hz=50, channel_name=name) as (skin, device):
        other = can.Bus(interface="virtual", channel=name, bitrate=1_000_000)
        try:
            other.send(can.Message(arbitration_id=0x7E0, data=b"\x02\x01\x0c", is_extended_id=False))
            frames = skin.wait_frames(3, timeout=5.0)
        finally:
            other.shutdown()
        assert frames[1].device_time_us - frames[0].device_time_us == 20_000
        assert skin.counters.sequence_gaps == 0


def test_rate_beyond_the_bus_and_forces_content_are_refused() -> None:
    with pytest.raises(ConfigError, match="rejected"):
        with sim_skin(rate_hz=250):  # 37 x 135 bits x 250 Hz = 125 % of 1 Mbit/s
            pass
    with pytest.raises(ConfigError, match="counts only"):
        make_skin(SkinConfig(type="can", interface="virtual", channel=channel(), content="counts+forces"))


def test_error_frames_corruption_and_drops_are_counted() -> None:
    with sim_skin(dead_modules=(7,)) as (skin, device):
        assert device is not None
        skin.wait_frames(2, timeout=5.0)
        device.inject_error_frames(2)
        device.corrupt_next(1)  # an error frame, then the controller resends: nothing lost
        device.drop_next(3)
        frames = skin.wait_frames(10, timeout=5.0)
        assert skin.counters.extra["error_frames"] == 3
        assert skin.counters.sequence_gaps == 3
        assert all(f.status & STATUS_MODULE_FAULT and not f.counts[7].any() for f in frames)


def test_bus_off_reaches_the_caller_and_the_stream_resumes() -> None:
    name = channel()
    with sim_skin(timeout=0.3, backoff_initial=0.02, backoff_max=0.1, channel_name=name) as (skin, device):
        assert device is not None
        skin.wait_frames(3, timeout=5.0)
        device.bus_off(1.0)
        with pytest.raises(DeviceTimeout, match="silent"):
            # the supervisor's typed error arrives before this consumer's own, longer, timeout
            for _ in skin.frames(timeout=5.0):
                pass
        frames = skin.wait_frames(5, timeout=5.0)
        assert len(frames) == 5
        assert skin.counters.reconnects == 1
        assert skin.counters.sequence_gaps > 0  # the device's timer kept counting while it was off the bus
        assert skin.counters.extra["error_frames"] >= 16


def test_unplugged_skin_reboots_and_resumes() -> None:
    name = channel()
    with sim_skin(timeout=0.3, backoff_initial=0.02, backoff_max=0.1, channel_name=name) as (skin, device):
        assert device is not None
        skin.wait_frames(3, timeout=5.0)
        device.disconnect()
        with pytest.raises(DeviceTimeout, match="silent"):
            for _ in skin.frames(timeout=5.0):
                pass
        device.reconnect()
        assert len(skin.wait_frames(3, timeout=5.0)) == 3
        assert skin.counters.reconnects == 1 and device.counters.reboots == 1


def test_host_adapter_failure_is_reported_and_the_bus_reopened() -> None:
    name = channel()
    with sim_skin(timeout=0.5, backoff_initial=0.02, backoff_max=0.1, channel_name=name) as (skin, device):
        assert isinstance(skin, CanSkin)
        skin.wait_frames(3, timeout=5.0)
        # The adapter vanishes under the driver: python-can's recv now raises in the Notifier thread.
        skin._bus.shutdown()
        with pytest.raises(DeviceDisconnected, match="receive failed"):
            for _ in skin.frames(timeout=5.0):
                pass
        assert len(skin.wait_frames(3, timeout=5.0)) == 3
        assert skin.counters.reconnects == 1


def test_commands_use_standard_ids() -> None:
    name = channel()
    sniffer = can.Bus(interface="virtual", channel=name, bitrate=1_000_000)
    try:
        with sim_skin(channel_name=name) as (skin, device):
            skin.wait_frames(1, timeout=5.0)
        seen = []
        while (message := sniffer.recv(0.0)) is not None:
            seen.append(message)
    finally:
        sniffer.shutdown()
    commands = [m for m in seen if m.arbitration_id == CAN_COMMAND_ID]
    assert commands and all(not m.is_extended_id for m in seen)


@pytest.mark.slow
def test_sixty_seconds_on_virtual_can_lose_no_frame() -> None:
    """6 000 cycles (222 000 CAN frames): 60 s of device time at the default 100 Hz, time-compressed 2x.

    Compression is equivalent here: python-can's virtual bus queues are unbounded, so a host
    stall delays frames but cannot drop them at any rate; a lost frame can only come from the
    driver's own assembly of cycles, which sees the same frames in the same order at any speed.
    The device, the bus and the driver share one interpreter: at 5x (18 500 frames/s) the simulated
    device itself fell behind its schedule on this 2-core machine, at 2x (7 400 frames/s) it keeps it.
    """
    n = 6_000
    name = channel()
    with sim_skin(clock_scale=2.0, timeout=2.0, channel_name=name) as (skin, device):
        assert device is not None
        frames = skin.wait_frames(n, timeout=240.0)
        counters = skin.counters
        device = device.counters
    assert device.tx_overflows == 0 and device.overruns == 0, device  # the simulation kept its schedule
    assert np.all(np.diff([f.sequence for f in frames]) % 65536 == 1)
    assert set(np.diff([f.device_time_us for f in frames]).tolist()) == {10_000}
    assert counters.sequence_gaps == 0 and counters.extra["incomplete_cycles"] == 0


def test_simulated_can_skin_read_through_its_factory_calibration_gives_forces() -> None:
    with sim_skin(constant_forces, noise_counts=0.0) as (skin, device):
        (frame,) = CalibratedSkin(skin, factory=device.factory_calibration).wait_frames(1, timeout=5.0)
    assert frame.forces is not None
    np.testing.assert_allclose(frame.forces, constant_forces(), atol=0.03)


def test_frame_handling_death_is_reported(monkeypatch: pytest.MonkeyPatch) -> None:
    with sim_skin() as (skin, device):
        assert isinstance(skin, CanSkin)
        skin.wait_frames(1, timeout=5.0)

        def broken_feed(*args: object, **kwargs: object) -> None:
            raise RuntimeError("decoder bug")

        monkeypatch.setattr(skin._decoder, "feed", broken_feed)
        with pytest.raises(DeviceError, match="died"):
            for _ in skin.frames(timeout=5.0):
                pass
        with pytest.raises(DeviceError, match="died"):
            skin.wait_frames(1, timeout=0.1)
