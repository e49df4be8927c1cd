"""`vtp data import --format lerobot` through the real CLI, on LeRobot datasets of a two-joint robot written here.

LeRobot itself does not install beside vtp's torch (lerobot 0.4 pins torch < 2.11), so ``write_lerobot`` writes
what its ``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` write, as its source
(lerobot/datasets/lerobot_dataset.py, utils.py, video_utils.py) defines it: meta/info.json with its features
and path templates, the frames' parquet with the arrow types of its Hugging Face features, the episodes'
index, tasks and statistics, and each camera's video encoded with PyAV as LeRobot encodes it (AV1 by SVT-AV1,
yuv420p, a keyframe every 2 frames, crf 30) and, in v3.0, the episodes' videos concatenated into one file by
its stream copy. v3.0 is what LeRobot writes now; v2.1 is the layout before it, of one file per episode.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from cli.test_faults import error_line, folder_sha, vtp

from conftest import missing_in_ci, run_vtp

FPS, STEPS, EPISODES = 50, 12, 6  # frames per episode: STEPS + 1
TOP, WRIST = "observation.images.top", "observation.images.wrist"
FEATURES = {
    "observation.state": {"dtype": "float32", "shape": [4], "names": ["j0.pos", "j1.pos", "j0.vel", "j1.vel"]},
    "observation.force": {"dtype": "float32", "shape": [2], "names": ["tip", "pad"]},
    TOP: {"dtype": "video", "shape": [84, 84, 3], "names": ["height", "width", "channels"]},
    WRIST: {"dtype": "image", "shape": [32, 32, 3], "names": ["height", "width", "channels"]},
    "action": {"dtype": "float32", "shape": [2], "names": ["j0.torque", "j1.torque"]},
}
DEFAULT_FEATURES = {  # lerobot.datasets.utils.DEFAULT_FEATURES
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
PATHS = {  # codebase version -> info.json's data_path and video_path
    "v3.0": ("data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
             "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"),
    "v2.1": ("data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
             "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"),
}
MAPPING = {"robot": "two-joint finger",  # control_hz: info.json's fps
           "proprio": {"key": "observation.state", "units": ["rad", "rad", "rad/s", "rad/s"]},
           "action": {"key": "action", "units": "1"}, "force": {"key": "observation.force", "units": "N"},
           "image": {"key": TOP}, "min_shards": 1}
TASK = "press the box"


@pytest.fixture(scope="module")
def lerobot_modules():
    try:
        import av
        import pyarrow
    except ImportError as err:
        missing_in_ci(f"pyarrow or av is not installed ({err}): pip install '.[lerobot]'")
    return pyarrow, av


def recorded(episode: int) -> dict[str, np.ndarray]:
    """One episode's frames: the top camera a flat colour of its frame (which a lossy video keeps, and which
    tells each frame from the next), the wrist camera noise (its PNG is lossless)."""
    rng = np.random.default_rng(episode)
    frames = STEPS + 1
    colour = np.stack([12 * np.arange(frames), np.full(frames, 40 * episode), np.full(frames, 128)], 1)
    return {"observation.state": rng.normal(0, 1, (frames, 4)).astype(np.float32),
            "observation.force": rng.gamma(1.0, 2.0, (frames, 2)).astype(np.float32),
            TOP: np.broadcast_to(colour[:, None, None, :], (frames, 84, 84, 3)).astype(np.uint8),
            WRIST: rng.integers(0, 256, (frames, 32, 32, 3), dtype=np.uint8),
            "action": rng.uniform(-1, 1, (frames, 2)).astype(np.float32)}


# ----------------------------------------------------------------------------------------- LeRobot's writer


def encode_video(frames: np.ndarray, path: Path) -> float:
    """video_utils.encode_video_frames: LeRobot's default codec and options; the video's duration (s), as
    get_video_duration_in_s reads it."""
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as output:
        stream = output.add_stream("libsvtav1", FPS, options={"g": "2", "crf": "30", "preset": "12"})
        stream.pix_fmt, stream.width, stream.height = "yuv420p", frames.shape[2], frames.shape[1]
        for image in frames:
            output.mux(stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")))
        output.mux(stream.encode())
    with av.open(str(path)) as container:
        video = container.streams.video[0]
        return float(video.duration * video.time_base)


def concatenate_videos(paths: list[Path], out: Path) -> None:
    """video_utils.concatenate_video_files: FFmpeg's concat demuxer, the packets copied, not encoded again."""
    import av

    with tempfile.TemporaryDirectory() as folder:
        listing, joined = Path(folder) / "list.ffconcat", Path(folder) / "joined.mp4"
        listing.write_text("ffconcat version 1.0\n" + "".join(f"file '{p.resolve()}'\n" for p in paths))
        with av.open(str(listing), "r", format="concat", options={"safe": "0"}) as source, \
                av.open(str(joined), "w", options={"movflags": "faststart"}) as output:
            streams = {}
            for stream in source.streams.video:
                streams[stream.index] = output.add_stream_from_template(template=stream, opaque=True)
                streams[stream.index].time_base = stream.time_base
            for packet in source.demux():
                if packet.stream.index in streams and packet.dts is not None:
                    packet.stream = streams[packet.stream.index]
                    output.mux(packet)
        shutil.move(joined, out)


