"""The serial skin driver against the simulated skin over a pseudo-terminal, and against raw wire bytes (socket://)."""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from calibration.skin_forces import CalibratedSkin
from drivers.errors import ConfigError, DeviceDisconnected, DeviceError, DeviceNotConnected, DeviceTimeout
from drivers.sim.skin import SimulatedSkin
from drivers.sim.skin_driver import open_simulated_skin
from drivers.skin import SkinConfig, SkinFrame, make_skin
from drivers.skin.base import Skin
from drivers.skin.codec import encode_sample
from drivers.skin.frames import STATUS_MODULE_FAULT
from drivers.skin.serial_skin import SerialSkin


def constant_forces() -> np.ndarray:
    forces = np.zeros((36, 3))
    forces[14] = (0.5, -0.3, -4.0)
    forces[21] = (0.0, 0.0, -1.5)
    return forces


@pytest.fixture
def pair() -> Iterator[tuple[Any, SimulatedSkin]]:
    with open_simulated_skin(constant_forces, noise_counts=0.0, seed=5, link={"timeout": 0.5}) as opened:
        yield opened


@pytest.fixture
def skin(pair: tuple[Any, SimulatedSkin]) -> SerialSkin:
    assert isinstance(pair[0], SerialSkin)
    return pair[0]


@pytest.fixture
def device(pair: tuple[Any, SimulatedSkin]) -> SimulatedSkin:
    return pair[1]


def test_sim_skin_is_a_skin_read_through_the_real_tty(skin: SerialSkin, device: SimulatedSkin) -> None:
    assert isinstance(skin, Skin)
    assert skin.url.startswith("/tmp/") and skin.url == device.tty_path
    identity = skin.identify()
    assert identity.serial_number == device.model.serial_number == "SK-5C000005"
    assert identity.n_modules == 36 and identity.firmware_version == "1.0.0"
    frames = skin.wait_frames(20, timeout=5.0)
    expected = device.model.force_to_counts(constant_forces())
    for frame in frames:
        assert np.array_equal(frame.counts, expected)
        assert frame.forces is None  # counts-only stream, no calibration
    sequences = [f.sequence for f in frames]
    assert sequences == list(range(sequences[0], sequences[0] + 20))
    assert {b.device_time_us - a.device_time_us for a, b in zip(frames, frames[1:], strict=False)} == {5000}
    assert all(b.host_time_ns >= a.host_time_ns for a, b in zip(frames, frames[1:], strict=False))
    assert skin.latest() is not None


def test_calibration_gives_forces(skin: SerialSkin, device: SimulatedSkin) -> None:
    (frame,) = CalibratedSkin(skin, factory=device.model).wait_frames(1, timeout=5.0)
    assert frame.forces is not None
    np.testing.assert_allclose(frame.forces, constant_forces(), atol=0.03)
    assert frame.force_norms().argmax() == 14


def test_device_forces_payload() -> None:
    link = {"content": "counts+forces", "rate_hz": 100}
    with open_simulated_skin(constant_forces, noise_counts=0.0, link=link) as (skin, _):
        frames = skin.wait_frames(3, timeout=5.0)
        assert frames[1].device_time_us - frames[0].device_time_us == 10_000
        assert frames[0].forces is not None
        np.testing.assert_allclose(frames[0].forces, constant_forces(), atol=0.03)


def test_rate_beyond_the_link_is_refused() -> None:
    # 400 Hz of 303-byte frames needs 121 % of a 1 Mbaud link.
    with pytest.raises(ConfigError, match="rejected"):
        with open_simulated_skin(link={"rate_hz": 400}):
            pass


def test_listeners_raw_listeners_and_dead_modules() -> None:
    seen: list[SkinFrame] = []
    raw: list[tuple[int, bytes]] = []
    done = threading.Event()

    def on_frame(frame: SkinFrame) -> None:
        seen.append(frame)
        if len(seen) >= 5:
            done.set()

    with open_simulated_skin(constant_forces, dead_modules=(3, 30)) as (skin, _):
        skin.add_listener(on_frame)
        skin.add_raw_listener(lambda t, chunk: raw.append((t, chunk)))
        assert done.wait(5.0)
    assert all(f.status & STATUS_MODULE_FAULT for f in seen)
    assert all(not f.counts[3].any() and not f.counts[30].any() and f.counts[4].all() for f in seen)
    assert raw and all(isinstance(chunk, bytes) for _, chunk in raw)


def test_corrupted_and_dropped_frames_are_counted() -> None:
    with open_simulated_skin(constant_forces) as (skin, device):
        skin.wait_frames(3, timeout=5.0)
        device.corrupt_next(3)
        device.drop_next(4)
        skin.wait_frames(40, timeout=5.0)
        counters = skin.counters
        assert counters.resyncs == 3  # each corrupted frame was dropped up to its delimiter
        assert counters.crc_errors + counters.extra["malformed"] == 3
        assert counters.sequence_gaps == 7


