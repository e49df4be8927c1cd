"""`vtp control`: the closed loop on the tiny real data and a tiny model fitted by the real CLI; 3-step episodes
of each task with every controller, and the bookkeeping of the loop, the models and the planner."""

from __future__ import annotations

import json
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest
import torch

from vtp import Predictor
from vtp.cli import main
from vtp.control.config import CONTROLLERS, load_control_config
from vtp.control.kinematics import link_frames, tip_position
from vtp.control.loop import run_task, scene_config
from vtp.control.models import LearnedModel, OffsetCorrected, SimulatorModel
from vtp.control.planner import executable
from vtp.control.scene import Scene
from vtp.core.config import ConfigError

from conftest import CONF, fit_args, task_yaml
from conftest import CONTROL_STEPS as STEPS


@pytest.fixture(scope="module")
def checkpoint(velocity_checkpoint) -> Path:
    """A tiny proprio + velocity model (outputs proprio and force), fitted for one epoch on the tiny data."""
    return velocity_checkpoint


@pytest.fixture(scope="module")
def predictor(checkpoint) -> Predictor:
    return Predictor.from_checkpoint(checkpoint)


@contextmanager
def head_rollout(ckpt: Path):
    """A proprio + velocity checkpoint with heads (conftest's head_checkpoint), rolled out from a real reading of
    the tiny scene: (cfg, scene, actions [4, 3, 3], the rollout, Predictor's prediction for the first action);
    the scene is closed after."""
    predictor = Predictor.from_checkpoint(ckpt)
    cfg = load_control_config("avoid", scene=str(CONF / "data_tiny.yaml"))
    scene = Scene(scene_config(cfg))
    try:
        scene.reset(1, 0)
        reading = scene.step(np.array([0.05, -0.01, 0.01]))
        actions = torch.rand(4, 3, 3, dtype=torch.float64) * 0.02
        one = predictor.predict(proprio=reading.proprio, velocity=reading.velocity,
                                action=actions[0, 0].float().numpy())
        yield cfg, scene, actions, LearnedModel(predictor).rollout(reading, actions), one
    finally:
        scene.close()


def test_the_shipped_tasks_load():
    shipped = sorted(p.stem for p in (CONF.parents[1] / "configs" / "control").glob("*.yaml"))
    assert {"touch", "avoid", "touch_smooth", "avoid_foresight"} <= set(shipped)
    for name in shipped:
        cfg = load_control_config(name)
        assert name.startswith(cfg.task) and cfg.controllers == list(CONTROLLERS) and cfg.seed != 0


def test_a_three_step_episode_of_each_task_with_every_controller(checkpoint, tmp_path):
    paths = [str(task_yaml(tmp_path, t)) for t in ("touch", "avoid")]
    argv = ["control", "--ckpt_path", str(checkpoint), "--task", *paths, "--out", str(tmp_path / "out"), "--quiet"]
    assert main(argv) == 0
    for task in ("touch", "avoid"):
        out = tmp_path / "out" / task
        written = {p.name for p in out.iterdir()}
        assert written >= {"results.json", "report.md", "force_over_time.png", "model_error.png"}
        results = json.loads((out / "results.json").read_text())
        assert list(results["episodes"]) == list(CONTROLLERS)
        for name, records in results["episodes"].items():
            (record,) = records
            steps = record["steps"]
            assert 1 <= steps <= STEPS and len(record["value"]) == len(record["ok"]) == len(record["plan_ms"]) == steps
            assert record["success"] == (record["time_to_success_s"] is not None)
            assert record["force_error"] >= 0
            s = results["summary"][name]
            assert s["episodes"] == 1 and s["successes"] == int(record["success"]) and s["steps"] == steps
            assert s["plan_ms_mean"] == pytest.approx(np.mean(record["plan_ms"]))
        assert set(results["targets"]) == {"vs_random", "vs_privileged", "plan_ms"}
        assert set(results["diagnostics"]) == {"learned", "reactive", "privileged"}
        assert results["diagnostics"]["learned"]["k"][0] == 1
        report = (out / "report.md").read_text()
        assert all(f"| {name} | 1 |" in report for name in CONTROLLERS)


