"""Safe output paths and atomic writes (outputs/): what is refused, what is replaced, what survives a failure."""

from __future__ import annotations

import ast
import os
import stat
from pathlib import Path

import pytest

from outputs import (
    OutputError,
    OutputExistsError,
    PendingOutput,
    atomic_output,
    atomic_write_bytes,
    atomic_write_text,
    check_output,
    check_output_dir,
    same_file,
)


def test_a_new_file_is_written_whole_and_nothing_else_is_left(tmp_path: Path) -> None:
    path = atomic_write_bytes(tmp_path / "sub" / "out.bin", b"abc", overwrite=False)
    assert path.read_bytes() == b"abc"
    assert sorted(p.name for p in path.parent.iterdir()) == ["out.bin"]


def test_new_files_get_the_umask_permissions_not_mkstemp_ones(tmp_path: Path) -> None:
    umask = os.umask(0o022)
    try:
        path = atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def test_an_existing_file_is_refused_without_overwrite_and_left_as_it_was(tmp_path: Path) -> None:
    path = tmp_path / "out.txt"
    path.write_text("old")
    with pytest.raises(OutputExistsError, match=r"out.txt: exists \(give --force to replace it\)"):
        check_output(path)
    with pytest.raises(OutputExistsError):
        atomic_write_text(path, "new", overwrite=False)
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_overwrite_replaces_and_keeps_the_permissions(tmp_path: Path) -> None:
    path = tmp_path / "out.txt"
    path.write_text("old")
    path.chmod(0o600)
    atomic_write_text(path, "new", overwrite=True)
    assert path.read_text() == "new"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600


def test_a_file_that_appears_after_the_check_is_not_replaced(tmp_path: Path) -> None:
    path = tmp_path / "out.txt"
    pending = PendingOutput(path, overwrite=False)
    pending.temporary.write_text("mine")
    path.write_text("theirs")  # another process, between the check and the commit
    with pytest.raises(OutputExistsError):
        pending.commit()
    assert path.read_text() == "theirs"
    assert not pending.temporary.exists()


def test_a_failing_writer_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "out.txt"
    path.write_text("old")
    with pytest.raises(RuntimeError), atomic_output(path) as temporary:
        temporary.write_text("half")
        raise RuntimeError("disk full")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_the_temporary_name_keeps_the_suffix_writers_read_the_format_from(tmp_path: Path) -> None:
    with atomic_output(tmp_path / "log.blf.gz") as temporary:
        assert temporary.parent == tmp_path and temporary.name.endswith("-log.blf.gz")
        temporary.write_bytes(b"x")


@pytest.mark.parametrize("overwrite", [False, True])
def test_a_fifo_is_never_written_to(tmp_path: Path, overwrite: bool) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(OutputError, match="pipe: a FIFO: outputs are written to regular files only"):
        check_output(fifo, overwrite=overwrite)
    with pytest.raises(OutputError, match="a FIFO"):
        atomic_write_bytes(fifo, b"x", overwrite=overwrite)
    assert stat.S_ISFIFO(fifo.lstat().st_mode)


@pytest.mark.parametrize("overwrite", [False, True])
def test_a_symlink_to_a_device_is_never_written_through(tmp_path: Path, overwrite: bool) -> None:
    link = tmp_path / "out.npz"
    link.symlink_to("/dev/null")
    with pytest.raises(OutputError, match=r"out.npz: a symlink to /dev/null, a character device"):
        atomic_write_bytes(link, b"x", overwrite=overwrite)
    assert link.is_symlink() and os.readlink(link) == "/dev/null"


def test_a_device_node_is_refused(tmp_path: Path) -> None:
    with pytest.raises(OutputError, match="/dev/null: a character device"):
        check_output("/dev/null", overwrite=True)


def test_a_symlink_to_a_regular_file_is_written_through_when_asked(tmp_path: Path) -> None:
    target = tmp_path / "models" / "v1.npz"
    target.parent.mkdir()
    target.write_bytes(b"old")
    link = tmp_path / "latest.npz"
    link.symlink_to(target)
    with pytest.raises(OutputExistsError):
        check_output(link)
    assert atomic_write_bytes(link, b"new", overwrite=True) == target
    assert link.is_symlink() and target.read_bytes() == b"new"


@pytest.mark.parametrize(
    ("make", "fragment"),
    [
        (lambda p: p.mkdir(), "a directory: outputs are written to regular files only"),
        (lambda p: None, None),
    ],
)
def test_directories_and_new_paths(tmp_path: Path, make, fragment: str | None) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "x"
    make(path)
    if fragment is None:
        assert check_output(path) == path
    else:
        with pytest.raises(OutputError, match=fragment):
            check_output(path, overwrite=True)


def test_an_empty_path_and_a_file_as_parent_are_one_line_errors(tmp_path: Path) -> None:
    with pytest.raises(OutputError, match="an empty path"):
        check_output("")
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(OutputError, match=f"{blocker} is not a directory"):
        check_output(blocker / "deeper" / "out.txt")


def test_output_directories(tmp_path: Path) -> None:
    assert check_output_dir(tmp_path / "new", ["a.csv"]) == tmp_path / "new"
    existing = tmp_path / "report"
    existing.mkdir()
    (existing / "notes.txt").write_text("kept")
    check_output_dir(existing, ["a.csv"])  # other files are no obstacle
    (existing / "a.csv").write_text("")
    with pytest.raises(OutputExistsError, match="a.csv: exists"):
        check_output_dir(existing, ["a.csv"])
    check_output_dir(existing, ["a.csv"], overwrite=True)
    with pytest.raises(OutputError, match="a regular file, not a directory"):
        check_output_dir(existing / "notes.txt", ["a.csv"], overwrite=True)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(OutputError, match="a FIFO, not a directory"):
        check_output_dir(fifo, overwrite=True)


def test_same_file(tmp_path: Path) -> None:
    a = tmp_path / "a"
    a.write_text("")
    (tmp_path / "b").symlink_to(a)
    assert same_file(a, tmp_path / "b") and not same_file(a, tmp_path / "c") and not same_file(None, a)


def test_outputs_imports_nothing_of_the_project() -> None:
    # Every layer imports outputs/, so it must import none of them (docs/architecture.md, layer 0).
    project = {"drivers", "calibration", "recognition", "exploration", "vtac"}
    source = Path(__file__).resolve().parents[2] / "outputs"
    for file in source.rglob("*.py"):
        for node in ast.walk(ast.parse(file.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            assert not {n.split(".")[0] for n in names} & project, (file, names)
