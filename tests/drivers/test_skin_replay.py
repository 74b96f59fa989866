"""Recording the raw skin stream and replaying it through the same decoders: identical frames."""

from __future__ import annotations

import itertools
import os
import threading
from pathlib import Path

import numpy as np
import pytest

from drivers.errors import ConfigError, DeviceError, EndOfStream
from drivers.sim.skin_driver import open_simulated_skin
from drivers.skin import SkinConfig, SkinFrame, make_skin
from drivers.skin.base import Skin
from drivers.skin.codec import encode_sample
from drivers.skin.record import (
    CanLogWriter,
    SerialRawWriter,
    can_message_from_bytes,
    can_message_to_bytes,
    read_raw_metadata,
    read_raw_serial,
)
from drivers.skin.replay import ReplaySkin

_channels = itertools.count()


class FakeClock:
    """Advances only when slept on: paced replays run instantly and report what they waited."""

    def __init__(self) -> None:
        self.now_ns = 1_000_000_000
        self.sleeps: list[float] = []

    def monotonic_ns(self) -> int:
        return self.now_ns

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now_ns += int(seconds * 1e9)


def same_frames(a: list[SkinFrame], b: list[SkinFrame]) -> bool:
    return len(a) == len(b) and all(
        (x.sequence, x.device_time_us, x.host_time_ns, x.status) == (y.sequence, y.device_time_us, y.host_time_ns, y.status)
        and np.array_equal(x.counts, y.counts)
        for x, y in zip(a, b, strict=True)
    )


def record_live(transport: str, writer: SerialRawWriter | CanLogWriter, n: int) -> list[SkinFrame]:
    """Frames a live (simulated) skin produced while ``writer`` recorded its raw stream."""
    frames: list[SkinFrame] = []
    enough = threading.Event()

    def keep(frame: SkinFrame) -> None:
        if not enough.is_set():
            frames.append(frame)
            if len(frames) >= n:
                enough.set()

    link = {"channel": f"replay-{os.getpid()}-{next(_channels)}"} if transport == "can" else {}
    with open_simulated_skin(transport=transport, link=link) as (skin, _):
        skin.add_raw_listener(writer)
        skin.add_listener(keep)
        assert enough.wait(10.0)
        skin.remove_listener(keep)
        skin.remove_raw_listener(writer)
    writer.close()
    return frames


def test_serial_recording_replays_identical_frames(tmp_path: Path) -> None:
    path = tmp_path / "skin.vtskin"
    writer = SerialRawWriter(path, {"identity": {"serial_number": "SK-5C000000", "firmware_version": "1.0.0", "n_modules": 36}})
    live = record_live("pty", writer, 30)
    assert read_raw_metadata(path)["transport"] == "serial"
    with make_skin(SkinConfig(type="replay", path=str(path))) as replay:
        assert isinstance(replay, Skin)
        replayed = list(replay.frames())
        assert replay.identify().serial_number == "SK-5C000000"
    # The live list starts at the first frame after the listener was attached and stops at n; the recording
    # holds every chunk the raw listener saw, which may include a few frames on either side.
    start = next(i for i, f in enumerate(replayed) if f.sequence == live[0].sequence)
    assert same_frames(replayed[start : start + len(live)], live)


