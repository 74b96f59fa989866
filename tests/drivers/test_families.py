"""The device families' shape: registered configurations, abstract bases, typed errors, one CAN byte form."""

from __future__ import annotations

import base64
import threading

import can
import pytest

from drivers.arm.base import ArmBase
from drivers.arm.config import ArmConfig, FriArmConfig, make_arm
from drivers.camera.base import CameraBase
from drivers.camera.config import CameraConfig, FileCameraConfig
from drivers.device import Device
from drivers.errors import (
    ArmError,
    ArmFault,
    ArmTimeout,
    ConfigError,
    DeviceDisconnected,
    DeviceError,
    DeviceTimeout,
    MotionAborted,
    SkinDisconnected,
    SkinError,
    SkinReplayMismatch,
    SkinTimeout,
)
from drivers.skin import CanSkinConfig, ReplaySkinConfig, SerialSkinConfig, SkinConfig, make_skin
from drivers.skin.base import Skin
from drivers.skin.record import can_message_from_bytes, can_message_to_bytes
from drivers.skin.replay import ReplaySkin
from drivers.skin.stream import StreamingSkin
from tests.drivers.test_skin_replay import synthetic_chunks


def test_a_configuration_by_type_name_is_the_backend_class() -> None:
    assert isinstance(SkinConfig(type="serial", url="loop://"), SerialSkinConfig)
    assert isinstance(SkinConfig(url="loop://"), SerialSkinConfig)  # serial unless told
    assert SkinConfig(type="can", interface="virtual", channel="x") == CanSkinConfig(interface="virtual", channel="x")
    assert SkinConfig(type="replay", path="a.vtskin").type == "replay"
    assert isinstance(ArmConfig(type="fri", fri_port=0), FriArmConfig) and ArmConfig().type == "fri"
    assert CameraConfig(type="files", path="clouds") == FileCameraConfig(path="clouds")
    with pytest.raises(ConfigError, match="serial skins have no bitrate"):
        SkinConfig(type="serial", url="loop://", bitrate=1_000_000)
    with pytest.raises(ConfigError, match="unknown skin type"):
        SkinConfig(type="sim")
    with pytest.raises(ConfigError, match="unknown arm type"):
        ArmConfig(type="sim")
    with pytest.raises(ConfigError, match="configuration of 'serial'"):
        SerialSkinConfig(type="can")  # type: ignore[call-arg]


def test_only_a_replay_takes_a_source_or_a_clock() -> None:
    with pytest.raises(ConfigError, match="for replay skins"):
        make_skin(SerialSkinConfig(url="loop://"), source=[])
    replay = make_skin(ReplaySkinConfig(transport="serial"), source=list(synthetic_chunks(3)))
    assert isinstance(replay, ReplaySkin)
    assert make_arm(FriArmConfig(fri_port=0)).limits is not None


def test_backends_derive_from_their_family_base() -> None:
    from drivers.arm.fri.client import FriArm
    from drivers.sim.arm import SimArm
    from drivers.sim.arm_process import SimArmProcess
    from drivers.skin.can_skin import CanSkin
    from drivers.skin.serial_skin import SerialSkin
    from exploration.armlog import RecordingArm, ReplayArm

    for arm in (FriArm, SimArm, SimArmProcess, RecordingArm, ReplayArm):
        assert issubclass(arm, ArmBase) and not arm.__abstractmethods__
    from drivers.camera.files import FileCamera
    from drivers.sim.camera import SimCamera

    for camera in (FileCamera, SimCamera):
        assert issubclass(camera, CameraBase) and not camera.__abstractmethods__
    for skin in (SerialSkin, CanSkin, ReplaySkin):
        assert issubclass(skin, StreamingSkin) and not skin.__abstractmethods__
    with pytest.raises(TypeError):
        StreamingSkin(0.5)  # type: ignore[abstract]
    with pytest.raises(TypeError):
        ArmBase()  # type: ignore[abstract]
    replay = ReplaySkin([], "serial")
    assert isinstance(replay, Skin) and callable(replay.add_raw_listener)
    assert all(issubclass(base, Device) for base in (ArmBase, CameraBase, StreamingSkin))


def test_a_device_closes_when_its_block_raises() -> None:
    calls: list[str] = []

    class Probe(Device):
        def connect(self) -> None:
            calls.append("connect")

        def close(self) -> None:
            calls.append("close")

    with pytest.raises(RuntimeError), Probe() as probe:
        assert isinstance(probe, Probe)
        raise RuntimeError("inside the block")
    assert calls == ["connect", "close"]


