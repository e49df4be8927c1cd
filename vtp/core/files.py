"""Writing outputs without losing work: every vtp writer goes through here.

- ``atomic_path`` / ``atomic_file`` / ``write_bytes`` / ``write_text``: the content goes to a temporary name of
  this process's own (``temporary_path``: pid and a random suffix) in the target's folder, then
  ``os.replace`` puts it under its final name. A reader, or another process writing the same file, never
  sees half a file, and a failure leaves nothing under the final name.
- A full disk (``ENOSPC``, a quota, or a file-size limit's ``EFBIG``) becomes ``DiskFullError``: one line
  naming the path, and the bytes needed where the writer knows them. ``one_line_os_error`` converts such an
  error raised anywhere else (a library's own writer) into the same line.
- ``FolderLock``: an advisory ``fcntl.flock`` on a lock file in an output folder, so that a second writer of
  the same folder is refused ("DIR is being written by process PID") instead of racing the first.
- ``refuse_input`` and ``refuse_existing``: an output never replaces an input, and an existing output is only
  replaced where the user said so. Which outputs ask for a flag: those whose loss the same command does not
  recreate from its inputs (an exported model's file is named by the user: ``--overwrite``; a predictions
  file: ``--overwrite``; a merged dataset, a recording, a `vtp data` folder: never replaced). Reports,
  figures and tables derived from their inputs (analysis, baselines, report, compare, data-curve, control
  results) are replaced atomically by a rerun.

Free of torch and numpy: the simulation workers import it.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import secrets
import shutil
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO

FULL = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)  # no space, over quota, over the file-size limit
LOCK_FILE = ".vtp-lock"


class OutputError(Exception):
    """An output that cannot or must not be written; its message is one line naming the path."""


class DiskFullError(OutputError):
    """The disk (or the quota, or the file-size limit) is full: nothing was left under the final name."""


class BusyError(OutputError):
    """Another process holds the output folder's lock."""


def full_error(err: BaseException) -> OSError | None:
    """The OSError of a full disk that caused ``err`` (itself, or one it was raised from), else None."""
    seen = set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        if isinstance(err, OSError) and err.errno in FULL:
            return err
        err = err.__cause__ or err.__context__
    return None


def _free_bytes(path: Path) -> int | None:
    for folder in (path, *path.parents):
        if folder.is_dir():
            try:
                return shutil.disk_usage(folder).free
            except OSError:
                return None
    return None


def disk_full(err: OSError, path: str | Path | None = None, needed: int | None = None,
              estimate: bool = False, folder: str | Path | None = None) -> DiskFullError:
    """The one-line error of a full disk while writing ``path`` (``needed`` bytes, where known; ``estimate``:
    about that many). Where neither ``path`` nor the error names the file (a library's buffered write fails
    on close, without a name), the line names ``folder``, the folder it was writing in, and that folder's
    free space."""
    named = path if path is not None else err.filename
    reason = (err.strerror or os.strerror(err.errno)).lower()
    if err.errno == errno.EFBIG:
        reason += " (the file-size limit, ulimit -f)"
    details = []
    if needed is not None:
        details.append(f"{'about ' if estimate else ''}{needed} bytes needed")
    where = Path(named).parent if named is not None else Path(folder) if folder is not None else None
    free = _free_bytes(where) if where is not None else None
    if err.errno == errno.ENOSPC and free is not None:
        details.append(f"{free} free")
    detail = f" ({', '.join(details)})" if details else ""
    if named is not None:
        return DiskFullError(f"cannot write {Path(named)}: {reason}{detail}; nothing was left under that name")
    return DiskFullError(f"cannot write {f'in {folder}' if folder is not None else 'a file'}: {reason}{detail}")


def one_line_os_error(err: BaseException, folder: str | Path | None = None) -> OutputError | None:
    """``err`` as one line if it is (or was raised from) a full disk, else None; ``folder``: the folder being
    written, named where the error names no file."""
    if isinstance(err, OutputError):
        return err
    full = full_error(err)
    return disk_full(full, folder=folder) if full is not None else None


def unique_suffix() -> str:
    """A name part no other process (nor another call of this one) uses: the pid and 8 random hex digits."""
    return f"{os.getpid()}-{secrets.token_hex(4)}"


def temporary_path(path: str | Path) -> Path:
    """A temporary name for ``path`` in its own folder (so that the final rename stays on one file system):
    ``NAME.PID-RANDOM.tmp``."""
    path = Path(path)
    return path.with_name(f"{path.name}.{unique_suffix()}.tmp")


def temporaries(path: str | Path) -> list[Path]:
    """The temporary files of ``path`` that writers (this process's or others') left in its folder, the
    ``NAME.tmp`` of an older vtp too."""
    path = Path(path)
    legacy = path.with_name(f"{path.name}.tmp")
    return sorted({*path.parent.glob(f"{path.name}.*.tmp"), *([legacy] if legacy.exists() else [])})