def image_cell(image: np.ndarray, frame: int) -> dict:
    """A frame of an image feature as datasets.Image() stores it: the PNG's bytes and the file's name."""
    return {"bytes": cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))[1].tobytes(),
            "path": f"frame-{frame:06d}.png"}


def frames_table(pa, episode: int, arrays: dict[str, np.ndarray], first_index: int):
    """The parquet rows of one episode, in the order and arrow types of get_hf_features_from_features."""
    n = len(arrays["action"])
    columns = {}
    for key, feature in FEATURES.items():
        if feature["dtype"] == "video":
            continue
        if feature["dtype"] == "image":
            columns[key] = pa.array([image_cell(x, t) for t, x in enumerate(arrays[key])],
                                    pa.struct([("bytes", pa.binary()), ("path", pa.string())]))
        else:
            columns[key] = pa.array(list(arrays[key]), pa.list_(pa.float32(), feature["shape"][0]))
    columns |= {"timestamp": pa.array(np.arange(n, dtype=np.float32) / FPS), "frame_index": pa.array(np.arange(n)),
                "episode_index": pa.array(np.full(n, episode)), "index": pa.array(first_index + np.arange(n)),
                "task_index": pa.array(np.zeros(n, np.int64))}
    return pa.table(columns)


def statistics(arrays: dict[str, np.ndarray]) -> dict[str, dict]:
    """compute_episode_stats of the numeric features (no quantiles)."""
    return {key: {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
                  "std": x.std(0).tolist(), "count": [len(x)]}
            for key, x in arrays.items() if FEATURES[key]["dtype"] == "float32"}