def test_each_family_has_registries_of_its_own() -> None:
    assert (SkinConfig.family, ArmConfig.family, CameraConfig.family) == ("skin", "arm", "camera")
    assert set(SkinConfig.configs) == {"serial", "can", "replay"} and set(ArmConfig.configs) == {"fri"}
    assert set(CameraConfig.configs) == {"files"} and CameraConfig.backends["files"].startswith("drivers.camera.files:")
    assert "configs" not in vars(FriArmConfig)  # a backend's class shares its family's registries


def test_errors_say_their_family_and_their_kind() -> None:
    assert issubclass(SkinTimeout, SkinError) and issubclass(SkinTimeout, DeviceTimeout)
    assert issubclass(SkinDisconnected, DeviceDisconnected) and issubclass(SkinDisconnected, SkinError)
    assert issubclass(ArmTimeout, ArmError) and issubclass(ArmTimeout, DeviceTimeout)
    assert issubclass(MotionAborted, ArmError) and issubclass(ArmFault, ArmError)
    assert not issubclass(SkinError, ArmError) and issubclass(SkinError, DeviceError)


def test_the_can_byte_form_is_the_session_files() -> None:
    # id 0x123 (u32 LE), flags 0, data 01 02: the bytes every session file's /skin/raw holds, base64.
    stored = base64.b64decode("IwEAAAABAg==")
    message = can_message_from_bytes(stored, 2_000_000_000)
    assert message.arbitration_id == 0x123 and bytes(message.data) == b"\x01\x02" and message.timestamp == 2.0
    assert can_message_to_bytes(message) == stored
    flags = can.Message(arbitration_id=7, is_extended_id=True, is_error_frame=True, data=b"")
    assert can_message_to_bytes(flags) == b"\x07\x00\x00\x00\x03"
    remote = can.Message(arbitration_id=7, is_extended_id=False, is_remote_frame=True, dlc=0)
    assert can_message_to_bytes(remote)[4] == 4 and can_message_from_bytes(can_message_to_bytes(remote)).is_remote_frame


def test_a_replay_serves_recorded_acquisitions_by_their_keys() -> None:
    chunks = list(synthetic_chunks(6))
    with ReplaySkin(chunks, "serial") as plain:
        frames = list(plain.frames())
    keys = [(f.sequence, f.device_time_us) for f in frames]
    seen = []
    skin = ReplaySkin(chunks, "serial", acquisitions=[keys[1:3], keys[4:5]])
    skin.add_listener(seen.append)
    with skin:
        assert skin.remaining == 2
        first = skin.wait_frames(2, timeout=0.0)
        assert [(f.sequence, f.device_time_us) for f in first] == keys[1:3]
        assert skin.latest() is first[-1] and seen == first
        with pytest.raises(SkinReplayMismatch, match="averaged 1"):
            skin.wait_frames(3, timeout=0.0)
        assert skin.wait_frames(1, timeout=0.0)[0].sequence == keys[4][0]
        with pytest.raises(SkinReplayMismatch, match="after the last"):
            skin.wait_frames(1, timeout=0.0)


def test_a_removed_raw_listener_is_not_running_once_removal_returns() -> None:
    # A session removes its recording hook and closes its file right after: a call still in progress on the
    # reader thread would write into a closed file (seen as "skin raw listener failed" on SIGTERM).
    entered, release, removed = threading.Event(), threading.Event(), threading.Event()
    calls: list[int] = []

    def slow_listener(host_time_ns: int, chunk: object) -> None:
        calls.append(host_time_ns)
        entered.set()
        release.wait(5.0)

    skin = ReplaySkin(list(synthetic_chunks(20)), "serial")  # pulled: the consumer's thread emits the raw chunks
    skin.add_raw_listener(slow_listener)
    with skin:
        consumer = threading.Thread(target=lambda: skin.wait_frames(20, timeout=10.0))
        consumer.start()
        assert entered.wait(5.0)
        remover = threading.Thread(target=lambda: (skin.remove_raw_listener(slow_listener), removed.set()))
        remover.start()
        assert not removed.wait(0.2)  # the call in progress holds the removal
        release.set()
        assert removed.wait(5.0)
        seen = len(calls)
        remover.join()
        consumer.join(10.0)
    assert seen == 1 and len(calls) == 1  # never called again after the removal returned
