"""``vtac calibrate`` of the skin: force models (from a recording), module positions and mounting, tare, show."""

from __future__ import annotations

import argparse
import json

from vtac.commands.calibrate.common import check_outputs, floats, real_devices, replaces


def run_record_force(args: argparse.Namespace) -> int:
    from vtac.app.benches import record_force_on_simulated_rig

    check_outputs(args, args.output)
    recording = record_force_on_simulated_rig(args.seed, args.trials, args.steps, tuple(args.dead_modules))
    path = recording.save(args.output, overwrite=args.force)
    print(f"{path}: {recording.n_frames} frames of skin {recording.serial_number}, {recording.procedure['trials']} load trials")
    return 0


def run_force(args: argparse.Namespace) -> int:
    from calibration.errors import InsufficientDataError
    from calibration.force import ForceRecording, fit_force_calibration, summarize_fit
    from calibration.model import SkinCalibration

    check_outputs(args, args.output)
    recording = ForceRecording.load(args.recording)
    base = SkinCalibration.load(args.calibration, expected_serial=recording.serial_number) if args.calibration else None
    try:
        result = fit_force_calibration(recording, base)
    except InsufficientDataError as exc:  # nothing is written: say which recording could not be fitted
        raise InsufficientDataError(f"{args.recording}: {exc}") from exc
    path = result.calibration.save(args.output, overwrite=replaces(args, args.output))
    if args.table:
        print(summarize_fit(result))
    details = result.calibration.records["force"].details
    heldout = details.get("mean_heldout_rmse_n", [float("nan")] * 3)
    print(
        f"{path}: skin {recording.serial_number}, {details['usable_modules']}/36 modules usable, "
        f"mean held-out RMSE Fx {heldout[0]:.4f} Fy {heldout[1]:.4f} Fz {heldout[2]:.4f} N; "
        f"dead {details['dead_modules']}, saturated {details['saturated_modules']}, failed {details['failed_modules']}"
    )
    return 0


def _print_geometry(args: argparse.Namespace, summary: dict) -> None:
    if args.json:
        print(json.dumps(summary))
        return
    line = f"{summary['calibration']}: {summary['presses']} presses"
    if "error_after_rms_mm" in summary:
        line += (
            f" ({summary['simulated_time_s']:.0f} s simulated); module positions vs truth: "
            f"rms {summary['error_before_rms_mm']:.3f} mm nominal -> {summary['error_after_rms_mm']:.3f} mm calibrated "
            f"(max {summary['error_after_max_mm']:.3f} mm)"
        )
    else:
        line += f"; modules moved {summary['shift_rms_mm']:.3f} mm rms from the previous calibration"
    print(line)


def run_geometry(args: argparse.Namespace) -> int:
    from calibration.force import fit_force_calibration
    from calibration.geometry import GeometryConfig, PlateReference, SphereReference, calibrate_geometry
    from calibration.model import SkinCalibration
    from calibration.report import plot_module_positions
    from vtac.app.benches import calibrate_geometry_on_simulated_bench, perturbed_skin, record_force_on_simulated_rig

    config = GeometryConfig(iterations=args.iterations)
    check_outputs(args, args.output, args.png)
    if args.skin != "sim" or args.arm != "sim":
        if not args.calibration:
            from vtac.cli import UsageError

            raise UsageError("real devices need --calibration with force models")
        x, y, z, radius = floats(args.sphere, 4, "--sphere")
        height, px, py = floats(args.plate, 3, "--plate")
        base = SkinCalibration.load(args.calibration)
        skin, arm = real_devices(args.skin, args.arm)
        assert arm is not None
        with arm, skin:
            result = calibrate_geometry(
                arm, skin, base, SphereReference((x, y, z), radius), PlateReference(height, (px, py)), config
            )
        path = result.calibration.save(args.output, overwrite=replaces(args, args.output))
        if args.png:
            plot_module_positions(result.calibration, args.png, overwrite=args.force)
        shift = result.details["shift_from_previous_rms_m"] * 1e3
        _print_geometry(
            args,
            {"calibration": str(path), "serial_number": base.serial_number, "presses": result.presses, "shift_rms_mm": shift},
        )
        return 0

    if args.calibration:
        base = SkinCalibration.load(args.calibration)
    else:
        base = fit_force_calibration(record_force_on_simulated_rig(args.seed)).calibration
    truth = perturbed_skin(args.perturbation_seed, max_offset_m=args.max_offset_mm * 1e-3)
    run = calibrate_geometry_on_simulated_bench(base, truth, skin_seed=args.seed, config=config)
    calibration = run.result.calibration  # type: ignore[attr-defined]
    path = calibration.save(args.output, overwrite=replaces(args, args.output))
    if args.png:
        plot_module_positions(calibration, args.png, truth_ee=truth.module_positions_ee(), overwrite=args.force)
    summary = {
        "calibration": str(path),
        "serial_number": calibration.serial_number,
        "presses": run.result.presses,  # type: ignore[attr-defined]
        "error_before_rms_mm": run.error_before_rms_m * 1e3,
        "error_after_rms_mm": run.error_after_rms_m * 1e3,
        "error_after_max_mm": run.error_after_max_m * 1e3,
        "simulated_time_s": run.sim_time_s,
    }
    _print_geometry(args, summary)
    return 0


