"""Bounds on what users type, Ray's faults and small message faults, each on the real CLI and real tiny data:
a count beyond its maximum (from the command line or a yaml), a Ray address that does not parse or answer, Ray
missing, `vtp control --record` into a dataset, a run's config.yaml cut short, `--privileged_episodes 0`.
Each asserts the exit status, the one line, and that no input or earlier output changed and nothing was left.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from test_faults import error_line, folder_sha, vtp

from vtp.cli import main
from vtp.cli.args import PER_CPU, cpu_limit, cpus

from conftest import TINY, free_port, merged, missing_in_ci, task_yaml

HUGE = 1_000_000_000_000
HELP = "(`{verb} --help` lists the options)"


def refused(verb: str, flag: str, value, maximum, why: str) -> str:
    """The line of a flag refused as it is parsed, above its maximum."""
    return (f"{verb}: error: argument {flag}: {value} is above the maximum {maximum} ({why}) "
            + HELP.format(verb=verb))


@pytest.fixture
def earlier(tmp_path) -> Path:
    """A folder holding an earlier output, which a refused run must leave as it was, adding nothing."""
    folder = tmp_path / "earlier"
    folder.mkdir()
    (folder / "notes.txt").write_text("an earlier output\n")
    return folder


def snapshot(folder: Path) -> tuple[dict[str, str], list[str]]:
    """Every file's sha256, and the names of everything under ``folder`` (an empty .parts/ included)."""
    return folder_sha(folder), sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def require_ray() -> None:
    try:
        import ray  # noqa: F401
    except ImportError:
        missing_in_ci("Ray is not installed (pip install '.[ray]')")


# --------------------------------------------------------------------------------------------- 1, 2. Ray


@pytest.mark.parametrize("address, why", [
    ("nonsense::::", "is not a Ray address: give host:port, ray://host:port, auto or local"),
    ("host:abc", "is not a Ray address: give host:port, ray://host:port, auto or local"),
    ("http://host:6379", "is not a Ray address: give host:port, ray://host:port, auto or local"),
    ("127.0.0.1:{port}", "(Connection refused): start one there (`ray start --head`), or give the address of one "
                         "that runs"),
    ("ray://127.0.0.1:{port}", "(Connection refused): start one there (`ray start --head`), or give the address "
                               "of one that runs"),
])
def test_a_ray_address_that_does_not_parse_or_answer_is_one_line_before_anything_is_written(
        address, why, earlier, tmp_path, capsys):
    require_ray()
    address = address.format(port=free_port())  # a port nothing listens at: the connection is refused
    before, config = snapshot(earlier), TINY.read_bytes()
    for out in (earlier, tmp_path / "new"):
        code, err = vtp(["data", "--config", TINY, "--out", out, "--quiet", "--launcher", "ray", "--ray_address",
                         address], capsys)
        assert code == 2
        line = error_line(err, "vtp data:")
        if why.startswith("is not"):
            assert line == f"vtp data: --ray_address {address} {why}"
        else:
            assert line == f"vtp data: no Ray cluster at --ray_address {address} {why}"
    assert snapshot(earlier) == before
    assert not (tmp_path / "new").exists() and TINY.read_bytes() == config


WITHOUT_RAY = textwrap.dedent("""
    import sys
    sys.modules["ray"] = None  # `import ray` raises ImportError, as where Ray is not installed
    from vtp.cli import main
    sys.exit(main(sys.argv[1:]))
""")


def test_without_ray_nothing_is_left_behind(earlier, tmp_path):
    before = snapshot(earlier)
    for out in (earlier, tmp_path / "new"):
        done = subprocess.run([sys.executable, "-c", WITHOUT_RAY, "data", "--config", str(TINY), "--out", str(out),
                               "--quiet", "--launcher", "ray"], capture_output=True, text=True, timeout=300)
        assert done.returncode == 2, done.stderr
        assert error_line(done.stderr, "vtp data:") == \
            "vtp data: --launcher ray needs Ray, which is not installed: pip install 'vtp[ray]'"
    assert snapshot(earlier) == before
    assert not (tmp_path / "new").exists()


# --------------------------------------------------------------------------------------------- 3. counts


