"""Shared fixtures and helpers of the whole suite (tests/ mirrors vtp/: tests/data tests vtp/data, ...).

Tiny shards from the real simulator and tiny models fitted by the real CLI, each built once per session: a
variant of the tiny data (``tiny_variant``) or of a fit (``fitted``) asked for twice is the first one's folder.
Every command a fixture runs must succeed, or the fixture fails there, naming it.
"""

from __future__ import annotations

import copy
import glob
import itertools
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

# Lightning imported here binds its log handler to the session's stderr; first imported by a fit inside a test, it
# would bind it to that test's captured stderr, closed after it, and a later in-process CLI test (vtp_stderr) would
# read "--- Logging error ---" there
import lightning.pytorch  # noqa: F401
import numpy as np
import pybullet as pb
import pytest
import torch
import yaml

from vtp.cli import main
from vtp.core.schema import CONTACT_THRESHOLD_N
from vtp.data.config import load_data_config
from vtp.data.writer import generate
from vtp.sim.config import SimConfig
from vtp.sim.episode import Simulation
from vtp.sim.layout import ACTION_DIM, FORCE_DIM, IMAGE_SIZE, PROPRIO_DIM

TESTS = Path(__file__).parent
CONF = TESTS / "conf"
REPO = TESTS.parent
TINY = CONF / "data_tiny.yaml"


# One torch thread, here and in every process a test starts: on the test machine's 2 shared cores, threads that wait
# on each other make a tiny model's step many times slower than one thread does (`vtp control`, which some tests run
# in this process, sets one thread anyway: without this, every later test's speed hung on whether they ran first).
os.environ["OMP_NUM_THREADS"] = "1"


@pytest.fixture(scope="session", autouse=True)
def one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def run_vtp(argv: list[str]) -> None:
    """`vtp ARGV` in this process; fails the caller unless it exits 0."""
    code = main(argv)
    assert code == 0, f"vtp {' '.join(map(str, argv))} exited {code}"


def vtp_stderr(argv: list[str], in_process: bool, capsys) -> tuple[int, str]:
    """(exit status, stderr) of `vtp ARGV`: in a process of its own (what a user's shell sees: `python -m vtp.cli`),
    or in this one (the same CLI, without the seconds a process takes to import torch and Lightning; capsys is
    the test's)."""
    if not in_process:
        proc = subprocess.run([sys.executable, "-m", "vtp.cli", *map(str, argv)], capture_output=True, text=True)
        return proc.returncode, proc.stderr
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as stop:  # argparse's own exit, as in the process
        code = stop.code
    return code, capsys.readouterr().err


