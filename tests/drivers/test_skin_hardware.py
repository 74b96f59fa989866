"""A real skin on the bench: run with VTAC_HARDWARE=1 and VTAC_SKIN_URL (serial) or VTAC_SKIN_CAN=interface:channel."""

from __future__ import annotations

import os

import pytest

from drivers.skin import SkinConfig, make_skin

pytestmark = pytest.mark.hardware


def hardware_config() -> SkinConfig:
    if url := os.environ.get("VTAC_SKIN_URL"):
        return SkinConfig(type="serial", url=url)
    if spec := os.environ.get("VTAC_SKIN_CAN"):
        interface, _, channel = spec.partition(":")
        return SkinConfig(type="can", interface=interface, channel=channel)
    pytest.skip("set VTAC_SKIN_URL or VTAC_SKIN_CAN to the skin under test")


def test_real_skin_identifies_and_streams_without_loss() -> None:
    with make_skin(hardware_config()) as skin:
        identity = skin.identify()
        assert identity.n_modules == 36 and identity.serial_number.startswith("SK-")
        frames = skin.wait_frames(200, timeout=10.0)
        assert all(frame.counts.shape == (36, 4) for frame in frames)
        assert skin.counters.sequence_gaps == 0 and skin.counters.crc_errors == 0