def test_the_loop_keeps_its_books(predictor, tmp_path):
    """Each executed action within the arm's limits, the command their sum, velocity the readings' change."""
    for task, correction in (("touch", False), ("avoid", False), ("touch", True)):
        cfg = load_control_config(str(task_yaml(tmp_path, task, offset_correction=correction)),
                                  controllers=["learned", "reactive"])
        result = run_task(cfg, predictor, progress=False, diagnose=correction)
        scene_cfg = result["scene"]
        low = np.array([scene_cfg.arm.q1_range[0], scene_cfg.arm.q2_range[0], scene_cfg.arm.q3_range[0]])
        high = np.array([scene_cfg.arm.q1_range[1], scene_cfg.arm.q2_range[1], scene_cfg.arm.q3_range[1]])
        for runs in result["runs"].values():
            run = runs[0]
            assert len(run.readings) == len(run.actions) + 1 == run.record["steps"] + 1
            assert np.all(run.readings[0].velocity == 0)
            for t, action in enumerate(run.actions):
                before, after = run.readings[t], run.readings[t + 1]
                assert np.all(np.abs(action) <= np.array(scene_cfg.policy.max_step) + 1e-12)
                np.testing.assert_allclose(after.command, before.command + action, atol=1e-12)
                assert np.all(after.command >= low - 1e-12) and np.all(after.command <= high + 1e-12)
                np.testing.assert_array_equal(after.velocity, after.proprio - before.proprio)
                assert np.all(after.object_force <= after.force)


def test_the_learned_rollout_is_the_predictor_fed_back(predictor):
    """Step 1 is Predictor.predict; step 2 predicts from its proprio and the predicted change as velocity."""
    model = LearnedModel(predictor)
    scene = Scene(scene_config(load_control_config("touch", scene=str(CONF / "data_tiny.yaml"))))
    try:
        scene.reset(1, 0)
        reading = scene.step(np.array([0.05, -0.01, 0.01]))
    finally:
        scene.close()
    actions = torch.tensor([[[0.02, -0.01, 0.0], [0.0, 0.01, 0.02]], [[-0.1, 0.0, 0.0], [0.0, 0.0, 0.0]]],
                           dtype=torch.float64)
    out = model.rollout(reading, actions)
    for i in range(2):
        one = predictor.predict(proprio=reading.proprio, velocity=reading.velocity,
                                action=actions[i, 0].float().numpy())
        np.testing.assert_allclose(out.proprio[i, 0].numpy(), one["next_proprio"], atol=1e-5)
        np.testing.assert_allclose(out.force[i, 0].numpy(), np.clip(one["next_force"], 0, None), atol=1e-5)
        two = predictor.predict(proprio=one["next_proprio"], velocity=one["next_proprio"] - reading.proprio,
                                action=actions[i, 1].float().numpy())
        np.testing.assert_allclose(out.proprio[i, 1].numpy(), two["next_proprio"], atol=1e-4)
        np.testing.assert_allclose(out.force[i, 1].numpy(), np.clip(two["next_force"], 0, None), atol=1e-4)


def test_offset_correction_adds_the_last_one_step_residual(predictor):
    """Nothing before two readings; then the force measured minus the one predicted for the executed step,
    updated once per reading (the planner rolls out from one reading several times), cleared by reset."""
    raw = LearnedModel(predictor)
    model = OffsetCorrected(LearnedModel(predictor))
    scene = Scene(scene_config(load_control_config("touch", scene=str(CONF / "data_tiny.yaml"))))
    try:
        first = scene.reset(1, 0)
        second = scene.step(np.array([0.05, -0.02, 0.01]))
        third = scene.step(np.array([0.0, -0.02, 0.0]))
    finally:
        scene.close()
    actions = torch.tensor([[[0.02, -0.01, 0.0], [0.0, 0.01, 0.02]]], dtype=torch.float64)
    torch.testing.assert_close(model.rollout(first, actions).force, raw.rollout(first, actions).force)
    executed = torch.as_tensor(second.command - first.command)[None, None]
    residual = torch.as_tensor(second.force) - raw.rollout(first, executed).force[0, 0]
    for _ in range(2):
        torch.testing.assert_close(model.rollout(second, actions).force,
                                   (raw.rollout(second, actions).force + residual).clamp_min(0.0))
    model.rollout(third, actions)
    assert not torch.equal(model.offset, residual)
    model.reset()
    torch.testing.assert_close(model.rollout(third, actions).force, raw.rollout(third, actions).force)
    half = OffsetCorrected(LearnedModel(predictor), gain=0.5)
    for reading in (first, second, third):
        half.rollout(reading, actions)
    executed = torch.as_tensor(third.command - second.command)[None, None]
    last = torch.as_tensor(third.force) - raw.rollout(second, executed).force[0, 0]
    torch.testing.assert_close(half.offset, residual + 0.5 * (last - residual))


