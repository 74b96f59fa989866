"""Fuzz session files: the property of tests/exploration/test_session_fuzz.py with many more examples.

    .venv/bin/python bench/fuzz_sessions.py [--examples 10000] [--seed 0]

Records one short session on the simulated devices, then reads 10,000 mutated copies of its
``session.mcap`` (bit flips, overwritten, inserted and deleted bytes, cuts; one to three per
copy). Every copy must be refused with a one-line ``SessionFileError`` or read with every
accepted vertex identical to the recorded one and lying before the first changed byte, with
the damage reported. Any other exception or a silent acceptance fails the run (exit 1).
Prints how the copies were classified and the time per copy.
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _figures import figure  # noqa: E402
from hypothesis import HealthCheck, given, seed, settings  # noqa: E402

from tests.exploration.test_session_fuzz import check_mutated, mutate, mutations, record_session  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    outcomes: collections.Counter[str] = collections.Counter()
    with tempfile.TemporaryDirectory() as tmp:
        recorded = record_session(Path(tmp) / "source")
        print(f"session: {len(recorded.data)} bytes, {len(recorded.marker_ends)} vertices", flush=True)

        @seed(args.seed)
        @settings(max_examples=args.examples, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck))  # fmt: skip
        @given(edits=mutations(len(recorded.data)))
        def property_(edits: list[tuple[str, int, bytes]]) -> None:
            outcomes[check_mutated(recorded, Path(tmp) / "mutated", mutate(recorded.data, edits))] += 1

        started = time.perf_counter()
        property_()
        elapsed = time.perf_counter() - started
    total = sum(outcomes.values())
    print(f"{total} mutated copies in {elapsed:.0f} s ({1000 * elapsed / max(total, 1):.1f} ms each): "
          + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())) + "; no traceback, no silent acceptance")  # fmt: skip
    figure("fuzz_sessions", "mutated session files checked", total, "files", target=">= 10000, no failure")
    return 0


if __name__ == "__main__":
    sys.exit(main())
