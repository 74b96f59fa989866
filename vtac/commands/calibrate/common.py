"""What the steps of ``vtac calibrate`` share: which outputs may be replaced, the real devices, number lists."""

from __future__ import annotations

import argparse


def replaces(args: argparse.Namespace, path: str) -> bool:
    """Whether ``path`` may be replaced: with --force, or when it is the --calibration being updated."""
    from outputs import same_file

    return bool(args.force) or same_file(path, getattr(args, "calibration", None))


def check_outputs(args: argparse.Namespace, *paths: str | None) -> None:
    """Before any recording, fit or device motion: every output writable, none replaced unless :func:`replaces`."""
    from outputs import check_output

    for path in paths:
        if path is not None:
            check_output(path, overwrite=replaces(args, path))


def floats(text: str | None, n: int, flag: str) -> tuple[float, ...]:
    from vtac.cli import UsageError

    try:
        values = tuple(float(v) for v in (text or "").split(","))
    except ValueError:
        values = ()
    if len(values) != n:
        raise UsageError(f"{flag} expects {n} comma-separated numbers (metres)")
    return values


def real_devices(skin_spec: str, arm_spec: str | None):  # -> (skin, arm or None), not connected
    from drivers.arm.config import ArmConfig, make_arm
    from drivers.skin.config import SkinConfig, make_skin
    from exploration.devices import parse_arm, parse_skin
    from vtac.cli import UsageError

    skin_options, arm_options = parse_skin(skin_spec), parse_arm(arm_spec) if arm_spec else None
    if skin_options["type"] == "sim" or (arm_options is not None and arm_options["type"] == "sim"):
        raise UsageError("a simulated skin goes with the simulated arm (their physics is shared) and vice versa")
    return make_skin(SkinConfig(**skin_options)), (make_arm(ArmConfig(**arm_options)) if arm_options else None)