def test_the_simulator_model_rewinds_the_scene_exactly():
    """A step after the privileged planner's rollouts is the step it would have been without them."""
    scene = Scene(scene_config(load_control_config("touch", scene=str(CONF / "data_tiny.yaml"))))
    try:
        scene.reset(1, 0)
        for _ in range(3):
            scene.step(np.array([0.1, -0.02, 0.02]))
        snap = scene.save()
        plain = scene.step(np.array([0.05, -0.03, 0.0]))
        scene.restore(snap)
        out = SimulatorModel(scene).rollout(plain, torch.rand(3, 4, 3, dtype=torch.float64) * 0.02)
        assert out.proprio.shape == (3, 4, 23) and out.force.shape == (3, 4, 20)
        again = scene.step(np.array([0.05, -0.03, 0.0]))
        np.testing.assert_array_equal(again.proprio, plain.proprio)
        np.testing.assert_array_equal(again.force, plain.force)
        np.testing.assert_array_equal(again.command, plain.command)
    finally:
        scene.close()


def test_forward_kinematics_match_pybullet():
    scene = Scene(scene_config(load_control_config("touch", scene=str(CONF / "data_tiny.yaml"))))
    try:
        scene.reset(1, 2)
        for _ in range(6):
            reading = scene.step(np.array([0.1, -0.02, 0.03]))
        robot = scene.sim.robot
        positions, _ = link_frames(torch.tensor(reading.proprio, dtype=torch.float64), scene.cfg.finger)
        truth = [pb.getLinkState(robot.uid, j, computeForwardKinematics=True, physicsClientId=scene.client)[4]
                 for j in robot.finger_joints]
        np.testing.assert_allclose(positions.numpy(), np.array(truth), atol=1e-6)
        tip = tip_position(torch.tensor(reading.proprio, dtype=torch.float64), scene.cfg.finger)
        np.testing.assert_allclose(tip.numpy(), robot.tip_position(), atol=1e-6)
    finally:
        scene.close()


def test_executable_actions_stay_within_the_limits():
    step, low, high = np.array([0.12, 0.03, 0.03]), np.array([-1.0, 0.30, 0.28]), np.array([1.0, 0.46, 0.56])
    actions = torch.tensor(np.random.default_rng(0).uniform(-0.2, 0.2, (64, 6, 3)))
    out = executable(actions, np.array([0.95, 0.31, 0.55]), step, low, high)
    commands = np.array([0.95, 0.31, 0.55]) + np.cumsum(out.numpy(), axis=1)
    assert np.all(np.abs(out.numpy()) <= step + 1e-12)
    assert np.all(commands >= low - 1e-12) and np.all(commands <= high + 1e-12)
    inside = executable(torch.full((1, 2, 3), 0.01, dtype=torch.float64), np.array([0.0, 0.38, 0.42]), step, low, high)
    np.testing.assert_allclose(inside.numpy(), 0.01, rtol=1e-12)  # nothing to clip: the actions as given


def test_a_decaying_population_rolls_out_fewer_candidates_each_iteration(checkpoint, predictor, tmp_path):
    """iCEM's decay: 32, 16, then never below twice the elites (8); the planner rolls out exactly those, and the
    report names them."""
    from vtp.control.planner import CEMPlanner
    from vtp.control.tasks import AvoidTask

    planner_cfg = {"candidates": 32, "elites": 4, "iterations": 3, "horizon": 3, "population_decay": 2.0}
    cfg = load_control_config(str(task_yaml(tmp_path, "avoid", planner=planner_cfg)))
    assert [cfg.planner.population(i) for i in range(3)] == [32, 16, 8] and cfg.planner.evaluated() == 56
    scene = Scene(scene_config(cfg))
    try:
        task = AvoidTask(cfg.avoid, scene)
        _, reading = task.start(1, 0, scene.reset(1, 0))
        drawn = []

        def cost(outcome, actions):
            drawn.append(len(actions))
            return task.cost(outcome, actions)

        planner = CEMPlanner(cfg.planner, scene.max_step, scene.low, scene.high)
        for _ in range(2):  # the second step also starts from the last step's elites
            action, info = planner.plan(LearnedModel(predictor), reading, cost)
            reading = scene.step(action)
        assert drawn == [32, 16, 8] * 2 and info["evaluated"] == 56
    finally:
        scene.close()
    out = tmp_path / "out"
    assert main(["control", "--ckpt_path", str(checkpoint), "--task",
                 str(task_yaml(tmp_path, "avoid", planner=planner_cfg)),
                 "--controllers", "learned", "--out", str(out), "--quiet"]) == 0
    assert "32 + 16 + 8 candidates (decay 2), horizon 3" in (out / "avoid" / "report.md").read_text()
    with pytest.raises(ConfigError, match="population_decay"):
        load_control_config(str(task_yaml(tmp_path, "avoid", planner={**planner_cfg, "population_decay": 0.5})))


