"""Cross-modal benchmarks: build them with the real commands, then print the tables.

Two benchmarks of the 15 built-in objects, each made of

- ``DIR/visual/<label>/NNN.pcd``: ``vtac capture --object all --views 40 --poses 2 --seed S``
  (camera frame, table removed);
- ``DIR/tactile/<label>/<K>.pcd``: the ``cloud.pcd`` of ``vtac explore --object <label> --seed K --json``
  (robot base frame, +z up, object pose random for the seed, default 1 cm grid), the session
  directory kept under ``DIR/sessions/<label>-<K>``.

``T`` is the tuning benchmark, ``U`` the untuned one (different seeds, hence different object
placements for the camera and the arm)::

    python bench/crossmodal.py build --bench T --root /work/bench-data --jobs 2
    python bench/crossmodal.py build --bench U --root /work/bench-data --jobs 2
    python bench/crossmodal.py evaluate --root /work/bench-data

``build`` is resumable: a tactile cloud already copied is not explored again, and a finished
visual set is not re-captured. Every command runs niced.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# Run as a script, this directory comes first on sys.path, and bench/recognition.py would shadow the package.
if sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
    sys.path.pop(0)

OBJECTS = (
    "cup_mat", "mat", "tweezers", "spanner", "socket_wrench", "wrench", "allen_key", "ruler",
    "shaver", "hairpin", "pincers", "holder", "small_tape", "tape", "mouse",
)


@dataclass(frozen=True)
class BenchSpec:
    """Seeds of one benchmark: the camera's dataset seed and the tactile exploration seeds."""

    name: str
    visual_seed: int
    tactile_seeds: tuple[int, ...]


BENCHES = {
    "T": BenchSpec("T", visual_seed=1000, tactile_seeds=(1, 2, 3, 4, 5)),
    "U": BenchSpec("U", visual_seed=2000, tactile_seeds=(101, 102, 103, 104, 105)),
}


def _vtac() -> str:
    exe = Path(sys.executable).with_name("vtac")
    return str(exe) if exe.exists() else "vtac"


def _run(cmd: list[str], log: Path) -> tuple[int, float, str]:
    start = time.monotonic()
    with open(log, "w") as err:
        proc = subprocess.run(["nice", "-n", "10", *cmd], stdout=subprocess.PIPE, stderr=err, text=True)
    return proc.returncode, time.monotonic() - start, proc.stdout


def build_visual(root: Path, spec: BenchSpec, views: int, poses: int) -> None:
    out = root / spec.name / "visual"
    done = out / ".done"
    if done.exists():
        print(f"[{spec.name}] visual: already built", flush=True)
        return
    if out.exists():
        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [_vtac(), "capture", "--object", "all", "--views", str(views), "--poses", str(poses),
           "--seed", str(spec.visual_seed), "-o", str(out)]
    rc, wall, _ = _run(cmd, root / spec.name / "capture.log")
    if rc != 0:
        raise SystemExit(f"[{spec.name}] vtac capture failed (exit {rc}); see {root / spec.name / 'capture.log'}")
    done.write_text(json.dumps({"seed": spec.visual_seed, "views": views, "poses": poses, "wall_s": wall}))
    n = sum(1 for _ in out.glob("*/*.pcd"))
    print(f"[{spec.name}] visual: {n} clouds in {wall:.0f} s", flush=True)


def explore_one(root: Path, spec: BenchSpec, name: str, seed: int) -> dict:
    bench = root / spec.name
    target = bench / "tactile" / name / f"{seed}.pcd"
    summary_path = bench / "sessions" / f"{name}-{seed}.json"
    if target.exists() and summary_path.exists():
        return json.loads(summary_path.read_text())
    session = bench / "sessions" / f"{name}-{seed}"
    if session.exists():
        shutil.rmtree(session)
    session.parent.mkdir(parents=True, exist_ok=True)
    cmd = [_vtac(), "explore", "--object", name, "--seed", str(seed), "--json", "-o", str(session)]
    rc, wall, stdout = _run(cmd, bench / "sessions" / f"{name}-{seed}.log")
    summary: dict = {"object": name, "seed": seed, "exit": rc, "wall_s": round(wall, 1)}
    if rc == 0:
        try:
            summary.update(json.loads(stdout.strip().splitlines()[-1]))
        except (json.JSONDecodeError, IndexError):
            summary["stdout"] = stdout[-500:]
        cloud = session / "cloud.pcd"
        if cloud.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(cloud, target)
    summary_path.write_text(json.dumps(summary, indent=1))
    return summary


