"""The demo's report: cloud renderings, confusion matrices and a Markdown/HTML summary beside the seed's figures."""

from __future__ import annotations

import html
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from outputs import atomic_output, atomic_write_text
from vtac.app.demo_types import MODELS, PRIMARY_MODEL, SEED_FIGURES, DemoResult


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")  # headless: no display on a robot PC or CI
    import matplotlib.pyplot as plt

    return plt


def _principal_frame(points: np.ndarray) -> np.ndarray:
    """Points centred and rotated onto their principal axes (largest first), for a viewpoint-free rendering."""
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    if np.linalg.det(vt) < 0:
        vt[2] *= -1
    return centred @ vt.T


def _equal_axes(ax: Any, pts: np.ndarray) -> None:
    """Equal scales on the three axes of a 3-D plot, around the points' bounding box (at least 1 mm wide)."""
    span = max(float(np.ptp(pts, axis=0).max()), 1.0) / 2
    for setter, centre in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), (pts.max(0) + pts.min(0)) / 2, strict=True):
        setter(centre - span, centre + span)


def _save(fig: Any, path: Path, **options: Any) -> Path:
    """Write ``fig`` to ``path`` (atomically: a complete file or none) and close it, written or not."""
    try:
        with atomic_output(path) as tmp:  # replaces an earlier run's figure
            fig.savefig(tmp, **options)
    finally:
        _pyplot().close(fig)
    return path


def render_cloud(points: np.ndarray, path: Path, title: str, *, color: str = "tab:blue", principal: bool = False) -> Path:
    """A 3-D scatter of a cloud (millimetres, equal axes) as PNG."""
    plt = _pyplot()
    pts = _principal_frame(points) if principal else points - points.mean(axis=0)
    pts = pts * 1e3
    fig = plt.figure(figsize=(4.8, 4.2), dpi=110)
    ax = fig.add_subplot(projection="3d")
    ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=4 if len(pts) > 500 else 14, c=pts[:, 2], cmap="viridis", depthshade=False)
    _equal_axes(ax, pts)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.view_init(elev=35, azim=-60)
    ax.set_title(f"{title}\n{len(points)} points", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def render_overview(visual: np.ndarray, tactile: np.ndarray, path: Path, caption: str) -> Path:
    """Seen vs touched side by side (the README's picture)."""
    plt = _pyplot()
    fig = plt.figure(figsize=(9.6, 4.4), dpi=110)
    for k, (points, title, cmap) in enumerate(
        ((visual, "seen: camera cloud (principal axes)", "viridis"), (tactile, "touched: tactile cloud (base frame)", "magma"))
    ):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        pts = (_principal_frame(points) if k == 0 else points - points.mean(axis=0)) * 1e3
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=3 if len(pts) > 500 else 16, c=pts[:, 2], cmap=cmap, depthshade=False)
        _equal_axes(ax, pts)
        ax.view_init(elev=40, azim=-60)
        ax.set_title(f"{title}, {len(points)} points", fontsize=9)
        ax.set_xlabel("mm", fontsize=7)
    fig.suptitle(caption, fontsize=11)
    fig.tight_layout()
    return _save(fig, path)


@dataclass(frozen=True)
class ComparisonRow:
    """One row of the summary table: what, this run's figure, the seed's, and a 95 % interval if any (fractions)."""

    what: str
    ours: float | None
    seed: float | None
    ci95: tuple[float, float] | None = None


def _cell(table: Any, transfer: str, classifier: str) -> Any:
    return next((r for r in table.results if r.transfer == transfer and r.classifier == classifier), None)


def _accuracy(cell: Any) -> float | None:
    return None if cell is None else float(cell.accuracy)


def _pct(value: float | None) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{100 * value:.1f} %"


def _ci(row: ComparisonRow) -> str:
    return "" if row.ci95 is None else f"{100 * row.ci95[0]:.1f}-{100 * row.ci95[1]:.1f} %"


#: how the report names each model (:data:`vtac.app.demo.MODELS`)
MODEL_TITLES = {
    "touch-bridge-gfk": "touch-bridge-gfk",
    "tl-cmr-plus": "tl-cmr-plus",
    "cmr": "CMR (seed)",
    "tl-cmr": "TL-CMR (seed)",
}
#: what each model is, in one line
BRIDGE_WHAT = "touch-bridge-gfk: virtual touches, touch-shape, GFK, RBF SVM"
PLUS_WHAT = "tl-cmr-plus: up frame, CLUE + footprint, GFK, RBF SVM"


