"""Anytime recognition during an exploration: the posterior after every press, and when to stop.

After each press the contacts so far (every press, the table filtered out as the session's own
filter does) are described as the session's cloud would be, and the model's anytime posterior
(:meth:`recognition.pipeline.Recognizer.posterior`, calibrated on partial virtual explorations of
the visual clouds) gives each class's probability. The rule (:class:`StopRule`): stop as soon as
the top class reaches probability ``stop_at``, but never before ``min_presses`` presses (default 5;
fewer feel too little of any object: a corner of a plate and a small disk are the same three presses).
The decision names the top class, or ``unknown`` when the model's unknown-object score rejects
the contacts so far. A grid that ends without reaching ``stop_at`` is decided by the model on the
whole cloud, as without early stop.

The same :class:`AnytimeRecognizer` runs live (``vtac explore --stop-at``), in a replay (``vtac
replay --model``, which checks that it reaches the recorded decision) and offline over recorded
sessions (``vtac evaluate --anytime``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from exploration.config import SessionConfig
from exploration.contacts import Contacts
from exploration.errors import ConfigError
from exploration.session import recognise
from exploration.sessiondir import cloud_geometry, read_recorded_session
from exploration.table import remove_table
from outputs import atomic_output
from recognition.anytime import planned_area, press_order
from recognition.descriptors.base import DescriptorError
from recognition.pipeline import pipeline_entry

#: see recognition.anytime.MIN_PRESSES
MIN_PRESSES = 5
UNKNOWN = "unknown"


@dataclass(frozen=True)
class StopRule:
    """Stop when the top class reaches ``stop_at`` (probability in (0, 1]) after at least ``min_presses`` presses."""

    stop_at: float
    min_presses: int = MIN_PRESSES

    def __post_init__(self) -> None:
        if not (0.0 < self.stop_at <= 1.0):
            raise ConfigError(f"--stop-at must be a probability in (0, 1], got {self.stop_at}")
        if self.min_presses < 1:
            raise ConfigError(f"the minimum number of presses must be at least 1, got {self.min_presses}")

    def to_dict(self) -> dict[str, Any]:
        return {"stop_at": self.stop_at, "min_presses": self.min_presses}


@dataclass
class Posterior:
    """The recognition after one press (what ``/exploration/recognition`` records)."""

    vertex: int  # the press just made (plan index)
    presses: int  # presses made so far
    planned: int  # presses planned (the grid)
    label: str | None  # top class (None: the contacts so far describe nothing yet)
    confidence: float | None  # its probability
    unknown: float | None  # P(unknown object)
    rejected: bool  # the unknown score rejects the contacts so far
    decided: bool  # the stop rule holds: the exploration stops here
    update_ms: float  # time to describe the contacts so far and update the posterior
    probabilities: dict[str, float] = field(default_factory=dict)

    @property
    def decision(self) -> str | None:
        return UNKNOWN if self.rejected else self.label

    def to_dict(self, rule: StopRule | None = None) -> dict[str, Any]:
        return {
            **(rule.to_dict() if rule is not None else {"stop_at": None, "min_presses": None}),
            "vertex": self.vertex, "presses": self.presses, "planned": self.planned, "label": self.label,
            "confidence": self.confidence, "unknown": self.unknown, "rejected": self.rejected, "decided": self.decided,
            "update_ms": round(self.update_ms, 3), "probabilities": self.probabilities,
        }


def check_anytime_model(recognizer: Any, model: str) -> None:
    """Refuse, before the arm moves, a model that has no anytime posterior (a file from before calibration)."""
    if not getattr(recognizer, "has_anytime", False):
        kind = getattr(getattr(recognizer, "config", None), "type", "?")
        raise ConfigError(
            f"{model}: this model has no calibrated anytime posterior ({kind}, written without partial explorations); "
            "retrain it with vtac train --pipeline touch-bridge-gfk (or touch-bridge) to use --stop-at"
        )


class AnytimeRecognizer:
    """The posterior after every press of one session, and the stop rule.

    Parameters
    ----------
    recognizer : recognition.pipeline.Recognizer
        A model with an anytime posterior (:func:`check_anytime_model`).
    config : SessionConfig
        The session's (its table filter and seed, its skin and grid for the cloud's geometry).
    rule : StopRule or None
        ``None`` records the posterior after every press and never stops early.
    on_update : callable, optional
        Called with every :class:`Posterior` as it is made.
    """

    def __init__(
        self, recognizer: Any, config: SessionConfig, rule: StopRule | None, on_update: Any = None
    ) -> None:
        self.recognizer = recognizer
        self.config = config
        self.rule = rule
        self.on_update = on_update  # called with each Posterior (a live view of the decision)
        self.descriptor = pipeline_entry(recognizer.config.type).make_descriptor(recognizer.config, "target")
        self.history: list[Posterior] = []

    def cloud_so_far(self, contacts: Mapping[int, Contacts]) -> tuple[np.ndarray, Any]:
        """The object's points of the presses so far (table filtered as the session does) and their geometry."""
        points = np.vstack([contacts[v].points for v in sorted(contacts)]) if contacts else np.zeros((0, 3))
        fit = remove_table(points, self.config.table, seed=self.config.seed)
        return points[fit.keep], cloud_geometry(self.config, fit)

    def update(self, contacts: Mapping[int, Contacts], vertex: int, planned: int) -> Posterior:
        """The posterior after the press at ``vertex``, given every press's contacts so far."""
        started = time.perf_counter()
        presses = len(contacts)
        cloud, geometry = self.cloud_so_far(contacts)
        label: str | None = None
        confidence = unknown = None
        rejected = decided = False
        probabilities: dict[str, float] = {}
        try:
            features = self.descriptor.compute(cloud, geometry) if len(cloud) >= 3 else None
        except DescriptorError:
            features = None  # too few distinct places felt yet: nothing to name
        if features is not None:
            # What the cell knows before it presses: the planned grid's size (the object's box), and its order.
            result = self.recognizer.posterior(
                features[None, :], min(presses / max(planned, 1), 1.0), planned_area(planned, self.config.grid.step),
                "active" if self.config.grid.order == "active" else "grid",
            )
            row = result.probabilities[0]
            top = int(np.argmax(row))
            label = self.recognizer.classes[top]
            confidence, unknown, rejected = float(row[top]), float(result.unknown[0]), bool(result.rejected[0])
            probabilities = {c: float(p) for c, p in zip(self.recognizer.classes, row, strict=True)}
            if self.rule is not None:
                decided = presses >= self.rule.min_presses and confidence >= self.rule.stop_at and presses < planned
        posterior = Posterior(vertex, presses, planned, label, confidence, unknown, rejected, decided,
                              1000.0 * (time.perf_counter() - started), probabilities)
        self.history.append(posterior)
        if self.on_update is not None:
            self.on_update(posterior)
        return posterior


