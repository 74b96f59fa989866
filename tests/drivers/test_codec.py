"""The skin's pure serial codec: COBS, CRC, frames, and the streaming decoder under corruption."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.errors import FrameError
from drivers.skin.codec import SerialStreamDecoder, decode_frame, encode_frame, encode_sample, identity_payload, parse_identity
from drivers.skin.frames import (
    MAX_ENCODED_SIZE,
    MessageType,
    Packet,
    SkinSample,
    StreamContent,
    cobs_decode,
    cobs_encode,
    crc16_ccitt,
    encoded_frame_size,
    serial_max_rate_hz,
)


def make_counts(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 4096, (36, 4), dtype=np.uint16)


def make_stream(n: int, first_sequence: int = 0, seed: int = 0) -> tuple[bytes, list[tuple[int, int]], list[np.ndarray]]:
    """``n`` COUNTS frames; returns the bytes, each frame's [start, end) span (delimiter included) and its counts."""
    parts, spans, counts = [], [], []
    position = 0
    for i in range(n):
        c = make_counts(seed + i)
        frame = encode_sample(first_sequence + i, 1000 * i, 0, c)
        parts.append(frame)
        spans.append((position, position + len(frame)))
        counts.append(c)
        position += len(frame)
    return b"".join(parts), spans, counts


def test_crc_is_ccitt_false() -> None:
    # The catalogue check value of CRC-16/CCITT-FALSE; XMODEM (init 0) would give 0x31C3.
    assert crc16_ccitt(b"123456789") == 0x29B1


@given(st.binary(max_size=1200))
def test_cobs_round_trip_has_no_zero(data: bytes) -> None:
    encoded = cobs_encode(data)
    assert b"\x00" not in encoded
    assert bytes(cobs_decode(encoded)) == data
    assert len(encoded) <= len(data) + len(data) // 254 + 1


def test_cobs_long_runs() -> None:
    for n in (253, 254, 255, 508, 600):
        data = bytes(range(1, 256)) * 3
        assert bytes(cobs_decode(cobs_encode(data[:n]))) == data[:n]
        assert bytes(cobs_decode(cobs_encode(data[:n] + b"\x00" + data[:n]))) == data[:n] + b"\x00" + data[:n]


def test_cobs_rejects_block_past_end() -> None:
    with pytest.raises(FrameError):
        cobs_decode(b"\x05ab")


@pytest.mark.parametrize("content", list(StreamContent))
def test_sample_round_trip(content: StreamContent) -> None:
    counts = make_counts(1)
    forces = np.random.default_rng(2).uniform(-10, 10, (36, 3))
    frame = encode_sample(65535, 2**32 - 1, 0x0003, counts, forces, content)
    assert frame.endswith(b"\x00") and b"\x00" not in frame[:-1]
    assert len(frame) <= encoded_frame_size(MessageType(int(content)))
    sample = decode_frame(frame[:-1])
    assert isinstance(sample, SkinSample)
    assert (sample.sequence, sample.device_time_us, sample.status) == (65535, 2**32 - 1, 3)
    if content != StreamContent.FORCES:
        assert sample.counts is not None and np.array_equal(sample.counts, counts)
    if content != StreamContent.COUNTS:
        assert sample.forces_mN is not None and np.array_equal(sample.forces_mN, np.rint(forces * 1000))


def test_identity_round_trip() -> None:
    frame = encode_frame(int(MessageType.IDENTITY), 7, 99, identity_payload(0x5C000001, (1, 2, 3), 36, 4, 200, 1))
    packet = decode_frame(frame[:-1])
    assert isinstance(packet, Packet)
    info = parse_identity(packet.payload)
    assert info.serial_number_text == "SK-5C000001" and info.firmware_text == "1.2.3" and info.rate_hz == 200


def test_rejects_wrong_version_and_length() -> None:
    good = encode_sample(1, 2, 0, make_counts(0))
    body = cobs_decode(good[:-1])
    body[0] = 2  # a future protocol version, CRC recomputed
    reframed = bytes(body[:-2]) + crc16_ccitt(bytes(body[:-2])).to_bytes(2, "big")
    with pytest.raises(FrameError, match="version"):
        decode_frame(cobs_encode(reframed))
    short = bytes(body[:-3]) + crc16_ccitt(bytes(body[:-3])).to_bytes(2, "big")
    with pytest.raises(FrameError, match="needs"):
        decode_frame(cobs_encode(short))