#: the simulated table's height in the base frame (drivers.sim.world default) and a tolerance below the thinnest object
KNOWN_TABLE_HEIGHT, KNOWN_TABLE_TOLERANCE = 0.0, 0.0005


def snapshot(root: Path, bench: str, name: str, per_object: int = 3) -> int:
    """Freeze the first ``per_object`` tactile seeds of every object as ``DIR/<name>`` (and its known-table twin)."""
    target = root / bench / name
    if target.exists():
        shutil.rmtree(target)
    seeds = {str(k) for k in BENCHES[bench].tactile_seeds[:per_object]}
    for cloud in sorted((root / bench / "tactile").glob("*/*.pcd")):
        if cloud.stem in seeds:
            (target / cloud.parent.name).mkdir(parents=True, exist_ok=True)
            shutil.copyfile(cloud, target / cloud.parent.name / cloud.name)
    return derive_known_table(root, bench, name)


def derive_known_table(root: Path, bench: str, source: str = "tactile") -> int:
    """``DIR/tactile-known/<label>/<K>.pcd``: each session's recorded contacts with the table removed at its known height.

    The cloud ``vtac explore`` writes with ``[table] height = 0.0, tolerance = 0.0005`` in its
    session.toml (the table filter runs on the recorded contacts after the presses, which it
    does not influence), recomputed from ``contacts.npz`` with the same function.
    """
    from exploration.config import TableConfig
    from exploration.table import remove_table
    from recognition.clouds import write_cloud

    count = 0
    for contacts in sorted((root / bench / "sessions").glob("*/contacts.npz")):
        name, seed = contacts.parent.name.rsplit("-", 1)
        if not (root / bench / source / name / f"{seed}.pcd").exists():
            continue
        with np.load(contacts) as data:
            points = data["points"]
        fit = remove_table(points, TableConfig(height=KNOWN_TABLE_HEIGHT, tolerance=KNOWN_TABLE_TOLERANCE))
        write_cloud(root / bench / f"{source}-known" / name / f"{seed}.pcd", points[fit.keep])
        count += 1
    return count


def build(args: argparse.Namespace) -> int:
    root = Path(args.root)
    specs = [BENCHES[b] for b in args.bench]
    objects = OBJECTS if args.objects == "all" else tuple(args.objects.split(","))
    # Seed by seed, alternating benchmarks, so that a partial build has every object in every benchmark.
    jobs = [
        (spec, name, spec.tactile_seeds[i]) for i in range(args.tactile) for spec in specs for name in objects
        if i < len(spec.tactile_seeds)
    ]
    with cf.ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(build_visual, root, spec, args.views, args.poses) for spec in specs if not args.no_visual]
        tactile = {pool.submit(explore_one, root, *job): job for job in jobs}
        for fut in cf.as_completed(tactile):
            s = fut.result()
            print(f"[{tactile[fut][0].name}] {s['object']}-{s['seed']}: exit {s['exit']}, {s.get('points', '?')} points, "
                  f"{s.get('vertices', '?')} vertices, {s['wall_s']} s", flush=True)
        for f in futures:
            f.result()
    for spec in specs:
        print(f"[{spec.name}] tactile-known: {derive_known_table(root, spec.name)} clouds", flush=True)
    return 0


# -- evaluation ---------------------------------------------------------------------------------

CLASSIFIER_NAMES = ("1nn", "3nn", "5nn", "svm-lin", "svm-rbf")