def _unlink_quietly(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_path(path: str | Path, needed: int | None = None) -> Iterator[Path]:
    """A temporary path to write ``path``'s content to; on success it is renamed to ``path``, on any failure
    removed. A full disk raises DiskFullError naming ``path`` (``needed``: the bytes, where known)."""
    path = Path(path)
    tmp = temporary_path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        yield tmp
        os.replace(tmp, path)
    except BaseException as err:
        _unlink_quietly(tmp)
        full = full_error(err)
        if full is not None and not isinstance(err, OutputError):
            raise disk_full(full, path, needed) from None
        raise


@contextlib.contextmanager
def atomic_file(path: str | Path, mode: str = "wb", needed: int | None = None, **open_kwargs) -> Iterator[IO]:
    """An open file whose content becomes ``path`` once the block ends (see ``atomic_path``); matplotlib's
    ``savefig(f, format=...)`` and numpy's ``savez(f, ...)`` write into it as into a path."""
    with atomic_path(path, needed) as tmp:
        with open(tmp, mode, **open_kwargs) as f:
            yield f


def write_bytes(path: str | Path, data: bytes) -> Path:
    with atomic_path(path, needed=len(data)) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | Path, text: str) -> Path:
    return write_bytes(path, text.encode("utf-8"))


def save_figure(fig, path: str | Path, **kwargs) -> Path:
    """``fig.savefig`` to ``path`` through a temporary file; the format from ``path``'s suffix."""
    path = Path(path)
    with atomic_file(path) as f:
        fig.savefig(f, format=path.suffix.lstrip(".") or None, **kwargs)
    return path


# --- outputs against inputs --------------------------------------------------------------------------------


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether ``a`` and ``b`` name one file (a link, a relative path, the same inode)."""
    a, b = Path(a), Path(b)
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def within(path: str | Path, folder: str | Path) -> bool:
    """Whether ``path`` is ``folder`` or lies inside it (resolved)."""
    path, folder = Path(path).resolve(), Path(folder).resolve()
    return path == folder or folder in path.parents


def refuse_input(out: str | Path, inputs: Iterable[tuple[str, str | Path | None]], flag: str = "--out") -> None:
    """Raise OutputError if ``out`` is one of ``inputs`` ((what, path) pairs, e.g. ("the checkpoint", CKPT)):
    an output never replaces what the command reads."""
    for what, path in inputs:
        if path is not None and same_file(out, path):
            raise OutputError(f"{flag} {out} is {what} it reads: name another {flag}")


def refuse_existing(out: str | Path, overwrite: bool, flag: str = "--out", switch: str = "--overwrite") -> None:
    """Raise OutputError if ``out`` exists and ``overwrite`` was not given (or is a folder, where a file goes)."""
    out = Path(out)
    if out.is_dir():
        raise OutputError(f"{flag} {out} is a folder: name the file to write")
    if out.exists() and not overwrite:
        raise OutputError(f"{out} exists: pass {switch} to replace it, or name another {flag}")


def output_folder(out: str | Path, flag: str = "--out") -> Path:
    """``out`` as a folder to write into, created; OutputError if a file is there."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{flag} {out} is a file, not a folder: name a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        full = full_error(err)
        raise (disk_full(full, out) if full else OutputError(f"cannot create {flag} {out}: {err.strerror or err}")) \
            from None
    return out


# --- one writer per folder ---------------------------------------------------------------------------------


class FolderLock:
    """An advisory lock on an output folder (``fcntl.flock`` on its ``.vtp-lock``): ``exclusive`` for a
    writer that must be alone, shared for writers that may work beside each other (parts of one `vtp data`
    run, each also locking a ``name`` of its own). Refused at once, not waited for: BusyError names the
    process that holds it. Released when the block ends or the process dies.

    ``tidy``: a folder the lock itself created, and that holds nothing but the lock file when it is released (a
    fit refused before it wrote anything), is removed again, the lock file with it, while still locked."""

    def __init__(self, folder: str | Path, exclusive: bool = True, name: str = LOCK_FILE, tidy: bool = False):
        self.folder, self.exclusive, self.path = Path(folder), exclusive, Path(folder) / name
        self.fd: int | None = None
        self.tidy, self.created = tidy, False

    def holder(self) -> str:
        try:
            pid = self.path.read_text().strip()
        except OSError:
            pid = ""
        return f"process {pid}" if pid.isdigit() else "another process"

    def _busy_error(self) -> BusyError:
        return BusyError(f"{self.folder} is being written by {self.holder()}: wait for it to finish, or write "
                         "into another folder")

    def check_free(self) -> None:
        """Raise BusyError if another writer holds the lock now; creates and writes nothing (a folder about to
        be refused for another reason is left as it was)."""
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except OSError:
            return  # no lock file: nobody holds it
        try:
            fcntl.flock(fd, (fcntl.LOCK_EX if self.exclusive else fcntl.LOCK_SH) | fcntl.LOCK_NB)
        except BlockingIOError:
            raise self._busy_error() from None
        finally:
            os.close(fd)  # and with it the probe's own lock

    def acquire(self) -> FolderLock:
        self.created = not self.folder.exists()
        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, (fcntl.LOCK_EX if self.exclusive else fcntl.LOCK_SH) | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise self._busy_error() from None
        with contextlib.suppress(OSError):  # the pid, for the message of a writer refused (best effort: a full disk)
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is not None:
            if self.tidy and self.created:
                with contextlib.suppress(OSError):  # anything written beside the lock: the folder stays
                    if [p.name for p in self.folder.iterdir()] == [self.path.name]:
                        self.path.unlink()
                        self.folder.rmdir()
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
