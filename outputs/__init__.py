"""Safe output paths and atomic writes, shared by every layer of the project.

This package imports nothing of the project (standard library only), so the
drivers, calibration, recognition and exploration layers can all use it without
importing one another.

Two rules hold for every file the project writes:

- it is written to a regular file only: never over a device node, FIFO or socket,
  nor through a symlink to one (:func:`check_output`), and an existing file is
  replaced only when the caller says so (``overwrite=True``, ``--force`` on the
  command line);
- it is written atomically: to a temporary file in the same directory, flushed to
  disk (fsync) and renamed over the target, so a reader sees the old file or the
  new one, never half of one, and a crash or a full disk leaves the old file as it
  was (:func:`atomic_output`, :class:`PendingOutput`).

Commands check their outputs with :func:`check_output` / :func:`check_output_dir`
before any long work; the writers check again when they commit, so a file that
appeared in between is not replaced either (without ``overwrite`` the commit is a
hard link, which fails rather than replace).
"""

from __future__ import annotations

import errno
import os
import secrets
import stat
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

FORCE_HINT = "give --force to replace it"

# Hard links are not available on every file system (FAT, some network shares); there the
# no-replace commit falls back to an existence check and a rename.
_NO_HARD_LINKS = {errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EXDEV, errno.EMLINK, errno.ENOSYS}


class OutputError(OSError):
    """An output path that cannot or may not be written (an ``OSError``: a problem of the file system, not a bug)."""


class OutputExistsError(OutputError):
    """The output exists and replacing it was not asked for."""


def _kind(mode: int) -> str:
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISDIR(mode):
        return "a directory"
    return "not a regular file"


def _check_parent(path: Path, shown: object) -> None:
    """The nearest existing ancestor of ``path`` must be a writable directory (the rest is created)."""
    parent = path.parent
    while not parent.exists():
        if parent == parent.parent:
            return
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"{shown}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{shown}: directory {parent} is not writable")


def check_output(path: str | os.PathLike[str], *, overwrite: bool = False, hint: str = FORCE_HINT) -> Path:
    """Check that ``path`` may be written as a file and return the file to write.

    A symlink is followed: the returned path is its target, so the write replaces the
    target and keeps the link. Raises :class:`OutputError` for an empty path, a
    directory, a special file (device, FIFO, socket) or a symlink to one, or a parent
    that is not a writable directory, and :class:`OutputExistsError` for an existing
    file (or symlink) unless ``overwrite``; ``hint`` ends that message.
    """
    text = os.fspath(path)
    if not text:
        raise OutputError("'': an empty path is not a file name")
    given = Path(text)
    try:
        link = given.lstat()
    except (FileNotFoundError, NotADirectoryError):
        _check_parent(given, text)
        return given
    target = given
    if stat.S_ISLNK(link.st_mode):
        target = Path(os.path.realpath(given))
        try:
            mode = target.stat().st_mode
        except (FileNotFoundError, NotADirectoryError):
            mode = None
        if mode is not None and not stat.S_ISREG(mode):
            raise OutputError(f"{text}: a symlink to {target}, {_kind(mode)}: outputs are written to regular files only")
    elif not stat.S_ISREG(link.st_mode):
        raise OutputError(f"{text}: {_kind(link.st_mode)}: outputs are written to regular files only")
    if not overwrite:
        raise OutputExistsError(f"{text}: exists ({hint})" if hint else f"{text}: exists")
    _check_parent(target, text)
    return target


def check_output_dir(
    directory: str | os.PathLike[str], names: Iterable[str] = (), *, overwrite: bool = False, hint: str = FORCE_HINT
) -> Path:
    """Check that ``directory`` may hold the files ``names`` (each checked by :func:`check_output`).

    The directory may exist (it is not emptied); it must be a directory, or a symlink
    to one, or not exist yet under a writable parent.
    """
    text = os.fspath(directory)
    if not text:
        raise OutputError("'': an empty path is not a directory name")
    given = Path(text)
    if given.exists() or given.is_symlink():
        try:
            mode = given.stat().st_mode
        except FileNotFoundError:
            raise OutputError(f"{text}: a symlink to nothing ({os.path.realpath(given)})") from None
        if not stat.S_ISDIR(mode):
            what = "a regular file" if stat.S_ISREG(mode) else _kind(mode)
            raise OutputError(f"{text}: {what}, not a directory")
        if not os.access(given, os.W_OK | os.X_OK):
            raise OutputError(f"{text}: directory is not writable")
    else:
        _check_parent(given, text)
    for name in names:
        check_output(given / name, overwrite=overwrite, hint=hint)
    return given


