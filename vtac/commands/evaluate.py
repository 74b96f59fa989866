"""``vtac evaluate``: the default pipeline's cross-modal accuracy, or accuracy tables of descriptor x transfer x classifier."""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING, Any

from vtac import argtypes

if TYPE_CHECKING:
    from recognition.reporting import Evaluation

# Written out here so that building the parser imports no numerical library; equal to
# recognition.evaluate.DEFAULT_PIPELINE and recognition.metrics.BOOTSTRAP_RESAMPLES (a test checks it).
DEFAULT_PIPELINE = "touch-bridge-gfk"
BOOTSTRAP_RESAMPLES = 2000


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "evaluate",
        help=f"cross-modal accuracy of the default pipeline ({DEFAULT_PIPELINE}), or accuracy tables (the seed's Tables II-VII)",
        description=f"Train on labelled --source clouds (plus the unlabelled --target clouds for transfer methods) and score "
        f"on the --target labels. With a --target and none of --descriptor/--transfer/--classifier: one pipeline, "
        f"--pipeline (default {DEFAULT_PIPELINE}) with its own parts, reported with a 95 % bootstrap confidence interval, "
        f"per-class accuracy and the confusion matrix. Any of --descriptor/--transfer/--classifier gives a table of every "
        f"selected combination (names may be 'all' or comma-separated lists; unset ones mean all). With --cv K and no "
        f"--target: the monomodal K-fold table within --source (the seed's descriptors esf, shot, clue, no transfer, "
        f"every classifier, unless given).",
    )
    parser.add_argument("--source", metavar="DIR", help="labelled source dataset DIR/<label>/*.pcd")
    parser.add_argument("--target", metavar="DIR", help="target dataset; labels used only to score")
    parser.add_argument("--features", metavar="STORE",
                        help="instead of --source: a feature store of the visual clouds (vtac featurize); one pipeline "
                        "(the store's, or --pipeline) whose --transfer/--classifier may be replaced, or --cv K")
    parser.add_argument("--target-features", metavar="STORE",
                        help="instead of --target: a feature store of the tactile clouds (vtac featurize --role target)")
    parser.add_argument("--descriptor", default=None,
                        help="esf, shot, clue, ... or all (the seed's: esf, shot, clue); selects the table")
    parser.add_argument("--transfer", default=None,
                        help="none, pca, tca, sa, gfk or all (table default: all; none with --cv); selects the table")
    parser.add_argument("--classifier", default=None,
                        help="1nn, 3nn, 5nn, svm-lin, svm-rbf or all (table default: all); selects the table")
    parser.add_argument("--pipeline", default=None,
                        help=f"named pipeline: without a part flag the one pipeline evaluated (default {DEFAULT_PIPELINE}); "
                        "with them, the pipeline of every cell (default: cmr for none, else tl-cmr)")
    parser.add_argument("--dimension", type=int, default=None, metavar="D", help="transfer subspace dimension d (default 27)")
    parser.add_argument("--cv", type=int, default=None, metavar="K", help="K-fold cross-validation within --source")
    parser.add_argument("--seed", type=argtypes.seed, default=0, help="seed of the bootstrap confidence intervals (default 0)")
    parser.add_argument("--resamples", type=int, default=BOOTSTRAP_RESAMPLES, metavar="N",
                        help=f"bootstrap resamples of the confidence intervals (default {BOOTSTRAP_RESAMPLES})")
    parser.add_argument("--no-equalize", action="store_true", help="skip MLS + voxel-grid equalization")
    parser.add_argument("--workers", type=argtypes.positive_int, default=None, metavar="N",
                        help="descriptor processes (default: all cores)")
    parser.add_argument("--no-cache", action="store_true", help="neither read nor write the descriptor cache")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the text report")
    parser.add_argument("--report", metavar="DIR",
                        help="write results.csv and the best cell's confusion matrix, CI and per-class accuracy (PNG, JSON)")
    parser.add_argument("--force", action="store_true", help="replace the files of an earlier report in --report DIR")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    # -- anytime recognition over recorded sessions (docs/anytime.md) ----------------------------------
    parser.add_argument("--anytime", metavar="SESSIONS_DIR",
                        help="replay the recorded sessions under SESSIONS_DIR press by press with --model: accuracy "
                        "against presses for the grid and the active order (--report DIR: anytime.json, anytime.png)")
    parser.add_argument("--model", metavar="MODEL", help="with --anytime: the trained model (vtac train)")
    parser.add_argument("--stop-at", type=argtypes.probability, default=0.8, metavar="P",
                        help="with --anytime: the stop rule's probability (default 0.8, tuned on T: docs/anytime.md)")
    parser.add_argument("--min-presses", type=argtypes.positive_int, default=5, metavar="N",
                        help="with --anytime: presses before an early stop (default 5)")
    # ---------------------------------------------------------------------------------------------------
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from recognition.cache import DescriptorCache
    from recognition.evaluate import DEFAULT_PIPELINE as default_pipeline
    from recognition.reporting import check_report_output, write_report
    from vtac.cli import UsageError

    if args.anytime is not None:
        return _run_anytime(args)
    if args.features is not None or args.target_features is not None:
        if args.source is not None or args.target is not None or args.features is None:
            raise UsageError("--features and --target-features replace --source and --target: give stores or clouds, not both")
        if args.descriptor is not None or args.no_equalize:
            raise UsageError(
                "the store's descriptor and equalization are fixed when it is featurized (--descriptor, --no-equalize)"
            )
    elif args.source is None:
        raise UsageError("give --source DIR (clouds), --features STORE (vtac featurize) or --anytime SESSIONS_DIR --model MODEL")
    target_given = args.target is not None or args.target_features is not None
    if args.cv is not None and target_given:
        raise UsageError("--cv evaluates one dataset: give --source only")
    if args.cv is None and not target_given:
        raise UsageError("give --target DIR for a cross-modal evaluation, or --cv K for k-fold accuracy within --source")
    if args.resamples < 1:
        raise UsageError(f"--resamples must be at least 1, got {args.resamples}")
    if args.seed < 0:
        raise UsageError(f"--seed must be a non-negative integer, got {args.seed}")
    if args.report is not None:
        check_report_output(args.report, overwrite=args.force)  # now, not after the evaluation
    common = {
        "workers": args.workers, "cache": None if args.no_cache else DescriptorCache(),
        "progress": not args.quiet and sys.stderr.isatty(),
    }
    bootstrap = {"seed": args.seed, "resamples": args.resamples}
    one_pipeline = args.cv is None and args.descriptor is None and args.transfer is None and args.classifier is None
    if args.features is not None:
        one_pipeline = args.cv is None
        evaluation = _evaluate_stores(args, bootstrap)
    elif one_pipeline:
        evaluation = _evaluate_pipeline(args, args.pipeline or default_pipeline, common, bootstrap)
    else:
        evaluation = _evaluate_table(args, common, bootstrap)
    for note in evaluation.notes:
        print(f"vtac evaluate: note: {note}", file=sys.stderr)
    if args.json:
        print(json.dumps(evaluation.to_json()))
    else:
        what = f"{args.cv}-fold cross-validation" if args.cv is not None else "cross-modal"
        scored = evaluation.results[0].n_scored if evaluation.results else 0
        print(f"{what} accuracy (%), {evaluation.n_source} source / {evaluation.n_target} target clouds, {scored} scored, "
              f"equalization {'on' if evaluation.equalize else 'off'}")
        best = evaluation.best()
        if one_pipeline:
            print(best.summary())
            if evaluation.confidence_text():
                print(evaluation.confidence_text())
            print(f"({evaluation.bootstrap['resamples']} bootstrap resamples over the scored clouds, seed {args.seed})")
        else:
            print(evaluation.table())
            print(f"best: {best.descriptor} + {best.transfer} + {best.classifier}: {100 * best.accuracy:.1f} % "
                  f"({best.ci_text()})")
    if args.report is not None:
        for path in write_report(evaluation, args.report, overwrite=args.force):
            print(f"vtac evaluate: wrote {path}", file=sys.stderr)
    return 0