def _single(evaluation: Any) -> Any:
    return evaluation.results[0] if evaluation is not None and evaluation.results else None


def comparison_rows(result: DemoResult) -> list[ComparisonRow]:
    """The summary table's rows: touch-bridge, tl-cmr-plus and the seed's pipelines on the demo's tactile clouds, the
    monomodal visual accuracy, then the live sessions of every model (:data:`vtac.app.demo.MODELS` order)."""

    mono = max((r.accuracy for r in result.monomodal.results), default=None)
    plus = _single(result.plus)
    bridge = _single(result.bridge)
    live = result.live_accuracy
    n_live = len(result.live)
    return [
        ComparisonRow(BRIDGE_WHAT, _accuracy(bridge), SEED_FIGURES["tl_cmr_svm_rbf"], getattr(bridge, "ci95", None)),
        ComparisonRow(PLUS_WHAT, _accuracy(plus), SEED_FIGURES["tl_cmr_svm_rbf"], getattr(plus, "ci95", None)),
        ComparisonRow("CMR (seed): CLUE, 5-NN, no transfer", _accuracy(_cell(result.table, "none", "5nn")),
                      SEED_FIGURES["cmr_5nn"], getattr(_cell(result.table, "none", "5nn"), "ci95", None)),
        ComparisonRow("TL-CMR (seed): CLUE + GFK, RBF SVM", _accuracy(_cell(result.table, "gfk", "svm-rbf")),
                      SEED_FIGURES["tl_cmr_svm_rbf"], getattr(_cell(result.table, "gfk", "svm-rbf"), "ci95", None)),
        ComparisonRow("TL-CMR (seed): CLUE + GFK, 3-NN", _accuracy(_cell(result.table, "gfk", "3nn")),
                      SEED_FIGURES["tl_cmr_3nn"], getattr(_cell(result.table, "gfk", "3nn"), "ci95", None)),
        ComparisonRow(f"monomodal visual: CLUE, best classifier ({result.monomodal.folds}-fold)", mono,
                      SEED_FIGURES["monomodal_visual"]),
        *[ComparisonRow(f"live sessions ({n_live}): {MODEL_TITLES[model]}", live[model], None) for model in MODELS],
    ]


def _mark(label: str, truth: str) -> str:
    return f"{label} {'✓' if label == truth else '✗'}"


#: confusion matrices in the report: (file stem, title)
CONFUSIONS = (
    ("touch-bridge-gfk", "touch-bridge-gfk (virtual touches of the visual clouds, touch-shape, GFK d = 10, RBF SVM)"),
    ("tl-cmr-plus", "tl-cmr-plus (up frame, CLUE + footprint, GFK, RBF SVM)"),
    ("cmr", "CMR, the seed's (CLUE, 5-NN)"),
    ("tl-cmr", "TL-CMR, the seed's (CLUE + GFK, RBF SVM)"),
)


def _confusion_cells(result: DemoResult) -> dict[str, Any]:
    cells = {"touch-bridge-gfk": _single(result.bridge), "tl-cmr-plus": _single(result.plus),
             "cmr": _cell(result.table, "none", "5nn"), "tl-cmr": _cell(result.table, "gfk", "svm-rbf")}
    return {name: cell for name, cell in cells.items() if cell is not None}


