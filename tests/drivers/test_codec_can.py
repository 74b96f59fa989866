"""The skin's CAN codec: cycle assembly, robustness to lost/reordered/stray frames, the DBC."""

from __future__ import annotations

from importlib import resources

import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.skin.can_codec import (
    CAN_MODULE_BASE_ID,
    CAN_RESPONSE_ID,
    CAN_SYNC_ID,
    CanCycleDecoder,
    decode_can_frames,
    decode_can_response,
    encode_can_ack,
    encode_can_cycle,
    encode_can_identity,
)
from drivers.skin.frames import STATUS_MODULE_FAULT, STATUS_SATURATED, MessageType, Packet, can_bus_load


def counts_for(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(1, 4095, (36, 4), dtype=np.uint16)


def cycles(n: int, first: int = 0) -> tuple[list[list[tuple[int, bytes]]], list[np.ndarray]]:
    counts = [counts_for(first + i) for i in range(n)]
    return [encode_can_cycle(first + i, 10_000 * i, 0, counts[i]) for i in range(n)], counts


def test_cycle_round_trip_and_wrap() -> None:
    frames, counts = cycles(4, first=65534)
    samples = decode_can_frames([f for cycle in frames for f in cycle])
    assert [s.sequence for s in samples] == [65534, 65535, 0, 1]
    for sample, expected in zip(samples, counts, strict=True):
        assert sample.counts is not None and np.array_equal(sample.counts, expected)
    assert samples[1].device_time_us == 10_000


def test_missing_module_drops_only_its_cycle() -> None:
    frames, counts = cycles(3)
    del frames[1][7]
    decoder = CanCycleDecoder()
    samples = decode_can_frames([f for cycle in frames for f in cycle], decoder)
    assert [s.sequence for s in samples] == [0, 2]
    assert decoder.counters.incomplete_cycles == 1 and decoder.counters.sequence_gaps == 1


def test_module_frames_in_any_order_and_strays_ignored() -> None:
    frames, counts = cycles(2)
    rng = np.random.default_rng(0)
    first = frames[0][:1] + [frames[0][1 + i] for i in rng.permutation(36)]
    stray = (CAN_MODULE_BASE_ID + 3, frames[1][4][1])  # a frame of cycle 1 inside cycle 0
    decoder = CanCycleDecoder()
    samples = decode_can_frames([first[0], stray, *first[1:], (0x7FF, b"\x01"), *frames[1]], decoder)
    assert [s.sequence for s in samples] == [0, 1]
    assert all(np.array_equal(s.counts, c) for s, c in zip(samples, counts, strict=True))  # type: ignore[arg-type]
    assert decoder.counters.stray_module_frames == 1 and decoder.counters.foreign_frames == 1


def test_module_status_reaches_sample_status() -> None:
    counts = counts_for(1)
    counts[5, 2] = 4095
    faults = [i == 9 for i in range(36)]
    (sample,) = decode_can_frames(encode_can_cycle(3, 0, 0, counts, faults))
    assert sample.status & STATUS_SATURATED and sample.status & STATUS_MODULE_FAULT


def test_responses() -> None:
    decoder = CanCycleDecoder()
    packet = decoder.feed(CAN_RESPONSE_ID, encode_can_identity(0x5C000002, (1, 0, 4)))
    assert isinstance(packet, Packet) and packet.msg_type == MessageType.IDENTITY
    kind, info = decode_can_response(packet.payload)
    assert not isinstance(info, tuple) and info.serial_number_text == "SK-5C000002" and info.firmware == (1, 0, 4)
    assert decode_can_response(encode_can_ack(0x82, 1)) == (MessageType.ACK, (0x82, 1))


@settings(max_examples=100, deadline=None)
@given(st.data())
def test_lost_duplicated_and_garbage_frames_never_corrupt_a_sample(data: st.DataObject) -> None:
    frames, counts = cycles(5)
    flat = [(i, f) for i, cycle in enumerate(frames) for f in cycle]
    damaged: set[int] = set()
    for _ in range(data.draw(st.integers(1, 6))):
        k = data.draw(st.integers(0, len(flat) - 1))
        action = data.draw(st.sampled_from(["drop", "duplicate", "garbage", "truncate"]))
        cycle, (arbitration_id, payload) = flat[k]
        if action == "drop":
            flat.pop(k)
            damaged.add(cycle)
            if arbitration_id == CAN_SYNC_ID and cycle > 0:
                damaged.add(cycle - 1)  # its modules now look like strays of the previous, incomplete cycle
        elif action == "duplicate":
            flat.insert(k, flat[k])
        elif action == "truncate":
            flat[k] = (cycle, (arbitration_id, payload[: data.draw(st.integers(0, 7))]))
            damaged.add(cycle)
            if arbitration_id == CAN_SYNC_ID and cycle > 0:
                damaged.add(cycle - 1)
        else:
            junk = data.draw(st.binary(min_size=0, max_size=8))
            flat.insert(k, (cycle, (data.draw(st.sampled_from([0x000, 0x7FF, CAN_RESPONSE_ID, 0x3FF])), junk)))
    decoder = CanCycleDecoder()
    samples = decode_can_frames([f for _, f in flat], decoder)
    for sample in samples:
        assert sample.counts is not None and np.array_equal(sample.counts, counts[sample.sequence])
    assert {s.sequence for s in samples} >= set(range(5)) - damaged


def test_bus_load_arithmetic() -> None:
    # 37 frames per sample, 135 bits each with worst-case stuffing: 100 Hz is 50 % of 1 Mbit/s, 120 Hz about 60 %.
    assert can_bus_load(100) == pytest.approx(0.4995)
    assert can_bus_load(100, worst_case=False) == pytest.approx(0.4107)
    assert can_bus_load(120) < 0.6 < can_bus_load(125)


def test_dbc_loads_and_decodes_encoder_frames() -> None:
    path = resources.files("drivers.skin").joinpath("skin.dbc")
    db = cantools.database.load_file(str(path))
    counts = counts_for(4)
    frames = encode_can_cycle(513, 987_654, 0x0004, counts)
    sync = db.decode_message(frames[0][0], frames[0][1])
    assert sync == {"Sequence": 513, "DeviceTime": 987_654, "Status": 4}
    for i, (arbitration_id, payload) in enumerate(frames[1:]):
        message = db.get_message_by_frame_id(arbitration_id)
        assert message.name == f"SkinModule{i:02d}"
        signals = message.decode(payload)
        assert [signals[f"Count{j}"] for j in range(4)] == counts[i].tolist()
        assert signals["SequenceLow"] == 513 & 0xFF
    identity = db.decode_message(CAN_RESPONSE_ID, encode_can_identity(0x5C000003, (2, 1, 0)), decode_choices=False)
    assert identity["SerialNumber"] == 0x5C000003 and identity["FirmwareMajor"] == 2
    # and the DBC's encoder produces what the skin sends
    encoded = db.encode_message(CAN_MODULE_BASE_ID + 7, {f"Count{j}": int(counts[7, j]) for j in range(4)}
                                | {"SequenceLow": 513 & 0xFF, "ModuleStatus": 0})
    assert bytes(encoded) == frames[8][1]
