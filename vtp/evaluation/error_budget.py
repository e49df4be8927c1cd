"""The error budget of the next force: which piece of the simulator's state, how much history or how much capacity
the learners lack between today's best model and the floor.

Each row is a learner fitted on the training split and scored on the test split (next-force RMSE in N, all
links, vtp.evaluation.baselines.score). The information rows add the simulator's oracle state at t
(`vtp data --oracle_state`, vtp.sim.oracle) one piece after another to the blind features (standardised proprio,
velocity and action):

- ``blind``: the baselines' "MLP (proprio, velocity, action)", with their recipe (vtp.evaluation.baselines:
  sklearn's MLP, two layers of 256, L2 1.0, early stopping on a tenth of the samples, the standardised change of
  proprio and the next force as targets), so that it reproduces that baseline on the same split;
- ``boxes``: + the poses and velocities of the ``boxes`` boxes nearest the arm's azimuth, in the arm's frame;
- ``friction``: + each finger joint's Dahl friction state (torque and last-step speed);
- ``contacts``: + each link's contact with the ground and with the boxes at t (position and normal force).

Beside them, on the blind features alone: history (the same MLP on the last K readings; a GRU over each
episode's history) and capacity (the blind MLP at 2x and 4x width). The floor is `vtp data floor`'s (the
next force no model that places the boxes to a pixel can foresee, vtp.evaluation.force_floor).

Each row's share of the gap is (reference - row) / (reference - floor): how much of the way from the best vtp
model (the reference) to the floor the row's information, history or capacity goes; a row worse than the model
has a negative share. The information rows' ``step`` share is the same for the piece the row adds alone
(the row before it minus the row).

Each row's result is saved as it finishes (``rows/NAME.json`` in the output folder), so that a run stopped part
way is resumed by running it again.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vtp.core.files import write_text
from vtp.data.datamodule import ShardDataModule
from vtp.data.shard_reader import NpyDecoder, read_samples
from vtp.evaluation.baseline_features import Features, read_split, subsample
from vtp.evaluation.baselines import _regressor, score
from vtp.sim.oracle import BOXES_FILE, CONTACTS_FILE, FRICTION_FILE, ORACLE_FILES

BUDGET_FILE = "budget.json"
BUDGET_TABLE = "budget.md"
BUDGET_FIGURE = "budget.png"
ROWS_FOLDER = "rows"
FLOOR_FILE = Path("floor") / "floor.json"
WIDTH = 256  # the baselines' MLP width (vtp.evaluation.baselines._regressor)
BOXES = 2  # boxes whose state the ``boxes`` row gets, nearest the arm's azimuth first
MAX_ITER = 200  # the baselines' MLP epochs at most
GRU_WIDTH = 128  # the GRU's state: each of its two layers costs about what one MLP layer of 256 does per sample
GRU_BATCH = 8  # episodes per optimiser step


class BudgetError(ValueError):
    """Input the budget cannot use: data without the oracle files, an unreadable floor or model metrics."""


@dataclass(frozen=True)
class Row:
    """One learner of the budget.

    Args:
        name: its key (and its result file's name).
        label: what the table calls it.
        group: information, history or capacity.
        features: the blind features, then each oracle piece added (``boxes``, ``friction``, ``contacts``).
        lags: readings of the blind features it gets (1: the present only).
        width: the MLP's layer width; for ``gru``, the recurrent state's size.
        gru: a GRU over each episode's history instead of an MLP.
    """

    name: str
    label: str
    group: str
    features: tuple[str, ...] = ()
    lags: int = 1
    width: int = WIDTH
    gru: bool = False


ROWS = (
    Row("blind", "MLP (proprio, velocity, action)", "information"),
    Row("boxes", "+ box poses and velocities", "information", ("boxes",)),
    Row("friction", "+ each joint's friction state", "information", ("boxes", "friction")),
    Row("contacts", "+ the contacts at t", "information", ("boxes", "friction", "contacts")),
    Row("history_2", "MLP on the last 2 readings", "history", lags=2),
    Row("history_4", "MLP on the last 4 readings", "history", lags=4),
    Row("gru", "GRU over the episode's history", "history", width=GRU_WIDTH, gru=True),
    Row("width_2x", f"MLP at 2x width ({2 * WIDTH}, {2 * WIDTH})", "capacity", width=2 * WIDTH),
    Row("width_4x", f"MLP at 4x width ({4 * WIDTH}, {4 * WIDTH})", "capacity", width=4 * WIDTH),
)
ROW_NAMES = tuple(r.name for r in ROWS)
INFORMATION = [r.name for r in ROWS if r.group == "information"]


# ------------------------------------------------------------------------------------------- reading


def require_oracle(dm: ShardDataModule) -> dict:
    """dataset.json's ``oracle_state``; BudgetError naming the fix where the data hold no oracle files."""
    described = dm.manifest.get("oracle_state")
    if not described or set(described.get("files", {})) != set(ORACLE_FILES):
        raise BudgetError(f"{dm.root} holds no oracle state (dataset.json has no 'oracle_state'): regenerate it with "
                          "`vtp data --config CONFIG --oracle_state --out NEW_FOLDER`, "
                          "then `vtp budget --data NEW_FOLDER`")
    return described


def read_oracle(dm: ShardDataModule, split: str, progress: bool = False) -> dict[str, np.ndarray]:
    """The oracle arrays of ``split`` in stored order (read_split's), one stacked array per file."""
    npy, columns = NpyDecoder(), {name: [] for name in ORACLE_FILES}
    shards = list(zip(dm.shards(split), dm.shard_sizes(split)))
    for shard, size in tqdm(shards, desc=f"oracle state ({split})", unit="shard", disable=not progress, leave=False):
        for raw in read_samples(shard, size):
            for name in ORACLE_FILES:
                if name not in raw:
                    raise BudgetError(f"sample {raw['__key__']} in {shard} has no {name}: the shard was not written "
                                      "with --oracle_state; regenerate the data with `vtp data --oracle_state`")
                columns[name].append(np.array(npy(raw[name]), dtype=np.float32))
    return {name: np.stack(v) for name, v in columns.items()}


def read_floor(path: Path) -> dict:
    """The floor of a floor.json (`vtp data floor`): its RMSE over all samples at the coarsest jitter (the boxes
    known to about a pixel), which jitter, and the data and samples it was measured on."""
    try:
        held = json.loads(Path(path).read_text())
        jitter = max(held["floor"], key=float)
        return {"rmse_force": float(held["floor"][jitter]["all"]), "jitter_m": float(jitter), "source": str(path),
                "data": held.get("data"), "samples": held.get("samples"), "split": held.get("split")}
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise BudgetError(f"{path} is not a `vtp data floor` result ({err}); run `vtp data floor --data DATA` "
                          "to write DATA/floor/floor.json") from None


def read_reference(path: Path) -> dict:
    """The next-force RMSE (N) of a model's test_metrics.json (`vtp test`)."""
    try:
        held = json.loads(Path(path).read_text())
        value = held.get("test/rmse_force", held.get("rmse_force"))
        return {"rmse_force": float(value), "source": str(path)}
    except (OSError, ValueError, TypeError) as err:
        raise BudgetError(f"{path} holds no model's test metrics with test/rmse_force ({err}); pass a "
                          "test_metrics.json that `vtp test` wrote, or --reference N") from None


# ------------------------------------------------------------------------------------------- features


def _standardise(train: np.ndarray, *others: np.ndarray) -> list[np.ndarray]:
    mean, std = train.mean(0), train.std(0)
    std = np.where(std > 1e-6, std, 1.0)  # a constant feature: unscaled
    return [((x - mean) / std).astype(np.float32) for x in (train, *others)]


def box_state(boxes: np.ndarray, q1: np.ndarray, slots: int) -> np.ndarray:
    """[N, slots * 15]: the ``slots`` boxes nearest the arm's azimuth ``q1`` (rad), nearest first, each as present,
    the sine and cosine of its azimuth from the arm's, its centre's radius and height, the sine and cosine of four
    times its yaw from its azimuth (a box looks the same every quarter turn), its up axis's height (1: upright),
    its velocity and angular velocity in the arm's frame (radial, tangential, vertical), and its half extents and
    mass; zeros where a scene has fewer boxes. ``boxes``: oracle_boxes.npy rows [N, B, 18]."""
    present = boxes[..., 0] > 0
    x, y, z = boxes[..., 1], boxes[..., 2], boxes[..., 3]
    qx, qy, qz, qw = (boxes[..., i] for i in range(4, 8))
    azimuth = np.arctan2(y, x)
    dangle = np.remainder(azimuth - q1[:, None] + np.pi, 2 * np.pi) - np.pi
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz)) - azimuth
    up = 1 - 2 * (qx * qx + qy * qy)
    cos, sin = np.cos(q1)[:, None], np.sin(q1)[:, None]

    def arm_frame(vx, vy):
        return vx * cos + vy * sin, -vx * sin + vy * cos

    v_r, v_t = arm_frame(boxes[..., 8], boxes[..., 9])
    w_r, w_t = arm_frame(boxes[..., 11], boxes[..., 12])
    rows = np.stack([present.astype(np.float32), np.sin(dangle), np.cos(dangle), np.hypot(x, y), z,
                     np.sin(4 * yaw), np.cos(4 * yaw), up, v_r, v_t, boxes[..., 10], w_r, w_t, boxes[..., 13],
                     boxes[..., 14], boxes[..., 15], boxes[..., 16], boxes[..., 17]], -1)
    rows = np.where(present[..., None], rows, 0.0)
    order = np.argsort(np.where(present, np.abs(dangle), np.inf), axis=1, kind="stable")[:, :slots]
    picked = np.take_along_axis(rows, order[..., None], axis=1)
    if picked.shape[1] < slots:  # a scene config of fewer boxes than slots
        picked = np.concatenate([picked, np.zeros((len(rows), slots - picked.shape[1], rows.shape[-1]))], 1)
    return picked.reshape(len(rows), -1).astype(np.float32)


