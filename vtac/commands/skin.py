"""``vtac skin``: run a simulated skin, monitor a live skin, record its raw stream."""

from __future__ import annotations

import argparse
import contextlib
import json
import threading
from collections.abc import Iterator
from typing import Any

from vtac import argtypes
from vtac.commands.explore import add_link_arguments

# The devices' sample rates (drivers.skin.config.SkinConfig checks the same range; a test compares them).
RATE_HZ = argtypes.integer(1, 2000, "Hz")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("skin", help="tactile skin: simulate, monitor, record", description=__doc__)
    commands = parser.add_subparsers(dest="skin_command", metavar="SKIN_COMMAND", required=True)

    sim = commands.add_parser("sim", help="run a simulated skin until interrupted",
                              description="Start a simulated skin speaking the wire protocol; prints where it is.")
    where = sim.add_mutually_exclusive_group()
    where.add_argument("--pty", action="store_true", help="on a pseudo-terminal (default); prints the tty path")
    where.add_argument("--can-channel", metavar="NAME", help="on a CAN channel (virtual buses only reach this process)")
    sim.add_argument("--can-interface", default="virtual", metavar="I", help="python-can interface for --can-channel")
    sim.add_argument("--rate", type=RATE_HZ, metavar="HZ", help="sample rate at power-up (default from the link budget)")
    sim.add_argument("--seed", type=argtypes.seed, default=0, help="manufacturing variation and noise seed")
    sim.add_argument("--noise", type=argtypes.non_negative, default=2.0, metavar="COUNTS", help="count noise standard deviation")
    sim.add_argument("--seconds", type=argtypes.non_negative, metavar="S",
                     help="stop after S seconds instead of waiting for Ctrl-C")
    sim.set_defaults(func=run_sim)

    for name, helptext in (("monitor", "live heatmap of module forces and link counters"),
                           ("record", "record the raw stream with host timestamps")):
        command = commands.add_parser(name, help=helptext, description=helptext)
        source = command.add_mutually_exclusive_group()  # one of them, or --can-context naming the channel
        source.add_argument("--serial", metavar="URL",
                            help="tty path or pyserial URL (socket://, rfc2217://, hwgrep://, spy://, loop://)")
        source.add_argument("--can-channel", metavar="C", help="python-can channel")
        command.add_argument("--can-interface", metavar="I", help="python-can interface (socketcan, pcan, virtual, ...)")
        command.add_argument("--sim", action="store_true",
                             help="with --can-channel: start a simulated skin on that channel in this process")
        command.add_argument("--rate", type=RATE_HZ, metavar="HZ", help="ask the device for this sample rate")
        command.add_argument("--device-forces", action="store_true",
                             help="serial: ask for the device's calibrated forces beside the counts")
        command.add_argument("--seconds", type=argtypes.positive, metavar="S", help="stop after S seconds (default: Ctrl-C)")
        command.add_argument("--timeout", type=argtypes.positive, default=0.5, metavar="S", help="link supervision timeout")
        add_link_arguments(command)
        if name == "monitor":
            command.add_argument("--json", action="store_true", help="no heatmap; print a JSON summary at the end")
            command.set_defaults(func=run_monitor)
        else:
            command.add_argument("-o", "--output", required=True, metavar="FILE",
                                 help=".vtskin for serial; a python-can log (.log candump, .blf, .asc) for CAN")
            command.add_argument("--force", action="store_true", help="replace FILE if it exists")
            command.set_defaults(func=run_record)


def _config(args: argparse.Namespace) -> Any:
    from drivers.errors import ConfigError
    from drivers.skin.config import CanSkinConfig, SerialSkinConfig

    content: Any = "counts+forces" if args.device_forces else "counts"
    if args.device_forces and args.rate is None:
        args.rate = 100  # counts and forces together fit a 1 Mbaud link up to 192 Hz only
    if not (args.serial or args.can_channel or args.can_context):
        raise ConfigError("give --serial URL, --can-channel C or --can-context NAME")
    serial_link = {"baudrate": args.baudrate} if args.baudrate is not None else {}
    can_link: dict[str, Any] = {k: getattr(args, k) for k in ("data_bitrate", "can_context") if getattr(args, k) is not None}
    if args.bitrate is not None:
        can_link["bitrate"] = args.bitrate
    elif args.can_context is not None:
        can_link["bitrate"] = None  # the context's bit rate (1 Mbit/s if it has none)
    if args.serial:
        if args.sim:
            raise ConfigError("--sim goes with --can-channel (a simulated serial skin: vtac skin sim --pty)")
        if can_link:
            raise ConfigError("--bitrate, --data-bitrate and --can-context are for CAN skins; this one is serial")
        return SerialSkinConfig(url=args.serial, rate_hz=args.rate, content=content, timeout=args.timeout,
                          **serial_link)  # fmt: skip
    if serial_link:
        raise ConfigError("--baudrate is for serial skins; this one is on CAN")
    if args.device_forces:
        raise ConfigError("the CAN protocol carries counts only (--device-forces is for serial skins)")
    if args.sim:
        return CanSkinConfig(interface=args.can_interface or "virtual",
                          channel=args.can_channel, rate_hz=args.rate, timeout=args.timeout, **can_link)
    if not args.can_interface and not args.can_context:
        raise ConfigError("--can-channel needs --can-interface or --can-context (or --sim for a simulated skin in this process)")
    return CanSkinConfig(interface=args.can_interface, channel=args.can_channel, rate_hz=args.rate,
                      timeout=args.timeout, **can_link)


