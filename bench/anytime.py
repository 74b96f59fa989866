"""Anytime recognition benchmark: presses used, accuracy at the decision, open set, posterior update time.

Runs on the frozen generalization benchmarks (``bench/generalization.py build/freeze``): for each,
the default pipeline is trained on its visual clouds (and its unlabelled tactile ones), then every
recorded session is pressed again offline, press by press, in the order of each strategy
(:func:`exploration.anytime.anytime_offline`: ``grid`` is the recorded serpentine, ``active`` the
recorded grid re-planned coarse to fine, each vertex's recorded contacts).

Reported per benchmark:

- the full grid's accuracy (the model on each whole recorded cloud), ECE, and the share of known objects the
  unknown-object score rejects with the whole library;
- per strategy, with the stop rule: accuracy at the decision, mean presses and mean share of the
  grid pressed, share of sessions stopped early;
- open set (benchmarks of 12 classes or more): 3 classes withheld from the library in turn (seeded draws),
  AUROC of P(unknown) known against unknown, accuracy on the known objects (a rejected known
  object counts as wrong) against the closed-set model's on the same objects, share of unknown ones
  rejected;
- posterior update time after a press (median, p95, max, ms), beside the time of one full-cloud
  recognition in the same run (the reference).

``orders`` compares the press orders with hindsight-greedy information-driven ones (``greedy-entropy``,
``greedy-oracle``: :func:`_greedy_run`) over the first presses.

``tune`` sweeps the stop rule on one benchmark (T, the tuning benchmark) and prints the cheapest
rule whose decisions stay within 2 points of the full grid; ``run`` reports every benchmark once
with the rule given.

Usage::

    python bench/anytime.py tune --root /work/gen-data --bench T
    python bench/anytime.py run --root /work/gen-data --stop-at 0.9 --min-presses 3 --json anytime.json
    python bench/anytime.py orders --root /work/gen-data --bench T --presses 12
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

# Run as a script, this directory comes first on sys.path, and bench/recognition.py would shadow the package.
if sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
    sys.path.pop(0)

import numpy as np  # noqa: E402

#: C to T2 were added after the tuning (bench/generalization.py)
BENCHES = ("T", "A", "A-rig", "B-rig", "T-rig", "C", "C-rig", "D", "D-rig", "T2")
STOP_AT = (0.7, 0.8, 0.9, 0.95, 0.98, 0.99)
#: benchmarks with at least this many classes get the open-set test (3 classes withheld in turn)
OPEN_SET_MIN_CLASSES = 12
MIN_PRESSES = (3, 5, 8)


def _train(visual: Path, tactile: Path, keep: set[str] | None = None, unknown_space: str = "mapped") -> Any:
    from recognition.cache import DescriptorCache
    from recognition.evaluate import DEFAULT_PIPELINE, adapt_config_to_target, load_dataset_clouds, load_dataset_geometries
    from recognition.pipeline import make_config, train

    clouds, labels, paths = load_dataset_clouds(visual)
    if keep is not None:
        chosen = [i for i, label in enumerate(labels) if label in keep]
        clouds, labels, paths = [clouds[i] for i in chosen], [labels[i] for i in chosen], [paths[i] for i in chosen]
    t_clouds, _, t_paths = load_dataset_clouds(tactile)
    config = adapt_config_to_target(make_config(DEFAULT_PIPELINE), tactile)
    return train(clouds, labels, t_clouds, config=config, cache=DescriptorCache(), source_names=paths,
                 target_names=t_paths, source_geometries=load_dataset_geometries(paths),
                 target_geometries=load_dataset_geometries(t_paths), unknown_space=unknown_space)


def _sessions(bench: Path) -> list[Path]:
    return sorted(p for p in (bench / "sessions").iterdir() if (p / "session.mcap").is_file())


def _offline(recognizer: Any, sessions: list[Path]) -> dict[str, list[Any]]:
    from exploration.anytime import StopRule, anytime_offline
    from exploration.sessiondir import read_recorded_session

    runs: dict[str, list[Any]] = {"grid": [], "active": []}
    for session in sessions:
        recorded = read_recorded_session(session)
        for strategy in runs:
            runs[strategy].append(anytime_offline(recognizer, recorded, strategy, StopRule(1.0)))
    return runs


def _summary(runs: dict[str, list[Any]], stop_at: float, min_presses: int,
             grid_stop_at: float | None = None) -> dict[str, Any]:
    from exploration.anytime import StopRule, anytime_curve, with_rule

    out: dict[str, Any] = {}
    for strategy, items in runs.items():
        p = grid_stop_at if strategy == "grid" and grid_stop_at is not None else stop_at
        curve = anytime_curve([with_rule(r, StopRule(p, min_presses)) for r in items])
        curve["stop_at"] = p
        out[strategy] = {k: curve[k] for k in ("n", "stop_at", "decision_accuracy", "full_grid_accuracy", "mean_presses",
                                               "mean_planned", "mean_share", "stopped_early")}
        out[strategy]["curve"] = {"presses": curve["presses"], "accuracy": curve["accuracy"]}
    return out


def _ece(recognizer: Any, tactile: Path) -> dict[str, float]:
    from recognition.evaluate import load_dataset_clouds, load_dataset_geometries
    from recognition.metrics import expected_calibration_error

    clouds, labels, paths = load_dataset_clouds(tactile)
    predictions = recognizer.predict(clouds, geometries=load_dataset_geometries(paths))
    index = {c: i for i, c in enumerate(recognizer.classes)}
    truth = np.array([index.get(label, -1) for label in labels])
    return {"accuracy": float(np.mean(np.array(predictions.labels) == np.array(labels))),
            "ece": expected_calibration_error(predictions.probabilities, truth),
            # known objects (the whole library) the unknown-object score calls unknown at the full grid
            "known_rejected": float(np.mean(predictions.rejected))}


def _open_set(visual: Path, tactile: Path, closed: Any, draws: int, seed: int,
              unknown_space: str = "mapped") -> dict[str, Any]:
    from recognition.evaluate import load_dataset_clouds, load_dataset_geometries
    from recognition.metrics import auroc

    clouds, labels, paths = load_dataset_clouds(tactile)
    geometries = load_dataset_geometries(paths)
    X_closed = closed.describe(clouds, geometries=geometries)
    closed_labels = np.array(closed.predict_features(X_closed).labels)
    classes = sorted(set(labels))
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(draws):
        withheld = sorted(rng.choice(classes, 3, replace=False).tolist())
        model = _train(visual, tactile, set(classes) - set(withheld), unknown_space)
        predictions = model.predict_features(model.describe(clouds, geometries=geometries))
        unknown = np.array([label in withheld for label in labels])
        decided = np.where(predictions.rejected, "unknown", np.array(predictions.labels))
        truth = np.array(labels)
        rows.append({
            "withheld": withheld,
            "auroc": auroc(predictions.unknown[unknown], predictions.unknown[~unknown]),
            "known_accuracy": float(np.mean(decided[~unknown] == truth[~unknown])),
            "closed_known_accuracy": float(np.mean(closed_labels[~unknown] == truth[~unknown])),
            "known_rejected": float(np.mean(predictions.rejected[~unknown])),
            "unknown_rejected": float(np.mean(predictions.rejected[unknown])),
        })
    mean = {key: float(np.mean([r[key] for r in rows])) for key in rows[0] if key != "withheld"}
    return {"draws": rows, "mean": mean}


def _timing(recognizer: Any, runs: dict[str, list[Any]], tactile: Path) -> dict[str, float]:
    from recognition.evaluate import load_dataset_clouds, load_dataset_geometries

    updates = np.array([p.update_ms for items in runs.values() for r in items for p in r.posteriors])
    clouds, _, paths = load_dataset_clouds(tactile)
    geometries = load_dataset_geometries(paths)
    reference = []
    for cloud, geometry in list(zip(clouds, geometries, strict=True))[:20]:
        started = time.perf_counter()
        recognizer.predict([cloud], geometries=[geometry])
        reference.append(1000.0 * (time.perf_counter() - started))
    median_reference = float(np.median(reference))
    return {"updates": int(len(updates)), "median_ms": float(np.median(updates)), "p95_ms": float(np.percentile(updates, 95)),
            "max_ms": float(updates.max()), "reference_full_recognition_ms": median_reference,
            "median_over_reference": float(np.median(updates)) / median_reference}


#: presses the greedy references look ahead for (each step scores every remaining vertex)
GREEDY_PRESSES = 12
GREEDY = ("greedy-entropy", "greedy-oracle")


def _greedy_run(recognizer: Any, recorded: Any, criterion: str, truth: str | None, presses: int) -> dict[str, Any]:
    """A recorded session pressed in a hindsight-greedy order: each next press the remaining vertex whose *recorded*
    contacts, added to those so far, give the lowest posterior entropy (``greedy-entropy``: what an expected-information
    choice aims at, with the expectation replaced by the outcome, so at least as informed as any real strategy) or the
    highest probability of the true class (``greedy-oracle``: reads the label, a bound on any order with this posterior).
    Returns the top class and its probability after each press."""
    from exploration.anytime import AnytimeRecognizer
    from recognition.anytime import planned_area
    from recognition.descriptors.base import DescriptorError

    runner = AnytimeRecognizer(recognizer, recorded.config, None)
    planned = len(recorded.plan)
    area = planned_area(planned, recorded.config.grid.step)
    classes = list(recognizer.classes)
    target = classes.index(truth) if truth in classes else None
    if criterion == "greedy-oracle" and target is None:
        raise SystemExit(f"{recorded.segments[0]}: greedy-oracle needs the session's label among the model's classes")
    so_far: dict[int, Any] = {}
    remaining = sorted(recorded.contacts)
    labels: list[str | None] = []
    confidence: list[float | None] = []
    for k in range(1, min(presses, len(remaining)) + 1):
        rows, candidates = [], []
        for vertex in remaining:
            cloud, geometry = runner.cloud_so_far({**so_far, vertex: recorded.contacts[vertex]})
            try:
                if len(cloud) >= 3:
                    rows.append(runner.descriptor.compute(cloud, geometry))
                    candidates.append(vertex)
            except DescriptorError:
                pass
        if not rows:  # no single press describes anything yet: take the next vertex in the plan's numbering
            vertex = remaining.pop(0)
            so_far[vertex] = recorded.contacts[vertex]
            labels.append(None)
            confidence.append(None)
            continue
        probabilities = recognizer.posterior(np.vstack(rows), min(k / planned, 1.0), area, "active").probabilities
        if criterion == "greedy-oracle":
            best = int(np.argmax(probabilities[:, target]))
        else:
            entropy = -np.sum(probabilities * np.log(np.clip(probabilities, 1e-12, None)), axis=1)
            best = int(np.argmin(entropy))
        vertex = candidates[best]
        so_far[vertex] = recorded.contacts[vertex]
        remaining.remove(vertex)
        labels.append(classes[int(np.argmax(probabilities[best]))])
        confidence.append(float(np.max(probabilities[best])))
    return {"labels": labels, "confidence": confidence}


def orders(root: Path, names: list[str], presses: int, stop_at: float, min_presses: int) -> list[dict[str, Any]]:
    """How close the ``active`` order comes to hindsight-greedy information-driven orders: accuracy after each of the
    first ``presses`` presses, and the stop rule's decision within them, for grid, active and the greedy references."""
    from exploration.anytime import StopRule, anytime_offline, session_truth
    from exploration.sessiondir import read_recorded_session

    results = []
    for name in names:
        bench = root / name
        started = time.monotonic()
        recognizer = _train(bench / "visual", bench / "tactile")
        curves: dict[str, list[list[bool]]] = {s: [] for s in ("grid", "active", *GREEDY)}
        decisions: dict[str, list[tuple[bool, int]]] = {s: [] for s in curves}
        for session in _sessions(bench):
            recorded = read_recorded_session(session)
            truth = session_truth(recorded)
            runs: dict[str, tuple[list[str | None], list[float | None]]] = {}
            for strategy in ("grid", "active"):
                run = anytime_offline(recognizer, recorded, strategy, StopRule(1.0), truth=truth)
                posteriors = run.posteriors[:presses]
                runs[strategy] = ([p.label for p in posteriors], [p.confidence for p in posteriors])
            for criterion in GREEDY:
                greedy = _greedy_run(recognizer, recorded, criterion, truth, presses)
                runs[criterion] = (greedy["labels"], greedy["confidence"])
            for strategy, (labels, confidence) in runs.items():
                curves[strategy].append([label == truth for label in labels])
                stop = next((k for k, c in enumerate(confidence, 1) if k >= min_presses and c is not None and c >= stop_at),
                            None)
                decisions[strategy].append((stop is not None and labels[stop - 1] == truth, stop or 0))
            print(f"[{name}] {session.name} ({truth}): right after "
                  + ", ".join(f"{s} {sum(curves[s][-1])}" for s in curves) + f" of {presses} presses", flush=True)
        summary: dict[str, Any] = {"bench": name, "presses": presses, "stop_at": stop_at, "min_presses": min_presses,
                                   "sessions": len(curves["grid"])}
        for strategy, items in curves.items():
            width = max(len(i) for i in items)
            accuracy = [float(np.mean([i[k] if k < len(i) else i[-1] for i in items])) for k in range(width)]
            stopped = [d for d in decisions[strategy] if d[1] > 0]
            summary[strategy] = {
                "accuracy_after": accuracy,
                "stopped_within": len(stopped) / len(items),
                "decision_accuracy": float(np.mean([d[0] for d in stopped])) if stopped else None,
                "mean_presses": float(np.mean([d[1] for d in stopped])) if stopped else None,
            }
            print(f"[{name}] {strategy:15s} accuracy after 1..{width} presses: "
                  + " ".join(f"{100 * a:.0f}" for a in accuracy)
                  + (f"; P {stop_at} min {min_presses} within {presses}: {100 * summary[strategy]['stopped_within']:.0f} % "
                     f"stopped, {100 * summary[strategy]['decision_accuracy']:.1f} % right at "
                     f"{summary[strategy]['mean_presses']:.1f} presses" if stopped else ""), flush=True)
        summary["wall_s"] = round(time.monotonic() - started, 1)
        results.append(summary)
    return results