def seed_tables(root: Path, bench: str, workers: int) -> dict:
    """The seed's pipelines through ``vtac evaluate`` (cross-modal table and monomodal visual 10-fold CV)."""
    out: dict = {}
    base = root / bench
    runs = {
        "cross": ["--source", str(base / "visual"), "--target", str(base / "tactile"), "--descriptor", "esf,shot,clue",
                  "--transfer", "none,gfk,sa,tca,pca", "--classifier", "all"],
        "cv_visual": ["--source", str(base / "visual"), "--cv", "10", "--descriptor", "esf,shot,clue", "--transfer", "none",
                      "--classifier", "all"],
        "cv_tactile": ["--source", str(base / "tactile"), "--cv", "5", "--descriptor", "esf,shot,clue", "--transfer", "none",
                       "--classifier", "all"],
    }
    for key, extra in runs.items():
        cmd = [_vtac(), "evaluate", *extra, "--workers", str(workers), "--json", "--quiet"]
        proc = subprocess.run(["nice", "-n", "10", *cmd], capture_output=True, text=True)
        if proc.returncode != 0:
            out[key] = {"error": proc.stderr.strip()[-400:]}
            continue
        out[key] = json.loads(proc.stdout)
    return out


def load_bench(root: Path, bench: str, tactile: str = "tactile") -> tuple[list, list[str], list, list[str]]:
    from recognition.evaluate import load_dataset_clouds

    if tactile == "tactile-known":
        derive_known_table(root, bench)  # same sessions as the recorded set
    # a frozen set "<name>-known" is derived with its snapshot
    vis, yv, _ = load_dataset_clouds(root / bench / "visual")
    tac, yt, _ = load_dataset_clouds(root / bench / tactile)
    return vis, yv, tac, yt


#: descriptor variants of the study: name -> (class name, parameters, per-role sensor?)
def descriptor_variants() -> dict[str, tuple[str, dict, bool]]:
    fine = {"align": True, "leaf": 0.0025}
    return {
        "seed-leaf2.5": ("concat", {"normal_orientation": "centroid", "leaf": 0.0025}, False),
        "modal-align-leaf2.5": ("modal-concat", fine, True),
        "modal-touch3-leaf2.5": ("modal-concat", {**fine, "touch": True, "depth": 0.003}, True),
        "modal-touch3-dil3-leaf2.5": ("modal-concat", {**fine, "touch": True, "depth": 0.003, "dilation": 0.003}, True),
        "seed-viewpoint": ("concat", {"normal_orientation": "viewpoint"}, False),  # PCL's normals, as published
        "seed-centroid": ("concat", {"normal_orientation": "centroid"}, False),  # the project's default
        "modal-noalign": ("modal-concat", {"align": False}, True),  # toward the sensor, each in its own frame
        "modal-align": ("modal-concat", {"align": True}, True),  # up frame, normals toward +z
        "modal-touch3": ("modal-concat", {"align": True, "touch": True, "depth": 0.003}, True),
        "modal-touch6": ("modal-concat", {"align": True, "touch": True, "depth": 0.006}, True),
        "modal-touch3-dil3": ("modal-concat", {"align": True, "touch": True, "depth": 0.003, "dilation": 0.003}, True),
        "modal-touch3-dil5": ("modal-concat", {"align": True, "touch": True, "depth": 0.003, "dilation": 0.005}, True),
    }


def concat_features(variant: str, vis: list, tac: list, workers: int, cache_root: Path) -> tuple[np.ndarray, np.ndarray]:
    from recognition.cache import DescriptorCache
    from recognition.descriptors import make_descriptor
    from recognition.equalize import Equalizer
    from recognition.features import compute_descriptors

    name, params, per_role = descriptor_variants()[variant]
    params = dict(params)
    equalizer = Equalizer(leaf=params.pop("leaf", 0.005))
    cache = DescriptorCache(cache_root)
    out = []
    for clouds, sensor in ((vis, "camera"), (tac, "skin")):
        desc = make_descriptor(name, **({**params, "sensor": sensor} if per_role else params))
        out.append(compute_descriptors(clouds, {name: desc}, equalizer, workers=workers, cache=cache)[name])
    return out[0], out[1]


