"""The skin's link set up as users know it: baud rate, pyserial URLs, CAN bit rates, CAN FD, python-can contexts."""

from __future__ import annotations

import itertools
import json
import os
import termios
from pathlib import Path

import pytest

from drivers.errors import ConfigError
from drivers.sim.skin import SimulatedSkin
from drivers.sim.skin_driver import open_simulated_skin
from drivers.skin import SkinConfig, make_skin
from drivers.skin.serial_skin import SerialSkin
from vtac.cli import main

_channels = itertools.count()


def channel() -> str:
    return f"test-link-{os.getpid()}-{next(_channels)}"


@pytest.fixture
def can_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A home directory of this test's own: python-can reads ~/can.conf, ~/.can and ~/.canrc from it."""
    monkeypatch.setenv("HOME", str(tmp_path))
    return tmp_path


def _device(**options: object) -> tuple[SimulatedSkin, str]:
    """A simulated skin on a pseudo-terminal, as a skin on a USB-serial adapter would be: its tty path."""
    device = SimulatedSkin(None, seed=1, **options)  # type: ignore[arg-type]
    return device, device.start_pty()


def test_a_serial_skin_opens_its_port_at_the_given_baud_rate() -> None:
    device, tty = _device(baudrate=115_200, rate_hz=25)
    try:
        with SerialSkin(SkinConfig(type="serial", url=tty, baudrate=115_200, rate_hz=25, timeout=2.0)) as skin:
            skin.connect()
            assert len(skin.wait_frames(10, timeout=5.0)) == 10
            port = skin._port
            assert port.baudrate == 115_200
            _, _, _, _, ispeed, ospeed, _ = termios.tcgetattr(port.fd)  # what the tty itself was set to
            assert ispeed == ospeed == termios.B115200
    finally:
        device.close()


def test_a_rate_the_baud_rate_cannot_carry_is_refused_by_the_device() -> None:
    device, tty = _device(baudrate=115_200, rate_hz=25)
    try:
        skin = SerialSkin(SkinConfig(type="serial", url=tty, baudrate=115_200, rate_hz=200, timeout=2.0))
        with pytest.raises(ConfigError, match="out of range for its link"):
            skin.connect()
    finally:
        device.close()


def test_a_spy_url_writes_a_wire_trace_of_the_skin(tmp_path: Path) -> None:
    device, tty = _device()
    trace = tmp_path / "wire.txt"
    try:
        with SerialSkin(SkinConfig(type="serial", url=f"spy://{tty}?file={trace}", timeout=2.0)) as skin:
            skin.connect()
            frames = skin.wait_frames(5, timeout=5.0)
            assert [f.sequence for f in frames] == sorted(f.sequence for f in frames)
    finally:
        device.close()
    text = trace.read_text()
    assert "TX" in text and "RX" in text  # the start command out, the frames in, as hex dumps


def test_can_fd_opens_the_bus_with_its_data_bit_rate_and_streams() -> None:
    link = {"channel": channel(), "bitrate": 1_000_000, "data_bitrate": 5_000_000}
    with open_simulated_skin(transport="can", link=link) as (skin, _):
        assert skin.bus_config["fd"] is True and skin.bus_config["data_bitrate"] == 5_000_000  # type: ignore[attr-defined]
        assert len(skin.wait_frames(5, timeout=5.0)) == 5
    with pytest.raises(ConfigError, match="below the arbitration"):
        SkinConfig(type="can", interface="virtual", channel="x", bitrate=1_000_000, data_bitrate=500_000)