def anytime_lines(result: DemoResult) -> list[str]:
    """The report's anytime section: presses made against planned, the decision, the robot time saved."""

    s = result.settings
    if s.stop_at is None:
        return ["## Anytime recognition", "", "Off (`--full-grid`): every live session pressed its whole grid."]
    lines = [
        "## Anytime recognition",
        "",
        f"Live sessions stop as soon as {PRIMARY_MODEL}'s calibrated posterior gives its top class a probability of "
        f"{s.stop_at} after at least {s.min_presses} presses ({s.strategy} order; docs/anytime.md).",
        "",
        "| object | decision | probability | presses | planned | robot time saved (s) |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for r in result.live:
        p = r.predictions[PRIMARY_MODEL]
        confidence = p.get("confidence")
        saved = r.robot_seconds_saved
        lines.append(f"| {r.truth} | {_mark(p['label'], r.truth)} | {'-' if confidence is None else f'{confidence:.2f}'} | "
                     f"{r.presses} | {r.vertices} | {'-' if saved is None else f'{saved:.0f}'} |")
    return lines


def plot_posterior(live: Any, path: Path) -> Path:
    """The answer's probability of its top class and of the true class after every press of a live session."""
    plt = _pyplot()
    presses = [p["presses"] for p in live.posteriors]
    top = [p["confidence"] if p["confidence"] is not None else 0.0 for p in live.posteriors]
    truth = [p["probabilities"].get(live.truth, 0.0) if p["probabilities"] else 0.0 for p in live.posteriors]
    figure, axes = plt.subplots(figsize=(6.4, 3.6))
    axes.plot(presses, top, label="top class")
    axes.plot(presses, truth, label=f"{live.truth} (the truth)", linestyle="--")
    decided = [p["presses"] for p in live.posteriors if p["decided"]]
    if decided:
        axes.axvline(decided[0], color="grey", linestyle=":", label=f"decision after {decided[0]} presses")
    axes.set_xlabel(f"presses (of {live.vertices} planned)")
    axes.set_ylabel("probability")
    axes.set_ylim(0, 1.02)
    axes.legend(fontsize=8, loc="lower right")
    axes.set_title(f"{live.truth}: the posterior as the presses go", fontsize=10)
    figure.tight_layout()
    return _save(figure, path, dpi=100, format="png")


def write_figures(result: DemoResult) -> list[tuple[str, str]]:
    """The report's PNGs, written into ``figures/``: (title, file name) each, for :func:`write_summary`."""
    return _figures(result)


def write_summary(result: DemoResult, images: list[tuple[str, str]]) -> Path:
    """Write ``summary.md``, ``summary.html`` and ``summary.json`` around the figures ``images``."""
    out = result.settings.output
    rows = comparison_rows(result)
    md = _markdown(result, rows, images)
    atomic_write_text(out / "summary.md", "\n".join(md) + "\n")
    atomic_write_text(out / "summary.html", _html(result, rows, images, md[2]))
    atomic_write_text(out / "summary.json", json.dumps(_summary(result, rows), indent=2) + "\n")
    return out / "summary.md"


def _figures(result: DemoResult) -> list[tuple[str, str]]:
    """The report's PNGs, written: (title, file name) each."""

    out = result.settings.output
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    images: list[tuple[str, str]] = []
    first = result.live[0] if result.live else None
    if first is not None:
        visual = result.visual[first.truth][0]
        recognised = first.predictions[PRIMARY_MODEL]["label"]
        images.append((
            f"Overview: {first.truth}",
            render_overview(visual, first.cloud, figures / "overview.png",
                            f"{first.truth}: recognised by touch as {recognised} ({PRIMARY_MODEL})").name,
        ))
        images.append((
            f"Visual cloud of {first.truth}",
            render_cloud(visual, figures / f"visual-{first.truth}.png", f"{first.truth}: one camera view", principal=True).name,
        ))
        images.append((
            f"Tactile cloud of {first.truth}",
            render_cloud(first.cloud, figures / f"tactile-{first.truth}.png", f"{first.truth}: live tactile exploration").name,
        ))
    from recognition.reporting import plot_confusion  # scikit-learn and the rest: only once a report is written

    cells = _confusion_cells(result)
    for stem, title in CONFUSIONS:
        cell = cells.get(stem)
        if cell is not None:
            images.append((
                title,
                plot_confusion(cell.confusion, cell.labels, figures / f"confusion-{stem}.png",
                               f"{title}\non {cell.n_scored} tactile clouds: {100 * cell.accuracy:.1f} %").name,
            ))

    for r in result.live:
        if r.posteriors:
            images.append((f"Anytime recognition of {r.truth}", plot_posterior(r, figures / f"anytime-{r.truth}.png").name))
    return images


def _note(result: DemoResult) -> str:
    return (
        "touch-bridge-gfk gives the demo's answer. It learns from the visual clouds, each explored virtually by "
        f"the cell's skin on the live sessions' {result.settings.step * 100:.1f} cm grid; the tactile clouds are the "
        "unlabelled target of the transfers (touch-bridge-gfk, tl-cmr-plus, TL-CMR) and are recognised by every trained "
        "model (transductive, as in the seed); their labels only score. The seed's figure beside touch-bridge-gfk and "
        "tl-cmr-plus is its TL-CMR's. The intervals are percentile bootstraps over the scored clouds."
    )


def _markdown(result: DemoResult, rows: list[ComparisonRow], images: list[tuple[str, str]]) -> list[str]:
    """``summary.md``, line by line (the third line is the run's one-line description)."""

    cells = _confusion_cells(result)
    s = result.settings
    n_visual = sum(len(v) for v in result.visual.values())
    n_tactile = sum(len(v) for v in result.tactile.values())
    plus_cell = cells.get("tl-cmr-plus")
    bridge_cell = cells.get("touch-bridge-gfk")
    titles = [MODEL_TITLES[m] for m in MODELS]
    note = _note(result)
    md = [
        "# vtac demo report",
        "",
        f"Visual dataset: {n_visual} camera clouds of {len(result.visual)} objects ({s.views} views over {s.poses} "
        f"placements each). Unlabelled tactile clouds: {n_tactile} ({s.touches} per object, random poses, "
        f"{s.training_step * 100:.1f} cm grid). Live sessions: {len(result.live)} ({s.step * 100:.1f} cm grid). Seed {s.seed}.",
        "",
        "## Accuracy beside the seed (Falco et al. 2019, 15 real objects)",
        "",
        "| pipeline | this run | 95 % CI | seed |",
        "|---|---:|---:|---:|",
        *[f"| {r.what} | {_pct(r.ours)} | {_ci(r)} | {_pct(r.seed)} |" for r in rows],
        "",
        note,
        "",
        "## Every classifier (the seed's CLUE descriptor, tactile clouds)",
        "",
        "```",
        result.table.table(),
        "```",
        "",
        "## touch-bridge-gfk on the tactile clouds",
        "",
        "```",
        bridge_cell.summary() if bridge_cell is not None else "-",
        "```",
        "",
        "## tl-cmr-plus on the tactile clouds",
        "",
        "```",
        plus_cell.summary() if plus_cell is not None else "-",
        "```",
        "",
        "## Live recognitions",
        "",
        f"| object | {titles[0]} | score | {' | '.join(titles[1:])} | vertices | wall (s) | real time (s) |",
        "|---|---|---:|" + "---|" * (len(titles) - 1) + "---:|---:|---:|",
    ]
    for r in result.live:
        primary, *others = (r.predictions[m] for m in MODELS)
        md.append(
            f"| {r.truth} | {_mark(primary['label'], r.truth)} | {primary['score']:.3f} | "
            + "".join(f"{_mark(o['label'], r.truth)} | " for o in others)
            + f"{r.vertices} | {r.duration_s:.1f} | {r.sim_duration_s or 0:.1f} |"
        )
    md += ["", *anytime_lines(result), *cell_calibration_lines(result)]
    md += [
        "",
        "## Timings",
        "",
        f"Wall time of each step ({s.workers} worker processes):",
        "",
        "| step | seconds |",
        "|---|---:|",
        *[f"| {k} | {v:.1f} |" for k, v in result.timings.items()],
        "",
        "Work in the worker processes (the visual dataset and the unlabelled touches share them): wall time of the "
        "jobs and their CPU time, the simulated devices' processes included:",
        "",
        "| work | wall (process-seconds) | CPU (seconds) |",
        "|---|---:|---:|",
        *[f"| {k} | {v:.1f} | {result.cpu.get(k, float('nan')):.1f} |" for k, v in result.work.items()],
        "",
        "## Figures",
        "",
    ]
    md += [f"![{title}](figures/{name})" for title, name in images]
    return md


def _html(result: DemoResult, rows: list[ComparisonRow], images: list[tuple[str, str]], intro: str) -> str:
    """``summary.html``: the markdown report's tables and figures."""

    cells = _confusion_cells(result)
    plus_cell, bridge_cell = cells.get("tl-cmr-plus"), cells.get("touch-bridge-gfk")
    titles = [MODEL_TITLES[m] for m in MODELS]
    note = _note(result)
    body = [
        f"<h1>vtac demo report</h1><p>{html.escape(intro)}</p>",
        "<h2>Accuracy beside the seed (Falco et al. 2019)</h2>"
        "<table><tr><th>pipeline</th><th>this run</th><th>95 % CI</th><th>seed</th></tr>",
    ]
    body += [f"<tr><td>{html.escape(r.what)}</td><td>{_pct(r.ours)}</td><td>{_ci(r)}</td><td>{_pct(r.seed)}</td></tr>"
             for r in rows]
    body.append(f"</table><p>{html.escape(note)}</p>")
    body.append(f"<h2>Every classifier (the seed's CLUE)</h2><pre>{html.escape(result.table.table())}</pre>")
    if bridge_cell is not None:
        body.append(f"<h2>touch-bridge-gfk on the tactile clouds</h2><pre>{html.escape(bridge_cell.summary())}</pre>")
    if plus_cell is not None:
        body.append(f"<h2>tl-cmr-plus on the tactile clouds</h2><pre>{html.escape(plus_cell.summary())}</pre>")
    body.append("<h2>Live recognitions</h2><ul>")
    for r in result.live:
        primary, *others = (r.predictions[m] for m in MODELS)
        body.append(
            f"<li>{html.escape(r.truth)}: {html.escape(titles[0])} {html.escape(primary['label'])} "
            f"(score {primary['score']:.3f}), "
            + ", ".join(f"{html.escape(t)} {html.escape(o['label'])}" for t, o in zip(titles[1:], others, strict=True))
            + "</li>"
        )
    body.append("</ul><h2>Figures</h2>")
    body += [
        f"<figure><img src='figures/{n}' alt='{html.escape(t)}'><figcaption>{html.escape(t)}</figcaption></figure>"
        for t, n in images
    ]
    style = "body{font-family:sans-serif;max-width:60em;margin:2em auto}td,th{padding:.2em .8em;border-bottom:1px solid #ccc}"
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>vtac demo</title><style>{style}</style></head>"
        f"<body>{''.join(body)}</body></html>\n"
    )



