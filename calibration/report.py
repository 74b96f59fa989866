"""Readable summaries and figures of a calibration file."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from calibration.force_model import FORCE_AXES
from calibration.model import SkinCalibration, transform_points
from drivers.skin.base import DEFAULT_T_EE_SKIN
from outputs import atomic_output


def summary_lines(calibration: SkinCalibration) -> list[str]:
    """A few lines per part: geometry, force models, tare, with their dates and procedures."""
    c = calibration
    lines = [f"skin {c.serial_number}  (created {c.created})"]
    lines.append(f"  grid        {c.grid.rows} x {c.grid.cols}, pitch {c.grid.pitch_m * 1e3:.3f} mm")
    t = c.T_ee_skin[:3, 3] * 1e3
    tilt = np.degrees(np.arccos(np.clip(c.T_ee_skin[2, 2], -1.0, 1.0)))
    lines.append(f"  T_ee_skin   translation [{t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}] mm, tilt {tilt:.3f} deg")
    default = np.linalg.norm(c.module_positions_ee - _default_nominal(c), axis=1) * 1e3
    rigid = np.linalg.norm(c.module_positions_ee - c.nominal_positions_ee(), axis=1) * 1e3
    lines.append(
        f"  modules     off the nominal grid on the default mounting: rms {np.sqrt(np.mean(default**2)):.3f} mm, "
        f"max {default.max():.3f} mm"
    )
    lines.append(
        f"              off the nominal grid on this T_ee_skin: rms {np.sqrt(np.mean(rigid**2)):.3f} mm, max {rigid.max():.3f} mm"
    )
    for name, record in sorted(c.records.items()):
        lines.append(f"  {name:<11} {record.procedure} on {record.date}")
    if c.force_models is None:
        lines.append("  force       not calibrated")
    else:
        usable = c.usable_modules
        kinds: dict[str, int] = {}
        for m in c.force_models:
            key = m.label
            kinds[key] = kinds.get(key, 0) + 1
        lines.append(
            f"  force       {int(usable.sum())}/{c.n_modules} modules usable; models "
            + ", ".join(f"{k} x{v}" for k, v in sorted(kinds.items()))
        )
        dead = [i for i, m in enumerate(c.force_models) if m.dead]
        saturated = [i for i, m in enumerate(c.force_models) if m.saturated]
        if dead:
            lines.append(f"              dead: {dead}")
        if saturated:
            lines.append(f"              saturated: {saturated}")
        stats = [m.stats for m, ok in zip(c.force_models, usable, strict=True) if ok and m.stats is not None]
        if stats:
            heldout = np.array([s.heldout_rmse_n for s in stats])
            r2 = np.array([s.r2 for s in stats])
            fs = max(float(np.max([s.full_scale_n for s in stats])), 1e-12)
            lines.append(
                "              held-out RMSE mean "
                + ", ".join(f"{a} {v:.4f}" for a, v in zip(FORCE_AXES, heldout.mean(axis=0), strict=True))
                + f" N (worst module {100 * heldout.max() / fs:.2f} % of {fs:.1f} N)"
            )
            lines.append(
                "              R^2 min "
                + ", ".join(f"{a} {v:.4f}" for a, v in zip(FORCE_AXES, np.nanmin(r2, axis=0), strict=True))
            )
    if c.tare_counts is not None:
        lines.append(f"  tare        counts {c.tare_counts.min():.0f} .. {c.tare_counts.max():.0f}")
    return lines


def _default_nominal(calibration: SkinCalibration) -> np.ndarray:
    """Where an uncalibrated skin's modules are assumed to be: the nominal grid on the default mounting."""
    return transform_points(DEFAULT_T_EE_SKIN, calibration.grid.module_positions())


def plot_module_positions(
    calibration: SkinCalibration, path: str | os.PathLike[str], truth_ee: np.ndarray | None = None, *, overwrite: bool = True
) -> Path:
    """PNG of module positions in the end-effector xy plane: nominal grid vs calibrated (offsets magnified).

    Written atomically; over an existing file only with ``overwrite``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nominal = _default_nominal(calibration) * 1e3
    calibrated = calibration.module_positions_ee * 1e3
    fig, ax = plt.subplots(figsize=(6.4, 6.6), dpi=110)
    ax.scatter(nominal[:, 0], nominal[:, 1], marker="+", s=80, color="0.5", label="nominal (grid on the default mounting)")
    ax.scatter(calibrated[:, 0], calibrated[:, 1], marker="o", s=22, color="tab:blue", label="calibrated")
    for a, b in zip(nominal, calibrated, strict=True):
        ax.plot([a[0], b[0]], [a[1], b[1]], color="tab:blue", lw=0.8)
    if truth_ee is not None:
        truth = np.asarray(truth_ee) * 1e3
        ax.scatter(truth[:, 0], truth[:, 1], marker="x", s=22, color="tab:red", label="true (simulation)")
    for i, p in enumerate(calibrated):
        ax.annotate(str(i), p[:2], textcoords="offset points", xytext=(3, 3), fontsize=6, color="0.3")
    ax.set_aspect("equal")
    ax.set_xlabel("end-effector x (mm)")
    ax.set_ylabel("end-effector y (mm)")
    ax.set_title(f"skin {calibration.serial_number}: module positions")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, fontsize=8, frameon=False)
    ax.grid(True, lw=0.3)
    fig.tight_layout()
    path = Path(path)
    try:
        with atomic_output(path, overwrite=overwrite) as tmp:
            fig.savefig(tmp)
    finally:
        plt.close(fig)
    return path
