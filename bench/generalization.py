"""The generalization suite: cross-modal benchmarks on objects and cells nobody tuned on.

Each benchmark is made with the project's own commands (``vtac capture``, ``vtac explore``)
and frozen on disk (a manifest of SHA-256 digests) before anything is evaluated on it:

- ``DIR/<bench>/visual/<label>/NNN.pcd`` (+ ``NNN.json`` geometry sidecars): ``vtac capture``;
- ``DIR/<bench>/tactile/<label>/<K>.pcd`` (+ ``<K>.json``): ``vtac explore --object NAME --seed K``;
- ``DIR/<bench>/manifest.json``: the benchmark's spec and the digest of every file (``freeze``).

Benchmarks (:data:`BENCHES`):

``T``       the seed's 15 objects, the default cell: **the one the default pipeline was tuned on**;
``A``       ``shapes-a`` (12 objects none of the seed's), default cell;
``A-rig``   ``shapes-a``, camera far and low (0.9-1.1 m, 30-45 deg), 1.5x depth noise, a softer skin
            (pad stiffness x0.5) pressed by depth past first contact (no force cap), 1 cm grid;
``B-rig``   ``shapes-b`` (12 other objects), camera close and high (0.5-0.7 m, 60-75 deg), a firmer
            skin (x2), force-capped presses, 2 cm grid;
``T-rig``   the seed's 15 objects, camera 0.5-1.1 m and 30-75 deg, 2x depth noise, skin x2, 2 cm grid;
``C``       ``shapes-c`` (12 objects added after all of the above were evaluated), default cell;
``C-rig``   ``shapes-c``, camera 0.7-0.95 m and 40-65 deg, 1.25x depth noise, pads x0.7 pressed 10 mm
            past first contact, 1.5 cm grid;
``D``       ``shapes-d`` (12 objects added after C and C-rig were evaluated), default cell;
``D-rig``   ``shapes-d``, camera 0.55-0.8 m and 50-70 deg, 1.75x depth noise, pads x1.5 force-capped at
            24 N total or 3 N a module, 1.25 cm grid;
``T2``      the seed's 15 objects again with new seeds, on a cell no benchmark had: camera 0.65-0.95 m and
            40-70 deg, 1.25x depth noise, pads x0.8 force-capped, 1.5 cm grid (specified after D and D-rig were
            evaluated, before the unknown score's truncation: its untuned test on the seed's objects).

Usage::

    python bench/generalization.py build --bench T A A-rig B-rig T-rig --root /work/gen-data --jobs 2
    python bench/generalization.py freeze --root /work/gen-data
    python bench/generalization.py evaluate --root /work/gen-data --bench T          # tuning
    python bench/generalization.py evaluate --root /work/gen-data                    # the rest, once frozen

``build`` is resumable (a tactile cloud already made is not explored again). ``evaluate``
refuses a benchmark whose files differ from its manifest.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import hashlib
import json
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

# Run as a script, this directory comes first on sys.path, and bench/recognition.py would shadow the package.
if sys.path and Path(sys.path[0]).resolve() == Path(__file__).resolve().parent:
    sys.path.pop(0)


@dataclass(frozen=True)
class BenchSpec:
    """One benchmark: which objects, how the camera captured them, how the skin explored them."""

    name: str
    objects: str  # "seed", "shapes-a" ... "shapes-d"
    visual_seed: int
    tactile_seeds: tuple[int, ...]
    views: int = 40
    poses: int = 2
    distance: tuple[float, float] = (0.6, 1.0)
    elevation: tuple[float, float] = (35.0, 75.0)
    depth_noise: float = 1.0
    step: float = 0.01
    session_toml: dict[str, dict[str, float | None]] = field(default_factory=dict)
    tuned_on: bool = False

    def members(self) -> list[str]:
        from drivers.sim.object_sets import set_members
        from drivers.sim.objects import builtin_object_names

        return builtin_object_names() if self.objects == "seed" else set_members(self.objects)


# Depth past first contact: 15 mm of setpoint travel (15 N through the 1000 N/m impedance), the force stops out
# of reach (37.9 N total, 37 N a module), where the default presses to 30 N total or 4 N on one module.
SOFT_DEPTH_POLICY: dict[str, dict[str, float | None]] = {
    "sim": {"pad_stiffness_scale": 0.5},
    "press": {"extra_depth": 0.015, "total_force": 37.9, "module_force_max": 37.0},
}
FIRM_SKIN: dict[str, dict[str, float | None]] = {"sim": {"pad_stiffness_scale": 2.0}}
# C-rig's cell, chosen after the design was frozen and between the others': pads x0.7, 10 mm past first contact.
MEDIUM_DEPTH_POLICY: dict[str, dict[str, float | None]] = {
    "sim": {"pad_stiffness_scale": 0.7},
    "press": {"extra_depth": 0.010, "total_force": 37.9, "module_force_max": 37.0},
}

# D-rig's cell, chosen with D before either was built: pads x1.5, force-capped lower (24 N total or 3 N a module).
LIGHT_FIRM_POLICY: dict[str, dict[str, float | None]] = {
    "sim": {"pad_stiffness_scale": 1.5},
    "press": {"total_force": 24.0, "module_force_max": 3.0},
}

# T2's cell, chosen before T2 was built: pads x0.8 (a little softer), the default force cap.
SOFT_CAPPED_SKIN: dict[str, dict[str, float | None]] = {"sim": {"pad_stiffness_scale": 0.8}}

BENCHES = {
    "T": BenchSpec("T", "seed", 1000, (1, 2, 3), tuned_on=True),
    "A": BenchSpec("A", "shapes-a", 3000, (301, 302, 303), views=20),
    "A-rig": BenchSpec(
        "A-rig", "shapes-a", 4000, (401, 402, 403), views=20, distance=(0.9, 1.1), elevation=(30.0, 45.0),
        depth_noise=1.5, session_toml=SOFT_DEPTH_POLICY,
    ),
    "B-rig": BenchSpec(
        "B-rig", "shapes-b", 5000, (501, 502, 503), views=20, distance=(0.5, 0.7), elevation=(60.0, 75.0),
        step=0.02, session_toml=FIRM_SKIN,
    ),
    "T-rig": BenchSpec(
        "T-rig", "seed", 6000, (601, 602, 603), views=20, distance=(0.5, 1.1), elevation=(30.0, 75.0),
        depth_noise=2.0, step=0.02, session_toml=FIRM_SKIN,
    ),
    # Added once everything above had been evaluated: new objects on a new cell, never seen by any design choice.
    "C": BenchSpec("C", "shapes-c", 7000, (701, 702, 703), views=20),
    "C-rig": BenchSpec(
        "C-rig", "shapes-c", 9000, (901, 902, 903), views=20, distance=(0.7, 0.95), elevation=(40.0, 65.0),
        depth_noise=1.25, step=0.015, session_toml=MEDIUM_DEPTH_POLICY,
    ),
    # Added once C and C-rig had been evaluated, the default and the anytime rule frozen: a fourth object set on
    # the default cell, and on a cell no benchmark had (a lighter force cap, a 1.25 cm grid).
    "D": BenchSpec("D", "shapes-d", 11000, (1101, 1102, 1103), views=20),
    "D-rig": BenchSpec(
        "D-rig", "shapes-d", 12000, (1201, 1202, 1203), views=20, distance=(0.55, 0.8), elevation=(50.0, 70.0),
        depth_noise=1.75, step=0.0125, session_toml=LIGHT_FIRM_POLICY,
    ),
    # Added once D and D-rig had been evaluated, before the unknown score's truncation was written: the seed's
    # objects with fresh seeds on a cell no benchmark had (a slightly soft pad, a 1.5 cm grid), the untuned test
    # of the seed-object and the 3-of-15 open-set targets.
    "T2": BenchSpec(
        "T2", "seed", 13000, (1301, 1302, 1303), views=20, distance=(0.65, 0.95), elevation=(40.0, 70.0),
        depth_noise=1.25, step=0.015, session_toml=SOFT_CAPPED_SKIN,
    ),
}


def _vtac() -> str:
    exe = Path(sys.executable).with_name("vtac")
    return str(exe) if exe.exists() else "vtac"


def _run(cmd: list[str], log: Path) -> tuple[int, float, str]:
    start = time.monotonic()
    with open(log, "w") as err:
        proc = subprocess.run(["nice", "-n", "10", *cmd], stdout=subprocess.PIPE, stderr=err, text=True)
    return proc.returncode, time.monotonic() - start, proc.stdout


def _toml(sections: dict[str, dict[str, float | None]]) -> str:
    lines = []
    for section, values in sections.items():
        lines.append(f"[{section}]")
        lines.extend(f"{key} = {value}" for key, value in values.items() if value is not None)
    return "\n".join(lines) + "\n"


# The benchmarks' cell has its table at a configured height (its sessions were recorded so; a session
# without a known table finds it by RANSAC instead).
KNOWN_TABLE: dict[str, dict[str, float | None]] = {"table": {"height": 0.0}}


def _session_config(root: Path, spec: BenchSpec, cell: Path | None = None, skin: Path | None = None) -> Path:
    """The benchmark's session.toml: the configured table (or the cell calibration ``cell``: its table plane and
    camera pose, as on a calibrated cell), the skin calibration ``skin`` if given, its press policy and skin."""
    path = root / spec.name / "session.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    top = "" if skin is None else f"calibration = {json.dumps(str(Path(skin).resolve()))}\n"
    if cell is None:
        path.write_text(top + _toml({**KNOWN_TABLE, **spec.session_toml}))
    else:
        path.write_text(top + f"cell_calibration = {json.dumps(str(Path(cell).resolve()))}\n" + _toml(spec.session_toml))
    return path


def build_visual(root: Path, spec: BenchSpec) -> None:
    out = root / spec.name / "visual"
    done = root / spec.name / "visual.done"
    if done.exists():
        print(f"[{spec.name}] visual: already built", flush=True)
        return
    if out.exists():
        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [
        _vtac(), "capture", "--object", f"set:{spec.objects}", "--views", str(spec.views), "--poses", str(spec.poses),
        "--seed", str(spec.visual_seed), "--distance", *map(str, spec.distance), "--elevation", *map(str, spec.elevation),
        "--depth-noise", str(spec.depth_noise), "-o", str(out), "-j", "1",
    ]
    rc, wall, _ = _run(cmd, root / spec.name / "capture.log")
    if rc != 0:
        raise SystemExit(f"[{spec.name}] vtac capture failed (exit {rc}); see {root / spec.name / 'capture.log'}")
    done.write_text(json.dumps({"wall_s": round(wall, 1)}))
    print(f"[{spec.name}] visual: {sum(1 for _ in out.glob('*/*.pcd'))} clouds in {wall:.0f} s", flush=True)


def explore_one(root: Path, spec: BenchSpec, name: str, seed: int, config: Path | None) -> dict:
    bench = root / spec.name
    label = name.rpartition("/")[2]
    target = bench / "tactile" / label / f"{seed}.pcd"
    summary_path = bench / "sessions" / f"{label}-{seed}.json"
    if target.exists() and summary_path.exists():
        return dict(json.loads(summary_path.read_text()))
    session = bench / "sessions" / f"{label}-{seed}"
    if session.exists():
        shutil.rmtree(session)
    session.parent.mkdir(parents=True, exist_ok=True)
    cmd = [_vtac(), "explore", "--object", name, "--seed", str(seed), "--step", str(spec.step), "--json", "-o", str(session)]
    if config is not None:
        cmd += ["--config", str(config)]
    rc, wall, stdout = _run(cmd, bench / "sessions" / f"{label}-{seed}.log")
    summary: dict = {"object": label, "seed": seed, "exit": rc, "wall_s": round(wall, 1)}
    if rc == 0:
        try:
            summary.update(json.loads(stdout.strip().splitlines()[-1]))
        except (json.JSONDecodeError, IndexError):
            summary["stdout"] = stdout[-500:]
        cloud = session / "cloud.pcd"
        if cloud.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(cloud, target)
            shutil.copyfile(session / "cloud.json", target.with_suffix(".json"))
    summary_path.write_text(json.dumps(summary, indent=1))
    return summary


def build(root: Path, names: list[str], jobs: int, cell: Path | None = None, skin: Path | None = None) -> None:
    specs = [BENCHES[n] for n in names]
    for spec in specs:
        (root / spec.name).mkdir(parents=True, exist_ok=True)
        (root / spec.name / "spec.json").write_text(json.dumps(asdict(spec), indent=1))
    tasks = []
    for seed_index in range(max(len(s.tactile_seeds) for s in specs)):  # seed by seed: a partial build covers every object
        for spec in specs:
            if seed_index < len(spec.tactile_seeds):
                config = _session_config(root, spec, cell, skin)
                tasks.extend((spec, name, spec.tactile_seeds[seed_index], config) for name in spec.members())
    failed = []
    with cf.ThreadPoolExecutor(max_workers=jobs) as pool:
        visual = [pool.submit(build_visual, root, spec) for spec in specs]
        futures = {pool.submit(explore_one, root, *task): task for task in tasks}
        for done, future in enumerate(cf.as_completed(futures), 1):
            summary = future.result()
            _report(summary, f"{done}/{len(futures)}")
            if summary.get("exit") != 0:
                failed.append(futures[future])
        for future in visual:
            future.result()
    # A session aborted by the machine's load (a skin process starved past its link timeout) is explored once more,
    # alone (it left no cloud, so explore_one runs it again); one that fails again is left for the next build.
    for retry, task in enumerate(failed, 1):
        _report(explore_one(root, *task), f"retry {retry}/{len(failed)}")


def _report(summary: dict, where: str) -> None:
    status = "ok" if summary.get("exit") == 0 else f"exit {summary.get('exit')}"
    print(f"[{where}] {summary['object']}-{summary['seed']}: {status}, {summary.get('points')} points, {summary['wall_s']} s",
          flush=True)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _bench_files(bench: Path) -> list[Path]:
    return sorted(p for sub in ("visual", "tactile") for p in (bench / sub).glob("*/*") if p.is_file())


def freeze(root: Path, names: list[str]) -> None:
    for name in names:
        bench = root / name
        files = _bench_files(bench)
        manifest = {
            "spec": json.loads((bench / "spec.json").read_text()),
            "frozen_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "files": {str(p.relative_to(bench)): _digest(p) for p in files},
        }
        (bench / "manifest.json").write_text(json.dumps(manifest, indent=1))
        n_visual = sum(1 for p in files if p.parts[-3] == "visual" and p.suffix == ".pcd")
        n_tactile = sum(1 for p in files if p.parts[-3] == "tactile" and p.suffix == ".pcd")
        print(f"[{name}] frozen: {n_visual} visual and {n_tactile} tactile clouds")


def verify(root: Path, name: str) -> dict:
    bench = root / name
    path = bench / "manifest.json"
    if not path.exists():
        raise SystemExit(f"[{name}] not frozen: run 'freeze' first")
    manifest = json.loads(path.read_text())
    files = {str(p.relative_to(bench)): p for p in _bench_files(bench)}
    if set(files) != set(manifest["files"]):
        raise SystemExit(f"[{name}] files differ from the manifest ({len(files)} on disk, {len(manifest['files'])} frozen)")
    for rel, digest in manifest["files"].items():
        if _digest(files[rel]) != digest:
            raise SystemExit(f"[{name}] {rel} changed since the benchmark was frozen")
    return dict(manifest)


PIPELINES = ("touch-bridge-gfk", "touch-bridge", "tl-cmr-plus", "tl-cmr", "cmr")  # the default first


def _pipeline_row(pipeline: str, visual: Path, tactile: Path, workers: int | None, cache: object) -> dict:
    """Train ``pipeline`` on the visual clouds (and the unlabelled tactile ones if it uses them), score the tactile ones."""
    import numpy as np

    from recognition.evaluate import adapt_config_to_target, describe_config_dataset
    from recognition.metrics import clopper_pearson, cluster_bootstrap_ci
    from recognition.pipeline import fit_recognizer, make_config

    start = time.monotonic()
    config = adapt_config_to_target(make_config(pipeline), tactile)
    common = {"workers": workers, "cache": cache}
    X_source, y_source = describe_config_dataset(config, visual, "source", **common)  # type: ignore[arg-type]
    X_target, y_target = describe_config_dataset(config, tactile, "target", **common)  # type: ignore[arg-type]
    recognizer = fit_recognizer(config, X_source, y_source, X_target)
    predicted = np.asarray(recognizer.predict_features(X_target).labels)
    truth = np.asarray(y_target)
    correct = predicted == truth
    hits = int(correct.sum())
    cp = clopper_pearson(hits, len(truth))
    clustered = cluster_bootstrap_ci(correct, truth, seed=0)
    wrong = sorted({f"{t}->{p}" for t, p in zip(truth, predicted, strict=True) if t != p})
    return {
        "pipeline": pipeline, "accuracy": hits / len(truth), "correct": hits, "n": len(truth),
        "clopper_pearson": cp, "cluster_bootstrap": clustered, "errors": wrong,
        "config": config.to_dict(), "wall_s": round(time.monotonic() - start, 1),
    }


def _monomodal(features_of: str, directory: Path, role: str, folds: int, workers: int | None, cache: object) -> dict:
    """k-fold accuracy within one modality with ``features_of``'s descriptor (touch-shape in its role, or CLUE)."""
    from recognition.evaluate import cross_validate_features, describe_config_dataset
    from recognition.pipeline import make_config

    config = make_config(features_of) if features_of == "touch-bridge" else make_config("cmr")
    X, y = describe_config_dataset(config, directory, role, workers=workers, cache=cache)  # type: ignore[arg-type]
    evaluation = cross_validate_features({config.descriptor: X}, y, classifiers=("svm-rbf",), folds=folds)
    cell = evaluation.results[0]
    return {"descriptor": config.descriptor, "folds": folds, "accuracy": cell.accuracy, "n": cell.n_scored}