@pytest.mark.parametrize("args, message", [
    (["--task", "nosuchtask"], "unknown task"),
    (["--task", "touch", "--seed", "0", "--controllers", "random"], "seed 0 made training data"),
    (["--task", "touch", "--controllers", "learned,oracle"], "unknown controller 'oracle'"),
    (["--task", "touch", "--episodes", "0"], "must be at least 1"),
    (["--task", "touch"], "needs --ckpt_path"),
])
def test_bad_input_ends_in_one_line_and_exit_2(args, message, capsys):
    try:
        code = main(["control", *args])
    except SystemExit as stop:  # a flag out of range is refused as it is parsed (vtp.cli.args), in one line
        code = stop.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err


def test_a_contact_head_reaches_the_planners_cost(head_checkpoint):
    """A checkpoint with a contact head: the rollout's contact is its probabilities (step 1: Predictor's
    next_contact), and each task's contact_weight adds its term to the cost; without a head nothing changes."""
    from vtp.control.models import Outcome
    from vtp.control.tasks import AvoidTask, TouchTask

    ckpt = head_checkpoint("--model.init_args.network.heads.contact_weight", "1.0")
    with head_rollout(ckpt) as (cfg, scene, actions, out, one):
        np.testing.assert_allclose(out.contact[0, 0].numpy(), one["next_contact"], atol=1e-5)
        blind = Outcome(out.proprio, out.force)
        for task, term in ((AvoidTask(cfg.avoid, scene), out.contact.double().sum(-1).sum(-1)),
                           (TouchTask(cfg.touch, scene), (1 - out.contact[..., cfg.touch.link].double()).sum(-1))):
            if isinstance(task, AvoidTask):
                task.goal = np.array(cfg.avoid.tolerance)  # any pose: the goal term is the same in both costs
            else:
                task.box = 0
                task.update()
            task.cfg.contact_weight = 0.0
            assert torch.equal(task.cost(out, actions), task.cost(blind, actions))
            task.cfg.contact_weight = 2.0
            torch.testing.assert_close(task.cost(out, actions) - task.cost(blind, actions), 2.0 * term)


def test_an_ensemble_plans_on_the_mean_of_its_members_costs(checkpoint, tmp_path, tiny_data):
    """Two checkpoints: the outcome stacks the members' rollouts, the planner ranks candidates by the mean of the
    members' costs (PETS), and `vtp control` runs an episode with both and names them in its report."""
    from vtp.control.models import Ensemble
    from vtp.control.planner import CEMPlanner
    from vtp.control.tasks import TouchTask

    other = tmp_path / "other"
    assert main(fit_args("proprio", tiny_data, other, "--model.init_args.network.inputs", "[proprio, velocity]",
                         "--trainer.max_epochs", "1", "--seed_everything", "7")) == 0
    paths = [checkpoint, other / "checkpoints" / "last.ckpt"]
    members = [LearnedModel(Predictor.from_checkpoint(p)) for p in paths]
    ensemble = Ensemble(members)
    cfg = load_control_config(str(task_yaml(tmp_path, "touch")))
    scene = Scene(scene_config(cfg))
    try:
        reading = scene.reset(1, 0)
        task = TouchTask(cfg.touch, scene)
        task.box = 0
        task.update()
        actions = torch.rand(5, 3, 3, dtype=torch.float64) * 0.02
        out = ensemble.rollout(reading, actions)
        alone = [m.rollout(reading, actions) for m in members]
        assert out.force.shape == (2, 5, 3, 20)
        for i, one in enumerate(alone):
            torch.testing.assert_close(out.force[i], one.force)
        costs = torch.stack([task.cost(one, actions) for one in alone])
        torch.testing.assert_close(task.cost(out, actions), costs)
        torch.testing.assert_close(out.mean_force(), (alone[0].force + alone[1].force) / 2)
        assert not torch.allclose(costs[0], costs[1])  # two different models: the mean is not either one

        class Scored:  # the planner's cost, wrapped to see what it ranked
            def __call__(self, outcome, acts):
                self.members = task.cost(outcome, acts)
                return self.members

        scored = Scored()
        planner = CEMPlanner(cfg.planner, scene.max_step, scene.low, scene.high)
        _, info = planner.plan(ensemble, reading, scored)
        assert scored.members.shape == (2, cfg.planner.candidates)
        assert info["cost"] <= float(scored.members.mean(0).min()) + 1e-9
    finally:
        scene.close()
    out_dir = tmp_path / "out"
    assert main(["control", "--ckpt_path", *map(str, paths), "--task", str(task_yaml(tmp_path, "touch")),
                 "--controllers", "learned", "--out", str(out_dir), "--quiet"]) == 0
    results = json.loads((out_dir / "touch" / "results.json").read_text())
    assert results["ckpt_path"] == [str(p) for p in paths]
    assert "an ensemble of 2 checkpoints" in (out_dir / "touch" / "report.md").read_text()


