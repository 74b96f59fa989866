"""Skin decoding throughput on one core, beside what the links can physically carry.

Run by hand: ``.venv/bin/python bench/skin_decode.py [--frames N]``. Prints, for both
transports, frames decoded per second by the streaming decoders (and with the driver's
SkinFrame construction), the same for a textbook byte-at-a-time serial decoder measured
in the same run as a reference, and the ratio to the link's maximum frame rate at the
default bitrate. Targets: >= 50 000 serial frames/s, >= 20 000 CAN module frames/s.
"""

from __future__ import annotations

import argparse
import binascii
import time

import can
import numpy as np
from _figures import figure

from drivers.skin.base import SkinIdentity
from drivers.skin.can_codec import CanCycleDecoder, encode_can_cycle
from drivers.skin.codec import SerialStreamDecoder, encode_sample
from drivers.skin.frames import (
    CAN_FRAME_BITS_NOMINAL,
    CAN_FRAME_BITS_WORST,
    DEFAULT_BAUDRATE,
    DEFAULT_CAN_BITRATE,
    MessageType,
    SkinSample,
    encoded_frame_size,
    serial_max_rate_hz,
)
from drivers.skin.optics import OptoelectronicModel
from drivers.skin.stream import StreamingSkin


def realistic_counts(n: int, seed: int = 0) -> list[np.ndarray]:
    """Counts of a pressed skin with noise, as the simulated device makes them."""
    model = OptoelectronicModel.from_seed(seed)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        forces = np.zeros((36, 3))
        forces[:, 2] = -rng.uniform(0, 6, 36) * (rng.random(36) < 0.3)
        counts = model.force_to_counts(forces, quantize=False) + rng.normal(0, 2, (36, 4))
        out.append(np.clip(np.rint(counts), 0, 4095).astype(np.uint16))
    return out


def reference_decode(stream: bytes) -> int:
    """Byte-at-a-time COBS state machine + CRC check: the usual embedded-style decoder, for comparison."""
    frames = 0
    out = bytearray()
    code = 0
    remaining = 0
    for byte in stream:
        if byte == 0:
            if out and remaining == 0 and binascii.crc_hqx(bytes(out), 0xFFFF) == 0:
                frames += 1
            out.clear()
            remaining = code = 0
        elif remaining == 0:
            if code and code != 0xFF:
                out.append(0)  # the zero the previous block stood for
            code = byte
            remaining = byte - 1
        else:
            out.append(byte)
            remaining -= 1
    return frames


def best_of(runs: int, fn) -> float:  # type: ignore[no-untyped-def]
    best = float("inf")
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