def evaluate(root: Path, names: list[str], pipelines: list[str], workers: int | None, output: Path | None) -> list[dict]:
    from recognition.cache import DescriptorCache

    cache = DescriptorCache()
    rows = []
    manifests = {name: verify(root, name) for name in names}  # every benchmark checked before any is scored
    for name in names:
        manifest = manifests[name]
        visual, tactile = root / name / "visual", root / name / "tactile"
        result: dict = {"bench": name, "tuned_on": bool(manifest["spec"].get("tuned_on")), "pipelines": []}
        for pipeline in pipelines:
            row = _pipeline_row(pipeline, visual, tactile, workers, cache)
            result["pipelines"].append(row)
            lo, hi = row["clopper_pearson"]
            blo, bhi = row["cluster_bootstrap"]
            print(f"[{name}] {pipeline:13s} {100 * row['accuracy']:5.1f} % ({row['correct']}/{row['n']}; exact 95 % "
                  f"{100 * lo:.1f}-{100 * hi:.1f}; by object {100 * blo:.1f}-{100 * bhi:.1f}) {row['wall_s']} s", flush=True)
        tactile_folds = min(3, min(len(list(p.glob("*.pcd"))) for p in tactile.iterdir() if p.is_dir()))
        result["tactile_only"] = [  # k-fold within the tactile clouds needs two explorations of every object
            _monomodal(p, tactile, "target", tactile_folds, workers, cache) for p in ("touch-bridge", "cmr")
        ] if tactile_folds >= 2 else []
        result["visual_only"] = [_monomodal(p, visual, "source", 10, workers, cache) for p in ("touch-bridge", "cmr")]
        for key in ("tactile_only", "visual_only"):
            for row in result[key]:
                print(f"[{name}] {key} {row['descriptor']:11s} {row['folds']}-fold {100 * row['accuracy']:5.1f} % of {row['n']}",
                      flush=True)
        rows.append(result)
        if output is not None:  # after each benchmark: an interrupted run keeps what it measured
            output.write_text(json.dumps(rows, indent=1))
    return rows