def test_the_expected_costs_are_the_gaussians_expectations():
    from vtp.control.tasks import expected_excess_square, expected_square

    g = torch.Generator().manual_seed(0)
    mean = torch.tensor([-0.3, 0.2, 0.5, 1.4], dtype=torch.float64)
    std = torch.tensor([0.1, 0.4, 0.05, 0.7], dtype=torch.float64)
    x = mean + std * torch.randn(400_000, 4, generator=g, dtype=torch.float64)
    torch.testing.assert_close(expected_excess_square(mean, std, 0.5), ((x - 0.5).clamp_min(0) ** 2).mean(0),
                               rtol=0.02, atol=1e-4)
    torch.testing.assert_close(expected_square(mean, std, 0.5), ((x - 0.5) ** 2).mean(0), rtol=0.02, atol=1e-4)
    assert torch.equal(expected_excess_square(mean, None, 0.5), (mean - 0.5).clamp_min(0) ** 2)
    torch.testing.assert_close(expected_excess_square(mean, torch.zeros(4, dtype=torch.float64), 0.5),
                               (mean - 0.5).clamp_min(0) ** 2)  # a spread of 0 is the mean's cost


def test_a_variance_head_reaches_the_planners_cost_and_the_report(head_checkpoint, tmp_path):
    """A checkpoint with a variance head: the rollout carries the force's standard deviation (step 1: Predictor's
    next_force_std), each task's cost is the expected cost under it times its uncertainty (never below the
    mean's), uncertainty 0 scores the mean alone, and the report shows the head along the trajectories."""
    from vtp.control.models import Ensemble, Outcome
    from vtp.control.tasks import AvoidTask, TouchTask

    ckpt = head_checkpoint("--model.init_args.network.heads.variance_weight", "1.0")
    with head_rollout(ckpt) as (cfg, scene, actions, out, one):
        np.testing.assert_allclose(out.force_std[0, 0].numpy(), one["next_force_std"], rtol=1e-4)
        mean_only = Outcome(out.proprio, out.force)
        touch, avoid = TouchTask(cfg.touch, scene, uncertainty=2.0), AvoidTask(cfg.avoid, scene, uncertainty=2.0)
        touch.box, avoid.goal = 0, np.array(cfg.avoid.tolerance)
        touch.update()
        for task in (touch, avoid):
            spread = task.cost(out, actions)
            assert (spread >= task.cost(mean_only, actions) - 1e-9).all()
            task.uncertainty = 4.0
            assert (task.cost(out, actions) >= spread - 1e-9).all()
            task.uncertainty = 0.0
            assert torch.equal(task.cost(out, actions), task.cost(mean_only, actions))
        member = LearnedModel(Predictor.from_checkpoint(ckpt))
        pair = Ensemble([member, member]).rollout(scene.step(np.zeros(3)), actions)
        torch.testing.assert_close(pair.total_std(), pair.force_std[0])  # identical members: no spread between them
    out_dir = tmp_path / "out"
    assert main(["control", "--ckpt_path", str(ckpt), "--task",
                 str(task_yaml(tmp_path, "touch")), "--controllers", "learned", "--out", str(out_dir), "--quiet"]) == 0
    report = (out_dir / "touch" / "report.md").read_text()
    assert "predicted std" in report and "in predicted variances" in report