def same_file(a: str | os.PathLike[str] | None, b: str | os.PathLike[str] | None) -> bool:
    """Whether two paths name the same existing file (through links and relative paths)."""
    if not a or not b:
        return False
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


class PendingOutput:
    """A file being written: a temporary file beside the target until :meth:`commit` renames it.

    For writers that keep a file open (recordings) or need a path of their own
    (numpy, open3d, matplotlib, python-can pick the format from the suffix, which
    the temporary name keeps). Without ``overwrite`` an existing target is refused
    here and again at commit; a special file is refused either way.
    """

    def __init__(self, path: str | os.PathLike[str], *, overwrite: bool = True, hint: str = FORCE_HINT) -> None:
        self.path = check_output(path, overwrite=overwrite, hint=hint)
        self.overwrite = overwrite
        self._hint = hint
        self.path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            # the whole name kept at the end: numpy, open3d and python-can read the format from it
            candidate = self.path.with_name(f".tmp-{secrets.token_hex(4)}-{self.path.name}")
            try:
                # 0o666 and the umask give the permissions a plain open() would (mkstemp's are 0o600)
                fd = os.open(candidate, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            except FileExistsError:
                continue
            os.close(fd)
            break
        self.temporary = candidate
        self.committed = False

    def commit(self) -> Path:
        """Flush the temporary file to disk and rename it to the target; returns the target."""
        try:
            _fsync(self.temporary)
            current = self._current_mode()
            if current is not None:
                os.chmod(self.temporary, stat.S_IMODE(current))  # a replaced file keeps its permissions
            if self.overwrite:
                os.replace(self.temporary, self.path)
            else:
                self._link_without_replacing()
            _fsync_directory(self.path.parent)
        finally:
            self.discard()
        self.committed = True
        return self.path

    def discard(self) -> None:
        """Remove the temporary file (the target is left as it was)."""
        self.temporary.unlink(missing_ok=True)

    def _current_mode(self) -> int | None:
        try:
            mode = self.path.lstat().st_mode
        except FileNotFoundError:
            return None
        if not stat.S_ISREG(mode):  # appeared since the check: never replaced
            raise OutputError(f"{self.path}: {_kind(mode)}: outputs are written to regular files only")
        return mode

    def _link_without_replacing(self) -> None:
        try:
            os.link(self.temporary, self.path)
        except FileExistsError:
            raise OutputExistsError(f"{self.path}: exists ({self._hint})" if self._hint else f"{self.path}: exists") from None
        except OSError as exc:
            if exc.errno not in _NO_HARD_LINKS:
                raise
            if os.path.lexists(self.path):
                raise OutputExistsError(f"{self.path}: exists ({self._hint})") from None
            os.replace(self.temporary, self.path)


@contextmanager
def atomic_output(path: str | os.PathLike[str], *, overwrite: bool = True, hint: str = FORCE_HINT) -> Iterator[Path]:
    """``with atomic_output(path) as tmp: write(tmp)``: the target appears complete on success, unchanged on error."""
    pending = PendingOutput(path, overwrite=overwrite, hint=hint)
    try:
        yield pending.temporary
    except BaseException:
        pending.discard()
        raise
    pending.commit()


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, *, overwrite: bool = True, hint: str = FORCE_HINT) -> Path:
    """Write ``data`` to ``path`` atomically; returns the file written (a symlink's target)."""
    pending = PendingOutput(path, overwrite=overwrite, hint=hint)
    try:
        with open(pending.temporary, "wb") as handle:
            handle.write(data)
    except BaseException:
        pending.discard()
        raise
    return pending.commit()


def atomic_write_text(
    path: str | os.PathLike[str], text: str, *, overwrite: bool = True, hint: str = FORCE_HINT, encoding: str = "utf-8"
) -> Path:
    """Write ``text`` to ``path`` atomically; returns the file written (a symlink's target)."""
    return atomic_write_bytes(path, text.encode(encoding), overwrite=overwrite, hint=hint)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_directory(directory: Path) -> None:
    """Make the rename itself durable; not every platform can open a directory, which is then skipped."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


__all__ = [
    "FORCE_HINT",
    "OutputError",
    "OutputExistsError",
    "PendingOutput",
    "atomic_output",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_output",
    "check_output_dir",
    "same_file",
]