def _summary(result: DemoResult, rows: list[ComparisonRow]) -> dict[str, Any]:
    """``summary.json``."""

    s = result.settings
    n_visual = sum(len(v) for v in result.visual.values())
    n_tactile = sum(len(v) for v in result.tactile.values())
    return {
        "objects": list(s.objects),
        "seed": s.seed,
        "n_visual": n_visual,
        "n_tactile": n_tactile,
        "models": list(MODELS),
        "primary": PRIMARY_MODEL,
        "table": result.table.to_json(),
        "plus": None if result.plus is None else result.plus.to_json(),
        "bridge": None if result.bridge is None else result.bridge.to_json(),
        "monomodal": result.monomodal.to_json(),
        "comparison": [{"what": r.what, "ours": r.ours, "seed": r.seed, "ci95": None if r.ci95 is None else list(r.ci95)}
                       for r in rows],
        "live": [
            {
                "truth": r.truth,
                "pose": list(r.pose),
                "session": str(r.session),
                "vertices": r.vertices,
                "presses": r.presses,
                "stopped_early": r.stopped_early,
                "robot_seconds_saved": r.robot_seconds_saved,
                "posteriors": r.posteriors,
                "duration_s": r.duration_s,
                **{m: {"label": p["label"], "score": p["score"]} for m, p in r.predictions.items()},
            }
            for r in result.live
        ],
        "live_accuracy": result.live_accuracy,
        "timings": result.timings,
        "work": result.work,
        "cpu": result.cpu,
        "training_sessions": result.sessions,
        "cell_calibration": result.cell_calibration,
    }


