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
"""

from __future__ import annotations

from collections.abc import Iterator

from vtp.data.shards import ShardJob
from vtp.sim.config import SimConfig

MAX_RETRIES = 3  # per task, on the death of its worker process
TASK_NAME = "vtp_data_shard"  # the task's name: its worker process is titled ray::vtp_data_shard while it runs
LAUNCHERS = ("local", "ray")


class LauncherError(RuntimeError):
    """A launcher that cannot run here (Ray not installed, no cluster at the address)."""


def _write_task(cfg: SimConfig, job: ShardJob) -> tuple[str, int]:
    from vtp.data.workers import write_with

    return write_with(cfg, job)


def _import_ray():
    try:
        import ray
    except ImportError:
        raise LauncherError("--launcher ray needs Ray, which is not installed: pip install 'vtp[ray]'") from None
    return ray


def run_shards_ray(cfg: SimConfig, jobs: list[ShardJob], workers: int,
                   address: str | None = None) -> Iterator[tuple[str, int]]:
    """Write the shard of each job as a Ray task; yield (shard name, samples) as each is finished.

    At most ``workers`` tasks are in flight, handed out in the order given. Ray is joined at ``address`` (a
    cluster's, or "auto"), or, when None, the Ray instance this process already runs or a new local one (shut
    down at the end)."""
    if not jobs:
        return
    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        try:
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