@pytest.mark.parametrize("in_own_process", [False, True], ids=["device-thread", "device-process"])
def test_disconnect_reaches_the_caller_and_the_driver_resumes(in_own_process: bool) -> None:
    # The device in its own process takes its fault injection over a pipe: the same behaviour.
    link = {"timeout": 0.5, "backoff_initial": 0.02, "backoff_max": 0.1}
    source: Any = constant_forces
    if in_own_process:
        from drivers.sim.skin_process import ForceBoard

        source = ForceBoard()
        source.write(constant_forces(), np.eye(3))
    with open_simulated_skin(source, process=in_own_process, link=link) as (skin, device):
        assert isinstance(skin, SerialSkin)
        skin.wait_frames(5, timeout=5.0)
        device.disconnect()
        # The typed disconnect error, not the consumer's own timeout: it arrived within the configured timeout.
        with pytest.raises(DeviceDisconnected):
            for _ in skin.frames(timeout=link["timeout"]):
                pass
        with pytest.raises(DeviceTimeout):
            skin.wait_frames(1, timeout=0.2)  # the device is still away
        device.reconnect()
        frames = skin.wait_frames(5, timeout=5.0)
        assert len(frames) == 5
        assert skin.counters.reconnects == 1
        assert device.counters.reboots == 1
    if in_own_process:
        source.close()


def test_not_connected_errors() -> None:
    skin = make_skin(SkinConfig(type="serial", url="/nonexistent/tty"))
    with pytest.raises(DeviceNotConnected):
        skin.wait_frames(1, timeout=0.1)
    with pytest.raises(DeviceNotConnected, match="cannot open"):
        skin.connect()
    with pytest.raises(ConfigError):
        make_skin(SkinConfig(type="serial"))
    with pytest.raises(ConfigError, match="unknown skin type"):
        make_skin(SkinConfig(type="bogus"))  # type: ignore[arg-type]


def test_socket_url_and_remote_close() -> None:
    """pyserial's socket:// URL: a TCP peer streaming wire bytes (e.g. a ser2net bridge), then hanging up."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    counts = np.arange(144, dtype=np.uint16).reshape(36, 4)
    ready = threading.Event()

    def serve() -> None:
        connection, _ = server.accept()
        ready.wait(5.0)
        connection.sendall(b"".join(encode_sample(i, 5000 * i, 0, counts + i) for i in range(10)))
        connection.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    config = SkinConfig(type="serial", url=f"socket://127.0.0.1:{port}", handshake=False, timeout=1.0, backoff_initial=5.0)
    with make_skin(config) as skin:
        received: list[SkinFrame] = []
        iterator = skin.frames()
        ready.set()
        with pytest.raises(DeviceDisconnected):
            for frame in iterator:
                received.append(frame)
    thread.join(5.0)
    server.close()
    assert [f.sequence for f in received] == list(range(10))
    assert all(np.array_equal(f.counts, counts + f.sequence) for f in received)


@pytest.mark.slow
def test_sixty_seconds_over_the_pty_lose_no_frame() -> None:
    """12 000 frames: 60 s at the default 200 Hz, in real time.

    Not time-compressed on purpose: the link buffers a fixed number of bytes (the pty plus the
    simulated link's queue, about what a USB-serial stack holds in the kernel), so running the
    device faster would shrink the host stalls the link survives below the real link's.
    """
    n = 12_000
    with open_simulated_skin() as (skin, device):
        frames = skin.wait_frames(n, timeout=120.0)
        counters = skin.counters
        device_counters = device.counters
    # The simulation itself kept its schedule and the link's buffers never overflowed ...
    assert device_counters.overruns == 0 and device_counters.tx_overflows == 0, device_counters
    # ... and the driver delivered every frame, in order, evenly spaced in device time.
    sequences = np.array([f.sequence for f in frames])
    assert np.all(np.diff(sequences) % 65536 == 1)
    assert set(np.diff([f.device_time_us for f in frames]).tolist()) == {5000}
    assert counters.sequence_gaps == 0 and counters.crc_errors == 0


def test_reader_death_is_reported_to_every_later_call(monkeypatch: pytest.MonkeyPatch) -> None:
    with open_simulated_skin() as (skin, _):
        assert isinstance(skin, SerialSkin)
        skin.wait_frames(1, timeout=5.0)

        def broken_feed(data: bytes) -> list:  # type: ignore[type-arg]
            raise RuntimeError("decoder bug")

        monkeypatch.setattr(skin._decoder, "feed", broken_feed)
        with pytest.raises(DeviceError, match="reader thread died"):
            for _ in skin.frames(timeout=5.0):
                pass
        with pytest.raises(DeviceError, match="reader thread died"):
            skin.wait_frames(1, timeout=0.1)


def test_config_is_validated() -> None:
    for bad in ({"rate_hz": 0}, {"timeout": 0.0}, {"speed": -1.0}, {"content": "pressure"}):
        with pytest.raises(ConfigError):
            SkinConfig(type="serial", url="loop://", **bad)  # type: ignore[arg-type]


def test_loop_url_without_a_device_times_out_on_identify() -> None:
    # loop:// reflects the driver's own commands: nothing answers them, identify() must say so in time.
    with make_skin(SkinConfig(type="serial", url="loop://", handshake=False, timeout=0.2)) as skin:
        with pytest.raises(DeviceTimeout, match="IDENTIFY"):
            skin.identify()
        assert skin.counters.frames == 0
    with pytest.raises(DeviceTimeout):
        make_skin(SkinConfig(type="serial", url="loop://", timeout=0.2)).connect()  # handshake: no ACK comes back
