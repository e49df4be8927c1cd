"""Generative probes (Fig. 5) and feature importance, on tiny models fitted through the real CLI."""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from matplotlib.figure import Figure

from vtp.analysis import generative as gen
from vtp.analysis.generative_report import PROBES, _check_normalization
from vtp.analysis.importance import feature_importance, gradient_importance, permutation_importance
from vtp.analysis.loading import load_datamodule, model_normalization
from vtp.analysis.rollouts import rollout_predictions, rollouts
from vtp.analysis.split_data import ANALYSIS_KEYS, load_split, rmse, targets
from vtp.cli import main
from vtp.core.modalities import TARGET_KEYS
from vtp.evaluation.rollout_metrics import windows as find_windows
from vtp.inference.loading import load_model
from vtp.sim.flow import forward_warp, warp_back


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """The probes run many small operations: on a shared 2-core CPU one torch thread is many times faster
    than two waiting on each other (what `vtp analyze generative --threads 1`, its default, does too)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def action_data(tiny_variant) -> Path:
    """Tiny shards (8 episodes x 12 steps) whose actions tell the model something: a new waypoint every step
    (patience 1, so the action is not predictable from the state as in 12 steps toward one waypoint) and
    half of the actions null (the arm holds still)."""
    return tiny_variant(episodes=8, sim={"policy": {"patience": 1, "hold_prob": 0.5}})


@pytest.fixture(scope="module")
def proprio_checkpoint(action_data, fitted) -> Path:
    """A proprio-only model trained long enough (15 epochs of 18 steps, validated once) to have learned the
    arm's response to the action; its posterior std is capped (logvar <= -4) so that the few steps go to the
    mean path. Proprioception is residual (s_t+1 = s_t + decoder), the default: untrained, every action would
    leave the arm about where it is, so the test below needs the learned action dependence."""
    return fitted("proprio", action_data, "--trainer.max_epochs", "15", "--trainer.check_val_every_n_epoch", "15",
                  "--data.init_args.batch_size", "4", "--model.init_args.lr", "0.01",
                  "--model.init_args.network.hidden_dim", "64", "--model.init_args.network.logvar_max", "-4")


# flow_checkpoint (conftest): vision + proprio -> proprio, force, flow, for the flow panels and the warped-frame
# feedback


def load(ckpt: Path, data: Path, split: str):
    model = load_model(ckpt)
    dm = load_datamodule(ckpt, data, extra_keys=ANALYSIS_KEYS)
    return model, load_split(dm, split, normalization=model_normalization(model))


def test_a_model_of_other_statistics_is_warned_of(tiny_checkpoint, tiny_data):
    model, dm = load_model(tiny_checkpoint), load_datamodule(tiny_checkpoint, tiny_data)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _check_normalization(model, dm, tiny_checkpoint)  # trained on this data: silent
    model.stats.std_proprio.mul_(2)
    with pytest.warns(UserWarning, match="statistics differ"):
        _check_normalization(model, dm, tiny_checkpoint)


# ----------------------------------------------------------------------------------------- helpers


def test_find_windows_takes_only_consecutive_steps_of_one_episode():
    episode = np.array([0, 0, 0, 0, 1, 1, 1, 2])
    step = np.array([0, 1, 2, 4, 0, 1, 2, 5])
    assert find_windows(episode, step, 1).tolist() == [[i] for i in range(8)]
    assert find_windows(episode, step, 2).tolist() == [[0, 1], [1, 2], [4, 5], [5, 6]]
    assert find_windows(episode, step, 3).tolist() == [[0, 1, 2], [4, 5, 6]]
    assert find_windows(episode, step, 4).shape == (0, 4)
    perm = np.array([7, 3, 5, 0, 6, 2, 4, 1])  # any order: windows are found by (episode, step)
    found = find_windows(episode[perm], step[perm], 3)
    assert sorted((int(episode[perm][w[0]]), int(step[perm][w[0]])) for w in found) == [(0, 0), (1, 0)]


def test_forward_warp_moves_content_along_the_flow():
    img = np.zeros((16, 16, 3), np.float32)
    img[6:10, 4:8] = 1.0
    flow = np.zeros((16, 16, 2), np.float32)
    flow[..., 0], flow[..., 1] = 3.0, -2.0  # 3 px right, 2 px up
    out = forward_warp(img, flow)
    expected = np.zeros_like(img)
    expected[4:8, 7:11] = 1.0
    np.testing.assert_array_equal(out, expected)
    np.testing.assert_array_equal(warp_back(out, flow), img)  # the simulator's backward warp undoes it


def test_null_action_is_zero_in_physical_units(proprio_checkpoint, action_data):
    model, data = load(proprio_checkpoint, action_data, "test")
    norm = model.normalization()
    conditions = gen.action_conditions(norm, data.batch["action"], seed=0)
    assert torch.allclose(norm.destandardize("action", conditions["null"]), torch.zeros(len(data), 3), atol=1e-7)
    assert not torch.allclose(conditions["null"], torch.zeros(3))  # the data's action mean is not zero
    shuffled = conditions["shuffled"]
    assert sorted(shuffled[:, 0].tolist()) == sorted(data.batch["action"][:, 0].tolist())


# ----------------------------------------------------------------------------------------- the probes


def test_null_action_keeps_predictions_closer_to_the_input_than_random_actions(proprio_checkpoint, action_data):
    """The arm joints follow the commanded change: with the null action the model predicts that they stay
    (closer to) put, with random actions of the data's distribution that they move. Measured on the 72
    training samples (what this tiny model has fitted), the three joints pooled in units of their std."""
    model, data = load(proprio_checkpoint, action_data, "train")
    r = gen.action_probes(model, data, seed=0, progress=False).numbers
    json.dumps(r, allow_nan=False)
    arm = r["arm_distance_to_input_in_std"]
    for random in ("shuffled", "gaussian"):
        assert arm["null"] < 0.95 * arm[random], arm
    assert r["rmse_change"]["true"]["proprio"] == 0.0


def test_more_latent_samples_do_not_increase_the_error(tiny_checkpoint, tiny_data):
    model, data = load(tiny_checkpoint, tiny_data, "train")
    r = gen.sampling_stability_numbers(model, data, n_samples=(1, 4, 16), seed=0, progress=False)
    again = gen.sampling_stability_numbers(model, data, n_samples=(1, 4, 16), seed=0, progress=False)
    other = gen.sampling_stability_numbers(model, data, n_samples=(1, 4, 16), seed=1, progress=False)
    assert r == again  # seeded
    for m, v in r["modalities"].items():
        one, sixteen = v["rmse_avg_of_n"][0], v["rmse_avg_of_n"][-1]
        assert sixteen <= one + 1e-3 * one, (m, v)
        assert v["spread_std"] > 0  # the samples do differ
        # Jensen: the average beats a draw on average
        assert v["rmse_single_draw"] >= v["rmse_avg_of_n"][-1] - 1e-3 * one
        assert other["modalities"][m]["rmse_avg_of_n"][0] != one


def test_rollout_of_horizon_one_is_the_one_step_prediction(flow_checkpoint, tiny_data):
    model, data = load(flow_checkpoint, tiny_data, "test")
    windows = find_windows(data.episode, data.step, 1)
    assert len(windows) == len(data)
    res = rollout_predictions(model, data, windows)
    direct = model.model(data.take(windows[:, 0]), sample=False).predictions
    for m in model.model.outputs:
        assert torch.equal(res["rollout"][m][0], res["onestep"][m][0])
        assert torch.equal(res["rollout"][m][0], direct[m])
    numbers = rollouts(model, data, horizon=1, progress=False).numbers
    assert numbers["rmse"]["rollout"] == numbers["rmse"]["onestep"]

    # longer: the first step is still the one-step prediction, later steps see the fed-back state
    windows = find_windows(data.episode, data.step, 3)
    res = rollout_predictions(model, data, windows)
    for m in model.model.outputs:
        assert torch.equal(res["rollout"][m][0], res["onestep"][m][0])
        assert not torch.equal(res["rollout"][m][1], res["onestep"][m][1])
    first, fed = res["vision"][0], res["vision"][1]
    assert torch.equal(first, data.batch["vision"][windows[:, 0]])
    assert not torch.equal(fed, first)  # frame t warped by the predicted flow
    truth = rollouts(model, data, horizon=3, progress=False).numbers
    assert truth["feedback_mismatch"] == 0.0 and truth["fed_back"] == ["vision", "proprio"]
    target = targets(model.normalization(), data.take(windows[:, 2]), ["proprio"])["proprio"]
    assert truth["rmse"]["persistence"]["proprio"][2] == pytest.approx(
        rmse(target, model.normalization().destandardize("proprio", data.batch["proprio"][windows[:, 0]])))
    assert TARGET_KEYS["proprio"] == "next_proprio"


def test_groups_the_model_cannot_see_have_zero_importance(proprio_checkpoint, action_data):
    model, data = load(proprio_checkpoint, action_data, "test")
    assert model.model.inputs == ["proprio"] and {"vision", "force"} <= set(data.batch)  # shuffled for real
    perm = permutation_importance(model, data, seed=0, n_repeats=2, cache_codes=False, progress=False)
    cached = permutation_importance(model, data, seed=0, n_repeats=2, cache_codes=True, progress=False)
    grad = gradient_importance(model, data, progress=False)
    for result in (perm, cached, grad):
        for group in ("vision", "force"):
            assert all(v == 0.0 for v in result["importance"][group].values()), (group, result["importance"][group])
        seen = [v for g in ("q2", "q3", "dq2", "dq3", "finger_q00") for v in result["importance"][g].values()]
        assert max(abs(v) for v in seen) > 0
    for g in perm["importance"]:
        for c, v in perm["importance"][g].items():
            assert cached["importance"][g][c] == pytest.approx(v, rel=1e-4, abs=1e-6)


def test_gradient_importance_is_grad_times_input(flow_checkpoint, tiny_data):
    """Against autograd on the raw inputs; in float64, as the image's signed sum over 12288 pixels cancels."""
    model, data = load(flow_checkpoint, tiny_data, "test")
    model = model.double()
    data.batch = {k: v.double() for k, v in data.batch.items()}
    got = gradient_importance(model, data, progress=False)["importance"]
    batch = {k: v.clone().requires_grad_(k in ("vision", "proprio", "action")) for k, v in data.batch.items()}
    norm = model.normalization()
    force = norm.destandardize("force", model.model(batch, sample=False).predictions["force"])[:, 19]
    g_vision, g_proprio, g_action = torch.autograd.grad(force.sum(),
                                                        [batch["vision"], batch["proprio"], batch["action"]])
    expect = {
        "vision": (g_vision * data.batch["vision"]).flatten(1).sum(1).abs().mean(),
        "q1": (g_proprio[:, 20] * data.batch["proprio"][:, 20]).abs().mean(),
        "dq3": (g_action[:, 2] * data.batch["action"][:, 2]).abs().mean(),
    }
    for group, value in expect.items():
        assert float(value) > 0
        assert got[group]["link19"] == pytest.approx(float(value), rel=1e-6)