def cell_calibration_lines(result: DemoResult) -> list[str]:
    """The cell calibration the sessions used, with its errors against the simulator's truth (scoring only)."""
    summary = result.cell_calibration
    if not summary:
        return []
    table, camera = summary.get("table", {}), summary.get("camera", {})
    how = "loaded from an earlier run" if summary.get("loaded") else f"measured in {summary.get('seconds', 0.0):.0f} s"
    return [
        "",
        "## Cell calibration",
        "",
        f"`{summary.get('file')}`, {how} (`vtac calibrate table`, then `vtac calibrate camera`). The sessions took "
        "the table plane from it and planned their grids from the camera's view of each object through the "
        "calibrated camera pose; the errors are against the simulated cell's truth, which only scores them.",
        "",
        "| calibration | residuals rms (mm) | error |",
        "|---|---:|---|",
        f"| table plane ({table.get('touches', '-')} touches) | {table.get('residual_rms_mm', float('nan')):.4f} | "
        f"height {table.get('height_error_mm', float('nan')):+.4f} mm, tilt {table.get('tilt_deg', float('nan')):.4f} deg |",
        f"| camera pose ({camera.get('places', '-')} ball places) | {camera.get('residual_rms_mm', float('nan')):.3f} | "
        f"{camera.get('error_mm', float('nan')):.2f} mm, {camera.get('error_deg', float('nan')):.3f} deg "
        f"(nominal mounting: {camera.get('nominal_error_mm', float('nan')):.1f} mm, "
        f"{camera.get('nominal_error_deg', float('nan')):.2f} deg) |",
    ]
