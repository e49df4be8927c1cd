"""PyBullet, imported without the "pybullet build time: ..." line its C extension prints at import.

The line comes from C (on stderr), not from Python, so redirecting ``sys.stderr`` does not catch it: file
descriptors 1 and 2 point at /dev/null while the module loads, and C's stdio buffers are flushed before they
point back. An error of the import itself is raised as usual, after they do. Every vtp module imports
PyBullet from here::

    from vtp.sim._pybullet import pb
"""

from __future__ import annotations

import ctypes
import importlib
import os
import sys

QUIET_FDS = (1, 2)


def _flush_c_stdio() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # no C library to ask: nothing buffered that we could flush
        pass


def _import_quietly():
    try:
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        saved = [os.dup(fd) for fd in QUIET_FDS]
    except (OSError, ValueError, AttributeError):  # no file descriptors to redirect: import as it is
        return importlib.import_module("pybullet")
    try:
        with open(os.devnull, "w") as devnull:
            for fd in QUIET_FDS:
                os.dup2(devnull.fileno(), fd)
            try:
                return importlib.import_module("pybullet")
            finally:
                _flush_c_stdio()
                for fd, copy in zip(QUIET_FDS, saved):
                    os.dup2(copy, fd)
    finally:
        for copy in saved:
            os.close(copy)


pb = _import_quietly()