UP_OBJECTS = ("shapes-a/tower", "shapes-a/cube_box", "shapes-b/big_cube", "shapes-b/slim_box", "shapes-b/post",
              "shapes-a/large_plate", "mouse", "socket_wrench")


def up_check(views: int, seed: int) -> list[dict]:
    """Angular error (degrees) of the up direction of camera clouds, by estimator, object and elevation band.

    Each view is rendered by the simulated camera and segmented as ``vtac capture`` does; the truth is the
    table's normal in the camera frame. Estimators: the RANSAC plane the segmentation removed (what the
    sidecar stores), :func:`recognition.touch.estimate_up_robust` (no sidecar), and
    :func:`recognition.modality.estimate_up` (tl-cmr-plus's).
    """
    import math

    import numpy as np

    from drivers.camera.segmentation import segment_object
    from drivers.sim.camera import SimCamera, handheld_views
    from drivers.sim.catalog import builtin_object
    from drivers.sim.world import World
    from recognition.modality import estimate_up
    from recognition.touch import estimate_up_robust

    def angle(a: np.ndarray, b: np.ndarray) -> float:
        return math.degrees(math.acos(float(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))

    rows = []
    for band in ((30.0, 45.0), (45.0, 60.0), (60.0, 75.0)):
        for name in UP_OBJECTS:
            world = World()
            world.add(builtin_object(name), (0.55, 0.0), 0.3)
            camera = SimCamera(world)
            low, high = world.objects[0].world_bounds()
            target = np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, (high[2] - low[2]) / 2])
            rng = np.random.default_rng([seed, int(band[0]), len(rows)])
            errors: dict[str, list[float]] = {"sidecar": [], "robust": [], "tl-cmr-plus": []}
            for T in handheld_views(views, target, rng, distance=(0.5, 1.1), elevation_deg=band):
                points, (normal, _) = segment_object(camera.render(T, rng).points, seed=rng)
                truth = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])
                errors["sidecar"].append(angle(np.asarray(normal), truth))
                errors["robust"].append(angle(estimate_up_robust(points), truth))
                errors["tl-cmr-plus"].append(angle(estimate_up(points, "camera"), truth))
            row = {"object": name, "elevation": band, "views": views}
            for key, values in errors.items():
                row[key] = {"median": float(np.median(values)), "p90": float(np.percentile(values, 90)),
                            "max": float(np.max(values)), "over_10deg": int(np.sum(np.asarray(values) > 10.0))}
            rows.append(row)
            print(f"{name:20s} {band[0]:.0f}-{band[1]:.0f} deg  " + "  ".join(
                f"{k} median {v['median']:4.1f} p90 {v['p90']:5.1f} max {v['max']:5.1f} >10: {v['over_10deg']}"
                for k, v in ((k, row[k]) for k in errors)), flush=True)
    return rows