def tune(root: Path, name: str) -> dict[str, Any]:
    """The stop rule swept on one benchmark: the cheapest one within 2 points of the full grid, per strategy."""
    recognizer = _train(root / name / "visual", root / name / "tactile")
    runs = _offline(recognizer, _sessions(root / name))
    table = []
    for stop_at in STOP_AT:
        for min_presses in MIN_PRESSES:
            summary = _summary(runs, stop_at, min_presses)
            table.append({"stop_at": stop_at, "min_presses": min_presses,
                          **{f"{s}_{k}": summary[s][k] for s in summary for k in ("decision_accuracy", "mean_share")},
                          "full_grid_accuracy": summary["grid"]["full_grid_accuracy"]})
            row = table[-1]
            print(f"[{name}] P {stop_at:.2f} min {min_presses}: grid {100 * row['grid_decision_accuracy']:.1f} % "
                  f"at {100 * row['grid_mean_share']:.1f} % of the presses, active {100 * row['active_decision_accuracy']:.1f} % "
                  f"at {100 * row['active_mean_share']:.1f} % (full grid {100 * row['full_grid_accuracy']:.1f} %)", flush=True)
    ok = [r for r in table if min(r["grid_decision_accuracy"], r["active_decision_accuracy"]) >= r["full_grid_accuracy"] - 0.02]
    best = min(ok, key=lambda r: r["grid_mean_share"] + r["active_mean_share"]) if ok else None
    print(f"[{name}] chosen: {best}", flush=True)
    return {"bench": name, "table": table, "chosen": best}