def fuse(concat: np.ndarray, fusion: str) -> np.ndarray:
    from recognition.descriptors.clue import clue_from

    esf, shot = concat[:, :640], concat[:, 640:992]
    extents = concat[:, 992:994] if concat.shape[1] == 994 else None
    if fusion.endswith("+ext"):
        if extents is None:
            raise ValueError(f"{fusion}: these descriptors carry no extents")
        return np.hstack([fuse(concat, fusion[:-4]), extents])
    if fusion == "esf":
        return esf
    if fusion == "shot":
        return shot
    if fusion == "concat":
        return concat[:, :992]
    if fusion == "clue-none":
        return np.vstack([clue_from(e, s, "none", 1.0) for e, s in zip(esf, shot, strict=True)])
    if fusion == "clue-unit":
        return np.vstack([clue_from(e, s, "unit", 0.7) for e, s in zip(esf, shot, strict=True)])
    raise ValueError(fusion)


FUSIONS = ("esf", "shot", "clue-none", "clue-unit", "concat", "esf+ext", "clue-unit+ext")
#: transfer rows of the study: name -> (transfer, parameters)
TRANSFER_ROWS: dict[str, tuple[str, dict]] = {
    "none": ("none", {}),
    "gfk27": ("gfk", {"n_components": 27}),
    "gfk27-raw": ("gfk", {"n_components": 27, "scaling": "none"}),
    "gfk-sdm": ("gfk", {"n_components": "sdm"}),
    "sa27": ("sa", {"n_components": 27}),
    "tca27": ("tca", {"n_components": 27}),
    "pca27": ("pca", {"n_components": 27}),
}


def cell_predictions(Xs: np.ndarray, ys: list[str], Xt: np.ndarray, transfer_row: str,
                     classifiers: tuple[str, ...] = CLASSIFIER_NAMES, extents: bool = False,
                     extent_weight: float = 1.0) -> dict[str, tuple[np.ndarray, int | None]]:
    from recognition.improved import PlusTransferClassifier
    from recognition.transfer._base import single_threaded_blas

    transfer, params = TRANSFER_ROWS[transfer_row]
    out: dict[str, tuple[np.ndarray, int | None]] = {}
    with single_threaded_blas():
        for clf in classifiers:
            model = PlusTransferClassifier(transfer, params, classifier=clf, extent_dims=2 if extents else 0,
                                           extent_weight=extent_weight)
            try:
                model.fit(Xs, np.asarray(ys), Xt)
            except Exception as exc:  # a transfer that cannot be fitted on these sizes is a blank cell
                print(f"  {transfer_row}/{clf}: {exc}", file=sys.stderr)
                continue
            out[clf] = (np.asarray(model.predict(Xt)), model.n_components_)
    return out


def true_class_rank(Xs: np.ndarray, ys: list[str], Xt: np.ndarray, yt: list[str]) -> float:
    """Mean rank (1 = nearest) of the true class by nearest source cloud, source z-scored: a less noisy signal than accuracy."""
    mean, std = Xs.mean(axis=0), Xs.std(axis=0)
    std[std < 1e-12] = 1.0
    A, B = (Xs - mean) / std, (Xt - mean) / std
    D = np.sqrt(np.maximum((B**2).sum(1)[:, None] + (A**2).sum(1)[None, :] - 2 * B @ A.T, 0))
    classes = sorted(set(ys))
    ys_arr = np.asarray(ys)
    per_class = np.column_stack([D[:, ys_arr == c].min(axis=1) for c in classes])
    truth = np.array([classes.index(v) for v in yt])
    ranks = (per_class < per_class[np.arange(len(truth)), truth][:, None]).sum(axis=1) + 1
    return float(ranks.mean())


