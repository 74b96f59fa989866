"""``vtac evaluate``: accuracy tables of descriptor x transfer x classifier (the seed's Tables II-VII)."""

from __future__ import annotations

import argparse
import json
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "evaluate",
        help="cross-modal (or k-fold monomodal) accuracy tables",
        description="Train on labelled --source clouds (plus the unlabelled --target clouds for transfer methods) and score on "
        "the --target labels, for every selected descriptor, transfer and classifier. With --cv K and no --target: "
        "K-fold accuracy within --source. Names may be 'all' or comma-separated lists.",
    )
    parser.add_argument("--source", required=True, metavar="DIR", help="labelled source dataset DIR/<label>/*.pcd")
    parser.add_argument("--target", metavar="DIR", help="target dataset; labels used only to score")
    parser.add_argument("--descriptor", default="all", help="esf, shot, clue, ... or all (the seed's: esf, shot, clue)")
    parser.add_argument("--transfer", default=None, help="none, pca, tca, sa, gfk or all (default: all; none with --cv)")
    parser.add_argument("--classifier", default="all", help="1nn, 3nn, 5nn, svm-lin, svm-rbf or all")
    parser.add_argument("--pipeline", default=None, help="named pipeline of every cell (default: cmr for none, else tl-cmr)")
    parser.add_argument("--dimension", type=int, default=None, metavar="D", help="transfer subspace dimension d (default 27)")
    parser.add_argument("--cv", type=int, default=None, metavar="K", help="K-fold cross-validation within --source")
    parser.add_argument("--no-equalize", action="store_true", help="skip MLS + voxel-grid equalization")
    parser.add_argument("--workers", type=int, default=None, metavar="N", help="descriptor processes (default: all cores)")
    parser.add_argument("--no-cache", action="store_true", help="neither read nor write the descriptor cache")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--report", metavar="DIR", help="write results.csv and the best cell's confusion matrix (PNG, JSON)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from recognition.cache import DescriptorCache
    from recognition.classifiers import CLASSIFIERS, canonical_classifier_name
    from recognition.descriptors import DESCRIPTORS
    from recognition.evaluate import cross_validate_features, describe_dataset, evaluate_features, parse_names, write_report
    from recognition.pipeline import SEED_DESCRIPTORS, canonical_descriptor_name
    from recognition.transfer import TRANSFERS, canonical_transfer_name
    from vtac.cli import UsageError

    if args.cv is not None and args.target is not None:
        raise UsageError("--cv evaluates one dataset: give --source only")
    if args.cv is None and args.target is None:
        raise UsageError("give --target DIR for a cross-modal evaluation, or --cv K for k-fold accuracy within --source")
    every_descriptor = [name for name in SEED_DESCRIPTORS if name in DESCRIPTORS] or sorted(DESCRIPTORS)
    descriptors = parse_names(args.descriptor, every_descriptor, canonical_descriptor_name)
    default_transfer = "none" if args.cv is not None else "all"
    transfers = parse_names(args.transfer or default_transfer, list(TRANSFERS), canonical_transfer_name)
    classifiers = parse_names(args.classifier, list(CLASSIFIERS), canonical_classifier_name)
    transfer_params = {t: {"n_components": args.dimension} for t in transfers if t != "none"} if args.dimension else None
    cache = None if args.no_cache else DescriptorCache()
    progress = not args.quiet and sys.stderr.isatty()
    equalize = not args.no_equalize
    common = {"workers": args.workers, "cache": cache, "progress": progress, "equalize": equalize}
    source, y_source = describe_dataset(args.source, descriptors, description="source descriptors", **common)
    if args.cv is not None:
        evaluation = cross_validate_features(
            source, y_source, transfers=transfers, classifiers=classifiers, folds=args.cv, equalize=equalize,
            pipeline=args.pipeline, transfer_params=transfer_params,
        )
    else:
        target, y_target = describe_dataset(args.target, descriptors, description="target descriptors", **common)
        evaluation = evaluate_features(
            source, y_source, target, y_target, transfers=transfers, classifiers=classifiers, equalize=equalize,
            pipeline=args.pipeline, transfer_params=transfer_params,
        )
    for note in evaluation.notes:
        print(f"vtac evaluate: note: {note}", file=sys.stderr)
    if args.json:
        print(json.dumps(evaluation.to_json()))
    else:
        what = f"{args.cv}-fold cross-validation" if args.cv is not None else "cross-modal"
        scored = evaluation.results[0].n_scored if evaluation.results else 0
        print(f"{what} accuracy (%), {evaluation.n_source} source / {evaluation.n_target} target clouds, {scored} scored, "
              f"equalization {'on' if equalize else 'off'}")
        print(evaluation.table())
        best = evaluation.best()
        print(f"best: {best.descriptor} + {best.transfer} + {best.classifier}: {100 * best.accuracy:.1f} %")
    if args.report:
        for path in write_report(evaluation, args.report):
            print(f"vtac evaluate: wrote {path}", file=sys.stderr)
    return 0