def final_recognition(
    recognizer: Any, history: list[Posterior], cloud: np.ndarray, geometry: Any, planned: int, name: str
) -> dict[str, Any]:
    """``vtac explore --json``'s ``"recognition"``: the early decision if the rule held, else the model on the whole cloud.

    ``label`` is the decision (a class, or ``unknown``); ``confidence`` its class's probability; ``presses``
    the presses it took; ``stopped_early`` whether the rule held before the grid's end; ``unknown`` P(unknown).
    """
    decided = next((p for p in history if p.decided), None)
    if decided is not None:
        return {
            "label": decided.decision, "class": decided.label, "confidence": decided.confidence, "presses": decided.presses,
            "planned": planned, "stopped_early": True, "unknown": decided.unknown, "rejected": decided.rejected,
            "probabilities": decided.probabilities,
        }
    full = recognise(recognizer, cloud, geometry, name=name)
    presses = history[-1].presses if history else planned
    return {**full, "presses": presses, "planned": planned, "stopped_early": False}


def recorded_rule(records: list[dict[str, Any]]) -> StopRule | None:
    """The stop rule a session's ``/exploration/recognition`` records were decided with (None: recorded without one)."""
    for record in records:
        if record.get("stop_at") is not None:
            return StopRule(float(record["stop_at"]), int(record.get("min_presses") or MIN_PRESSES))
    return None


def compare_decisions(recorded: list[dict[str, Any]], replayed: list[Posterior]) -> tuple[bool, str]:
    """Whether a replay reached the recorded posterior press by press (same top class and decision), and the recorded decision."""
    decided = next((r for r in recorded if r.get("decided")), None)
    what = "none recorded"
    if decided is not None:
        what = f"{'unknown' if decided.get('rejected') else decided.get('label')} after {decided.get('presses')} presses"
    elif recorded:
        what = f"no early stop in {recorded[-1].get('presses')} presses"
    same = len(recorded) == len(replayed) and all(
        r.get("vertex") == p.vertex and r.get("label") == p.label and bool(r.get("decided")) == p.decided
        and bool(r.get("rejected")) == p.rejected
        and (r.get("confidence") is None) == (p.confidence is None)
        and (p.confidence is None or abs(float(r["confidence"]) - p.confidence) <= 1e-9)
        for r, p in zip(recorded, replayed, strict=False)
    )
    return same, what