LIMITED = f"{PER_CPU} per CPU, of the {cpus()} this process may use"
FLAGS = [  # (verb, the arguments it needs, flag, value, maximum, why)
    ("data", ["--config", str(TINY)], "--episodes", HUGE, 1_000_000, "the episodes' order is drawn in memory"),
    ("data", ["--config", str(TINY)], "--steps", HUGE, 10_000, "an episode is held whole in memory"),
    ("data", ["--config", str(TINY)], "--workers", HUGE, 1024, "processes or Ray tasks at once"),
    ("data", ["--config", str(TINY)], "--seed", 2**32, 2**32 - 1, "seeds are 32-bit"),
    ("control", ["--task", "touch"], "--threads", HUGE, cpu_limit(), LIMITED),
    ("control", ["--task", "touch"], "--episodes", HUGE, 10_000, "each episode is played by every controller"),
    ("control", ["--task", "touch"], "--privileged_episodes", HUGE, 10_000, "the most --episodes takes"),
    ("control", ["--task", "touch"], "--max_steps", HUGE, 10_000, "1000 s at 10 Hz"),
    ("control", ["--task", "touch"], "--seed", 2**32, 2**32 - 1, "seeds are 32-bit"),
    ("control", ["--task", "touch"], "--force_uncertainty", "1e12", 100.0, "where the spread alone ranks the plans"),
    ("data floor", ["--data", "{data}"], "--branches", HUGE, 1000, "each branch is an interval simulated again"),
    ("data floor", ["--data", "{data}"], "--every", HUGE, 10_000, "the most steps an episode of `vtp data` has"),
    ("data floor", ["--data", "{data}"], "--episodes", HUGE, 1_000_000, "the most a `vtp data` run has"),
]


@pytest.mark.parametrize("verb, needs, flag, value, maximum, why", FLAGS, ids=[f"{v} {f}" for v, _, f, *_ in FLAGS])
def test_every_count_above_its_maximum_is_one_line_before_any_work(verb, needs, flag, value, maximum, why,
                                                                   tiny_data, tmp_path, capsys):
    data = folder_sha(tiny_data)
    needs = [a.format(data=tiny_data) for a in needs]
    code, err = vtp([*verb.split(), *needs, "--out", tmp_path / "out", "--quiet", flag, value], capsys)
    assert code == 2
    assert error_line(err, f"vtp {verb}:") == refused(f"vtp {verb}", flag, value, maximum, why)
    assert folder_sha(tiny_data) == data and not list(tmp_path.iterdir())


@pytest.mark.parametrize("verb, flag, shown", [
    ("data", "--episodes", "at most 1000000"), ("data", "--steps", "at most 10000"),
    ("data", "--workers", f"at most {cpu_limit()} here"), ("data", "--seed", "at most 4294967295"),
    ("control", "--threads", f"at most {cpu_limit()} here"), ("control", "--episodes", "at most 10000"),
    ("control", "--max_steps", "at most 10000"), ("control", "--privileged_episodes", "0: none"),
    ("data floor", "--branches", "2 to 1000"), ("data floor", "--jitter", "0.28 m in the default scene"),
])
def test_the_help_names_each_maximum(verb, flag, shown, capsys):
    with pytest.raises(SystemExit):
        main([*verb.split(), "--help"])
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps the help over lines
    options = text[text.index("options:"):]  # past the usage line, which names every flag too
    option = options[options.index(f"{flag} "):]
    assert shown in option[:400], option[:400]


def data_yaml(folder: Path, **overrides) -> Path:
    """The tiny data config with ``overrides`` (nested keys as dicts)."""
    path = folder / "data.yaml"
    path.write_text(yaml.safe_dump(merged(yaml.safe_load(TINY.read_text()), overrides)))
    return path