def contact_state(contacts: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """[N, links * 8]: each link's contact with the ground and with the boxes together at t, each as its position
    in the arm's frame (radial, tangential, height; m) and its normal force (N); oracle_contacts.npy [N, links,
    1 + B, 4] with the boxes' slots summed (their positions force-weighted)."""
    ground = contacts[:, :, 0]
    boxes = contacts[:, :, 1:]
    force = boxes[..., 3].sum(-1)
    weights = np.where(force[..., None] > 0, boxes[..., 3] / np.maximum(force[..., None], 1e-12), 0.0)
    position = (boxes[..., :3] * weights[..., None]).sum(-2)
    merged = np.stack([ground, np.concatenate([position, force[..., None]], -1)], 2)  # [N, links, 2, 4]
    cos, sin = np.cos(q1)[:, None, None], np.sin(q1)[:, None, None]
    px, py = merged[..., 0], merged[..., 1]
    touching = merged[..., 3] > 0
    radial = np.where(touching, px * cos + py * sin, 0.0)
    tangential = np.where(touching, -px * sin + py * cos, 0.0)
    out = np.stack([radial, tangential, merged[..., 2], merged[..., 3]], -1)
    return out.reshape(len(out), -1).astype(np.float32)


def oracle_pieces(oracle: dict, q1: np.ndarray, slots: int) -> dict[str, np.ndarray]:
    """The unstandardised feature block of each oracle piece: boxes, friction, contacts."""
    return {"boxes": box_state(oracle[BOXES_FILE], q1, slots),
            "friction": oracle[FRICTION_FILE].reshape(len(q1), -1),
            "contacts": contact_state(oracle[CONTACTS_FILE], q1)}


def lagged(x: np.ndarray, meta: list[dict], lags: int) -> np.ndarray:
    """[N, lags * (F + 1) - 1]: each sample's features and those of the ``lags - 1`` readings before it in its
    episode, each past reading with a flag (1: there; 0: before the episode's start, features zero)."""
    where = {(m["episode"], m["step"]): i for i, m in enumerate(meta)}
    blocks = [x]
    for k in range(1, lags):
        index = np.array([where.get((m["episode"], m["step"] - k), -1) for m in meta])
        there = index >= 0
        blocks += [np.where(there[:, None], x[np.maximum(index, 0)], 0.0), there[:, None].astype(np.float32)]
    return np.concatenate(blocks, 1).astype(np.float32)


# ------------------------------------------------------------------------------------------- learners


class _IterationBar:
    """A file for sklearn's verbose output that ticks a progress bar at each "Iteration N" line it is sent."""

    def __init__(self, bar: tqdm):
        self.bar, self.pending = bar, ""

    def write(self, text: str) -> int:
        self.pending += text
        *lines, self.pending = self.pending.split("\n")
        for line in lines:
            if line.startswith("Iteration"):
                self.bar.update(1)
                self.bar.set_postfix_str(line.split(",", 1)[-1].strip())
        return len(text)

    def flush(self) -> None:
        pass


def fit_mlp(x_train: np.ndarray, y_train: np.ndarray, width: int, seed: int, label: str, progress: bool,
            max_iter: int = MAX_ITER):
    """The baselines' MLP (vtp.evaluation.baselines._regressor) at ``width``, fitted with a progress bar over its
    epochs; returns the fitted regressor."""
    from sklearn.exceptions import ConvergenceWarning

    model = _regressor("mlp", seed).set_params(hidden_layer_sizes=(width, width), max_iter=max_iter,
                                                verbose=progress)
    with tqdm(total=max_iter, desc=label, unit="epoch", disable=not progress, leave=False) as bar, \
            contextlib.redirect_stdout(_IterationBar(bar)), warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model.fit(x_train, y_train)
    return model


def _episodes(meta: list[dict]) -> list[np.ndarray]:
    """The sample indices of each episode, in step order."""
    groups: dict[int, list[tuple[int, int]]] = {}
    for i, m in enumerate(meta):
        groups.setdefault(m["episode"], []).append((m["step"], i))
    return [np.array([i for _, i in sorted(v)]) for _, v in sorted(groups.items())]


def fit_gru(x_train: np.ndarray, y_train: np.ndarray, meta_train: list[dict], x_test: np.ndarray,
            meta_test: list[dict], hidden: int, seed: int, label: str, progress: bool, max_epochs: int = MAX_ITER,
            patience: int = 10) -> np.ndarray:
    """A two-layer GRU over each episode's history of the blind features, read out linearly into the MLP's
    targets: Adam (learning rate 1e-3, batches of GRU_BATCH episodes), early stopping on a tenth of the training
    episodes (the MLP's tenth of samples, by episode), as the MLP stops (no gain above 1e-4 for ``patience``
    epochs). Returns its predictions of the test samples, in their order."""
    import torch

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    episodes = _episodes(meta_train)
    order = rng.permutation(len(episodes))
    held = max(1, len(episodes) // 10) if len(episodes) > 1 else 0
    val, fit = [episodes[i] for i in order[:held]], [episodes[i] for i in order[held:]]

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.gru = torch.nn.GRU(x_train.shape[1], hidden, num_layers=2, batch_first=True)
            self.out = torch.nn.Linear(hidden, y_train.shape[1])

        def forward(self, x):
            return self.out(self.gru(x)[0])

    def batch(indices: list[np.ndarray], x: np.ndarray, y: np.ndarray | None):
        length = max(len(i) for i in indices)
        xs = torch.zeros(len(indices), length, x.shape[1])
        ys = torch.zeros(len(indices), length, y_train.shape[1])
        mask = torch.zeros(len(indices), length, 1)
        for b, i in enumerate(indices):
            xs[b, : len(i)] = torch.from_numpy(x[i])
            if y is not None:
                ys[b, : len(i)] = torch.from_numpy(y[i])
            mask[b, : len(i)] = 1
        return xs, ys, mask

    def loss_of(net, indices):
        xs, ys, mask = batch(indices, x_train, y_train)
        return (((net(xs) - ys) ** 2) * mask).sum() / (mask.sum() * ys.shape[-1])

    net = Net()
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-3)
    best, best_state, waited = math.inf, None, 0
    with tqdm(total=max_epochs, desc=label, unit="epoch", disable=not progress, leave=False) as bar:
        for _ in range(max_epochs):
            net.train()
            shuffled = rng.permutation(len(fit))
            for start in range(0, len(fit), GRU_BATCH):
                optimiser.zero_grad()
                loss = loss_of(net, [fit[i] for i in shuffled[start : start + GRU_BATCH]])
                loss.backward()
                optimiser.step()
            net.eval()
            with torch.no_grad():
                score_now = float(loss_of(net, val or fit))
            bar.update(1)
            bar.set_postfix_str(f"validation loss {score_now:.4f}")
            if score_now < best - 1e-4:
                best, waited = score_now, 0
                best_state = {k: v.clone() for k, v in net.state_dict().items()}
            else:
                waited += 1
                if waited >= patience:
                    break
    net.load_state_dict(best_state)
    net.eval()
    out = np.zeros((len(x_test), y_train.shape[1]), dtype=np.float32)
    with torch.no_grad():
        for indices in _episodes(meta_test):
            xs, _, _ = batch([indices], x_test, None)
            out[indices] = net(xs)[0].numpy()
    return out


# ------------------------------------------------------------------------------------------- the budget


@dataclass
class Prepared:
    """What every row is fitted and scored on: the splits (read_split's), their oracle blocks, the blind
    designs (the baselines' ``blind+velocity``) and targets, and the training samples kept (``max_train``)."""

    dm: ShardDataModule
    train: dict
    test: dict
    pieces_train: dict[str, np.ndarray]
    pieces_test: dict[str, np.ndarray]
    features: Features
    blind_train: np.ndarray
    blind_test: np.ndarray
    y_train: np.ndarray
    kept: np.ndarray  # indices of the training samples fitted on, ascending


def prepare(dm: ShardDataModule, max_train: int | None, seed: int, boxes: int, progress: bool) -> Prepared:
    """Read both splits and build the blind designs and the oracle blocks (``boxes`` box slots)."""
    train, test = read_split(dm, "train"), read_split(dm, "test")
    kept = subsample({"index": np.arange(len(train["meta"])), "meta": train["meta"]}, max_train, seed)["index"]
    fitted = {k: ([v[i] for i in kept] if k == "meta" else v[kept]) for k, v in train.items()}
    features = Features(dm, fitted)  # standardised with the dataset's statistics, as the baselines are
    q1 = dm.layout.commanded[0] if dm.layout.commanded else 0
    pieces = [oracle_pieces(read_oracle(dm, split, progress), data["proprio"][:, q1], boxes)
              for split, data in (("train", train), ("test", test))]
    return Prepared(dm, train, test, *pieces, features, features.designs(train)["blind+velocity"],
                    features.designs(test)["blind+velocity"], features.targets(train), kept)


def design(row: Row, p: Prepared) -> tuple[np.ndarray, np.ndarray]:
    """The (train, test) design matrices of ``row``: the blind features with the row's oracle pieces
    (standardised on the samples fitted on) or its lagged readings."""
    x_train, x_test = p.blind_train, p.blind_test
    if row.lags > 1:
        x_train, x_test = lagged(x_train, p.train["meta"], row.lags), lagged(x_test, p.test["meta"], row.lags)
    blocks_train, blocks_test = [x_train], [x_test]
    for piece in row.features:
        train, test = p.pieces_train[piece], p.pieces_test[piece]
        fitted, test_std = _standardise(train[p.kept], test)
        standardised_train = np.zeros_like(train, dtype=np.float32)
        standardised_train[p.kept] = fitted
        blocks_train.append(standardised_train)
        blocks_test.append(test_std)
    return np.concatenate(blocks_train, 1), np.concatenate(blocks_test, 1)


def fit_row(row: Row, p: Prepared, seed: int, progress: bool, max_iter: int = MAX_ITER,
            gru_epochs: int = MAX_ITER) -> dict:
    """Fit ``row`` on the training samples kept and score it on the test split: its metrics (physical units,
    vtp.evaluation.baselines.score), its features' count and its fitting time."""
    start = time.monotonic()
    x_train, x_test = design(row, p)
    if row.gru:
        episodes = {p.train["meta"][i]["episode"] for i in p.kept}
        chosen = [i for i, m in enumerate(p.train["meta"]) if m["episode"] in episodes]
        y = fit_gru(x_train[chosen], p.y_train[chosen], [p.train["meta"][i] for i in chosen], x_test,
                    p.test["meta"], row.width, seed, row.label, progress, max_epochs=gru_epochs)
    else:
        model = fit_mlp(x_train[p.kept], p.y_train[p.kept], row.width, seed, row.label, progress, max_iter)
        y = model.predict(x_test)
    metrics = score(p.test, p.dm.layout, *p.features.predictions(p.test, y))
    return {"label": row.label, "group": row.group, "features": x_train.shape[1], "width": row.width,
            "rmse_force": metrics["rmse_force"], "rmse_proprio": metrics.get("rmse_proprio"),
            "fit_s": round(time.monotonic() - start, 1)}


def shares(rows: dict[str, dict], reference: float | None, floor: float | None) -> None:
    """Add each row's share of the reference-to-floor gap (``share``) and, for the information rows, the share of
    the piece the row adds alone (``step``); None without a reference or a floor, or where they do not differ."""
    gap = None if reference is None or floor is None or reference - floor <= 0 else reference - floor
    previous = None
    for row in rows.values():
        row["share"] = None if gap is None else (reference - row["rmse_force"]) / gap
        if row["group"] == "information":
            row["step"] = None if gap is None or previous is None else (previous - row["rmse_force"]) / gap
            previous = row["rmse_force"]


def run_budget(data: str | Path, out: str | Path | None = None, rows: list[str] | None = None,
               reference: float | None = None, model: str | Path | None = None, floor: str | Path | None = None,
               seed: int = 0, max_train: int | None = None, boxes: int = BOXES, max_iter: int = MAX_ITER,
               gru_epochs: int = MAX_ITER, progress: bool = True, log: Callable[[str], None] = print) -> dict:
    """Fit the rows not yet done (each saved into ``out/rows/`` as it finishes), then write budget.json,
    budget.md and budget.png into ``out``.

    Args:
        data: a `vtp data --oracle_state` folder.
        out: where the budget goes; None: DATA/budget.
        rows: which rows (ROW_NAMES); None: all.
        reference: the best vtp model's next-force RMSE (N) on the same test split.
        model: a test_metrics.json (`vtp test`) to read the reference from instead.
        floor: a floor.json (`vtp data floor`); None: DATA/floor/floor.json where there is one.
        seed: the MLPs' and the GRU's seed, and the subsample's.
        max_train: fit on at most this many training samples (random, seeded, as `vtp baselines --max_train`).
        boxes: the boxes the ``boxes`` row gets, nearest the arm's azimuth first.
        max_iter: the MLPs' epochs at most (the baselines': 200).
        gru_epochs: the GRU's epochs at most.
        progress: progress bars over each fit's epochs.
        log: where each row's line goes.

    Returns:
        The content of budget.json.

    Raises:
        BudgetError: data without the oracle files, an unknown row, an unreadable floor or test_metrics.json.
        FileNotFoundError, ValueError: the data folder's own errors (vtp.data.datamodule).
    """
    chosen = list(ROW_NAMES) if rows is None else rows
    if unknown := [r for r in chosen if r not in ROW_NAMES]:
        raise BudgetError(f"unknown budget rows {unknown}; known: {', '.join(ROW_NAMES)}")
    dm = ShardDataModule(str(data), num_workers=0)
    require_oracle(dm)
    out = Path(out) if out is not None else Path(data) / "budget"
    ref = read_reference(Path(model)) if model is not None else (
        {"rmse_force": float(reference), "source": "--reference"} if reference is not None else None)
    floor_path = Path(floor) if floor is not None else Path(data) / FLOOR_FILE
    floor_held = read_floor(floor_path) if floor is not None or floor_path.is_file() else None
    key = {"data": str(data), "seed": seed, "max_train": max_train, "boxes": boxes, "max_iter": max_iter,
           "gru_epochs": gru_epochs, "samples": dm.manifest["splits"]["train"]["samples"],
           "shard_sha256": dm.manifest["splits"]["train"].get("shard_sha256")}
    results, prepared, start = {}, None, time.monotonic()
    for i, name in enumerate(chosen, 1):
        row = next(r for r in ROWS if r.name == name)
        path = out / ROWS_FOLDER / f"{name}.json"
        held = json.loads(path.read_text()) if path.is_file() else None
        if held is not None and held.get("key") == key:
            results[name] = held["result"]
            log(f"  [{i}/{len(chosen)}] {row.label:<44} kept  {held['result']['rmse_force']:.4f} N ({path})")
            continue
        if prepared is None:
            t0 = time.monotonic()
            prepared = prepare(dm, max_train, seed, boxes, progress)
            log(f"vtp budget: {len(prepared.kept)} of {len(prepared.train['meta'])} training samples, "
                f"{len(prepared.test['meta'])} test samples of {dm.layout.describe()} "
                f"(read in {time.monotonic() - t0:.1f} s)")
        results[name] = fit_row(row, prepared, seed, progress, max_iter, gru_epochs)
        write_text(path, json.dumps({"key": key, "result": results[name]}, indent=1))
        log(f"  [{i}/{len(chosen)}] {row.label:<44} {results[name]['fit_s']:7.1f} s  "
            f"{results[name]['rmse_force']:.4f} N")
    ordered = {r.name: results[r.name] for r in ROWS if r.name in results}
    shares(ordered, ref["rmse_force"] if ref else None, floor_held["rmse_force"] if floor_held else None)
    manifest = dm.manifest
    result = {
        "data": str(data), "split": "test", "n_test": manifest["splits"]["test"]["samples"],
        "n_train": max_train if max_train is not None and max_train < key["samples"] else key["samples"],
        "simulator_revision": manifest.get("simulator_revision"), "seed": seed, "boxes": boxes,
        "max_iter": max_iter, "gru_epochs": gru_epochs, "reference": ref, "floor": floor_held,
        "floor_missing": None if floor_held else (f"no {floor_path}: run `vtp data floor --data {data}` to write it "
                                                  "(or pass --floor FLOOR_JSON)"),
        "rows": ordered, "date": time.strftime("%Y-%m-%d", time.gmtime()),
        "seconds": round(time.monotonic() - start, 1),
    }
    write_text(out / BUDGET_FILE, json.dumps(result, indent=1))
    write_text(out / BUDGET_TABLE, markdown(result))
    figure(result, out / BUDGET_FIGURE)
    return result


def _percent(value: float | None) -> str:
    if value is None:
        return ""
    return "0%" if round(100 * value) == 0 else f"{100 * value:+.0f}%"


def markdown(result: dict) -> str:
    """budget.md: the rows, their RMSE and shares of the gap, the reference and the floor."""
    ref, floor = result["reference"], result["floor"]
    lines = [f"# Error budget of the next force: `{result['data']}`", "",
             f"Next-force RMSE (N, all links) on the {result['n_test']} test samples; fitted on {result['n_train']} "
             f"training samples (seed {result['seed']}, simulator revision {result['simulator_revision']}). Share: of "
             "the gap from the reference (the best vtp model) to the floor, how much the row closes; alone: what the "
             "piece the row adds closes by itself.", "",
             "| row | group | inputs | force RMSE (N) | share of the gap | alone |",
             "| --- | --- | --- | --- | --- | --- |"]
    for row in result["rows"].values():
        lines.append(f"| {row['label']} | {row['group']} | {row['features']} | {row['rmse_force']:.4f} | "
                     f"{_percent(row.get('share'))} | {_percent(row.get('step'))} |")
    if ref:
        lines.append(f"| reference: the best vtp model ({ref['source']}) | | | {ref['rmse_force']:.4f} | 0% | |")
    if floor:
        lines.append(f"| floor: boxes known to {1000 * floor['jitter_m']:.0f} mm ({floor['source']}) | | | "
                     f"{floor['rmse_force']:.4f} | 100% | |")
    lines.append("")
    if not ref:
        lines += ["No reference: pass `--reference N` or `--model TEST_METRICS_JSON` for the shares.", ""]
    if result.get("floor_missing"):
        lines += [f"No floor: {result['floor_missing']}.", ""]
    return "\n".join(lines)


def figure(result: dict, path: Path) -> None:
    """budget.png: each row's RMSE as a bar, the reference and the floor as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"information": "#3b7dd8", "history": "#e08a2c", "capacity": "#6a9a3a"}
    rows = list(result["rows"].values())
    fig, ax = plt.subplots(figsize=(8, 0.45 * len(rows) + 1.6))
    y = np.arange(len(rows))[::-1]
    ax.barh(y, [r["rmse_force"] for r in rows], color=[colours.get(r["group"], "grey") for r in rows])
    for yi, r in zip(y, rows):
        text = f"{r['rmse_force']:.4f}" + (f"  ({_percent(r['share'])})" if r.get("share") is not None else "")
        ax.text(r["rmse_force"], yi, " " + text, va="center", fontsize=8)
    for held, style, name in ((result["reference"], "--", "best vtp model"), (result["floor"], ":", "floor")):
        if held:
            ax.axvline(held["rmse_force"], color="black", linestyle=style, linewidth=1)
            ax.text(held["rmse_force"], len(rows) - 0.4, f" {name}", fontsize=8, va="bottom")
    ax.set_yticks(y, [r["label"] for r in rows], fontsize=8)
    ax.set_xlabel("next-force RMSE (N), test split")
    top = max([r["rmse_force"] for r in rows] + [result["reference"]["rmse_force"] if result["reference"] else 0])
    ax.set_xlim(0, top * 1.3)
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in colours.values()]
    ax.legend(handles, list(colours), fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=len(colours),
              frameon=False)
    ax.set_title("Error budget of the next force (share of the model-to-floor gap)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