def write_lerobot(root: Path, version: str = "v3.0") -> dict[int, dict[str, np.ndarray]]:
    """A LeRobot dataset of EPISODES episodes at ``root``, in the layout of codebase ``version``; returns what
    each episode recorded."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    held = {e: recorded(e) for e in range(EPISODES)}
    data_path, video_path = PATHS[version]
    (root / "meta").mkdir(parents=True)
    rows, tables, videos, start, total = [], [], [], 0.0, 0
    for e, arrays in held.items():
        n = len(arrays["action"])
        table = frames_table(pa, e, arrays, total)
        if version == "v3.0":
            tables.append(table)
            videos.append(root / f"episode_{e}.mp4")
            duration = encode_video(arrays[TOP], videos[-1])
            rows.append({"episode_index": e, "tasks": [TASK], "length": n, "data/chunk_index": 0,
                         "data/file_index": 0, "dataset_from_index": total, "dataset_to_index": total + n,
                         f"videos/{TOP}/chunk_index": 0, f"videos/{TOP}/file_index": 0,
                         f"videos/{TOP}/from_timestamp": start, f"videos/{TOP}/to_timestamp": start + duration,
                         **{f"stats/{k}/{s}": v for k, st in statistics(arrays).items() for s, v in st.items()},
                         "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
            start += duration
        else:
            path = root / data_path.format(episode_chunk=0, episode_index=e)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table, path)
            encode_video(arrays[TOP], root / video_path.format(episode_chunk=0, video_key=TOP, episode_index=e))
            rows.append({"episode_index": e, "tasks": [TASK], "length": n})
        total += n
    if version == "v3.0":
        path = root / data_path.format(chunk_index=0, file_index=0)
        path.parent.mkdir(parents=True)
        pq.write_table(pa.concat_tables(tables), path)
        out = root / video_path.format(video_key=TOP, chunk_index=0, file_index=0)
        out.parent.mkdir(parents=True)
        shutil.copyfile(videos[0], out)
        for video in videos[1:]:  # as save_episode appends each episode's video to the file
            concatenate_videos([out, video], out)
        for video in videos:
            video.unlink()
        (root / "meta/episodes/chunk-000").mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(rows), root / "meta/episodes/chunk-000/file-000.parquet")
        pq.write_table(pa.table({"task_index": [0], "__index_level_0__": [TASK]}), root / "meta/tasks.parquet")
    else:
        (root / "meta/episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        (root / "meta/tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": TASK}) + "\n")
    (root / "meta/stats.json").write_text(json.dumps(statistics(
        {k: np.concatenate([a[k] for a in held.values()]) for k in FEATURES}), indent=4))
    features = json.loads(json.dumps({**FEATURES, **DEFAULT_FEATURES}))
    features[TOP]["info"] = {"video.height": 84, "video.width": 84, "video.codec": "av1", "video.pix_fmt": "yuv420p",
                             "video.is_depth_map": False, "video.fps": FPS, "video.channels": 3, "has_audio": False}
    info = {"codebase_version": version, "robot_type": "two_joint_finger", "total_episodes": EPISODES,
            "total_frames": total, "total_tasks": 1, "chunks_size": 1000, "fps": FPS,
            "splits": {"train": f"0:{EPISODES}"}, "data_path": data_path, "video_path": video_path,
            "features": features}
    if version == "v3.0":
        info |= {"data_files_size_in_mb": 100, "video_files_size_in_mb": 200}
    else:
        info |= {"total_chunks": 1, "total_videos": EPISODES}
    (root / "meta/info.json").write_text(json.dumps(info, indent=4, ensure_ascii=False))
    return held


@pytest.fixture(scope="module")
def lerobot_datasets(lerobot_modules, tmp_path_factory):
    """``lerobot_datasets(version)``: (folder, what each episode recorded) of a dataset of that codebase version,
    written once."""
    made = {}

    def make(version: str) -> tuple[Path, dict]:
        if version not in made:
            root = tmp_path_factory.mktemp(f"lerobot_{version}") / "finger"
            made[version] = root, write_lerobot(root, version)
        return made[version]

    return make


@pytest.fixture(params=list(PATHS))
def lerobot_dataset(request, lerobot_datasets) -> tuple[Path, dict]:
    return lerobot_datasets(request.param)


# ----------------------------------------------------------------------------------------- the import


def samples(out: Path) -> dict[tuple[int, int], dict[str, np.ndarray]]:
    from vtp.core.schema import parse_sample_key
    from vtp.data.shard_reader import NpyDecoder, read_samples

    manifest, decode, found = json.loads((out / "dataset.json").read_text()), NpyDecoder(), {}
    for entry in manifest["splits"].values():
        for shard in entry["shards"]:
            for sample in read_samples(out / shard):
                found[parse_sample_key(sample["__key__"])] = {k[:-4]: np.array(decode(v)) for k, v in sample.items()
                                                              if k.endswith(".npy")}
    return found


def import_argv(source: Path, mapping: Path, out: Path) -> list:
    return ["data", "import", "--format", "lerobot", source, "--mapping", mapping, "--out", out, "--quiet"]


def test_a_lerobot_dataset_imports_frame_by_frame(lerobot_dataset, tmp_path, capsys):
    """Every transition (s_t, a_t, s_t+1) of every episode, in SI; the channels named as info.json names them;
    the 84-pixel video resized to 80, said in one line, each frame the video's frame at its timestamp."""
    root, held = lerobot_dataset
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(MAPPING))
    capsys.readouterr()
    run_vtp([str(a) for a in import_argv(root, tmp_path / "map.yaml", tmp_path / "out")])
    printed = capsys.readouterr().out.splitlines()
    assert printed[0] == ("camera images 84x84 resized to 80x80 (the encoder takes multiples of 16; set image.size "
                          "in the mapping to choose)")
    assert printed[1].startswith(f"wrote {tmp_path / 'out'}: train ")
    assert "splits: file, val and test drawn" in printed[1]
    manifest = json.loads((tmp_path / "out" / "dataset.json").read_text())
    modalities = manifest["modalities"]
    assert modalities["proprio"]["names"] == FEATURES["observation.state"]["names"]
    assert modalities["proprio"]["units"] == ["rad", "rad", "rad/s", "rad/s"]
    assert modalities["force"]["names"] == ["tip", "pad"] and modalities["rgb"]["shape"] == [80, 80, 3]
    assert manifest["control_hz"] == FPS and manifest["import"]["format"] == "lerobot"
    found = samples(tmp_path / "out")
    assert sorted(found) == [(e, t) for e in range(EPISODES) for t in range(STEPS)]
    for (e, t), files in found.items():
        for name, key in (("proprio", "observation.state"), ("force", "observation.force")):
            np.testing.assert_array_equal(files[name], held[e][key][t])
            np.testing.assert_array_equal(files[f"next_{name}"], held[e][key][t + 1])
        np.testing.assert_array_equal(files["action"], held[e]["action"][t])
        for name, step in (("rgb", t), ("next_rgb", t + 1)):
            colour = files[name].reshape(-1, 3).mean(0)
            assert np.abs(colour - held[e][TOP][step, 0, 0]).max() < 6, (e, t, name, colour)  # frames: 12 apart