@pytest.mark.parametrize("overrides, problem", [
    ({"episodes": HUGE}, f"config key 'episodes': must be at most 1000000, got {HUGE}"),
    ({"steps": HUGE}, f"config key 'steps': must be at most 10000, got {HUGE}"),
    ({"seed": 2**32}, f"config key 'seed': must be at most {2**32 - 1}, got {2**32}"),
    ({"episodes": 100_000, "steps": 1000},
     "config key 'episodes': 100000 episodes of 1000 steps are 100000000 samples, above the maximum 10000000 "
     "(a run's shards are written to disk)"),
    ({"workers": 1000}, f"config key 'workers': 1000 is above the maximum {cpu_limit()} for --launcher local "
                        f"({LIMITED}); --launcher ray runs more, over a cluster"),
    ({"sim": {"physics_hz": 10**9}}, "config key 'sim.physics_hz': at most 100000, got 1000000000"),
    ({"sim": {"settle_steps": HUGE}},
     f"config key 'sim.settle_steps': must cover one logging interval (100 steps), at most 100000; got {HUGE}"),
    ({"sim": {"solver_iterations": HUGE}}, f"config key 'sim.solver_iterations': must lie in 1..1000, got {HUGE}"),
    ({"sim": {"finger": {"n_links": 10**6}}},
     "config key 'sim.finger.n_links': a finger needs 2 links or more, at most 100; got 1000000"),
    ({"sim": {"boxes": {"count": [1, HUGE]}}}, f"config key 'sim.boxes.count': at most 50 boxes, got {HUGE}"),
    ({"sim": {"camera": {"size": 4096}}}, "config key 'sim.camera.size': at most 256 pixels, got 4096"),
])
def test_a_data_yaml_beyond_a_maximum_is_one_line_naming_the_file(overrides, problem, tmp_path, capsys):
    config = data_yaml(tmp_path, **overrides)
    held = config.read_bytes()
    code, err = vtp(["data", "--config", config, "--out", tmp_path / "out", "--quiet"], capsys)
    assert code == 2
    assert error_line(err, "vtp data:") == f"vtp data: {config}: {problem}"
    assert config.read_bytes() == held and sorted(p.name for p in tmp_path.iterdir()) == ["data.yaml"]


def test_episodes_times_steps_on_the_command_line_is_bounded_too(tmp_path, capsys):
    code, err = vtp(["data", "--config", TINY, "--out", tmp_path / "out", "--episodes", "1000000", "--steps", "10000"],
                    capsys)
    assert code == 2 and error_line(err, "vtp data:") == (
        "vtp data: --episodes 1000000: config key 'episodes': 1000000 episodes of 10000 steps are 10000000000 "
        "samples, above the maximum 10000000 (a run's shards are written to disk)")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("extra, problem", [
    ({"episodes": HUGE}, f"config key 'episodes': must be at most 10000, got {HUGE}"),
    ({"max_steps": HUGE}, f"config key 'max_steps': must be at most 10000, got {HUGE}"),
    ({"privileged_episodes": HUGE}, f"config key 'privileged_episodes': must be at most 10000, got {HUGE}"),
    ({"force_uncertainty": 1e12}, "config key 'force_uncertainty': must be at most 100.0, got 1000000000000.0"),
    ({"planner": {"candidates": HUGE, "elites": 2, "iterations": 2, "horizon": 3}},
     f"config key 'planner.candidates': must be at most 100000, got {HUGE}"),
    ({"planner": {"candidates": 8, "elites": 2, "iterations": 2, "horizon": HUGE}},
     f"config key 'planner.horizon': must be at most 1000, got {HUGE}"),
])
def test_a_control_yaml_beyond_a_maximum_is_one_line_naming_the_file(extra, problem, tmp_path, capsys):
    task = task_yaml(tmp_path, "touch", **extra)
    held = task.read_bytes()
    code, err = vtp(["control", "--task", task, "--controllers", "random", "--out", tmp_path / "out", "--quiet"],
                    capsys)
    assert code == 2
    assert error_line(err, "vtp control:") == f"vtp control: error: {task}: {problem}"
    assert task.read_bytes() == held and sorted(p.name for p in tmp_path.iterdir()) == ["touch.yaml"]


def test_a_jitter_wider_than_the_scene_is_refused(tiny_data, tmp_path, capsys):
    data = folder_sha(tiny_data)
    code, err = vtp(["data", "floor", "--data", tiny_data, "--out", tmp_path / "floor", "--quiet",
                     "--jitter", "0.001", "1e12"], capsys)
    assert code == 2
    assert error_line(err, "vtp data floor:") == (
        f"vtp data floor: error: --jitter 1e+12 is above the maximum 0.28 m for the scene of {tiny_data} (the width "
        "of its boxes' placement ring, sim.boxes.radius: a box moved further leaves the finger's reach)")
    assert folder_sha(tiny_data) == data and not list(tmp_path.iterdir())