def test_link_budget_default_rate() -> None:
    # 300 decoded bytes -> at most 303 on the wire; 1 Mbaud 8N1 carries 100 000 bytes/s.
    assert encoded_frame_size(MessageType.COUNTS) == 303
    assert serial_max_rate_hz(1_000_000) == pytest.approx(330.03, abs=0.01)
    assert 200 * 303 * 10 / 1_000_000 < 0.61


def test_decoder_counts_gaps_and_wrap() -> None:
    frames = [encode_sample(s, 0, 0, make_counts(s)) for s in (65533, 65534, 65535, 0, 3, 4)]
    decoder = SerialStreamDecoder()
    out = decoder.feed(b"".join(frames))
    assert [m.sequence for m in out] == [65533, 65534, 65535, 0, 3, 4]
    assert decoder.counters.sequence_gaps == 2  # 1 and 2 are missing; the wrap is not a gap
    assert decoder.counters.sequence_resets == 0


def test_decoder_drops_endless_garbage_and_recovers() -> None:
    decoder = SerialStreamDecoder()
    garbage = b"\x01" * (3 * MAX_ENCODED_SIZE)
    for i in range(0, len(garbage), 100):
        assert decoder.feed(garbage[i : i + 100]) == []
    frame = encode_sample(9, 0, 0, make_counts(3))
    out = decoder.feed(b"\x00" + frame)
    assert [m.sequence for m in out] == [9]
    assert decoder.counters.resyncs == 1


def decode_in_chunks(data: bytes, cuts: list[int]) -> tuple[list[SkinSample | Packet], SerialStreamDecoder]:
    decoder = SerialStreamDecoder()
    out: list[SkinSample | Packet] = []
    previous = 0
    for cut in sorted({min(c, len(data)) for c in cuts}) + [len(data)]:
        out.extend(decoder.feed(data[previous:cut]))
        previous = cut
    return out, decoder


def assert_only_intact(out: list[SkinSample | Packet], spans: list[tuple[int, int]], counts: list[np.ndarray],
                       touched: set[int]) -> None:
    """Every decoded frame equals an original one, in order, and every untouched frame is there."""
    decoded = {}
    for message in out:
        assert isinstance(message, SkinSample)
        assert message.counts is not None
        assert np.array_equal(message.counts, counts[message.sequence]), "a corrupted frame was accepted"
        decoded[message.sequence] = message
    sequences = [m.sequence for m in out]
    assert sequences == sorted(sequences)
    missing = set(range(len(spans))) - set(decoded)
    assert missing <= touched, f"intact frames lost: {sorted(missing - touched)}"


def frames_touching(spans: list[tuple[int, int]], start: int, stop: int) -> set[int]:
    """Frames whose bytes [start, stop) overlap; a frame whose delimiter is hit also loses the next one."""
    touched = set()
    for i, (a, b) in enumerate(spans):
        if a < stop and start < b:
            touched.add(i)
            if start <= b - 1 < stop:  # the delimiter itself changed: the following frame merges with this one
                touched.add(i + 1)
    return touched


stream_settings = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@stream_settings
@given(st.binary(min_size=0, max_size=5000), st.lists(st.integers(0, 5000), max_size=8))
def test_random_bytes_never_raise_nor_decode(data: bytes, cuts: list[int]) -> None:
    out, decoder = decode_in_chunks(data, cuts)
    # A random segment passes COBS, exact length, CRC-16 and the version byte with probability far below 1e-9.
    assert out == []
    assert decoder.counters.frames == 0


@stream_settings
@given(st.data())
def test_bit_flips_are_rejected_and_neighbours_recovered(data: st.DataObject) -> None:
    stream, spans, counts = make_stream(6)
    n_flips = data.draw(st.integers(1, 3))
    positions = data.draw(st.lists(st.integers(0, len(stream) - 1), min_size=n_flips, max_size=n_flips, unique=True))
    flips = [(position, data.draw(st.integers(0, 7))) for position in positions]
    # Cuts just before and after delimiters too: a chunk that opens with the delimiter ending a dropped stretch is
    # a case of its own, and uniform cuts almost never land there.
    boundaries = [b - 1 for _, b in spans] + [b for _, b in spans]
    cut = st.one_of(st.integers(0, len(stream)), st.sampled_from(boundaries))
    cuts = data.draw(st.lists(cut, max_size=5))
    check_bit_flips(flips, cuts)