@dataclass
class OfflineRun:
    """One recorded session pressed again offline in one strategy's order (:func:`anytime_offline`)."""

    session: str
    truth: str | None  # the object's label, for scoring (the directory's, or the simulated world's)
    strategy: str
    planned: int
    posteriors: list[Posterior]
    full_label: str  # the model's decision on the whole recorded cloud (what the full grid says)
    decision: str  # the early decision, or full_label when the rule never held
    presses: int  # presses the decision took

    @property
    def stopped_early(self) -> bool:
        return self.presses < self.planned

    def label_after(self, presses: int) -> str | None:
        """The top class after ``presses`` presses (the full grid's decision once the grid is done)."""
        if presses >= self.planned:
            return self.full_label
        return self.posteriors[presses - 1].decision if presses >= 1 else None


def session_truth(session: Any) -> str | None:
    """The label a recorded session is scored against: its folder's parent in a ``LABEL/SESSION`` layout, else the
    simulated world's object (``shapes-b/clamp`` -> ``clamp``). Scoring only: recognition never reads it."""
    name = getattr(session.config.object, "name", None)
    return None if name is None else str(name).split("/")[-1]


def anytime_offline(
    recognizer: Any, session: str | Any, strategy: str, rule: StopRule, truth: str | None = None
) -> OfflineRun:
    """Press a recorded session again offline in ``strategy``'s order, the posterior after each press.

    The recorded presses are the cell's: an object that does not move between presses feels the same at a vertex
    whatever came before, so the ``active`` order re-plans the recorded grid (its rows and columns) coarse to fine
    and takes each vertex's recorded contacts. Only vertices the session completed are pressed (a session the rule
    stopped early, or an aborted one, has fewer).
    """
    recorded = read_recorded_session(session) if isinstance(session, str | bytes) or hasattr(session, "__fspath__") else session
    plan = recorded.plan
    planned = len(plan)
    order = [int(v) for v in press_order(plan.rows, plan.cols, strategy) if int(v) in recorded.contacts]
    runner = AnytimeRecognizer(recognizer, recorded.config, rule)
    so_far: dict[int, Contacts] = {}
    for vertex in order:
        so_far[vertex] = recorded.contacts[vertex]
        runner.update(so_far, vertex, planned)
    cloud, geometry = runner.cloud_so_far(recorded.contacts)
    full = recognise(recognizer, cloud, geometry, name=str(recorded.segments[0]))
    run = OfflineRun(
        str(recorded.segments[0].parent), truth if truth is not None else session_truth(recorded), strategy, planned,
        runner.history, str(full["label"]), str(full["label"]), len(order),
    )
    return with_rule(run, rule)


def with_rule(run: OfflineRun, rule: StopRule) -> OfflineRun:
    """``run`` decided by ``rule`` instead (the posteriors do not depend on the rule: a sweep replays once)."""
    for posterior in run.posteriors:
        if posterior.presses >= rule.min_presses and posterior.confidence is not None \
                and posterior.confidence >= rule.stop_at and posterior.presses < run.planned:
            return dataclasses.replace(run, decision=str(posterior.decision), presses=posterior.presses)
    return dataclasses.replace(run, decision=run.full_label, presses=len(run.posteriors))


def anytime_curve(runs: list[OfflineRun], max_presses: int | None = None) -> dict[str, Any]:
    """Accuracy against presses over runs of one strategy: ``{"presses": [...], "accuracy": [...]}``, plus the
    decision's accuracy, mean presses and mean share of the grid, and the full grid's accuracy."""
    scored = [r for r in runs if r.truth is not None]
    if not scored:
        return {"presses": [], "accuracy": [], "n": 0}
    top = max_presses or max(r.planned for r in scored)
    ks = list(range(1, top + 1))
    accuracy = [float(np.mean([r.label_after(k) == r.truth for r in scored])) for k in ks]
    return {
        "n": len(scored),
        "presses": ks,
        "accuracy": accuracy,
        "decision_accuracy": float(np.mean([r.decision == r.truth for r in scored])),
        "full_grid_accuracy": float(np.mean([r.full_label == r.truth for r in scored])),
        "mean_presses": float(np.mean([r.presses for r in scored])),
        "mean_planned": float(np.mean([r.planned for r in scored])),
        "mean_share": float(np.mean([r.presses / r.planned for r in scored])),
        "stopped_early": float(np.mean([r.stopped_early for r in scored])),
    }