def _evaluate_pipeline(args: argparse.Namespace, pipeline: str, common: dict[str, Any], bootstrap: dict[str, int]) -> Evaluation:
    """One named pipeline with its own parts, source and target described in their roles."""
    from recognition.evaluate import adapt_config_to_target, describe_config_dataset, evaluate_config
    from recognition.pipeline import make_config
    from recognition.store_training import sized_classifier

    config = adapt_config_to_target(make_config(pipeline, equalize=not args.no_equalize), args.target)
    if args.dimension is not None and config.transfer != "none":
        config = config.replace(transfer_params={**config.transfer_params, "n_components": args.dimension})
    X_source, y_source = describe_config_dataset(config, args.source, "source", **common)
    X_target, y_target = describe_config_dataset(config, args.target, "target", **common)
    config, note = sized_classifier(config, len(y_source), len(set(y_source)))
    if note is not None:
        print(f"vtac evaluate: note: {note}", file=sys.stderr)
    return evaluate_config(config, X_source, y_source, X_target, y_target, **bootstrap)


def _evaluate_stores(args: argparse.Namespace, bootstrap: dict[str, int]) -> Evaluation:
    """One pipeline (or its k-fold table) on the descriptors of feature stores."""
    from recognition.evaluate import cross_validate_features, evaluate_config
    from recognition.store import read_features
    from recognition.store_training import config_for_stores, sized_classifier

    source = read_features(args.features)
    target = read_features(args.target_features) if args.target_features is not None else None
    config = config_for_stores(source, target, pipeline=args.pipeline, transfer=args.transfer, classifier=args.classifier,
                               dimension=args.dimension)
    if args.classifier is None:
        config, note = sized_classifier(config, len(source.labels), len(set(source.labels)))
        if note is not None:
            print(f"vtac evaluate: note: {note}", file=sys.stderr)
    if target is None:  # --cv K within the source store
        return cross_validate_features(
            {config.descriptor: source.X}, source.labels, folds=args.cv, transfers=[config.transfer],
            classifiers=[config.classifier], equalize=config.equalize, pipeline=config.type,
            transfer_params={config.transfer: config.transfer_params},
            classifier_params={config.classifier: config.classifier_params},
            **bootstrap,
        )
    return evaluate_config(config, source.X, source.labels, target.X, target.labels, **bootstrap)


