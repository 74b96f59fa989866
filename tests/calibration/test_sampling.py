from __future__ import annotations

import numpy as np

from calibration.sampling import FrameClock


def test_frame_clock_never_takes_a_frame_sampled_before_the_change() -> None:
    """A device at 1 kHz whose clock runs 5x faster than the host's, delivered with bursty latency."""
    rng = np.random.default_rng(0)
    period_ns = 1_000_000
    sample_ns = 10**12 + np.arange(5000) * period_ns
    device_us = (np.arange(5000) * 5000).astype(np.int64)  # 5 ms of device time per 1 ms of host time
    latency = rng.uniform(0.1e6, 0.6e6, 5000)
    latency[rng.choice(5000, 60, replace=False)] += rng.uniform(2e6, 30e6, 60)  # a starved reader: late bursts
    host_ns = np.maximum.accumulate(sample_ns + latency).astype(np.int64)
    clock = FrameClock()
    wrong = 0
    for i in range(5000):
        clock.observe(int(device_us[i]), int(host_ns[i]))
        if i > 100 and i % 13 == 0:
            change_ns = int(host_ns[i]) - 3 * period_ns  # a load applied 3 ms before this frame arrived
            accepted = clock.sampled_ns(int(device_us[i])) > change_ns + 2 * clock.period_ns + 0.002e9
            wrong += int(accepted and sample_ns[i] <= change_ns)
    assert wrong == 0
    assert abs(clock.scale - 200.0) < 1.0  # ns of host time per device microsecond
    assert abs(clock.period_ns - period_ns) < 0.01 * period_ns
