"""`vtp data --launcher ray`: the shards of a run as Ray tasks, on a laptop or a cluster alike.

Each task writes one shard with the writer of the local processes (vtp.data.workers.write_with, then
vtp/data/shards.py): the same bytes, under a temporary name renamed when complete, its record in ``.parts/``.
The driver (the `vtp data` process) only hands out shards, at most ``workers`` at a time, and then finalises
as a local run does (vtp.data.writer). Ray is imported here alone, and only when this launcher runs: it is the
optional extra ``vtp[ray]``.

A task whose worker process dies (killed, out of memory, its node lost) is run again by Ray, up to
``MAX_RETRIES`` times (``max_retries``: Ray retries system failures, not exceptions raised by the task). The
retry writes the whole shard again under a new temporary name and renames it over the same path, with the same
bytes: a shard is never written twice under two names, and whatever the killed attempt left (a temporary file,
or a record written just before it died) is replaced or, for the temporary file, removed by the driver at the
end. An exception in a task (a SimulationError, a full disk) is not retried: it stops the run as it does in a
local one.

An address is checked before a run writes anything (``require_ray``): that it parses, and that its host
answers at its port within ``CONNECT_TIMEOUT_S``. ray.init then tries the cluster's GCS once, not Ray's
default 20 times (each try waits for an answer itself): a port that answers but is no Ray cluster's would
otherwise keep it retrying for many minutes.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from urllib.parse import urlsplit

from vtp.data.shards import ShardJob
from vtp.sim.config import SimConfig

MAX_RETRIES = 3  # per task, on the death of its worker process
TASK_NAME = "vtp_data_shard"  # the task's name: its worker process is titled ray::vtp_data_shard while it runs
LAUNCHERS = ("local", "ray")
CONNECT_TIMEOUT_S = 30  # how long a cluster's host may take to answer at its port
FIND_ADDRESSES = ("auto", "local")  # what Ray resolves itself: the cluster this machine runs, or a new local one
GCS_TRIES = "RAY_gcs_server_port_wait_time_s"  # Ray's own budget of tries at a cluster's GCS (one a second at most)


class LauncherError(RuntimeError):
    """A launcher that cannot run here (Ray not installed, no cluster at the address)."""


def _write_task(cfg: SimConfig, job: ShardJob) -> tuple[str, int]:
    from vtp.data.workers import write_with

    return write_with(cfg, job)


def require_ray(address: str | None = None):
    """Ray, once it is importable and ``address`` (None: none given) is one that a cluster answers at;
    LauncherError otherwise."""
    try:
        import ray
    except ImportError:
        raise LauncherError("--launcher ray needs Ray, which is not installed: pip install 'vtp[ray]'") from None
    if address is not None and address not in FIND_ADDRESSES:
        _check_answers(address, *_host_port(address))
    return ray


def _host_port(address: str) -> tuple[str, int]:
    """The host and port of ``address``: host:port or ray://host:port."""
    parts = urlsplit(address if "://" in address else f"//{address}")
    try:
        port = parts.port
    except ValueError:  # not a number, or out of range
        port = None
    if parts.scheme not in ("", "ray") or not parts.hostname or port is None or parts.path or parts.query:
        raise LauncherError(f"--ray_address {address} is not a Ray address: give host:port, ray://host:port, "
                            f"{' or '.join(FIND_ADDRESSES)}")
    return parts.hostname, port


def _check_answers(address: str, host: str, port: int) -> None:
    try:
        socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as err:
        why = f"no answer within {CONNECT_TIMEOUT_S} s" if isinstance(err, TimeoutError) else err.strerror or str(err)
        raise LauncherError(f"no Ray cluster at --ray_address {address} ({why}): start one there "
                            "(`ray start --head`), or give the address of one that runs") from None


@contextmanager
def _gcs_tried_once(address: str | None):
    """While ray.init joins ``address``, one try at its GCS, unless the user set Ray's budget (GCS_TRIES). A new
    local Ray (None, "local") keeps Ray's default, as its own GCS may take a while to start."""
    if address in (None, "local") or GCS_TRIES in os.environ:
        yield
        return
    os.environ[GCS_TRIES] = "1"
    try:
        yield
    finally:
        del os.environ[GCS_TRIES]


def run_shards_ray(cfg: SimConfig, jobs: list[ShardJob], workers: int,
                   address: str | None = None) -> Iterator[tuple[str, int]]:
    """Write the shard of each job as a Ray task; yield (shard name, samples) as each is finished.

    At most ``workers`` tasks are in flight, handed out in the order given. Ray is joined at ``address`` (a
    cluster's, or "auto"), or, when None, the Ray instance this process already runs or a new local one (shut
    down at the end)."""
    if not jobs:
        return
    ray = require_ray(address)
    started = False
    if not ray.is_initialized():
        try:
            with _gcs_tried_once(address):
                ray.init(address=address, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
        except ConnectionError as err:
            raise LauncherError(f"no Ray cluster at {address}: {err}") from None
        started = True
    task = ray.remote(_write_task).options(name=TASK_NAME, num_cpus=1, max_retries=MAX_RETRIES)
    queue, pending = list(jobs), []
    try:
        sim = ray.put(cfg)
        while queue or pending:
            while queue and len(pending) < max(1, workers):
                pending.append(task.remote(sim, queue.pop(0)))
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:  # done, failed or interrupted: nothing of this run's goes on writing
        for ref in pending:
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()