def test_a_python_can_context_in_a_config_file_is_honoured(can_home: Path) -> None:
    chan = channel()
    (can_home / ".canrc").write_text(
        "[default]\ninterface = virtual\nchannel = not-this-one\n\n"
        f"[vtacskin]\ninterface = virtual\nchannel = {chan}\nbitrate = 500000\nreceive_own_messages = False\n"
    )
    device = SimulatedSkin(can_bitrate=500_000)
    device.start_can(chan, "virtual")
    try:
        with make_skin(SkinConfig(type="can", can_context="vtacskin", bitrate=None, timeout=2.0)) as skin:
            assert skin.bus_config == {  # type: ignore[attr-defined]
                "interface": "virtual", "channel": chan, "bitrate": 500_000, "receive_own_messages": False,
            }  # fmt: skip
            assert len(skin.wait_frames(5, timeout=5.0)) == 5  # the driver found the device on the context's channel
    finally:
        device.close()
    # What is given beats the file; the context's environment variables beat the file too.
    given = make_skin(SkinConfig(type="can", can_context="vtacskin", bitrate=250_000))
    assert given.bus_config["bitrate"] == 250_000 and given.bus_config["channel"] == chan  # type: ignore[attr-defined]


def test_a_context_from_the_environment_and_one_without_an_interface(can_home: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (can_home / "can.conf").write_text("[lab]\nchannel = can7\n")
    monkeypatch.setenv("CAN_BITRATE_lab", "125000")
    with pytest.raises(ConfigError, match="context 'lab' gives no interface"):
        make_skin(SkinConfig(type="can", can_context="lab", bitrate=None))
    monkeypatch.setenv("CAN_INTERFACE_lab", "virtual")
    skin = make_skin(SkinConfig(type="can", can_context="lab", bitrate=None))
    assert skin.bus_config == {"interface": "virtual", "channel": "can7", "bitrate": 125_000}  # type: ignore[attr-defined]


def test_the_cli_takes_link_options_and_refuses_the_wrong_kind(
    can_home: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    chan = channel()
    argv = ["skin", "monitor", "--can-channel", chan, "--sim", "--seconds", "0.5", "--json"]
    assert main([*argv, "--bitrate", "1000000", "--data-bitrate", "2000000"]) == 0
    assert json.loads(capsys.readouterr().out)["frames"] > 0
    (can_home / ".canrc").write_text(f"[bench]\ninterface = virtual\nchannel = {chan}\n")
    assert main(["skin", "monitor", "--can-context", "bench", "--sim", "--seconds", "0.5", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frames"] > 0

    for bad, fragment in [
        (["skin", "monitor", "--serial", "loop://", "--bitrate", "500000"], "for CAN skins"),
        (["skin", "monitor", "--can-channel", chan, "--sim", "--baudrate", "115200"], "for serial skins"),
        (["skin", "monitor", "--seconds", "1"], "--can-context"),
        (["explore", "-o", "x", "--bitrate", "500000"], "for CAN skins"),
        (["explore", "-o", "x", "--baudrate", "0"], "baudrate"),
    ]:
        assert main(bad) == 2, bad
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and fragment in err, (bad, err)


def test_the_link_table_of_session_toml_reaches_the_skin_and_is_checked(tmp_path: Path) -> None:
    from exploration.config import load_config
    from exploration.devices import link_options
    from exploration.errors import ConfigError as SessionConfigError

    toml = tmp_path / "session.toml"
    toml.write_text('skin = "can"\n[link]\nbitrate = 500000\ndata_bitrate = 2000000\ncan_context = "skin"\n')
    config = load_config(toml)
    assert link_options(config, "can") == {"bitrate": 500_000, "data_bitrate": 2_000_000, "can_context": "skin"}
    assert config.to_dict()["link"]["can_context"] == "skin"  # recorded with the session
    with pytest.raises(SessionConfigError, match="for CAN skins"):
        link_options(config, "serial")
    without_context = config.replace(link__can_context=None)
    with pytest.raises(SessionConfigError, match="needs link.can_context"):
        link_options(without_context, "can")
    from_context = config.replace(link__bitrate=None)  # no bit rate given: the context's, not 1 Mbit/s
    assert link_options(from_context, "can") == {"data_bitrate": 2_000_000, "can_context": "skin", "bitrate": None}
    toml.write_text('[link]\nbaudrate = "fast"\n')
    with pytest.raises(SessionConfigError, match="link.baudrate"):
        load_config(toml)
