"""Big clouds in bounded memory: the voxel pre-reduction above ``max_points``, its refusal, and MemoryError at the CLI."""

from __future__ import annotations

import resource
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from recognition.clouds import load_points
from recognition.descriptors import CLUE
from recognition.equalize import MAX_POINTS, EqualizationError, Equalizer, PreReductionWarning, equalize
from recognition.features import compute_descriptors
from vtac.cli import main

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "tests" / "fixtures" / "pcl"
sys.path.insert(0, str(ROOT / "bench"))
from memory import box_surface  # noqa: E402


def _voxels(points: np.ndarray, leaf: float = 0.005) -> set[tuple[int, ...]]:
    return set(map(tuple, np.floor(points / leaf).astype(np.int64)))


@pytest.mark.parametrize("name", ["tac_box", "cam_box", "tac_roof"])
def test_clouds_within_the_cap_are_equalized_bit_identically(name: str) -> None:
    cloud = load_points(FIXTURES / f"{name}.xyz")
    assert len(cloud) < MAX_POINTS
    with warnings.catch_warnings():
        warnings.simplefilter("error", PreReductionWarning)
        at_cap = equalize(cloud, max_points=len(cloud))  # exactly at the cap: no reduction
    np.testing.assert_array_equal(at_cap, equalize(cloud, max_points=10**9))
    np.testing.assert_array_equal(at_cap, equalize(cloud))


def test_a_cloud_above_the_cap_is_voxel_reduced_first_with_a_warning() -> None:
    cloud = box_surface(40_000, seed=3)
    exact = equalize(cloud)  # within the default cap
    with pytest.warns(PreReductionWarning, match=r"40000 points, above the cap of 8000 \(max_points\): reduced to \d+ voxel"):
        reduced = equalize(cloud, max_points=8000)
    a, b = _voxels(exact), _voxels(reduced)
    assert len(a & b) / len(a | b) >= 0.9  # the same occupied voxels, nearly all: the bar of the PCL parity tests
    assert abs(len(reduced) - len(exact)) < 0.1 * len(exact)


def test_a_cloud_the_pre_reduction_cannot_bring_within_the_cap_is_refused_naming_it() -> None:
    cloud = box_surface(20_000, seed=4)
    expected = r"20000 points still leave \d+ after a 5 mm voxel pre-reduction, above the cap of 100 points"
    with pytest.raises(EqualizationError, match=expected):
        equalize(cloud, max_points=100)
    with pytest.raises(EqualizationError, match="max_points must be a positive integer"):
        equalize(cloud, max_points=0)


def test_the_warning_names_the_cloud_from_worker_processes(tmp_path: Path) -> None:
    clouds = [box_surface(12_000, seed=s) for s in range(8)]
    names = [f"big/{i}.pcd" for i in range(8)]
    with pytest.warns(PreReductionWarning) as caught:
        compute_descriptors(clouds, {"clue": CLUE()}, Equalizer(max_points=5000), workers=2, names=names)
    messages = sorted(str(w.message) for w in caught if issubclass(w.category, PreReductionWarning))
    assert len(messages) == 8 and all(m.startswith(f"big/{i}.pcd: equalize: 12000 points") for i, m in enumerate(messages))


def test_describe_reports_the_pre_reduction_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "big.npy"
    np.save(path, box_surface(30_000, seed=5))
    assert main(["describe", str(path), "--max-points", "6000", "--json"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("vtac describe: warning: equalize: 30000 points, above the cap of 6000")
    assert main(["describe", str(path), "--max-points", "10", "--json"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("vtac describe: error: equalize: 30000 points still leave")
    assert main(["describe", str(path), "--no-equalize", "--max-points", "20000"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"vtac describe: error: {path}: 30000 points, above the cap of 20000")
    assert main(["equalize", str(path), str(tmp_path / "out.pcd"), "--max-points", "-3"]) == 2
    assert "--max-points must be a positive number" in capsys.readouterr().err and not (tmp_path / "out.pcd").exists()


def test_a_memory_error_is_one_line_and_exit_2(tmp_path: Path) -> None:
    path = tmp_path / "big.npy"
    np.save(path, box_surface(300_000, seed=6))  # about 3 GB to equalize without a cap

    def limit_memory() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))  # 2 GiB of address space

    result = subprocess.run(
        [sys.executable, "-m", "vtac", "describe", str(path), "--max-points", "1000000"],
        capture_output=True, text=True, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, preexec_fn=limit_memory,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vtac describe: error: out of memory") and "--max-points" in lines[0]