def check_bit_flips(flips: list[tuple[int, int]], cuts: list[int], n_frames: int = 6) -> None:
    """Flip ``(byte position, bit)`` pairs in ``make_stream(n_frames)``, decode in chunks, check only touched frames are lost."""
    stream, spans, counts = make_stream(n_frames)
    corrupted = bytearray(stream)
    touched: set[int] = set()
    for position, bit in flips:
        corrupted[position] ^= 1 << bit
        touched |= frames_touching(spans, position, position + 1)
    out, _ = decode_in_chunks(bytes(corrupted), cuts)
    assert_only_intact(out, spans, counts, touched)


def test_corrupted_last_delimiters_keep_earlier_frames() -> None:
    # Found by hypothesis: the delimiters of frames 4 and 5 flipped, so the stream ends in a 604-byte merged frame
    # with no delimiter after it. That tail is longer than any frame and is dropped, but frames 0-3 came in the
    # same chunk and must still decode.
    check_bit_flips([(1509, 0), (1811, 0)], [])


@pytest.mark.parametrize("cuts", [[], [302], [850], [302, 905], [400, 700, 905], [905, 906], list(range(1812))],
                         ids=["whole", "after-frame-0", "inside-merge", "merge-alone", "merge-in-pieces",
                              "delimiter-alone", "byte-by-byte"])
def test_corrupted_delimiter_mid_stream(cuts: list[int]) -> None:
    # Frame 1's delimiter (byte 603) flipped: frames 1 and 2 merge into 603 bytes, longer than any frame (519, a
    # COUNTS_FORCES frame), while the stream goes on. Only 1 and 2 may be lost, whether the merged bytes are dropped
    # as one oversized segment or as an undelimited tail over several chunks, before or after intact frames in the
    # same chunk, and whether or not a chunk opens with the delimiter that ends them.
    check_bit_flips([(603, 0)], cuts)


@stream_settings
@given(st.data())
def test_insertions_and_deletions_anywhere(data: st.DataObject) -> None:
    stream, spans, counts = make_stream(5)
    position = data.draw(st.integers(0, len(stream) - 1))
    if data.draw(st.booleans()):
        inserted = data.draw(st.binary(min_size=1, max_size=400))
        corrupted = stream[:position] + inserted + stream[position:]
        # The bytes go just before stream[position]: only the frame holding that byte is damaged (even when they
        # contain delimiters, which split it), the previous frame still ends with its own delimiter.
        touched = {i for i, (a, b) in enumerate(spans) if a <= position < b}
    else:
        length = data.draw(st.integers(1, 400))
        corrupted = stream[:position] + stream[position + length :]
        touched = frames_touching(spans, position, position + length)
    out, _ = decode_in_chunks(corrupted, data.draw(st.lists(st.integers(0, len(corrupted)), max_size=5)))
    assert_only_intact(out, spans, counts, touched)


@stream_settings
@given(st.data())
def test_truncations(data: st.DataObject) -> None:
    stream, spans, counts = make_stream(5)
    start = data.draw(st.integers(0, len(stream)))
    stop = data.draw(st.integers(start, len(stream)))
    out, _ = decode_in_chunks(stream[start:stop], data.draw(st.lists(st.integers(0, len(stream)), max_size=4)))
    touched = {i for i, (a, b) in enumerate(spans) if not (start <= a and b <= stop)}
    # A frame whose start was cut off merges with nothing: the cut is its own corruption.
    assert_only_intact(out, spans, counts, touched)
    complete = {i for i in range(len(spans)) if i not in touched}
    # The first complete frame after a cut in the middle of a frame needs its delimiter-led start: it still decodes.
    assert {m.sequence for m in out} == complete


def test_feeding_byte_by_byte_equals_feeding_all() -> None:
    stream, _, _ = make_stream(4)
    whole = SerialStreamDecoder().feed(stream)
    decoder = SerialStreamDecoder()
    single = [m for b in stream for m in decoder.feed(bytes([b]))]
    assert [m.sequence for m in single] == [m.sequence for m in whole] == [0, 1, 2, 3]
