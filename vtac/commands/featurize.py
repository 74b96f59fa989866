"""``vtac featurize``: the descriptors of a whole dataset into a Parquet feature store, resumably, locally or on Dask."""

from __future__ import annotations

import argparse
import sys

from vtac import argtypes

# Written out here so that building the parser imports no numerical library; equal to
# recognition.evaluate.DEFAULT_PIPELINE and recognition.featurize.DEFAULT_BATCH (a test checks both).
DEFAULT_PIPELINE = "touch-bridge-gfk"
DEFAULT_BATCH = 64


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "featurize",
        help="describe every cloud of a dataset into a feature store (Parquet), on local processes or a Dask cluster",
        description="Describe every cloud of DATASET/<label>/* as --pipeline does for clouds of --role (source: "
        "labelled visual clouds; target: tactile clouds) and add the rows to the store STORE (a directory of Parquet "
        "part files: path, label, content hash, descriptor and parameters, values). Resumable: clouds already in "
        "STORE are skipped, and every finished batch is on disk at once, so an interrupted run loses no finished row. "
        "With --scheduler the batches run on a Dask distributed cluster (the workers read DATASET at the same path). "
        "vtac train / vtac evaluate --features STORE then train on the store instead of the clouds. See docs/scale.md.",
    )
    parser.add_argument("dataset", metavar="DATASET", help="dataset directory DATASET/<label>/*.pcd")
    parser.add_argument("-o", "--output", required=True, metavar="STORE", help="feature store directory (created or resumed)")
    parser.add_argument("--pipeline", default=DEFAULT_PIPELINE,
                        help=f"named pipeline whose descriptor to compute (default {DEFAULT_PIPELINE})")
    parser.add_argument("--role", choices=("source", "target"), default="source",
                        help="source: labelled visual clouds (default); target: tactile clouds")
    parser.add_argument("--cell", metavar="DIR",
                        help="tactile dataset whose geometry sidecars give the cell's skin, press and grid (as vtac train "
                        "--target does); with --role target, DATASET's own sidecars are used")
    parser.add_argument("--no-equalize", action="store_true", help="skip MLS + voxel-grid equalization")
    parser.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on the Dask cluster of this scheduler")
    parser.add_argument("--workers", type=argtypes.positive_int, default=None, metavar="N",
                        help="local descriptor processes without --scheduler (default: all cores)")
    parser.add_argument("--batch-size", type=argtypes.positive_int, default=DEFAULT_BATCH, metavar="N",
                        help=f"clouds per task and per part file (default {DEFAULT_BATCH})")
    parser.add_argument("--force", action="store_true", help="start STORE afresh if it holds rows (they are removed)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from concurrent.futures import Executor
    from contextlib import AbstractContextManager, nullcontext

    from recognition.clouds import list_dataset
    from recognition.errors import RecognitionError
    from recognition.evaluate import load_dataset_geometries
    from recognition.featurize import check_store, featurize_dataset, make_featurizer

    if args.scheduler is not None and args.workers is not None:
        from vtac.cli import UsageError

        raise UsageError("--workers sets local processes; with --scheduler the cluster's workers run the batches")
    list_dataset(args.dataset)  # a missing or malformed dataset is refused before any connection
    cell_dir = args.dataset if args.role == "target" and args.cell is None else args.cell
    geometries = load_dataset_geometries([path for _, path in list_dataset(cell_dir)]) if cell_dir is not None else None
    featurizer = make_featurizer(args.pipeline, args.role, equalize=not args.no_equalize, cell_geometries=geometries)
    check_store(args.output, featurizer, args.dataset, overwrite=args.force)
    context: AbstractContextManager[Executor | None] = nullcontext(None)
    if args.scheduler is not None:
        from recognition.cluster import dask_executor

        context = dask_executor(args.scheduler)
    with context as executor:
        report = featurize_dataset(
            args.dataset, args.output, featurizer, executor=executor, workers=args.workers, batch_size=args.batch_size,
            progress=not args.quiet and sys.stderr.isatty(), fresh=args.force,
        )
    print(f"{args.output}: {report.skipped + report.written} of {report.total} clouds ({report.written} added now, "
          f"{report.skipped} already there), {featurizer.name} for the {args.role} role of {featurizer.pipeline}")
    if report.failed:
        for message in report.failed:
            print(f"vtac featurize: warning: {message.splitlines()[0]}", file=sys.stderr)
        raise RecognitionError(f"{len(report.failed)} of {report.total} clouds could not be described (listed above); "
                               "the store holds the others")
    return 0