# --------------------------------------------------------------------------------------------- 4. --record


def test_record_into_a_dataset_or_a_file_says_what_it_holds(tiny_data, tmp_path, capsys):
    dataset = tmp_path / "dataset"
    shutil.copytree(tiny_data, dataset)
    before = snapshot(dataset)
    task = task_yaml(tmp_path, "touch")
    code, err = vtp(["control", "--task", task, "--controllers", "random", "--record", dataset,
                     "--out", tmp_path / "control", "--quiet"], capsys)
    assert code == 2
    assert error_line(err, "vtp control:") == (
        f"vtp control: error: {dataset} holds a dataset (dataset.json of `vtp data`, `vtp data import` or "
        "`vtp data merge`): pass a new --record folder")
    file = tmp_path / "notes.txt"
    file.write_text("not a folder\n")
    code, err = vtp(["control", "--task", task, "--controllers", "random", "--record", file,
                     "--out", tmp_path / "control", "--quiet"], capsys)
    assert code == 2 and error_line(err, "vtp control:") == \
        f"vtp control: error: {file} is a file, not a folder: pass a new --record folder"
    assert file.read_text() == "not a folder\n" and snapshot(dataset) == before
    assert not (tmp_path / "control").exists()


# --------------------------------------------------------------------------------------------- 5. data-curve


@pytest.fixture
def tested_run(next_distance_checkpoint, tmp_path) -> Path:
    """A copy of a fitted and tested run folder (config.yaml, test_metrics.json)."""
    copy = tmp_path / "runs"
    shutil.copytree(next_distance_checkpoint.parents[1], copy)
    return next(copy.rglob("config.yaml")).parent


@pytest.mark.parametrize("cut, starts, ends", [
    # cut before the data section
    (lambda text: text[: text.index("\ndata:") + 1], "{config} names no data.init_args.root",
     ": it is cut short or not a `vtp fit` config; restore it, or leave {run} out"),
    # no longer YAML: a quoted string never closed
    (lambda text: text[: text.index(": '") + 3], "{config}: not valid YAML at line ",
     ": restore {config}, or leave {run} out"),
], ids=["before its data", "inside a string"])
def test_data_curve_names_a_config_yaml_cut_short(cut, starts, ends, tested_run, tmp_path, capsys):
    config = tested_run / "config.yaml"
    config.write_text(cut(config.read_text()))
    before = folder_sha(tested_run)
    code, err = vtp(["data-curve", tested_run, "--out", tmp_path / "curve"], capsys)
    assert code == 2
    line = error_line(err, "vtp data-curve:")
    assert line.startswith("vtp data-curve: error: " + starts.format(config=config)), line
    assert line.endswith(ends.format(config=config, run=tested_run)), line
    assert folder_sha(tested_run) == before and not (tmp_path / "curve").exists()


# --------------------------------------------------------------------------------------------- 6. privileged 0


def test_privileged_episodes_0_leaves_the_privileged_planner_out(tmp_path, capsys):
    task = task_yaml(tmp_path, "touch")
    held = task.read_bytes()
    out = tmp_path / "control"
    code, err = vtp(["control", "--task", task, "--controllers", "random,privileged", "--privileged_episodes", "0",
                     "--out", out, "--quiet"], capsys)
    assert code == 0, err
    results = json.loads((out / "touch" / "results.json").read_text())
    assert list(results["summary"]) == ["random"] and results["config"]["privileged_episodes"] == 0
    code, err = vtp(["control", "--task", task, "--controllers", "privileged", "--privileged_episodes", "0",
                     "--out", tmp_path / "again", "--quiet"], capsys)
    assert code == 2 and error_line(err, "vtp control:") == (
        "vtp control: error: --privileged_episodes 0: config key 'privileged_episodes': 0 leaves out the privileged "
        "planner, and no other controller is named")
    assert task.read_bytes() == held and not (tmp_path / "again").exists()
