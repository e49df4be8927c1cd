"""Open-loop rollouts of the MLP baselines, scored as `vtp test` scores the model's (vtp.evaluation.rollout_metrics).

The MLP on (proprio, action) and the MLP on (proprio, velocity, action) of vtp.evaluation.baselines, fitted as
`vtp baselines` fits them (the same training samples, seed and regressor), are rolled out over every window
of k consecutive steps of the test split: each step predicts the change of proprioception and the next force
from the state it is given, the true action given; its predicted proprioception is the next step's state and
the velocity the predicted change of proprioception, as the model's rollouts feed them back. The force is
predicted at every step from the fed-back state, never fed back (neither MLP takes it). The k-th step is scored
against s_t+k, so k = 1 gives the one-step rows of baselines.json.

The figures join each baseline's metrics in baselines.json (``rollout8_rmse_force``, ...), under the same names
as the model's ``test/rollout8_rmse_force``, which is where the data curve reads both.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from vtp.core.layout import Layout
from vtp.data.datamodule import ShardDataModule
from vtp.data.mirror import require_symmetric
from vtp.evaluation.baseline_features import FEATURE_LABELS, Features, read_split, subsample, with_mirror_images
from vtp.evaluation.baselines import _regressor
from vtp.evaluation.rollout_metrics import (
    DEFAULT_STEPS,
    check_steps,
    no_windows,
    rollout_keys,
    score_step,
    steps_table,
    windows,
)

# the baselines rolled out (their names in baselines.json) and the feature set each is fitted on
ROLLED = {"mlp": "blind", "mlp_velocity": "blind+velocity"}


def roll(model, kind: str, features: Features, test: Mapping[str, np.ndarray],
         w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The k-th step's (next_proprio, next_force) in physical units of ``model`` (a fitted regressor on the
    ``kind`` design) rolled out from the first sample of each window ``w`` [W, k] of ``test`` (read_split's)."""
    proprio, velocity = test["proprio"][w[:, 0]], test["velocity"][w[:, 0]]
    for j in range(w.shape[1]):
        state = {"proprio": proprio, "velocity": velocity, "action": test["action"][w[:, j]]}
        next_proprio, next_force = features.predictions(state, model.predict(features.designs(state)[kind]))
        proprio, velocity = next_proprio, next_proprio - proprio
    return next_proprio, next_force


def score_rollouts(model, kind: str, features: Features, test: Mapping[str, np.ndarray], layout: Layout,
                   steps: Sequence[int]) -> tuple[dict[str, float], list[int]]:
    """The k-step figures of one fitted baseline over the test split's windows, and the k without any window."""
    episode, step = [m["episode"] for m in test["meta"]], [m["step"] for m in test["meta"]]
    figures, missing = {}, []
    for k in steps:
        w = windows(episode, step, k)
        if len(w) == 0:
            missing.append(k)
            continue
        next_proprio, next_force = roll(model, kind, features, test, w)
        last = w[:, -1]
        figures.update(score_step(k, layout, len(w), force=test["force"][last], next_force=test["next_force"][last],
                                  pred_next_force=next_force, next_proprio=test["next_proprio"][last],
                                  pred_next_proprio=next_proprio))
    return figures, missing


def rollout_baselines(dm: ShardDataModule, max_train: int | None = None, seed: int = 0, mirror: bool = False,
                      steps: Sequence[int] = DEFAULT_STEPS,
                      log: Callable[[str], None] = print) -> dict[str, dict[str, float]]:
    """Fit the rolled-out baselines as `vtp baselines` does and score their rollouts of ``steps`` steps.

    Args:
        dm: the data (its training split fits, its test split scores).
        max_train: fit on at most this many training samples (`vtp baselines --max_train`, the same subsample).
        seed: the subsample's and the MLPs' seed.
        mirror: fit on the training samples and their mirror images too.
        steps: the rollout lengths k.
        log: where the progress lines, and the one naming k without any window, go.

    Returns:
        {baseline name: its ``rollout{k}_*`` figures}.

    Raises:
        ValueError: a step below 1, data without force, or mirror images of a scene that has none.
    """
    from sklearn.exceptions import ConvergenceWarning

    steps = check_steps(steps, "the rollout steps")
    layout = dm.layout
    if layout.force is None:
        raise ValueError(f"{dm.root} holds no force ({layout.describe()}): the baselines predict the next force")
    train, test = subsample(read_split(dm, "train"), max_train, seed), read_split(dm, "test")
    if mirror:
        require_symmetric(dm.manifest, dm.root, "--mirror")
        train = with_mirror_images(train, layout)
    features = Features(dm, train)  # the blind designs only: the rolled-out baselines see no box state
    x_train, y_train = features.designs(train), features.targets(train)
    out, missing = {}, []
    for name, kind in ROLLED.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            model = _regressor("mlp", seed).fit(x_train[kind], y_train)
        out[name], missing = score_rollouts(model, kind, features, test, layout, steps)
        log(f"  MLP [{FEATURE_LABELS[kind]}] rolled out over k = {', '.join(map(str, steps))} steps: force RMSE "
            + ", ".join(f"{out[name][f'rollout{k}_rmse_force']:.4f}" for k in steps if k not in missing) + " N")
    if missing:
        episode, step = [m["episode"] for m in test["meta"]], [m["step"] for m in test["meta"]]
        log(f"vtp baselines: {no_windows(missing, episode, step, 'the test split')}")
    return out


def add_rollouts(result: dict, figures: Mapping[str, Mapping[str, float]]) -> dict:
    """baselines.json's content ``result`` (vtp.evaluation.baselines.fit_baselines's) with each rolled-out
    baseline's k-step figures among its metrics; ``result`` itself, changed."""
    for name, values in figures.items():
        if name in result["models"]:
            result["models"][name]["metrics"].update(values)
    return result


def markdown(result: Mapping) -> str:
    """The k-step section of baselines.md: a row per rolled-out baseline and k; "" where there are none."""
    models = [result["models"][name] for name in ROLLED if name in result["models"]]
    rows = [(f"{m['label']} [{m['features']}]", m["metrics"]) for m in models if rollout_keys(m["metrics"])]
    if not rows:
        return ""
    return "\n".join(["## Open-loop rollouts", "",
                      "Each MLP fed its own predicted proprioception (velocity as its change), the true actions given; "
                      "the k-th step's error over every window of k consecutive steps of the test split "
                      "(vtp.evaluation.baseline_rollouts). k = 1 is the table above.", "",
                      steps_table(rows, prefix=""), ""])