def run_study(root: Path, benches: list[str], workers: int, out: Path, variants: list[str] | None = None,
              fusions: tuple[str, ...] = FUSIONS, rows: tuple[str, ...] = tuple(TRANSFER_ROWS),
              tactile_sets: tuple[str, ...] = ("tactile",), extent_weights: tuple[float, ...] = (1.0,)) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    results: dict = {}
    for bench, tactile in [(b, t) for b in benches for t in tactile_sets]:
        vis, yv, tac, yt = load_bench(root, bench, tactile)
        print(f"== benchmark {bench}/{tactile}: {len(vis)} visual, {len(tac)} tactile, {len(set(yt))} classes", flush=True)
        yt_arr = np.asarray(yt)
        for variant in variants or list(descriptor_variants()):
            t0 = time.monotonic()
            Cs, Ct = concat_features(variant, vis, tac, workers, root / "cache")
            print(f"-- {variant} ({time.monotonic() - t0:.0f} s)", flush=True)
            for fusion in fusions:
                if fusion.endswith("+ext") and Cs.shape[1] != 994:
                    continue
                Xs, Xt = fuse(Cs, fusion), fuse(Ct, fusion)
                rank = true_class_rank(Xs, yv, Xt, yt) if not fusion.endswith("+ext") else float("nan")
                results[f"{bench}|{tactile}|{variant}|{fusion}|rank"] = rank
                print(f"{bench}/{tactile} {variant:15s} {fusion:9s} mean rank of the true class {rank:.2f}", flush=True)
                for row in rows:
                    for weight in extent_weights if fusion.endswith("+ext") else (0.0,):
                        cells = cell_predictions(Xs, yv, Xt, row, extents=fusion.endswith("+ext"), extent_weight=weight)
                        accs = {clf: float(np.mean(pred == yt_arr)) for clf, (pred, _) in cells.items()}
                        d = next((dd for _, dd in cells.values()), None)
                        label = f"{fusion}@{weight:g}" if fusion.endswith("+ext") else fusion
                        results[f"{bench}|{tactile}|{variant}|{label}|{row}"] = {"acc": accs, "d": d}
                        print(f"{bench}/{tactile} {variant:15s} {label:9s} {row:9s} d={str(d):4s} "
                              + " ".join(f"{clf}={100 * a:5.1f}" for clf, a in accs.items()), flush=True)
        (out / "study.json").write_text(json.dumps(results, indent=1))
    return results


def final_report(root: Path, benches: list[str], tactile_sets: tuple[str, ...], workers: int, out: Path,
                 figures: Path | None) -> dict:
    """The improved pipeline through its public API (train, save, reload, recognise): accuracy, 95 % CI, per class, confusion."""
    import tempfile

    from recognition import improved
    from recognition.cache import DescriptorCache
    from recognition.metrics import bootstrap_ci, confusion_matrix
    from recognition.model_io import load_model, save_model
    from recognition.pipeline import train
    from recognition.reporting import plot_confusion

    report: dict = {}
    cache = DescriptorCache(root / "cache")
    for bench, tactile in [(b, t) for b in benches for t in tactile_sets]:
        vis, yv, tac, yt = load_bench(root, bench, tactile)
        config = improved.plus_config()
        t0 = time.monotonic()
        recognizer = train(vis, yv, tac, config=config, workers=workers, cache=cache, calibrate=False)
        with tempfile.TemporaryDirectory() as tmp:
            loaded = load_model(save_model(recognizer, Path(tmp) / "plus.npz"))
        predictions = loaded.predict(tac, workers=workers, cache=cache)
        same = predictions.labels == recognizer.predict(tac, workers=workers, cache=cache).labels
        labels = np.asarray(predictions.labels)
        truth = np.asarray(yt)
        correct = (labels == truth).astype(float)
        low, high = bootstrap_ci(correct, resamples=10000)
        classes = sorted(set(yv))
        confusion = confusion_matrix(classes, truth, labels)
        per_class = {c: float(correct[truth == c].mean()) for c in classes if (truth == c).any()}
        key = f"{bench}|{tactile}"
        report[key] = {"accuracy": float(correct.mean()), "ci95": [low, high], "n": len(truth), "per_class": per_class,
                       "confusion": confusion.tolist(), "classes": classes, "reloaded_identical": bool(same),
                       "d": recognizer.feature_model.n_components_, "seconds": time.monotonic() - t0}
        print(f"{key}: tl-cmr-plus {100 * correct.mean():.1f} % (95 % CI {100 * low:.1f}-{100 * high:.1f}, n = {len(truth)}, "
              f"d = {recognizer.feature_model.n_components_}), reloaded model identical: {same}", flush=True)
        print("  per class: " + ", ".join(f"{c} {100 * a:.0f}" for c, a in per_class.items()), flush=True)
        if figures is not None:
            plot_confusion(confusion, classes, figures / f"crossmodal-confusion-{bench}-{tactile}.png",
                           f"tl-cmr-plus, benchmark {bench} ({tactile}): {100 * correct.mean():.1f} %")
    out.mkdir(parents=True, exist_ok=True)
    (out / "final.json").write_text(json.dumps(report, indent=1))
    return report