def start_scripts(commands: dict[str, list[str]], at_once: int = 2) -> dict[str, Future]:
    """Each command of ``commands`` (a script and its arguments), run by this Python in a process of its own started
    in the repository root, as a user runs it, ``at_once`` at a time (the tests' machine has 2 cores, which the
    suite's one torch thread leaves half idle), one torch thread each; returns their futures, each giving its
    subprocess.CompletedProcess (stdout and stderr as text)."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    pool = ThreadPoolExecutor(at_once)
    futures = {name: pool.submit(subprocess.run, [sys.executable, *map(str, command)], cwd=REPO, env=env,
                                 capture_output=True, text=True, timeout=280)
               for name, command in commands.items()}
    pool.shutdown(wait=False)
    return futures


def missing_in_ci(what: str) -> None:
    """Skip the test for want of ``what`` (a tool or an extra), except in CI (CI set): there it fails, since a
    skipped test there would pass a check that never ran."""
    if os.environ.get("CI"):
        pytest.fail(f"{what} (CI is set: a test skipped for want of it is a failure)")
    pytest.skip(what)


# ----------------------------------------------------------------------------------------- a PostgreSQL server


def postgres_bin() -> Path | None:
    """The folder of the newest PostgreSQL server programs (initdb, pg_ctl) installed: Debian's
    /usr/lib/postgresql/VERSION/bin, or the PATH's."""
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/pg_ctl"), key=lambda p: int(Path(p).parts[-3]))
    if found:
        return Path(found[-1]).parent
    on_path = shutil.which("pg_ctl")
    return Path(on_path).parent if on_path and shutil.which("initdb") else None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[str]:
    """A real PostgreSQL server for the session: `initdb` and `pg_ctl` of the installed package, run as the
    package's `postgres` user when the tests run as root (the server refuses root), on a free port of
    127.0.0.1, its data in a temporary folder; stopped and removed after. Yields the URL of its `postgres`
    database for the user `vtp` (no password: local trust). Skipped without PostgreSQL (`apt-get install
    postgresql`), failed in CI."""
    bin_dir = postgres_bin()
    if bin_dir is None:
        missing_in_ci("PostgreSQL is not installed (apt-get install postgresql)")
    try:
        import psycopg2  # noqa: F401  (the driver SQLAlchemy's postgresql+psycopg2:// URLs use)
    except ImportError:
        missing_in_ci("psycopg2 is not installed (pip install '.[postgres]')")
    as_user: list[str] = []
    folder = Path(tempfile.mkdtemp(prefix="vtp-postgres-"))  # not under pytest's tmp: root-only, 0700
    if os.geteuid() == 0:
        as_user = ["runuser", "-u", "postgres", "--"]
        shutil.chown(folder, "postgres")
    port, data, log = free_port(), folder / "data", folder / "server.log"

    def run(*command: str) -> None:
        done = subprocess.run([*as_user, *command], capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, f"{' '.join(command)}: {done.stdout[-2000:]}{done.stderr[-2000:]}"

    run(str(bin_dir / "initdb"), "-D", str(data), "-U", "vtp", "--auth=trust", "-E", "UTF8", "--no-sync")
    run(str(bin_dir / "pg_ctl"), "-D", str(data), "-l", str(log), "-w", "-t", "60", "start",
        "-o", f"-p {port} -c listen_addresses=127.0.0.1 -k {folder} -F")
    try:
        yield f"postgresql+psycopg2://vtp@127.0.0.1:{port}"
    finally:
        run(str(bin_dir / "pg_ctl"), "-D", str(data), "-w", "-m", "immediate", "stop")
        shutil.rmtree(folder, ignore_errors=True)


_databases = itertools.count()


@pytest.fixture
def postgres_url(postgres_server) -> str:
    """A new, empty database on the session's PostgreSQL server (``postgres_server``), as a SQLAlchemy URL
    (``postgresql+psycopg2://vtp@127.0.0.1:PORT/NAME``): what a cluster's workers set as their storage."""
    import psycopg2

    name = f"vtp_test_{os.getpid()}_{next(_databases)}"
    connection = psycopg2.connect(postgres_server.replace("postgresql+psycopg2", "postgresql") + "/postgres")
    connection.autocommit = True  # CREATE DATABASE runs outside a transaction
    with connection.cursor() as cursor:
        cursor.execute(f"CREATE DATABASE {name}")
    connection.close()
    return f"{postgres_server}/{name}"


# ----------------------------------------------------------------------------------------- tiny data


def merged(base: dict, overrides: dict) -> dict:
    """``base`` with ``overrides`` written over it, nested mappings key by key."""
    out = copy.deepcopy(base)
    for key, value in overrides.items():
        out[key] = merged(out.get(key) or {}, value) if isinstance(value, dict) else value
    return out


@pytest.fixture(scope="session")
def tiny_variant(tmp_path_factory) -> Callable[..., Path]:
    """``tiny_variant(**overrides)``: the shards of tests/conf/data_tiny.yaml with ``overrides`` (nested keys as
    dicts: ``sim={"policy": {...}}``), generated once per distinct overrides; the config of a variant is
    ``data.yaml`` beside its data folder."""
    made: dict[str, Path] = {}

    def make(**overrides) -> Path:
        key = yaml.safe_dump(overrides, sort_keys=True)
        if key not in made:
            folder = tmp_path_factory.mktemp("tiny_data")
            config = folder / "data.yaml"
            if overrides:
                config.write_text(yaml.safe_dump(merged(yaml.safe_load(TINY.read_text()), overrides)))
            else:
                config = TINY
            assert generate(load_data_config(config), folder / "data", progress=False) is not None
            made[key] = folder / "data"
        return made[key]

    return make


@pytest.fixture(scope="session")
def tiny_data(tiny_variant) -> Path:
    """6 episodes x 12 transitions of the real scene: train 48, val 12, test 12 samples, 2+ shards each."""
    return tiny_variant()


@pytest.fixture(scope="session")
def crossing_data(tiny_variant) -> Path:
    """Shards of 5 samples, episodes of 6 steps (4 episodes): most shards start inside an episode. Its config
    is ``crossing_data.parent / "data.yaml"``."""
    return tiny_variant(episodes=4, steps=6, shard_size=5, min_shards=1)


# ----------------------------------------------------------------------------------------- tiny fits


def fit_args(config: str, data: Path, run_dir: Path, *extra: str) -> list[str]:
    """`vtp fit` arguments for a tiny config of tests/conf, writing under ``run_dir``."""
    return [
        "fit", "--config", str(CONF / f"{config}.yaml"),
        "--data.init_args.root", str(data),
        "--trainer.logger.init_args.save_dir", str(run_dir),
        "--checkpoint.dirpath", str(run_dir / "checkpoints"),
        *extra,
    ]


@pytest.fixture(scope="session")
def fitted(tmp_path_factory) -> Callable[..., Path]:
    """``fitted(config, data, *extra)``: the last.ckpt of `vtp fit` with a tiny config of tests/conf on ``data``
    and the ``extra`` arguments, fitted once per distinct arguments; its run folder is ``ckpt.parents[1]``."""
    runs: dict[tuple, Path] = {}

    def fit(config: str, data: Path, *extra: str) -> Path:
        key = (config, str(data), extra)
        if key not in runs:
            run_dir = tmp_path_factory.mktemp(f"fit_{config}")
            run_vtp(fit_args(config, data, run_dir, *extra))
            runs[key] = run_dir / "checkpoints" / "last.ckpt"
            assert runs[key].is_file(), runs[key]
        return runs[key]

    return fit


VELOCITY = ("--model.init_args.network.inputs", "[proprio, velocity]", "--trainer.max_epochs", "1")


@pytest.fixture(scope="session")
def tiny_checkpoint(fitted, tiny_data) -> Path:
    """A vision_prop model fitted for 2 epochs on the tiny data, through the real CLI."""
    return fitted("vision_prop", tiny_data)


@pytest.fixture(scope="session")
def flow_checkpoint(fitted, tiny_data) -> Path:
    """vision + proprio -> proprio, force, flow, fitted for one epoch on the tiny data."""
    return fitted("vision_prop_flow", tiny_data, "--trainer.max_epochs", "1")


@pytest.fixture(scope="session")
def velocity_checkpoint(fitted, tiny_data) -> Path:
    """A tiny proprio + velocity model (outputs proprio and force), fitted for one epoch: the control recipe's."""
    return fitted("proprio", tiny_data, *VELOCITY)


@pytest.fixture(scope="session")
def head_checkpoint(fitted, tiny_data) -> Callable[..., Path]:
    """``head_checkpoint(*head)``: the proprio + velocity model of ``velocity_checkpoint`` with the head
    arguments ``head`` (e.g. ``"--model.init_args.network.heads.contact_weight",
                        "1.0"``), fitted once per distinct heads."""
    return lambda *head: fitted("proprio", tiny_data, *VELOCITY[:2], *head, *VELOCITY[2:])


@pytest.fixture(scope="session")
def distance_checkpoint(head_checkpoint) -> Path:
    """With a distance head (each link's distance to the boxes now) and a contact head."""
    return head_checkpoint("--model.init_args.network.heads.distance_weight", "30.0",
                           "--model.init_args.network.heads.contact_weight", "1.0")


@pytest.fixture(scope="session")
def next_distance_checkpoint(head_checkpoint) -> Path:
    """With a next-distance head (each link's distance after the action), fitted in memory and tested: its run
    folder holds test_metrics.json."""
    return head_checkpoint("--model.init_args.network.heads.next_distance_weight", "30.0",
                           "--data.init_args.in_memory", "true",
                           "--test_after_fit", "true")


# ----------------------------------------------------------------------------------------- tiny models and batches

TINY_MODEL = dict(latent_dim=8, code_dim=16, hidden_dim=32, depth=1, cnn_channels=[8, 8, 16, 16])
_W = torch.randn(PROPRIO_DIM + ACTION_DIM, PROPRIO_DIM, generator=torch.Generator().manual_seed(123)) / 5


def make_batch(outputs=("proprio", "force", "flow"), n: int = 8, seed: int = 0) -> dict[str, torch.Tensor]:
    """A standardised batch of the data module's form; next states are a smooth function of (s_t, a_t); the
    velocity input drawn last (the other keys are those of a batch without it)."""
    g = torch.Generator().manual_seed(seed)
    proprio, action = torch.randn(n, PROPRIO_DIM, generator=g), torch.randn(n, ACTION_DIM, generator=g)
    batch = {
        "vision": torch.randn(n, 3, IMAGE_SIZE, IMAGE_SIZE, generator=g),
        "proprio": proprio,
        "force": torch.randn(n, FORCE_DIM, generator=g),
        "action": action,
        "next_proprio": proprio + torch.tanh(torch.cat([proprio, action], 1) @ _W),
        "next_force": torch.relu(proprio[:, :FORCE_DIM] + action[:, :1]) - 0.4,
        "episode": torch.arange(n), "step": torch.zeros(n, dtype=torch.long),
    }  # fmt: skip
    if "flow" in outputs:
        batch["flow"] = action[:, :2, None, None].expand(n, 2, IMAGE_SIZE, IMAGE_SIZE).clone()
    batch["velocity"] = torch.randn(n, PROPRIO_DIM, generator=g)
    return batch


# ----------------------------------------------------------------------------------------- contact metrics, in numpy

THR = CONTACT_THRESHOLD_N


def reference_metrics(pred, force, next_force, object_force=None, next_object_force=None, score=None, predicted=None):
    """The contact metrics written out in numpy, one definition at a time (AUROC by counting pairs)."""
    now, nxt = (force > THR).any(1), (next_force > THR).any(1)
    masks = {"free": ~now & ~nxt, "sustained": now & nxt, "onset": ~now & nxt, "release": now & ~nxt}
    if object_force is not None:
        obj_now, obj_next = (object_force > THR).any(1), (next_object_force > THR).any(1)
        masks.update(object=obj_next, ground=nxt & ~obj_next, object_onset=~obj_now & obj_next)
    out = {}
    for name, m in masks.items():
        out[f"n_{name}"] = float(m.sum())
        if pred is not None and m.any():
            out[f"force_rmse_{name}"] = float(np.sqrt(np.mean((pred[m].astype(np.float64) - next_force[m]) ** 2)))
    score = pred.max(1) if score is None else score
    predicted = (pred > THR).any(1) if predicted is None else predicted
    for suffix, subset in (("", np.ones_like(now)), ("_onset", ~now)):
        p, t, s = predicted[subset], nxt[subset], score[subset]
        tp, fp, fn = (p & t).sum(), (p & ~t).sum(), (~p & t).sum()
        out[f"contact_precision{suffix}"] = tp / (tp + fp) if tp + fp else 0.0
        out[f"contact_recall{suffix}"] = tp / (tp + fn) if tp + fn else 0.0
        out[f"contact_f1{suffix}"] = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else 0.0
        pos, neg = s[t], s[~t]
        if len(pos) and len(neg):
            diff = pos[:, None] - neg[None, :]
            out[f"contact_auroc{suffix}"] = float((diff > 0).mean() + 0.5 * (diff == 0).mean())
    return out


def fixed_batch(n: int = 90, seed: int = 0) -> dict[str, np.ndarray]:
    """Sparse non-negative forces (most links untouched), every regime present, object force a part of the
    total, predictions with noise, negative values and tied scores."""
    rng = np.random.default_rng(seed)

    def sparse(p):
        touch = rng.random((n, 20)) < p * rng.random((n, 1))
        return np.where(touch, rng.gamma(1.5, 0.8, (n, 20)), 0.0).astype(np.float32)

    force, next_force = sparse(0.4), sparse(0.4)
    force[:10] = 0  # some free at t
    next_force[5:10] = 0
    object_force = force * (rng.random((n, 1)) < 0.5)
    next_object_force = next_force * (rng.random((n, 1)) < 0.5)
    pred = (next_force + rng.normal(0, 0.3, next_force.shape)).astype(np.float32)
    pred[::7] = np.round(pred[::7], 1)  # tied scores
    pred[20:25] = -0.1  # predicted free
    return dict(pred=pred, force=force, next_force=next_force, object_force=object_force,
                next_object_force=next_object_force)


def assert_matches(values: dict, reference: dict) -> None:
    assert set(values) == set(reference)
    for k, v in reference.items():
        assert values[k] == pytest.approx(v, rel=1e-5, abs=1e-7), k


# ----------------------------------------------------------------------------------------- scenes and tasks


def one_box_scene(seed: int = 3) -> tuple[Simulation, object, float, float, float]:
    """A default scene with a single box: (sim, box, q1, q2, q3) where the arm pose (q1, q2, q3) hangs the
    straight finger's tip exactly at the top of the box; lower q2 to press on it."""
    cfg = SimConfig()
    cfg.boxes.count = (1, 1)
    sim = Simulation(cfg)
    sim.reset(np.random.default_rng(seed))
    box = sim.boxes[0]
    (x, y, _), _ = pb.getBasePositionAndOrientation(box.uid, physicsClientId=sim.client)
    finger_length = cfg.finger.n_links * cfg.finger.link_length + 0.02
    return sim, box, float(np.arctan2(y, x)), 2 * box.half_extents[2] + finger_length, float(np.hypot(x, y))


CONTROL_STEPS = 3  # the steps of each test episode of `vtp control`


def task_yaml(folder: Path, task: str, **extra) -> Path:
    """A control task on the tiny data's scene: one episode of CONTROL_STEPS steps per controller, tiny planner
    budgets."""
    cfg = {"task": task, "episodes": 1, "seed": 1, "max_steps": CONTROL_STEPS, "scene": str(TINY),
           "planner": {"candidates": 8, "elites": 2, "iterations": 2, "horizon": 3},
           "privileged": {"candidates": 3, "elites": 1, "iterations": 1, "horizon": 2}, **extra}
    path = folder / f"{task}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path