def test_a_lerobot_image_feature_imports_its_pngs_exactly(lerobot_dataset, tmp_path):
    root, held = lerobot_dataset
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(MAPPING | {"image": {"key": WRIST, "size": 32}}))
    run_vtp(["data", "import", "--format", "lerobot", str(root), "--mapping", str(tmp_path / "map.yaml"), "--out",
             str(tmp_path / "out"), "--quiet"])
    for (e, t), files in samples(tmp_path / "out").items():
        np.testing.assert_array_equal(files["rgb"], held[e][WRIST][t])
        np.testing.assert_array_equal(files["next_rgb"], held[e][WRIST][t + 1])


def test_a_lerobot_import_fits(lerobot_datasets, fitted, tmp_path):
    root, _ = lerobot_datasets("v3.0")
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(MAPPING))
    run_vtp([str(a) for a in import_argv(root, tmp_path / "map.yaml", tmp_path / "out")])
    assert fitted("vision_prop", tmp_path / "out", "--trainer.max_epochs", "1").is_file()


# ----------------------------------------------------------------------------------------- bad input


def mistyped(root: Path, mapping: dict, outside: Path) -> None:
    mapping["proprio"] = {"key": "observation.stat", "units": "rad"}


def image_size(root: Path, mapping: dict, outside: Path) -> None:
    mapping["image"] = {"key": TOP, "size": 72}


def version(root: Path, mapping: dict, outside: Path) -> None:
    info = json.loads((root / "meta/info.json").read_text())
    (root / "meta/info.json").write_text(json.dumps(info | {"codebase_version": "v1.6"}))


def template(root: Path, mapping: dict, outside: Path) -> None:
    info = json.loads((root / "meta/info.json").read_text())
    info["data_path"] = "data/{chunk_index.__class__}/file-{file_index:03d}.parquet"
    (root / "meta/info.json").write_text(json.dumps(info))


