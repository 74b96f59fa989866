"""``vtac train`` and ``vtac recognize``: build a model from labelled visual (and unlabelled tactile) clouds, then use it."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from vtac import argtypes


def _add_common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workers", type=argtypes.positive_int, default=None, metavar="N",
                        help="descriptor processes (default: all cores)")
    parser.add_argument("--no-cache", action="store_true", help="neither read nor write the descriptor cache")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


# Written out here so that building the parser imports no numerical library; equal to
# recognition.evaluate.DEFAULT_PIPELINE (a test checks it).
DEFAULT_PIPELINE = "touch-bridge-gfk"
#: the default without target clouds: the same bridge, source only
SOURCE_ONLY_PIPELINE = "touch-bridge"


def register(subparsers: argparse._SubParsersAction) -> None:
    train = subparsers.add_parser(
        "train",
        help=f"train a recognition model (default {DEFAULT_PIPELINE}) from dataset directories",
        description="Train on labelled source clouds DIR/<label>/*.pcd (visual) and, for pipelines with a transfer, "
        "unlabelled target clouds (tactile; their folder names are not used). Default pipeline: "
        f"{DEFAULT_PIPELINE} with --target (the cell's skin, press and grid read from the tactile clouds' geometry "
        f"sidecars, a GFK fitted with them), {SOURCE_ONLY_PIPELINE} without (source only, the nominal cell). "
        "With --descriptor or --transfer and no --pipeline, the seed's family: tl-cmr-plus when "
        "--target is given (it fits its transfer on the target clouds), cmr without --target or with --transfer none. "
        "--descriptor/--transfer/--classifier replace the pipeline's parts. "
        "Writes a model file (.npz + JSON header, no pickle).",
    )
    train.add_argument("--source", metavar="DIR", help="labelled source dataset (visual clouds)")
    train.add_argument("--target", metavar="DIR", help="target dataset (tactile clouds), used unlabelled to fit the transfer")
    train.add_argument("--features", metavar="STORE",
                       help="instead of --source: a feature store of the labelled visual clouds (vtac featurize); "
                       "see docs/scale.md")
    train.add_argument("--target-features", metavar="STORE",
                       help="instead of --target: a feature store of the tactile clouds (vtac featurize --role target)")
    train.add_argument("--pipeline", default=None,
                       help=f"named pipeline: {DEFAULT_PIPELINE} (default with --target), {SOURCE_ONLY_PIPELINE} (default "
                       "without), tl-cmr-plus, tl-cmr, cmr (with --descriptor or "
                       "--transfer and no --pipeline: tl-cmr-plus with --target, cmr without it or with --transfer none)")
    train.add_argument("--descriptor", default=None, help="esf, shot, clue, ... (default: the pipeline's)")
    train.add_argument("--transfer", default=None, help="none, pca, tca, sa, gfk (default: the pipeline's)")
    train.add_argument("--classifier", default=None, help="1nn, 3nn, 5nn, svm-lin, svm-rbf (default: the pipeline's)")
    train.add_argument("--dimension", type=argtypes.positive_int, default=None, metavar="D",
                       help="transfer subspace dimension d (default 27)")
    train.add_argument("--no-equalize", action="store_true", help="skip MLS + voxel-grid equalization")
    train.add_argument("--unknown-score", choices=("mapped", "truncated"), default="mapped",
                       help="the unknown-object score's distance: mapped (the classifier's space, the default) or "
                       "truncated (scaled descriptors, each feature at most 2 within-class deviations: rejects no "
                       "known object for one feature the sensors see differently, but fewer unknown ones; docs/anytime.md)")
    train.add_argument("-o", "--output", required=True, metavar="MODEL", help="model file to write (.npz)")
    train.add_argument("--force", action="store_true", help="replace MODEL if it exists")
    _add_common(train)
    train.set_defaults(func=run_train)

    recognize = subparsers.add_parser(
        "recognize", help="recognise clouds with a trained model", description="Print each cloud's label and per-class scores."
    )
    recognize.add_argument("--model", required=True, metavar="MODEL", help="model file written by vtac train")
    recognize.add_argument("clouds", nargs="+", metavar="CLOUD", help=".pcd, .ply, .xyz, .txt or .npy file")
    recognize.add_argument("--json", action="store_true", help="one JSON object per cloud and line")
    _add_common(recognize)
    recognize.set_defaults(func=run_recognize)


def _cache(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from recognition.cache import DescriptorCache

    return None if args.no_cache else DescriptorCache()


def run_train(args: argparse.Namespace) -> int:
    from outputs import check_output
    from recognition.evaluate import DEFAULT_PIPELINE as default_pipeline
    from recognition.evaluate import SEED_FAMILY_PIPELINE, load_dataset_clouds, load_dataset_geometries
    from recognition.model_io import save_model
    from recognition.pipeline import NamedPipeline, make_config, pipeline_entry, train

    check_output(args.output, overwrite=args.force)  # before the clouds are read and described
    if _from_stores(args):
        return _train_from_stores(args)
    pipeline = args.pipeline
    if pipeline is None and args.descriptor is None and args.transfer is None:
        pipeline = default_pipeline if args.target is not None else SOURCE_ONLY_PIPELINE
    elif pipeline is None:
        # the seed's family of parts: a transfer needs the unlabelled target clouds; without them (or without a
        # transfer) the source-only CMR
        pipeline = "cmr" if args.target is None or args.transfer == "none" else SEED_FAMILY_PIPELINE
    entry = pipeline_entry(pipeline)
    transfer_params = {"n_components": args.dimension} if args.dimension is not None and args.transfer != "none" else {}
    config = make_config(
        entry.name, descriptor=args.descriptor, transfer=args.transfer, classifier=args.classifier,
        equalize=not args.no_equalize, transfer_params=transfer_params,
    )
    if config.transfer == "none" and transfer_params:
        config = config.replace(transfer_params={})
    if entry.uses_target and args.target is None:
        from vtac.cli import UsageError

        raise UsageError(f"pipeline {entry.name!r} needs --target (unlabelled tactile clouds)")
    adapts = type(entry).adapt is not NamedPipeline.adapt
    if not entry.uses_target and args.target is not None:
        use = "only the cell's skin and grid are read from its clouds' sidecars" if adapts else "--target is not used"
        print(f"vtac train: note: pipeline {entry.name!r} trains on the source only; {use}", file=sys.stderr)
    source_clouds, source_labels, source_paths = load_dataset_clouds(args.source)
    config = _sized(config, source_labels, args)
    source_geometries = load_dataset_geometries(source_paths)
    target_clouds, target_paths, target_geometries = None, None, None
    if args.target is not None and (entry.uses_target or adapts):
        target_clouds, _, target_paths = load_dataset_clouds(args.target)
        target_geometries = load_dataset_geometries(target_paths)
        if not entry.uses_target:
            target_clouds = None
    progress = not args.quiet and sys.stderr.isatty()
    recognizer = train(
        source_clouds, source_labels, target_clouds, config=config, workers=args.workers, cache=_cache(args),
        progress=progress, source_names=source_paths, target_names=target_paths,
        source_geometries=source_geometries, target_geometries=target_geometries, unknown_space=args.unknown_score,
    )
    path = save_model(recognizer, args.output, overwrite=args.force)
    n_target = 0 if recognizer.X_target is None else len(recognizer.X_target)
    print(
        f"{path}: {config.type} {config.descriptor} + {config.transfer} + {config.classifier}, "
        f"{len(recognizer.classes)} classes, {len(source_clouds)} source / {n_target} target clouds"
    )
    return 0


def _from_stores(args: argparse.Namespace) -> bool:
    """Whether to train on feature stores; refuses a mix of stores and clouds, or neither."""
    from vtac.cli import UsageError

    if args.features is None and args.target_features is None:
        if args.source is None:
            raise UsageError("give --source DIR (clouds) or --features STORE (vtac featurize)")
        return False
    if args.source is not None or args.target is not None or args.features is None:
        raise UsageError("--features and --target-features replace --source and --target: give stores or clouds, not both")
    if args.descriptor is not None or args.no_equalize:
        raise UsageError("the store's descriptor and equalization are fixed when it is featurized (--descriptor, --no-equalize)")
    return True


def _sized(config: Any, labels: Any, args: argparse.Namespace) -> Any:
    """``config`` with a classifier for the library's size unless --classifier chose one (a note says so)."""
    from recognition.store_training import sized_classifier

    if args.classifier is not None:
        return config
    config, note = sized_classifier(config, len(labels), len(set(labels)))
    if note is not None:
        print(f"vtac {args.command}: note: {note}", file=sys.stderr)
    return config