def test_a_distance_head_reaches_the_avoid_cost(distance_checkpoint, tmp_path, predictor):
    """A checkpoint with a distance head: asked for (the avoid task's proximity_weight), the rollout carries each
    link's predicted distance to the boxes after each step, and the cost gains proximity_weight (1 - d/margin)^2
    per link and step within the margin; a model computes only the optional fields its task reads."""
    from vtp.control.config import ControlError
    from vtp.control.models import Outcome
    from vtp.control.tasks import AvoidTask

    with head_rollout(distance_checkpoint) as (cfg, scene, actions, out, _):
        headed = Predictor.from_checkpoint(distance_checkpoint)
        reading = scene.step(np.zeros(3))
        assert out.distance is None and out.contact is not None  # the defaults: contact and spread, where the heads are
        avoid = AvoidTask(cfg.avoid, scene)
        avoid.goal = np.array(cfg.avoid.tolerance)
        assert avoid.reads == frozenset({"force_std"})  # no contact_weight, no proximity_weight in avoid.yaml
        assert LearnedModel(headed, reads=avoid.reads).rollout(reading, actions).contact is None
        cfg.avoid.proximity_weight, cfg.avoid.proximity_margin = 3.0, 0.05
        assert "distance" in avoid.reads
        seen = LearnedModel(headed, reads=avoid.reads).rollout(reading, actions)
        assert seen.distance.shape == (4, 3, 20) and (seen.distance >= 0).all()
        assert not torch.equal(seen.distance[:, 0], seen.distance[:, 2])  # each step's state, not the first's
        near = (1 - seen.distance.double() / 0.05).clamp_min(0)
        torch.testing.assert_close(avoid.cost(seen, actions) - avoid.cost(Outcome(seen.proprio, seen.force), actions),
                                   3.0 * (near ** 2).sum((-1, -2)))
        with pytest.raises(ControlError, match="distance head"):
            LearnedModel(predictor, reads={"distance"})  # the module's checkpoint has none
    out_dir = tmp_path / "out"  # the report checks the head one step ahead against the scene's measured distances
    assert main(["control", "--ckpt_path", str(distance_checkpoint), "--task",
                 str(task_yaml(tmp_path, "avoid", avoid={"proximity_weight": 1.0})),
                 "--controllers", "learned,reactive", "--out", str(out_dir), "--quiet"]) == 0
    results = json.loads((out_dir / "avoid" / "results.json").read_text())
    for name in ("learned", "reactive"):
        near = results["diagnostics"][name]["distance_k1"]
        assert near["n"] == results["episodes"][name][0]["steps"] and sum(b["n"] for b in near["bins"]) == near["n"]
    assert "The distance head one step ahead" in (out_dir / "avoid" / "report.md").read_text()


def test_a_next_distance_head_foresees_each_steps_distance(next_distance_checkpoint):
    """A checkpoint with a next-distance head: the rollout's distance after each step is that head's on the step's
    conditioned latent (from the state before and the action), not a state head's, and vtp.Predictor's
    next_object_distance; val and test log its RMSE over the samples that have a next step."""
    with head_rollout(next_distance_checkpoint) as (cfg, scene, actions, out, _):
        predictor = Predictor.from_checkpoint(next_distance_checkpoint)
        cvae = predictor.graph.cvae
        assert cvae.distance_head is None and cvae.next_distance_head is not None
        model = LearnedModel(predictor, reads={"distance"})
        reading = scene.step(np.zeros(3))
        seen = model.rollout(reading, actions)
        with torch.no_grad():
            c = cvae.condition(cvae.encode(model._state(reading))[0].expand(4, -1),
                               model.norm.standardize("action", actions[:, 0].float()))
            first = model.norm.destandardize("distance", cvae.next_distance_head(c)).clamp_min(0.0)
        torch.testing.assert_close(seen.distance[:, 0], first)
        one = predictor.predict(proprio=reading.proprio, velocity=reading.velocity,
                                action=actions[0, 0].float().numpy())
        np.testing.assert_allclose(one["next_object_distance"], seen.distance[0, 0].numpy(), rtol=1e-4, atol=1e-6)
        assert seen.distance.shape == (4, 3, 20) and not torch.equal(seen.distance[:, 0], seen.distance[:, 2])
    metrics = json.loads(next(next_distance_checkpoint.parents[1].rglob("test_metrics.json")).read_text())
    assert 0 < metrics["test/rmse_next_object_distance"] < 0.2 and np.isfinite(metrics["test/next_distance_mse"])