def speed(root: Path, bench: str) -> dict:
    """The virtual exploration's time per visual cloud, and a cold ``vtac evaluate`` of touch-bridge beside tl-cmr-plus's.

    Cold: ``--no-cache``, a new process, every descriptor computed; the reference is the previous default
    pipeline on the same clouds in the same run.
    """
    import numpy as np

    from recognition.clouds import list_dataset, load_points
    from recognition.geometry import read_geometry
    from recognition.touch import table_frame, virtual_exploration

    visual, tactile = root / bench / "visual", root / bench / "tactile"
    times = []
    for _, path in list_dataset(visual):
        local = table_frame(load_points(path), read_geometry(path))
        start = time.perf_counter()
        virtual_exploration(local, step=0.01)
        times.append(time.perf_counter() - start)
    result = {"clouds": len(times), "virtual_ms_median": 1e3 * float(np.median(times)),
              "virtual_ms_p95": 1e3 * float(np.percentile(times, 95)), "virtual_ms_max": 1e3 * float(np.max(times))}
    print(f"virtual exploration of {len(times)} visual clouds: median {result['virtual_ms_median']:.1f} ms, "
          f"p95 {result['virtual_ms_p95']:.1f} ms, max {result['virtual_ms_max']:.1f} ms", flush=True)
    n_visual, n_tactile = len(times), len(list_dataset(tactile))
    for pipeline in ("touch-bridge-gfk", "touch-bridge", "tl-cmr-plus"):
        start = time.monotonic()
        proc = subprocess.run([_vtac(), "evaluate", "--pipeline", pipeline, "--source", str(visual), "--target", str(tactile),
                               "--no-cache", "--quiet", "--json"], capture_output=True, text=True)
        wall = time.monotonic() - start
        accuracy = json.loads(proc.stdout)["results"][0]["accuracy"] if proc.returncode == 0 else None
        result[f"cold_evaluate_s_{pipeline}"] = round(wall, 1)
        print(f"cold vtac evaluate --pipeline {pipeline}: {n_visual} visual + {n_tactile} tactile clouds in {wall:.1f} s "
              f"(accuracy {accuracy})", flush=True)
    ratio = result["cold_evaluate_s_tl-cmr-plus"] / max(result["cold_evaluate_s_touch-bridge-gfk"], 1e-9)
    print(f"touch-bridge-gfk (the default) is {ratio:.1f}x faster than tl-cmr-plus cold", flush=True)
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="make benchmarks with vtac capture and vtac explore")
    b.add_argument("--bench", nargs="+", default=list(BENCHES), choices=list(BENCHES))
    b.add_argument("--root", type=Path, required=True)
    b.add_argument("--jobs", type=int, default=2)
    b.add_argument("--cell-calibration", type=Path, default=None,
                   help="sessions on a calibrated cell: its table plane and camera pose (vtac calibrate table/camera) "
                        "instead of a configured table height")
    b.add_argument("--calibration", type=Path, default=None, help="the skin calibration the sessions use (vtac calibrate)")
    f = sub.add_parser("freeze", help="write each benchmark's manifest")
    f.add_argument("--bench", nargs="+", default=list(BENCHES), choices=list(BENCHES))
    f.add_argument("--root", type=Path, required=True)
    e = sub.add_parser("evaluate", help="score the pipelines on frozen benchmarks")
    e.add_argument("--bench", nargs="+", default=list(BENCHES), choices=list(BENCHES))
    e.add_argument("--root", type=Path, required=True)
    e.add_argument("--pipelines", nargs="+", default=list(PIPELINES))
    e.add_argument("--workers", type=int, default=None)
    e.add_argument("--json", type=Path, default=None, help="write the results here")
    u = sub.add_parser("up", help="angular error of the up direction of camera clouds")
    u.add_argument("--views", type=int, default=20)
    u.add_argument("--seed", type=int, default=0)
    u.add_argument("--json", type=Path, default=None)
    sp = sub.add_parser("speed", help="virtual exploration time and cold evaluate time against tl-cmr-plus")
    sp.add_argument("--root", type=Path, required=True)
    sp.add_argument("--bench", default="T", choices=list(BENCHES))
    args = parser.parse_args()
    if args.command == "build":
        build(args.root, args.bench, args.jobs, args.cell_calibration, args.calibration)
    elif args.command == "freeze":
        freeze(args.root, args.bench)
    elif args.command == "up":
        rows = up_check(args.views, args.seed)
        if args.json is not None:
            args.json.write_text(json.dumps(rows, indent=1))
    elif args.command == "speed":
        speed(args.root, args.bench)
    elif args.command == "evaluate":
        evaluate(args.root, args.bench, args.pipelines, args.workers, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