@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_can_log_replays_identical_frames(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"skin{suffix}"
    live = record_live("can", CanLogWriter(path), 10)
    with make_skin(SkinConfig(type="replay", path=str(path))) as replay:
        replayed = list(replay.frames())
        counters = replay.counters
    start = next(i for i, f in enumerate(replayed) if f.sequence == live[0].sequence)
    if suffix == ".log":
        assert same_frames(replayed[start : start + len(live)], live)  # candump keeps microseconds: exact
    else:
        # BLF keeps a monotonic clock's times relative to its first message (its start time must be a wall-clock
        # date): everything else is identical, and host times keep their spacing.
        window = replayed[start : start + len(live)]
        offset = window[0].host_time_ns - live[0].host_time_ns
        for x, y in zip(window, live, strict=True):
            assert (x.sequence, x.device_time_us) == (y.sequence, y.device_time_us) and np.array_equal(x.counts, y.counts)
            assert abs(x.host_time_ns - y.host_time_ns - offset) <= 10_000
    assert counters.sequence_gaps == 0


def synthetic_chunks(n: int, spacing_ns: int = 5_000_000) -> list[tuple[int, bytes]]:
    counts = np.arange(144, dtype=np.uint16).reshape(36, 4)
    return [(10**9 + i * spacing_ns, encode_sample(i, 5000 * i, 0, counts + i)) for i in range(n)]


def test_paced_replay_waits_the_recorded_intervals_on_its_clock() -> None:
    clock = FakeClock()
    chunks = synthetic_chunks(21)
    skin = make_skin(SkinConfig(type="replay", pace=True, speed=2.0, transport="serial"), source=chunks, clock=clock)
    with skin:
        frames = skin.wait_frames(21, timeout=1.0)
        with pytest.raises(EndOfStream):
            skin.wait_frames(1, timeout=1.0)
    assert [f.sequence for f in frames] == list(range(21))
    assert [f.host_time_ns for f in frames] == [t for t, _ in chunks]
    assert sum(clock.sleeps) == pytest.approx(20 * 0.005 / 2.0)
    assert all(s == pytest.approx(0.0025) for s in clock.sleeps)


def test_unpaced_replay_never_sleeps_and_feeds_listeners() -> None:
    clock = FakeClock()
    seen: list[int] = []
    skin = ReplaySkin(synthetic_chunks(8), "serial", clock=clock)
    skin.add_listener(lambda f: seen.append(f.sequence))
    with skin:
        assert skin.play() == 8
    assert seen == list(range(8)) and clock.sleeps == []
    with pytest.raises(DeviceError, match="no skin identity"):
        skin.identify()


def test_replay_of_session_chunks_split_anywhere() -> None:
    # A session file may store the chunks as read; the decoder must not care where they were cut.
    stream = b"".join(chunk for _, chunk in synthetic_chunks(6))
    pieces = [(10**9 + i, stream[i : i + 97]) for i in range(0, len(stream), 97)]
    with ReplaySkin(pieces, "serial") as skin:
        frames = list(skin.frames())
    assert [f.sequence for f in frames] == list(range(6))


def test_can_messages_survive_the_session_byte_form(tmp_path: Path) -> None:
    chunks: list[tuple[int, bytes]] = []
    live: list[SkinFrame] = []
    with open_simulated_skin(transport="can", link={"channel": f"replay-{os.getpid()}-{next(_channels)}"}) as (skin, _):
        skin.add_raw_listener(lambda t, message: chunks.append((t, can_message_to_bytes(message))))
        live = skin.wait_frames(5, timeout=5.0)
    first = can_message_from_bytes(chunks[0][1])
    assert not first.is_extended_id and can_message_to_bytes(first) == chunks[0][1]
    with make_skin(SkinConfig(type="replay", transport="can"), source=chunks) as replay:
        replayed = list(replay.frames())
    start = next(i for i, f in enumerate(replayed) if f.sequence == live[0].sequence)
    assert same_frames(replayed[start : start + 5], live)


def test_bad_recordings(tmp_path: Path) -> None:
    bogus = tmp_path / "x.vtskin"
    bogus.write_bytes(b"not a recording")
    with pytest.raises(ConfigError):
        list(read_raw_serial(bogus))
    with pytest.raises(ConfigError):
        make_skin(SkinConfig(type="replay"))
    truncated = tmp_path / "t.vtskin"
    writer = SerialRawWriter(truncated)
    for t, chunk in synthetic_chunks(3):
        writer(t, chunk)
    writer.close()
    truncated.write_bytes(truncated.read_bytes()[:-10])  # a crash in the middle of the last record
    assert len(list(read_raw_serial(truncated))) == 2