def _source(args: argparse.Namespace) -> str:
    return args.serial or f"CAN {args.can_interface or 'virtual'}:{args.can_channel}"


def run_sim(args: argparse.Namespace) -> int:
    from drivers.sim.skin import SimulatedSkin

    device = SimulatedSkin(seed=args.seed, noise_counts=args.noise, rate_hz=args.rate)
    stop = threading.Event()
    try:
        if args.can_channel:
            device.start_can(args.can_channel, args.can_interface)
            print(f"simulated skin {device.model.serial_number} on CAN {args.can_interface}:{args.can_channel} "
                  f"at {device.rate_hz} Hz", flush=True)
            if args.can_interface == "virtual":
                print("  a virtual CAN bus reaches this process only: use --can-interface socketcan (e.g. vcan0), "
                      "or vtac skin monitor --sim --can-channel NAME", flush=True)
        else:
            path = device.start_pty()
            print(f"simulated skin {device.model.serial_number} on {path} at {device.rate_hz} Hz", flush=True)
            print(f"  vtac skin monitor --serial {path}", flush=True)
        stop.wait(args.seconds)
    finally:
        device.close()
    return 0


@contextlib.contextmanager
def _simulated_device(args: argparse.Namespace, skin: Any) -> Iterator[None]:
    """With ``--sim``: a simulated skin started in this process on the CAN channel the driver resolved."""
    if not args.sim:
        yield
        return
    from drivers.sim.skin import SimulatedSkin

    device = SimulatedSkin(can_bitrate=int(skin.bus_config.get("bitrate") or 1_000_000))
    try:
        device.start_can(skin.channel, skin.interface)
        yield
    finally:
        device.close()


def run_monitor(args: argparse.Namespace) -> int:
    from drivers.skin.config import make_skin
    from drivers.skin.monitor import Heatmap, run_monitor

    skin = make_skin(_config(args))
    with _simulated_device(args, skin), skin:
        if args.json:
            summary = run_monitor(skin, args.seconds)
            print(json.dumps(summary.as_dict()), flush=True)
            summary.require_frames(_source(args))
            return 0
        from rich.live import Live

        heatmap = Heatmap(skin)
        with Live(heatmap, refresh_per_second=10, transient=False):
            summary = run_monitor(skin, args.seconds, on_frame=heatmap.update)
        print(f"\n{summary.frames} frames, {summary.rate} frames/s, crc errors {summary.crc_errors}, "
              f"gaps {summary.gaps}, resyncs {summary.resyncs}, reconnects {summary.reconnects}")
    summary.require_frames(_source(args))
    return 0


def run_record(args: argparse.Namespace) -> int:
    from drivers.skin.config import make_skin
    from drivers.skin.monitor import run_monitor
    from drivers.skin.record import check_recording_path, open_recorder
    from outputs import check_output

    config = _config(args)
    check_recording_path(args.output, "serial" if config.type == "serial" else "can")
    check_output(args.output, overwrite=args.force)  # before the skin is opened
    skin = make_skin(config)
    with _simulated_device(args, skin), skin:
        # The same keys for every link (None where they do not apply).
        metadata: dict[str, Any] = {name: getattr(config, name, None) for name in ("url", "interface", "channel")}
        try:
            identity = skin.identify()
            metadata["identity"] = {"serial_number": identity.serial_number, "firmware_version": identity.firmware_version,
                                    "n_modules": identity.n_modules}
        except Exception:  # noqa: BLE001 - a device that cannot identify itself is still worth recording
            pass
        recorder = open_recorder(args.output, metadata, overwrite=args.force)
        skin.add_raw_listener(recorder)
        try:
            summary = run_monitor(skin, args.seconds)
        finally:
            skin.remove_raw_listener(recorder)
            recorder.close()
    print(json.dumps({"output": args.output, "chunks": recorder.chunks, **summary.as_dict()}), flush=True)
    summary.require_frames(_source(args))
    return 0