#: the ablation chain of docs/crossmodal.md: label -> (descriptor variant, fusion, transfer row)
ABLATION: tuple[tuple[str, str, str, str], ...] = (
    ("seed as published: CLUE (no column scaling), PCL normals, GFK d=27", "seed-viewpoint", "clue-none", "gfk27"),
    ("  same, CMR (no transfer)", "seed-viewpoint", "clue-none", "none"),
    ("CLUE as published, normals toward the sensor (up frame)", "modal-align", "clue-none", "gfk27"),
    ("CLUE unit scaling (project default), PCL normals", "seed-viewpoint", "clue-unit", "gfk27"),
    ("CLUE unit scaling, centroid normals (project default)", "seed-centroid", "clue-unit", "gfk27"),
    ("CLUE unit scaling, normals toward the sensor (up frame)", "modal-align", "clue-unit", "gfk27"),
    ("  + GFK d by SDM", "modal-align", "clue-unit", "gfk-sdm"),
    ("  + metric footprint extents (w = 1), d = 27: tl-cmr-plus", "modal-align", "clue-unit+ext@1", "gfk27"),
    ("  tl-cmr-plus, GFK d by SDM", "modal-align", "clue-unit+ext@1", "gfk-sdm"),
    ("  tl-cmr-plus with extents w = 0.5", "modal-align", "clue-unit+ext@0.5", "gfk27"),
    ("  tl-cmr-plus with extents w = 2", "modal-align", "clue-unit+ext@2", "gfk27"),
    ("  tl-cmr-plus without transfer", "modal-align", "clue-unit+ext@1", "none"),
    ("  tl-cmr-plus with SA instead of GFK", "modal-align", "clue-unit+ext@1", "sa27"),
    ("  tl-cmr-plus with ESF instead of CLUE", "modal-align", "esf+ext@1", "gfk27"),
    ("  tl-cmr-plus + touch simulation (depth 3 mm)", "modal-touch3", "clue-unit+ext@1", "gfk27"),
    ("  tl-cmr-plus + touch + module dilation 3 mm", "modal-touch3-dil3", "clue-unit+ext@1", "gfk27"),
    ("ESF alone, no transfer", "seed-centroid", "esf", "none"),
)


