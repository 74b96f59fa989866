"""The simulated skin device itself: its load profile, its sensor model, its firmware on the wire."""

from __future__ import annotations

import time

import numpy as np
import pytest
import serial

from drivers.errors import ConfigError, DeviceError
from drivers.sim.skin import SimulatedSkin
from drivers.sim.skin_forces import ScriptedLoad, no_load
from drivers.skin.codec import SerialStreamDecoder, encode_frame, parse_ack, parse_identity
from drivers.skin.frames import AckResult, MessageType, Packet, SkinSample


class ManualClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_scripted_load_presses_and_releases() -> None:
    clock = ManualClock()
    load = ScriptedLoad(peak_N=8.0, period_s=2.0, clock=clock)
    assert np.allclose(load(), 0.0)
    clock.t = 1.0  # the middle of a press
    forces = load()
    assert forces.shape == (36, 3)
    assert np.all(forces[:, 2] <= 0) and -forces[:, 2].sum() == pytest.approx(8.0)
    assert np.linalg.norm(forces[:, :2].sum(axis=0)) == pytest.approx(0.1 * 8.0)  # drag along the motion
    clock.t = 5.0
    assert np.argmax(-load()[:, 2]) != np.argmax(-forces[:, 2])  # the patch moved


def test_sample_noise_drift_and_dead_modules() -> None:
    quiet = SimulatedSkin(no_load, seed=4, noise_counts=0.0)
    counts, status, onboard = quiet.sample(0.0)
    assert np.array_equal(counts, quiet.model.force_to_counts(np.zeros((36, 3))))
    assert status == 0 and np.abs(onboard).max() < 0.05
    drifting = SimulatedSkin(no_load, seed=4, noise_counts=0.0, drift_counts=30.0, drift_period_s=600.0)
    assert np.abs(drifting.sample(150.0)[0].astype(int) - counts).max() > 20
    noisy = SimulatedSkin(no_load, seed=4, noise_counts=3.0)
    spread = np.std([noisy.sample(0.0)[0].astype(float) - counts for _ in range(200)])
    assert 2.5 < spread < 3.5
    dead = SimulatedSkin(no_load, seed=4, dead_modules=[2])
    counts, status, onboard = dead.sample(0.0)
    assert not counts[2].any() and counts[3].all() and status & 0x2 and not onboard[2].any()
    with pytest.raises(ConfigError):
        SimulatedSkin(dead_modules=[36])


def test_bad_force_source_is_a_device_error() -> None:
    device = SimulatedSkin(lambda: np.zeros(3))
    with pytest.raises(DeviceError, match="shape"):
        device.sample(0.0)


class WireHost:
    """The host end of the pty, speaking the protocol directly with the codec (no driver)."""

    def __init__(self, path: str) -> None:
        self.port = serial.serial_for_url(path, baudrate=1_000_000, timeout=0.05)
        self.decoder = SerialStreamDecoder()
        self.sequence = 0

    def send(self, msg_type: MessageType, payload: bytes = b"") -> None:
        self.sequence += 1
        self.port.write(encode_frame(int(msg_type), self.sequence, 0, payload))

    def read_until(self, predicate, timeout: float = 5.0) -> list[SkinSample | Packet]:  # type: ignore[no-untyped-def]
        seen: list[SkinSample | Packet] = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            seen.extend(self.decoder.feed(self.port.read(4096)))
            if predicate(seen):
                return seen
        raise AssertionError(f"condition not met; saw {len(seen)} messages")


def test_firmware_answers_commands_on_the_wire() -> None:
    device = SimulatedSkin(no_load, seed=1, autostart=False)
    host = WireHost(device.start_pty())
    try:
        host.send(MessageType.IDENTIFY)
        messages = host.read_until(lambda m: any(isinstance(x, Packet) and x.msg_type == MessageType.IDENTITY for x in m))
        assert not any(isinstance(x, SkinSample) for x in messages)  # no streaming before START
        identity = next(x for x in messages if isinstance(x, Packet) and x.msg_type == MessageType.IDENTITY)
        info = parse_identity(identity.payload)
        assert info.serial_number == 0x5C000001 and info.n_modules == 36 and info.rate_hz == 200

        def ack_of(command: MessageType) -> tuple[int, int]:
            messages = host.read_until(lambda m: any(isinstance(x, Packet) and x.msg_type == MessageType.ACK for x in m))
            packet = next(x for x in messages if isinstance(x, Packet) and x.msg_type == MessageType.ACK)
            assert packet.payload[0] == command
            return parse_ack(packet.payload)

        host.send(MessageType.SET_RATE, (500).to_bytes(2, "little"))
        assert ack_of(MessageType.SET_RATE)[1] == AckResult.BAD_ARGUMENT  # beyond the 1 Mbaud link
        host.send(MessageType.SET_RATE, (50).to_bytes(2, "little"))
        assert ack_of(MessageType.SET_RATE)[1] == AckResult.OK
        host.send(MessageType.START_STREAM, bytes([1]))
        samples = [x for x in host.read_until(lambda m: sum(isinstance(x, SkinSample) for x in m) >= 3)
                   if isinstance(x, SkinSample)]
        assert samples[1].device_time_us - samples[0].device_time_us == 20_000
        host.send(MessageType.STOP_STREAM)
        host.read_until(lambda m: any(isinstance(x, Packet) and x.msg_type == MessageType.ACK for x in m))
        host.port.reset_input_buffer()
        host.send(MessageType.IDENTIFY)
        after = host.read_until(lambda m: any(isinstance(x, Packet) for x in m))
        assert not any(isinstance(x, SkinSample) for x in after)
        assert device.counters.commands == 6
    finally:
        host.port.close()
        device.close()


@pytest.mark.parametrize(("options", "fragment"), [
    ({"seed": -5}, "seed"),
    ({"seed": 1.5}, "seed"),
    ({"noise_counts": -1.0}, "noise_counts"),
    ({"noise_counts": float("nan")}, "noise_counts"),
    ({"drift_counts": float("inf")}, "drift_counts"),
    ({"drift_period_s": 0.0}, "drift_period_s"),
    ({"rate_hz": -5}, "rate_hz"),
    ({"rate_hz": 1_000_000}, "rate_hz"),
    ({"clock_scale": float("nan")}, "clock_scale"),
])
def test_bad_device_parameters_are_config_errors(options: dict, fragment: str) -> None:
    with pytest.raises(ConfigError, match=fragment):
        SimulatedSkin(**options)


def test_a_power_up_rate_the_link_cannot_carry_is_refused() -> None:
    device = SimulatedSkin(rate_hz=1000)
    with pytest.raises(ConfigError, match="at most"):
        device.start_pty()
    assert device.tty_path is None  # nothing left running