def run_tare(args: argparse.Namespace) -> int:
    import contextlib
    import sys

    import numpy as np

    from calibration.model import SkinCalibration, nominal_calibration
    from calibration.tare import TareConfig, tare_skin
    from vtac.app.benches import simulated_skin
    from vtac.cli import UsageError

    check_outputs(args, args.output or args.calibration)
    if args.skin == "sim":
        if args.arm:
            raise UsageError("the simulated skin is tared on its own (no arm): drop --arm")
        load = np.zeros((36, 3))
        load[14, 2] = -args.load_n  # pressing: along -z of the skin frame
        opened, arm = simulated_skin(args.seed, lambda: load), None
    elif args.load_n:
        raise UsageError(f"--load-n loads the simulated skin only; {args.skin} carries whatever rests on it")
    else:
        opened, arm = real_devices(args.skin, args.arm)
    with contextlib.ExitStack() as stack:
        skin = stack.enter_context(opened)  # a driver, or the simulated skin's context (which yields its driver)
        if arm is not None:
            stack.enter_context(arm)
        serial = skin.identify().serial_number
        calibration = (
            SkinCalibration.load(args.calibration, expected_serial=serial) if args.calibration else nominal_calibration(serial)
        )
        updated, result = tare_skin(skin, calibration, arm=arm, config=TareConfig(n_frames=args.frames))
    output = args.output or args.calibration
    where = f"{updated.save(output, overwrite=replaces(args, output))}: " if output else ""
    print(f"{where}tare of skin {serial} from {result.n_frames} frames, count noise max {result.std.max():.1f} rms")
    if calibration.tare_counts is None:
        # Only a previous zero (and force models) shows a steady load: the count spread sees load changes only.
        print(f"vtac calibrate: note: {args.calibration or 'the nominal calibration'} has no previous zero, so a steady "
              "load on the skin could not be detected; tare again with a force calibration (vtac calibrate force)",
              file=sys.stderr)
    return 0


def run_show(args: argparse.Namespace) -> int:
    from calibration.model import SkinCalibration
    from calibration.report import plot_module_positions, summary_lines

    check_outputs(args, args.png)
    calibration = SkinCalibration.load(args.calibration)
    if args.json:
        data = calibration.to_dict()
        data["force_models"] = (
            None
            if calibration.force_models is None
            else [
                {"kind": m["kind"], "dead": m["dead"], "saturated": m["saturated"], "stats": m["stats"]}
                for m in data["force_models"]
            ]
        )
        print(json.dumps(data))
    else:
        print("\n".join(summary_lines(calibration)))
    if args.png:
        print(f"figure: {plot_module_positions(calibration, args.png, overwrite=args.force)}")
    return 0