def _train_from_stores(args: argparse.Namespace) -> int:
    from recognition.model_io import save_model
    from recognition.pipeline import fit_recognizer
    from recognition.store import read_features
    from recognition.store_training import config_for_stores

    source = read_features(args.features)
    target = read_features(args.target_features) if args.target_features is not None else None
    config = config_for_stores(source, target, pipeline=args.pipeline, transfer=args.transfer, classifier=args.classifier,
                               dimension=args.dimension)
    config = _sized(config, source.labels, args)
    X_target = target.X if target is not None else None
    recognizer = fit_recognizer(config, source.X, source.labels, X_target)
    path = save_model(recognizer, args.output, overwrite=args.force)
    n_target = 0 if recognizer.X_target is None else len(recognizer.X_target)
    print(
        f"{path}: {config.type} {config.descriptor} + {config.transfer} + {config.classifier}, "
        f"{len(recognizer.classes)} classes, {len(source.paths)} source / {n_target} target rows from feature stores"
    )
    return 0


def _recognise_each(
    recognizer: Any, clouds: list[tuple[Any, Any]], paths: list[str], args: argparse.Namespace
) -> list[dict | str]:
    """Each cloud's result row, or the message of the error that stopped it; ``clouds`` holds (points, geometry)."""
    from recognition.errors import RecognitionError

    points, geometries = [c[0] for c in clouds], [c[1] for c in clouds]
    try:
        predictions = recognizer.predict(points, workers=args.workers, cache=_cache(args), names=paths, geometries=geometries)
        return list(predictions.per_cloud())
    except RecognitionError:
        pass  # one cloud failed while being described: describe them one by one to know which
    results: list[dict | str] = []
    for path, cloud, geometry in zip(paths, points, geometries, strict=True):
        try:
            prediction = recognizer.predict([cloud], workers=1, cache=_cache(args), names=[path], geometries=[geometry])
            results.append(prediction.per_cloud()[0])
        except RecognitionError as exc:
            results.append(str(exc))
    return results