class _Sink(StreamingSkin):
    """Only the frame construction and publication of the drivers (no thread, no I/O)."""

    def __init__(self) -> None:
        super().__init__(timeout=1.0)
        self._connected = True

    def connect(self) -> None:  # no link: the frames are published by the benchmark
        self._connected = True

    def close(self) -> None:
        self._connected = False

    def identify(self) -> SkinIdentity:
        return SkinIdentity("SK-BENCH", "bench", 36)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    n = args.frames
    counts = realistic_counts(min(n, 2000))

    # ------------------------------------------------------------------------------- serial
    stream = b"".join(encode_sample(i, 5000 * i, 0, counts[i % len(counts)]) for i in range(n))
    chunks = [stream[i : i + 4096] for i in range(0, len(stream), 4096)]

    def decode_serial() -> None:
        decoder = SerialStreamDecoder()
        total = 0
        for chunk in chunks:
            total += len(decoder.feed(chunk))
        assert total == n, total

    def decode_serial_to_frames() -> None:
        decoder = SerialStreamDecoder()
        sink = _Sink()
        for chunk in chunks:
            for message in decoder.feed(chunk):
                assert isinstance(message, SkinSample)
                sink._publish(message, 0)

    t_serial = best_of(args.runs, decode_serial)
    t_serial_frames = best_of(args.runs, decode_serial_to_frames)
    reference_n = min(n, 2000)
    reference_stream = stream[: sum(len(encode_sample(i, 5000 * i, 0, counts[i % len(counts)])) for i in range(reference_n))]
    t_reference = best_of(1, lambda: reference_decode(reference_stream)) * n / reference_n
    assert reference_decode(reference_stream) == reference_n
    serial_link = serial_max_rate_hz(DEFAULT_BAUDRATE)

    # ---------------------------------------------------------------------------------- CAN
    cycles = max(n // 36, 1)
    can_frames = [f for i in range(cycles) for f in encode_can_cycle(i, 10_000 * i, 0, counts[i % len(counts)])]
    messages = [can.Message(arbitration_id=a, data=d, is_extended_id=False) for a, d in can_frames]
    module_frames = cycles * 36

    def decode_can_tuples() -> None:
        decoder = CanCycleDecoder()
        feed = decoder.feed
        for arbitration_id, data in can_frames:
            feed(arbitration_id, data)
        assert decoder.counters.frames == cycles

    def decode_can_messages() -> None:
        decoder = CanCycleDecoder()
        sink = _Sink()
        for m in messages:
            result = decoder.feed(m.arbitration_id, m.data, is_extended_id=m.is_extended_id,
                                  is_error_frame=m.is_error_frame, is_remote_frame=m.is_remote_frame)
            if result is not None:
                assert isinstance(result, SkinSample)
                sink._publish(result, 0)
        assert decoder.counters.frames == cycles

    t_can = best_of(args.runs, decode_can_tuples)
    t_can_messages = best_of(args.runs, decode_can_messages)
    can_link_nominal = DEFAULT_CAN_BITRATE / CAN_FRAME_BITS_NOMINAL
    can_link_worst = DEFAULT_CAN_BITRATE / CAN_FRAME_BITS_WORST

    frame_bytes = encoded_frame_size(MessageType.COUNTS)
    print(f"serial: {n} COUNTS frames ({len(stream) / n:.1f} bytes each on the wire, at most {frame_bytes}), 4 KiB chunks")
    print(f"  streaming decoder          {n / t_serial:12,.0f} frames/s   ({len(stream) / t_serial / 1e6:.1f} MB/s)")
    print(f"  decoder + SkinFrame        {n / t_serial_frames:12,.0f} frames/s")
    print(f"  byte-at-a-time reference   {n / t_reference:12,.0f} frames/s   "
          f"(streaming decoder is {t_reference / t_serial:.1f}x faster)")
    print(f"  1 Mbaud link maximum       {serial_link:12,.0f} frames/s   "
          f"(decoder is {n / t_serial / serial_link:,.0f}x the link)")
    print(f"CAN: {cycles} cycles = {module_frames} module frames + {cycles} sync frames")
    print(f"  cycle decoder              {module_frames / t_can:12,.0f} module frames/s ({cycles / t_can:,.0f} samples/s)")
    print(f"  can.Message + SkinFrame    {module_frames / t_can_messages:12,.0f} module frames/s")
    print(f"  1 Mbit/s bus maximum       {can_link_nominal:12,.0f} frames/s unstuffed, {can_link_worst:,.0f} worst case "
          f"(decoder is {module_frames / t_can / can_link_nominal:,.1f}x the bus)")
    print(f"targets: serial >= 50 000 frames/s: {'met' if n / t_serial >= 50_000 else 'NOT met'}; "
          f"CAN >= 20 000 module frames/s: {'met' if module_frames / t_can >= 20_000 else 'NOT met'}")
    figure("skin_decode", "serial decoding", n / t_serial, "frames/s", target=">= 50 000",
           reference=n / t_reference, reference_name="byte-at-a-time decoder")
    figure("skin_decode", "serial decoding / 1 Mbaud link maximum", n / t_serial / serial_link, "x")
    figure("skin_decode", "CAN decoding", module_frames / t_can, "module frames/s", target=">= 20 000",
           reference=can_link_nominal, reference_name="1 Mbit/s bus maximum")


if __name__ == "__main__":
    main()