def _evaluate_table(args: argparse.Namespace, common: dict[str, Any], bootstrap: dict[str, int]) -> Evaluation:
    """Every selected descriptor x transfer x classifier combination (cross-modal or k-fold)."""
    from recognition.classifiers import CLASSIFIERS, canonical_classifier_name
    from recognition.composition import canonical_descriptor_name
    from recognition.descriptors import DESCRIPTORS
    from recognition.evaluate import cross_validate_features, describe_dataset, evaluate_features, parse_names
    from recognition.pipeline import SEED_DESCRIPTORS
    from recognition.transfer import TRANSFERS, canonical_transfer_name

    every_descriptor = [name for name in SEED_DESCRIPTORS if name in DESCRIPTORS] or sorted(DESCRIPTORS)
    descriptors = parse_names(args.descriptor or "all", every_descriptor, canonical_descriptor_name)
    default_transfer = "none" if args.cv is not None else "all"
    transfers = parse_names(args.transfer or default_transfer, list(TRANSFERS), canonical_transfer_name)
    classifiers = parse_names(args.classifier or "all", list(CLASSIFIERS), canonical_classifier_name)
    transfer_params = {t: {"n_components": args.dimension} for t in transfers if t != "none"} if args.dimension else None
    equalize = not args.no_equalize
    describe = {**common, "equalize": equalize, "pipeline": args.pipeline}
    source, y_source = describe_dataset(args.source, descriptors, description="source descriptors", role="source", **describe)
    options = {"transfers": transfers, "classifiers": classifiers, "equalize": equalize, "pipeline": args.pipeline,
               "transfer_params": transfer_params, **bootstrap}
    if args.cv is not None:
        return cross_validate_features(source, y_source, folds=args.cv, **options)
    target, y_target = describe_dataset(args.target, descriptors, description="target descriptors", role="target", **describe)
    return evaluate_features(source, y_source, target, y_target, **options)


def _run_anytime(args: argparse.Namespace) -> int:
    """``--anytime``: accuracy against presses over recorded sessions, both strategies, with the stop rule."""
    from exploration.anytime import (
        ANYTIME_REPORT_FILES,
        StopRule,
        anytime_report,
        check_anytime_model,
        find_sessions,
        plot_anytime,
    )
    from outputs import atomic_write_text, check_output_dir
    from recognition.model_io import load_model
    from vtac.cli import UsageError

    if args.model is None:
        raise UsageError("--anytime needs --model MODEL (the model to replay the sessions with)")
    if args.source is not None or args.target is not None or args.cv is not None:
        raise UsageError("--anytime replays recorded sessions with --model: leave out --source, --target and --cv")
    if args.report is not None:
        check_output_dir(args.report, list(ANYTIME_REPORT_FILES), overwrite=args.force)
    find_sessions(args.anytime)  # a directory without sessions is refused before the model is rebuilt
    recognizer = load_model(args.model)
    check_anytime_model(recognizer, args.model)
    report = anytime_report(recognizer, args.anytime, StopRule(args.stop_at, args.min_presses))
    if args.json:
        print(json.dumps(report))
    else:
        print(f"anytime recognition over {report['sessions']} sessions, stop at p >= {args.stop_at} after at least "
              f"{args.min_presses} presses")
        for strategy, curve in report["strategies"].items():
            if not curve.get("n"):
                print(f"{strategy}: no labelled session")
                continue
            saved = curve.get("robot_seconds_saved")
            saving = "" if saved is None else f", {saved:.0f} s of robot time saved"
            print(f"{strategy:<7} decision {100 * curve['decision_accuracy']:.1f} % after {curve['mean_presses']:.1f} of "
                  f"{curve['mean_planned']:.1f} presses ({100 * curve['mean_share']:.1f} %), full grid "
                  f"{100 * curve['full_grid_accuracy']:.1f} %{saving}")
    if args.report is not None:
        from pathlib import Path

        out = Path(args.report)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "anytime.json", json.dumps(report, indent=1) + "\n", overwrite=args.force)
        plot_anytime(report, out / "anytime.png", overwrite=args.force)
        for name in ANYTIME_REPORT_FILES:
            print(f"vtac evaluate: wrote {out / name}", file=sys.stderr)
    return 0