def run(root: Path, names: list[str], stop_at: float, min_presses: int, draws: int, grid_stop_at: float | None = None,
        output: Path | None = None, unknown_space: str = "mapped") -> list[dict[str, Any]]:
    results: list[dict[str, Any]] = []
    for name in names:
        bench = root / name
        started = time.monotonic()
        recognizer = _train(bench / "visual", bench / "tactile", unknown_space=unknown_space)
        runs = _offline(recognizer, _sessions(bench))
        result: dict[str, Any] = {"bench": name, "stop_at": stop_at, "min_presses": min_presses, "unknown_space": unknown_space,
                                  "full_grid": _ece(recognizer, bench / "tactile"),
                                  **_summary(runs, stop_at, min_presses, grid_stop_at),
                                  "timing": _timing(recognizer, runs, bench / "tactile")}
        for p in sorted({0.7, 0.8, 0.9, 0.95, 0.98} | {stop_at}):  # the whole trade-off, beside the chosen rule
            result.setdefault("sweep", []).append({"stop_at": p, **{s: {k: v for k, v in c.items() if k != "curve"}
                                                                     for s, c in _summary(runs, p, min_presses).items()}})
        if len({p.name for p in (bench / "visual").iterdir() if p.is_dir()}) >= OPEN_SET_MIN_CLASSES:
            result["open_set"] = _open_set(bench / "visual", bench / "tactile", recognizer, draws, 16, unknown_space)
        result["wall_s"] = round(time.monotonic() - started, 1)
        results.append(result)
        if output is not None:  # after every benchmark: a long run's first results are not lost
            output.write_text(json.dumps(results, indent=1) + "\n")
        g, a, t = result["grid"], result["active"], result["timing"]
        print(f"[{name}] full grid {100 * result['full_grid']['accuracy']:.1f} % (ECE {result['full_grid']['ece']:.3f}, "
              f"known rejected {100 * result['full_grid']['known_rejected']:.1f} %); "
              f"grid (P {g['stop_at']}): {100 * g['decision_accuracy']:.1f} % at {100 * g['mean_share']:.1f} % of the presses "
              f"({g['mean_presses']:.1f} of {g['mean_planned']:.1f}); active: {100 * a['decision_accuracy']:.1f} % at "
              f"{100 * a['mean_share']:.1f} % ({a['mean_presses']:.1f}); update {t['median_ms']:.1f} ms median, "
              f"{t['p95_ms']:.1f} p95, {t['max_ms']:.1f} max (x{t['median_over_reference']:.2f} a full recognition)", flush=True)
        if "open_set" in result:
            m = result["open_set"]["mean"]
            print(f"[{name}] open set (3 withheld, {draws} draws): AUROC {m['auroc']:.3f}, known accuracy "
                  f"{100 * m['known_accuracy']:.1f} % (closed set {100 * m['closed_known_accuracy']:.1f} %), unknown rejected "
                  f"{100 * m['unknown_rejected']:.1f} %, known rejected {100 * m['known_rejected']:.1f} %", flush=True)
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("tune", help="sweep the stop rule on one benchmark")
    t.add_argument("--root", type=Path, required=True)
    t.add_argument("--bench", default="T", choices=BENCHES)
    t.add_argument("--json", type=Path, default=None)
    r = sub.add_parser("run", help="report every benchmark with one stop rule")
    r.add_argument("--root", type=Path, required=True)
    r.add_argument("--bench", nargs="+", default=list(BENCHES), choices=BENCHES)
    r.add_argument("--stop-at", type=float, required=True)
    r.add_argument("--min-presses", type=int, required=True)
    r.add_argument("--draws", type=int, default=3, help="open set: withheld-class draws")
    r.add_argument("--grid-stop-at", type=float, default=None, help="another probability for the grid order")
    r.add_argument("--json", type=Path, default=None)
    r.add_argument("--unknown-space", default="mapped", choices=("mapped", "truncated"),
                   help="the unknown-object score's distance (docs/anytime.md)")
    o = sub.add_parser("orders", help="active and grid against hindsight-greedy information-driven orders")
    o.add_argument("--root", type=Path, required=True)
    o.add_argument("--bench", nargs="+", default=["T"], choices=BENCHES)
    o.add_argument("--presses", type=int, default=GREEDY_PRESSES)
    o.add_argument("--stop-at", type=float, default=0.8)
    o.add_argument("--min-presses", type=int, default=5)
    o.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    if args.command == "tune":
        out: Any = tune(args.root, args.bench)
    elif args.command == "orders":
        out = orders(args.root, args.bench, args.presses, args.stop_at, args.min_presses)
    else:
        out = run(args.root, args.bench, args.stop_at, args.min_presses, args.draws, args.grid_stop_at, args.json,
                  args.unknown_space)
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