def symlink_out(root: Path, mapping: dict, outside: Path) -> None:
    data = sorted((root / "data").rglob("*.parquet"))[0]
    outside.mkdir()
    shutil.move(data, outside / data.name)
    data.symlink_to(outside / data.name)


def video_list(root: Path, mapping: dict, outside: Path) -> None:
    """The video replaced by FFmpeg's concat list of a video outside the folder."""
    video = sorted((root / "videos").rglob("*.mp4"))[0]
    outside.mkdir()
    shutil.copyfile(video, outside / "other.mp4")
    video.write_text(f"ffconcat version 1.0\nfile '{outside / 'other.mp4'}'\n")


def late_frame(root: Path, mapping: dict, outside: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = sorted((root / "data").rglob("*.parquet"))[0]
    table = pq.read_table(data)
    timestamps = table["timestamp"].to_numpy().copy()
    timestamps[3] += 0.4 / FPS
    pq.write_table(table.set_column(table.schema.get_field_index("timestamp"), "timestamp",
                                    pa.array(timestamps, pa.float32())), data)


ONE_DATA_FILE = {"v3.0": "data/chunk-000/file-000.parquet", "v2.1": "data/chunk-000/episode_000000.parquet"}
ONE_VIDEO = {"v3.0": f"videos/{TOP}/chunk-000/file-000.mp4", "v2.1": f"videos/chunk-000/{TOP}/episode_000000.mp4"}


@pytest.mark.parametrize("spoil, says", [
    (mistyped, "{root}/{data}: episode 0: observation.stat not found: episode 0 lacks what the mapping declares; it "
               "holds observation.state, observation.images.top, observation.force, observation.images.wrist, action "
               "(nearest first): correct the mapping's key, or set `missing: skip` to skip the episodes that lack it"),
    (image_size, "{mapping}: image.size: image size 72 is not a multiple of 16 (the image encoder's 4 strided layers "
                 "each halve it): use 64 or 80"),
    (version, "{root}/meta/info.json: codebase_version 'v1.6': an import reads LeRobot's v2.0, v2.1, v3.0 (LeRobot's "
              "own scripts convert older datasets)"),
    (template, "{root}/meta/info.json: data_path 'data/{{chunk_index.__class__}}/file-{{file_index:03d}}.parquet': a "
               "path template of the fields {fields}"),
    (symlink_out, "{root}/{data} (data_path) leads out of {root}: an import reads only inside the dataset's folder"),
    (video_list, "{root}/{video}: episode 0 ({top}): not a readable MP4 video (Invalid data found when processing "
                 "input)"),
    (late_frame, "{root}/{video}: episode 0 ({top}), frame 3: the video has no frame within 0.0001 s of its timestamp "
                 "0.0680 s (the nearest is 0.0600 s)"),
], ids=["mistyped-key", "image-size", "version", "template", "symlink-out", "video-list", "late-frame"])
def test_a_bad_lerobot_import_is_one_line_exit_2_and_changes_nothing(lerobot_dataset, tmp_path, capsys, spoil, says):
    source, _ = lerobot_dataset
    version_of = json.loads((source / "meta/info.json").read_text())["codebase_version"]
    root = tmp_path / "finger"
    shutil.copytree(source, root)
    mapping = json.loads(json.dumps(MAPPING))
    spoil(root, mapping, tmp_path / "outside")
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(mapping))
    before = folder_sha(tmp_path)
    code, err = vtp(import_argv(root, tmp_path / "map.yaml", tmp_path / "out"), capsys)
    assert code == 2, err
    fields = "chunk_index, file_index" if version_of == "v3.0" else "episode_chunk, episode_index"
    assert error_line(err, "vtp data import:") == "vtp data import: " + says.format(
        root=root, mapping=tmp_path / "map.yaml", data=ONE_DATA_FILE[version_of], video=ONE_VIDEO[version_of],
        top=TOP, fields=fields)
    assert folder_sha(tmp_path) == before and not (tmp_path / "out").exists()
