"""Results of an evaluation and their reports: accuracy tables, per-class summaries, CSV, JSON and the confusion PNG.

:class:`CellResult` is one descriptor + transfer + classifier cell (its confusion matrix, per-class accuracies
and confidence interval), :class:`Evaluation` a table of them; :func:`write_report` writes ``results.csv``,
``confusion.json`` and ``confusion.png`` (:func:`plot_confusion`). The experiments that fill them are in
:mod:`recognition.evaluate`, the statistics in :mod:`recognition.metrics`.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from outputs import atomic_output, atomic_write_text, check_output_dir
from recognition.classifiers import CLASSIFIERS
from recognition.errors import PipelineConfigError
from recognition.metrics import BOOTSTRAP_RESAMPLES, CONFIDENCE


@dataclass(frozen=True)
class CellResult:
    """One table cell: a descriptor + transfer + classifier combination."""

    descriptor: str
    transfer: str
    classifier: str
    pipeline: str
    accuracy: float  # fraction of scored target samples recognised, in [0, 1]
    n_scored: int
    labels: tuple[str, ...]  # confusion-matrix axis: the source classes
    confusion: np.ndarray  # (n_labels, n_labels) counts, rows true label, columns predicted
    ci95: tuple[float, float] | None = None  # bootstrap confidence interval of ``accuracy`` (level: Evaluation.bootstrap)

    @property
    def per_class(self) -> dict[str, float]:
        """Accuracy of each class that has scored clouds: its diagonal count over its row of the confusion matrix."""
        totals = self.confusion.sum(axis=1)
        return {
            label: float(self.confusion[i, i] / totals[i]) for i, label in enumerate(self.labels) if totals[i] > 0
        }

    @property
    def per_class_counts(self) -> dict[str, int]:
        """Scored clouds of each class that has any."""
        totals = self.confusion.sum(axis=1)
        return {label: int(totals[i]) for i, label in enumerate(self.labels) if totals[i] > 0}

    def to_dict(self) -> dict[str, Any]:
        return {
            "descriptor": self.descriptor,
            "transfer": self.transfer,
            "classifier": self.classifier,
            "pipeline": self.pipeline,
            "accuracy": self.accuracy,
            "n_scored": self.n_scored,
            "ci95": None if self.ci95 is None else [self.ci95[0], self.ci95[1]],
            "per_class": self.per_class,
            "confusion": {"labels": list(self.labels), "matrix": self.confusion.tolist()},
        }

    def ci_text(self) -> str:
        """``"95 % CI 40.0-66.7 %"``, or an empty string without an interval."""
        if self.ci95 is None:
            return ""
        return f"95 % CI {100 * self.ci95[0]:.1f}-{100 * self.ci95[1]:.1f} %"

    def summary(self) -> str:
        """Accuracy with its interval, per-class accuracies and the confusion matrix, as text."""
        ci = f" ({self.ci_text()})" if self.ci95 is not None else ""
        lines = [
            f"{self.pipeline}: {self.descriptor} + {self.transfer} + {self.classifier}",
            f"accuracy {100 * self.accuracy:.1f} %{ci}, {int(np.trace(self.confusion))} of {self.n_scored} clouds",
            "",
        ]
        counts, accuracies = self.per_class_counts, self.per_class
        width = max(5, *(len(label) for label in self.labels))
        lines.append(f"{'class':<{width}} {'clouds':>6} {'right':>6} {'accuracy':>9}")
        for i, label in enumerate(self.labels):
            if label in counts:
                lines.append(f"{label:<{width}} {counts[label]:>6} {int(self.confusion[i, i]):>6} "
                             f"{100 * accuracies[label]:>8.1f}%")
        lines += ["", "confusion matrix (rows true class, columns predicted class by number, '.' = 0):"]
        n = len(self.labels)
        cell = max(2, len(str(n)), len(str(int(self.confusion.max(initial=0)))))
        lines.append(" " * (width + 4) + " ".join(f"{j + 1:>{cell}}" for j in range(n)))
        for i, label in enumerate(self.labels):
            values = " ".join(f"{int(v) if v else '.':>{cell}}" for v in self.confusion[i])
            lines.append(f"{i + 1:>2} {label:<{width}} {values}")
        return "\n".join(lines)


@dataclass
class Evaluation:
    """An accuracy table and what it was computed on."""

    mode: str  # "cross-modal" or "cross-validation"
    results: list[CellResult]
    n_source: int
    n_target: int
    equalize: bool | None = None
    folds: int | None = None
    shared_labels: tuple[str, ...] = ()
    source_only_labels: tuple[str, ...] = ()
    target_only_labels: tuple[str, ...] = ()
    notes: list[str] = field(default_factory=list)
    #: how the cells' confidence intervals were computed
    bootstrap: dict[str, Any] = field(
        default_factory=lambda: {"resamples": BOOTSTRAP_RESAMPLES, "level": CONFIDENCE, "seed": 0}
    )
    #: one pipeline (:func:`evaluate_config`): ``{"ece", "bins"}`` of its calibrated probabilities on the scored clouds
    calibration: dict[str, Any] | None = None
    #: one pipeline, target labels the source lacks: ``{"auroc", "known_accuracy", "unknown_rejected", ...}``
    open_set: dict[str, Any] | None = None

    def best(self) -> CellResult:
        """Highest accuracy (the first in table order on ties)."""
        if not self.results:
            raise PipelineConfigError("the evaluation has no results")
        return max(self.results, key=lambda r: r.accuracy)

    def to_json(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "results": [r.to_dict() for r in self.results],
            "n_source": self.n_source,
            "n_target": self.n_target,
            "equalize": self.equalize,
            "folds": self.folds,
            "shared_labels": list(self.shared_labels),
            "source_only_labels": list(self.source_only_labels),
            "target_only_labels": list(self.target_only_labels),
            "notes": list(self.notes),
            "bootstrap": dict(self.bootstrap),
            **({"calibration": dict(self.calibration)} if self.calibration is not None else {}),
            **({"open_set": dict(self.open_set)} if self.open_set is not None else {}),
        }

    def confidence_text(self) -> str:
        """The calibration and open-set lines of the text report (empty without them)."""
        lines = []
        if self.calibration is not None:
            lines.append(f"calibration: expected calibration error {self.calibration['ece']:.3f} "
                         f"({self.calibration['bins']} bins, calibrated on the source only)")
        if self.open_set is not None:
            o = self.open_set
            lines.append(f"open set ({o['n_unknown']} clouds of {len(o['unknown_labels'])} classes the source lacks): "
                         f"AUROC {o['auroc']:.3f}, known accuracy {100 * o['known_accuracy']:.1f} % "
                         f"({100 * o['known_rejected']:.1f} % of known rejected), unknown rejected "
                         f"{100 * o['unknown_rejected']:.1f} %")
        return "\n".join(lines)

    def table(self) -> str:
        """Rows descriptor + transfer, columns classifier, accuracies in percent."""
        classifiers = list(dict.fromkeys(r.classifier for r in self.results))
        rows = list(dict.fromkeys((r.descriptor, r.transfer) for r in self.results))
        cell = {(r.descriptor, r.transfer, r.classifier): r.accuracy for r in self.results}
        titles = [CLASSIFIERS[c].title if c in CLASSIFIERS else c for c in classifiers]
        width = max(7, *(len(t) for t in titles))
        header = f"{'descriptor':<11} {'transfer':<9}" + "".join(f" {t:>{width}}" for t in titles)
        lines = [header, "-" * len(header)]
        for descriptor, transfer in rows:
            values = []
            for c in classifiers:
                value = cell.get((descriptor, transfer, c))
                values.append(f" {'-' if value is None else f'{100 * value:.1f}':>{width}}")
            lines.append(f"{descriptor:<11} {transfer:<9}" + "".join(values))
        return "\n".join(lines)


REPORT_FILES = ("results.csv", "confusion.json", "confusion.png")


def check_report_output(directory: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """Check, before the evaluation, that :func:`write_report` may write its files into ``directory``."""
    return check_output_dir(directory, REPORT_FILES, overwrite=overwrite)


def write_report(evaluation: Evaluation, directory: str | os.PathLike[str], *, overwrite: bool = True) -> list[Path]:
    """Write ``results.csv`` (every cell, with its interval), ``confusion.json`` and ``confusion.png`` (the best cell).

    ``confusion.json`` holds the best cell's fields (:meth:`CellResult.to_dict`: accuracy, ``ci95``,
    ``per_class``), its matrix as ``labels`` + ``matrix`` (rows true, columns predicted) and the
    evaluation's ``bootstrap`` settings. Each file is written atomically; existing ones are
    replaced only with ``overwrite`` (:data:`REPORT_FILES`, checked before the first is written).
    """
    out = check_report_output(directory, overwrite=overwrite)
    csv_path = out / "results.csv"
    rows = io.StringIO(newline="")
    writer = csv.writer(rows)
    writer.writerow(["descriptor", "transfer", "classifier", "pipeline", "accuracy", "n_scored", "ci95_low", "ci95_high"])
    for r in evaluation.results:
        low, high = ("", "") if r.ci95 is None else (f"{r.ci95[0]:.6f}", f"{r.ci95[1]:.6f}")
        writer.writerow([r.descriptor, r.transfer, r.classifier, r.pipeline, f"{r.accuracy:.6f}", r.n_scored, low, high])
    atomic_write_text(csv_path, rows.getvalue(), overwrite=overwrite)
    best = evaluation.best()
    json_path = out / "confusion.json"
    cell = {key: value for key, value in best.to_dict().items() if key != "confusion"}  # the matrix is given flat below
    atomic_write_text(json_path, json.dumps({
        **cell, "mode": evaluation.mode, "labels": list(best.labels), "matrix": best.confusion.tolist(),
        "rows": "true label", "columns": "predicted label", "bootstrap": dict(evaluation.bootstrap),
    }, indent=2), overwrite=overwrite)
    ci = f" ({best.ci_text()})" if best.ci95 is not None else ""
    title = f"{best.pipeline}: {best.descriptor} + {best.transfer}, {best.classifier}: {100 * best.accuracy:.1f} %{ci}"
    png_path = plot_confusion(best.confusion, best.labels, out / "confusion.png", title, overwrite=overwrite)
    return [csv_path, json_path, png_path]


def plot_confusion(
    confusion: np.ndarray, labels: Sequence[str], path: str | os.PathLike[str], title: str, *, overwrite: bool = True
) -> Path:
    """A confusion matrix as PNG: each row's share of its true class, coloured, with the counts written in.

    Rows are true labels, columns predicted ones, in the order of ``labels``; returns the path.
    """
    # Figure + Agg canvas directly: no pyplot, no global backend switch in a library; matplotlib (over half a
    # second to import) only once a figure is drawn.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    confusion = np.asarray(confusion)
    n = len(labels)
    size = max(4.0, 0.45 * n + 2.0)
    figure = Figure(figsize=(size, size))
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    row_sums = confusion.sum(axis=1, keepdims=True)
    normalised = np.divide(confusion, row_sums, out=np.zeros(confusion.shape), where=row_sums > 0)
    image = axes.imshow(normalised, vmin=0.0, vmax=1.0, cmap="Blues")
    axes.set_xticks(range(n), list(labels), rotation=90)
    axes.set_yticks(range(n), list(labels))
    axes.set_xlabel("predicted")
    axes.set_ylabel("true")
    for i in range(n):
        for j in range(n):
            if confusion[i, j]:
                axes.text(j, i, str(int(confusion[i, j])), ha="center", va="center",
                          color="white" if normalised[i, j] > 0.5 else "black", fontsize=8)
    axes.set_title(title, fontsize=9)
    figure.colorbar(image, ax=axes, fraction=0.046, pad=0.04, label="share of the true class's clouds")
    figure.tight_layout()
    path = Path(path)
    with atomic_output(path, overwrite=overwrite) as tmp:
        figure.savefig(tmp, dpi=100)
    return path