def run_recognize(args: argparse.Namespace) -> int:
    """Every cloud gets its line: a label and scores on stdout, or an error on stderr (exit 2 if any failed)."""
    from recognition.cloud_checks import check_recognisable
    from recognition.clouds import load_points
    from recognition.errors import RecognitionError
    from recognition.geometry import read_geometry
    from recognition.model_io import load_model

    recognizer = load_model(args.model)
    results: list[dict | str | None] = [None] * len(args.clouds)
    readable: dict[int, tuple[Any, Any]] = {}
    for index, path in enumerate(args.clouds):
        try:
            points = load_points(path)
            check_recognisable(points, path)
            readable[index] = (points, read_geometry(path))
        except RecognitionError as exc:
            results[index] = str(exc)
    if readable:
        rows = _recognise_each(recognizer, list(readable.values()), [args.clouds[i] for i in readable], args)
        for index, outcome in zip(readable, rows, strict=True):
            results[index] = outcome
    for path, row in zip(args.clouds, results, strict=True):
        if isinstance(row, str):
            message = row if row.startswith(path) else f"{path}: {row}"
            print(f"vtac recognize: error: {message.splitlines()[0]}", file=sys.stderr, flush=True)
        elif args.json:
            print(json.dumps({"path": path, **(row or {})}), flush=True)
        elif row is not None and "probabilities" in row:
            # A calibrated model: the decision (the label or "unknown"), its probability and P(unknown object).
            ranked = sorted(row["probabilities"].items(), key=lambda item: -item[1])
            others = ", ".join(f"{label} {p:.2f}" for label, p in ranked[:3])
            print(f"{path}\t{row['decision']}\tp={row['confidence']:.2f}\tP(unknown)={row['unknown']:.2f}\t({others})",
                  flush=True)
        elif row is not None:
            ranked = sorted(row["scores"].items(), key=lambda item: -item[1])
            others = ", ".join(f"{label} {score:.3g}" for label, score in ranked[:3])
            print(f"{path}\t{row['label']}\t({others})", flush=True)
    return 2 if any(isinstance(row, str) for row in results) else 0