#: what ``vtac evaluate --anytime --report DIR`` writes
ANYTIME_REPORT_FILES = ("anytime.json", "anytime.png")


def find_sessions(directory: str | Path) -> list[tuple[Path, str | None]]:
    """Every session directory under ``directory`` (one holding ``session.mcap``) and its label from the layout.

    ``DIR/LABEL/SESSION/session.mcap`` labels a session ``LABEL``; a session directly in ``DIR`` has no
    label from the layout (its simulated world's object scores it, :func:`session_truth`).
    """
    root = Path(directory)
    if not root.is_dir():
        raise ConfigError(f"{root}: not a directory of sessions")
    import os

    found = []
    # os.walk follows symbolic links to session directories (Path.rglob does not before Python 3.13).
    mcaps = [Path(top) / "session.mcap" for top, _, files in os.walk(root, followlinks=True) if "session.mcap" in files]
    for mcap in sorted(mcaps):
        session = mcap.parent
        label = session.parent.name if session.parent != root and session.parent.parent == root else None
        found.append((session, label))
    if not found:
        raise ConfigError(f"{root}: holds no session (no session.mcap below it)")
    return found


def anytime_report(
    recognizer: Any, directory: str | Path, rule: StopRule, strategies: Sequence[str] = ("grid", "active"),
    press_seconds: float | None = None,
) -> dict[str, Any]:
    """Accuracy against presses over the recorded sessions under ``directory``, for each strategy, JSON-ready.

    ``press_seconds``: robot time of one press (s), to state the time saved; default the sessions' own mean
    (their simulated duration over their presses) when they recorded it.
    """
    sessions = find_sessions(directory)
    runs: dict[str, list[OfflineRun]] = {s: [] for s in strategies}
    seconds: list[float] = []
    for path, label in sessions:
        recorded = read_recorded_session(path)
        for strategy in strategies:
            runs[strategy].append(anytime_offline(recognizer, recorded, strategy, rule, truth=label))
        if press_seconds is None and recorded.completed:
            # The arm's own clock over the session (its measured states), shared by its presses.
            times = [float(r["state"]["time_s"]) for log in recorded.logs for r in log.topic("/arm/result")
                     if isinstance(r.get("state"), dict) and isinstance(r["state"].get("time_s"), int | float)]
            if len(times) >= 2:
                seconds.append((max(times) - min(times)) / recorded.completed)
    per_press = press_seconds if press_seconds is not None else (float(np.mean(seconds)) if seconds else None)
    out: dict[str, Any] = {"sessions": len(sessions), "rule": rule.to_dict(), "press_seconds": per_press, "strategies": {}}
    for strategy, items in runs.items():
        curve = anytime_curve(items)
        if per_press is not None and curve.get("n"):
            curve["robot_seconds_saved"] = per_press * (curve["mean_planned"] - curve["mean_presses"])
        curve["sessions"] = [{"session": r.session, "truth": r.truth, "decision": r.decision, "presses": r.presses,
                              "planned": r.planned, "full_grid": r.full_label} for r in items]
        out["strategies"][strategy] = curve
    return out


def plot_anytime(report: dict[str, Any], path: Path, *, overwrite: bool = False) -> Path:
    """Accuracy against presses for each strategy, the full grid's accuracy and each strategy's decision marked."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure


    figure = Figure(figsize=(7.0, 4.2))
    FigureCanvasAgg(figure)
    axes = figure.add_subplot(1, 1, 1)
    for strategy, curve in report["strategies"].items():
        if not curve.get("n"):
            continue
        line = axes.plot(curve["presses"], [100 * a for a in curve["accuracy"]], label=f"{strategy}")[0]
        axes.plot([curve["mean_presses"]], [100 * curve["decision_accuracy"]], "o", color=line.get_color(),
                  label=f"{strategy}: decision ({curve['mean_presses']:.1f} presses, {100 * curve['decision_accuracy']:.0f} %)")
        full = 100 * curve["full_grid_accuracy"]
    axes.axhline(full, color="grey", linestyle="--", label=f"full grid ({full:.0f} %)")
    axes.set_xlabel("presses")
    axes.set_ylabel("accuracy (%)")
    axes.set_ylim(0, 102)
    rule = report["rule"]
    axes.set_title(f"anytime recognition, {report['sessions']} sessions, stop at p >= {rule['stop_at']}, "
                   f"at least {rule['min_presses']} presses", fontsize=9)
    axes.legend(fontsize=8, loc="lower right")
    figure.tight_layout()
    with atomic_output(path, overwrite=overwrite) as tmp:
        figure.savefig(tmp, dpi=100, format="png")
    return path