def ablation_table(study_files: list[Path], classifiers: tuple[str, ...] = ("svm-rbf", "3nn"), tactile: str = "tactile") -> str:
    results: dict = {}
    for path in study_files:
        if path.exists():
            results.update(json.loads(path.read_text()))
    columns = [(b, t) for b in ("T", "U") for t in (tactile, f"{tactile}-known")]
    head = " | ".join(f"{b} {'known table' if t.endswith('-known') else 'recorded'} ({'/'.join(classifiers)})"
                      for b, t in columns)
    lines = [f"| change | {head} |", "|---" * (len(columns) + 1) + "|"]
    for label, variant, fusion, row in ABLATION:
        cells = []
        for bench, tactile in columns:
            keys = [f"{bench}|{tactile}|{variant}|{fusion}|{row}"]
            if fusion.endswith("@1"):
                keys.append(f"{bench}|{tactile}|{variant}|{fusion[:-2]}|{row}")  # runs before weights were swept
            found = next((results[k] for k in keys if k in results), None)
            cells.append("/".join(f"{100 * found['acc'][c]:.1f}" if c in found["acc"] else "-" for c in classifiers)
                         if found else "n/a")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def evaluate(args: argparse.Namespace) -> int:
    run_study(Path(args.root), args.bench, workers=args.workers, out=Path(args.out),
              variants=args.variants.split(",") if args.variants else None,
              fusions=tuple(args.fusions.split(",")), rows=tuple(args.rows.split(",")),
              tactile_sets=tuple(args.tactile.split(",")),
              extent_weights=tuple(float(w) for w in args.extent_weights.split(",")))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="capture the visual set and explore the tactile set")
    b.add_argument("--root", default="/work/bench-data")
    b.add_argument("--bench", nargs="+", default=["T"], choices=sorted(BENCHES))
    b.add_argument("--objects", default="all")
    b.add_argument("--tactile", type=int, default=5, help="tactile explorations per object")
    b.add_argument("--views", type=int, default=40)
    b.add_argument("--poses", type=int, default=2)
    b.add_argument("--jobs", type=int, default=2)
    b.add_argument("--no-visual", action="store_true")
    b.set_defaults(func=build)
    e = sub.add_parser("evaluate", help="print the seed's and the improved pipelines' tables")
    e.add_argument("--root", default="/work/bench-data")
    e.add_argument("--bench", nargs="+", default=["T", "U"], choices=sorted(BENCHES))
    e.add_argument("--workers", type=int, default=2)
    e.add_argument("--out", default="/work/bench-data/results", help="JSON results and figures")
    e.add_argument("--variants", default="", help="descriptor variants (default all)")
    e.add_argument("--fusions", default=",".join(FUSIONS))
    e.add_argument("--rows", default=",".join(TRANSFER_ROWS))
    e.add_argument("--tactile", default="tactile,tactile-known", help="tactile sets: as recorded, known table height")
    e.add_argument("--extent-weights", default="1", help="weights of the footprint extents (fusions '+ext')")
    f = sub.add_parser("final", help="tl-cmr-plus through its API: accuracy, bootstrap CI, per class, confusion PNG")
    f.add_argument("--root", default="/work/bench-data")
    f.add_argument("--bench", nargs="+", default=["T", "U"], choices=sorted(BENCHES))
    f.add_argument("--tactile", default="tactile,tactile-known")
    f.add_argument("--workers", type=int, default=1)
    f.add_argument("--out", default="/work/bench-data/results")
    f.add_argument("--figures", default="docs/figures")
    f.set_defaults(func=lambda a: final_report(Path(a.root), a.bench, tuple(a.tactile.split(",")), a.workers, Path(a.out),
                                               Path(a.figures)) and 0)
    t = sub.add_parser("table", help="the ablation table (markdown) from the study results")
    t.add_argument("studies", nargs="+", type=Path)
    t.add_argument("--tactile", default="tactile")
    t.set_defaults(func=lambda a: print(ablation_table(a.studies, tactile=a.tactile)) or 0)
    n = sub.add_parser("snapshot", help="freeze the tactile clouds explored so far (and their known-table twins)")
    n.add_argument("--root", default="/work/bench-data")
    n.add_argument("--bench", nargs="+", default=["T", "U"], choices=sorted(BENCHES))
    n.add_argument("--name", default="tactile-s3")
    n.add_argument("--per-object", type=int, default=3)
    n.set_defaults(func=lambda a: [print(b, snapshot(Path(a.root), b, a.name, a.per_object)) for b in a.bench] and 0)
    k = sub.add_parser("derive", help="tactile-known clouds from the recorded contacts")
    k.add_argument("--root", default="/work/bench-data")
    k.add_argument("--bench", nargs="+", default=["T", "U"], choices=sorted(BENCHES))
    k.set_defaults(func=lambda a: [print(b, derive_known_table(Path(a.root), b)) for b in a.bench] and 0)
    e.set_defaults(func=evaluate)
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    raise SystemExit(main())
