"""vtp.core.files: atomic writes under names of the process's own, the folder lock, a full disk in one line."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import textwrap

import pytest

from vtp.core.files import (
    BusyError,
    DiskFullError,
    FolderLock,
    OutputError,
    atomic_path,
    disk_full,
    refuse_existing,
    refuse_input,
    temporaries,
    temporary_path,
    write_text,
)


def test_temporary_names_are_unique_per_process_and_call(tmp_path):
    a, b = temporary_path(tmp_path / "x.tar"), temporary_path(tmp_path / "x.tar")
    assert a != b and a.parent == tmp_path and f".{os.getpid()}-" in a.name and a.name.endswith(".tmp")
    a.touch()
    assert temporaries(tmp_path / "x.tar") == [a]


def test_an_atomic_write_that_fails_leaves_neither_the_file_nor_its_temporary(tmp_path):
    target = tmp_path / "out.json"
    write_text(target, "old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("stopped")
    assert target.read_text() == "old" and list(tmp_path.iterdir()) == [target]


def test_a_full_disk_is_one_line_naming_the_path_and_the_bytes(tmp_path):
    err = disk_full(OSError(errno.ENOSPC, "No space left on device"), tmp_path / "a.ckpt", needed=1234)
    assert isinstance(err, DiskFullError) and "\n" not in str(err)
    assert str(err).startswith(f"cannot write {tmp_path / 'a.ckpt'}: no space left on device (1234 bytes needed, ")


def test_the_file_size_limit_gives_the_same_line_and_no_file(tmp_path):
    """RLIMIT_FSIZE: what a full disk does to a writer, without a file system of its own."""
    script = textwrap.dedent(f"""
        import resource, signal
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000))
        from vtp.core.files import DiskFullError, write_bytes
        try:
            write_bytes({str(tmp_path / 'big.bin')!r}, bytes(5000))
        except DiskFullError as err:
            print(err)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout.strip()
    assert out.startswith(f"cannot write {tmp_path / 'big.bin'}: file too large") and "5000 bytes needed" in out
    assert list(tmp_path.iterdir()) == []


def test_a_folder_lock_refuses_a_second_writer_and_names_the_first(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from vtp.core.files import FolderLock
        with FolderLock({str(tmp_path)!r}):
            print("held", flush=True)
            sys.stdin.readline()
    """)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(BusyError, match=f"{tmp_path} is being written by process {holder.pid}"):
            FolderLock(tmp_path).acquire()
        with pytest.raises(BusyError):
            FolderLock(tmp_path, exclusive=False).acquire()
    finally:
        holder.communicate("\n", timeout=30)
    with FolderLock(tmp_path):  # released with its process
        pass
    with FolderLock(tmp_path, exclusive=False), FolderLock(tmp_path, exclusive=False):  # shared: side by side
        with pytest.raises(BusyError):
            FolderLock(tmp_path).acquire()


def test_an_output_never_replaces_an_input_nor_an_existing_file_unasked(tmp_path):
    source = tmp_path / "model.ckpt"
    source.write_bytes(b"weights")
    os.link(source, tmp_path / "alias.ckpt")
    for out in (source, tmp_path / "alias.ckpt", tmp_path / "." / "model.ckpt"):
        with pytest.raises(OutputError, match="is the checkpoint it reads"):
            refuse_input(out, [("the checkpoint", source)])
    refuse_input(tmp_path / "other.onnx", [("the checkpoint", source)])
    with pytest.raises(OutputError, match="exists: pass --overwrite"):
        refuse_existing(source, overwrite=False)
    refuse_existing(source, overwrite=True)
    refuse_existing(tmp_path / "new.onnx", overwrite=False)