def test_every_probe_returns_numbers_and_a_figure(proprio_checkpoint, action_data, tmp_path):
    model, data = load(proprio_checkpoint, action_data, "test")
    probes = [
        gen.sampling_stability(model, data, (1, 2), progress=False),
        gen.action_probes(model, data, progress=False),
        gen.synthetic_observations(model, data, progress=False),
        gen.synthetic_actions(model, data, grid=3, progress=False),
        rollouts(model, data, horizon=2, progress=False),
        feature_importance(model, data, n_repeats=1, progress=False),
    ]
    assert [p.name for p in probes] == list(PROBES)
    for p in probes:
        assert isinstance(p.figure, Figure)
        json.dumps(p.numbers, allow_nan=False)
        p.figure.savefig(tmp_path / f"{p.name}.png")
        assert (tmp_path / f"{p.name}.png").stat().st_size > 1000
    syn = probes[3].numbers
    action = model.normalization().destandardize("action", data.batch["action"])
    assert syn["values"]["dq1"][0] == pytest.approx(float(action[:, 0].min()), rel=1e-5)
    assert syn["values"]["dq3"][-1] == pytest.approx(float(action[:, 2].max()), rel=1e-5)
    assert np.array(syn["total_force"]).shape == (3, 3) and np.array(syn["force"]).shape == (3, 3, 20)
    obs = probes[2].numbers
    assert obs["divergence"]["force"][0] == 0.0 and obs["divergence"]["force"][-1] > obs["divergence"]["force"][1]


def test_cli_writes_report_with_resolving_links(flow_checkpoint, tiny_checkpoint, tiny_data):
    """Two checkpoints (the flow model runs every probe; both get a sampling curve); --out defaults to the run."""
    rc = main(["analyze", "generative", "--ckpt_path", str(flow_checkpoint), str(tiny_checkpoint),
               "--data", str(tiny_data), "--horizon", "3", "--n_latent_samples", "1,2,4", "--no_progress"])
    assert rc == 0
    out = flow_checkpoint.parent.parent / "analysis" / "generative"
    report = (out / "report.md").read_text()
    links = re.findall(r"\]\(([^)\s]+)\)", report)
    assert {f"{p}.png" for p in PROBES} <= set(links)
    for link in links:
        assert (out / link).is_file(), link
    for p in PROBES:
        json.loads((out / f"{p}.json").read_text())
        assert (out / f"{p}.png").stat().st_size > 1000
    assert "| group |" in (out / "importance.md").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["results"]["sampling_stability"]["models"]) == 2
    assert summary["seconds"]["total"] > 0 and summary["n_samples"] == 12
