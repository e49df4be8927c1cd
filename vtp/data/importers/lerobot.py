"""Episodes of a local LeRobot dataset (https://github.com/huggingface/lerobot) as its ``LeRobotDataset`` writes
them: codebase v3.0, and v2.0 and v2.1 before it.

::

    meta/info.json                          codebase_version, fps, features (each key's dtype and shape),
                                            data_path and video_path (the files' templates), splits
    v3.0  meta/episodes/chunk-*/file-*.parquet   a row per episode: which files hold its frames and videos,
                                                 and where its video starts in them (from_timestamp)
          data/chunk-*/file-*.parquet            the frames of many episodes: episode_index, frame_index,
                                                 timestamp and a column per feature
          videos/KEY/chunk-*/file-*.mp4          the video of a camera KEY, episode after episode
    v2.x  meta/episodes.jsonl                    a line per episode
          data/chunk-*/episode_*.parquet         the frames of one episode
          videos/chunk-*/KEY/episode_*.mp4       its video of the camera KEY

A frame holds the observations of its step and the action taken there, so an episode of N frames is N - 1
transitions (s_t, a_t, s_t+1): the last frame's action has no next state and is not imported, nor is any
per-transition column's last row. The mapping names features by their keys (``observation.state``,
``action``, ``observation.images.top``), and a feature's channels take the names info.json gives them where
the mapping gives none; the episode index is its ``episode_index``, and with ``split: file`` the splits are
info.json's (LeRobot writes ``train`` alone). A camera of dtype ``video`` is decoded (PyAV) at
each frame's timestamp, to within LeRobotDataset's default tolerance; one of dtype ``image`` is decoded from
the PNG or JPEG bytes the parquet holds.

Only what lies inside the folder is read, and nothing is asked of the Hugging Face hub: a path that leads out
of the folder (a symlink, a template of info.json's) is refused, a template may name only LeRobot's own
fields, an image given by a path rather than its bytes is refused, and a video is read as MP4 alone, so that
FFmpeg follows no playlist, list or reference to another file. Needs pyarrow and av (``pip install
'vtp[lerobot]'``).
"""

from __future__ import annotations

import json
import math
import string
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vtp.core.files import within
from vtp.data.importers.convert import ImportDataError, Raw
from vtp.data.importers.mapping import ImportMapping
from vtp.data.importers.npz import SPLITS

VERSIONS = ("v2.0", "v2.1", "v3.0")
FRAME_COLUMNS = ("episode_index", "frame_index", "timestamp")  # of every LeRobot frame, beside its features
BOOKKEEPING = {*FRAME_COLUMNS, "index", "task_index"}  # LeRobot's DEFAULT_FEATURES: no observation of the robot's
TOLERANCE_S = 1e-4  # LeRobotDataset's default tolerance_s between a frame's timestamp and its video frame's


def _modules():
    try:
        import av
        import pyarrow
        import pyarrow.compute
        import pyarrow.parquet
    except ImportError as err:
        raise ImportDataError(f"--format lerobot needs pyarrow and av ({err}): pip install 'vtp[lerobot]'") from None
    return pyarrow, av


@dataclass
class Where:
    """The files of one episode: its frames' parquet, and per camera its video and where the episode starts."""

    data: Path
    videos: dict[str, tuple[Path, float]] = field(default_factory=dict)


class LeRobotEpisodes:
    """The episodes of the LeRobot dataset ``folder`` (see the module's docstring)."""

    def __init__(self, folder: str | Path):
        self.root = Path(folder)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root} is not a folder (--format lerobot reads a LeRobot dataset's folder: "
                                    "meta/info.json, data/, videos/)")
        self.pa, self.av = _modules()
        self.info_path = self._inside("meta/info.json", "the dataset's description")
        info = self._json(self.info_path)
        self.version = info.get("codebase_version")
        if self.version not in VERSIONS:
            raise ImportDataError(f"{self.info_path}: codebase_version {self.version!r}: an import reads LeRobot's "
                                  f"{', '.join(VERSIONS)} (LeRobot's own scripts convert older datasets)")
        self.control_hz = info.get("fps")  # the frames' rate, the mapping's control_hz where it gives none
        features = info.get("features")
        hz = self.control_hz
        rate = not isinstance(hz, bool) and isinstance(hz, (int, float)) and hz > 0
        if not (rate and isinstance(features, dict) and all(isinstance(f, dict) for f in features.values())):
            raise ImportDataError(f"{self.info_path}: not a LeRobot dataset's info.json (a positive fps, and "
                                  "features: each key's dtype and shape)")
        self.names = {k: [str(n) for n in f["names"]] for k, f in features.items() if isinstance(f.get("names"), list)
                      and f.get("dtype") not in ("video", "image")}
        self.videos = sorted(k for k, f in features.items() if f.get("dtype") == "video")
        self.images = {k for k, f in features.items() if f.get("dtype") == "image"}
        self.split_ranges = info.get("splits") or {}
        self.where = self._episodes(info)
        self._table: tuple[tuple, object] | None = None  # (file, columns) and the table last read

    # --- files -------------------------------------------------------------------------------------------

    def _inside(self, relative: str, what: str) -> Path:
        """``relative`` under the folder, refused where it leads out of it (absolute, .., a symlink)."""
        path = self.root / relative
        if Path(relative).is_absolute() or not within(path, self.root):
            raise ImportDataError(f"{path} ({what}) leads out of {self.root}: an import reads only inside the "
                                  "dataset's folder")
        return path

    def _template(self, info: dict, key: str, **values) -> Path:
        """info.json's path template ``key`` filled with ``values``: plain fields of ``values`` alone (no
        attribute, item or nested field), so that filling it reads nothing but the numbers and names given."""
        template = info.get(key)
        try:
            if not isinstance(template, str) or any(f is not None and (f not in values or "{" in (spec or ""))
                                                    for _, f, spec, _ in string.Formatter().parse(template)):
                raise ValueError
            relative = template.format(**values)
        except (ValueError, TypeError):  # TypeError: a field's number missing (None) where the index gives none
            raise ImportDataError(f"{self.info_path}: {key} {template!r}: a path template of the fields "
                                  f"{', '.join(values)}") from None
        return self._inside(relative, key)

    def _json(self, path: Path):
        try:
            return json.loads(path.read_text())
        except FileNotFoundError:
            raise ImportDataError(f"{path} not found: a LeRobot dataset's folder holds meta/info.json") from None
        except (OSError, ValueError) as err:
            raise ImportDataError(f"{path}: not readable JSON ({' '.join(str(err).split())})") from None

    def _columns(self, path: Path) -> list[str]:
        """The columns of the parquet file ``path``."""
        try:
            return self.pa.parquet.read_schema(path).names
        except FileNotFoundError:
            raise ImportDataError(f"{path} not found: {self.info_path} names it") from None
        except (OSError, self.pa.ArrowException) as err:
            raise ImportDataError(f"{path}: not a readable parquet file ({' '.join(str(err).split())})") from None

    def _parquet(self, path: Path, columns: list[str]):
        """The table of ``columns`` of the parquet file ``path``, each one that lacks refused."""
        names = self._columns(path)
        if lacking := [c for c in columns if c not in names]:
            raise ImportDataError(f"{path} has no column {lacking[0]!r} (it has {', '.join(names)})")
        try:
            return self.pa.parquet.read_table(path, columns=columns)
        except (OSError, self.pa.ArrowException) as err:
            raise ImportDataError(f"{path}: not a readable parquet file ({' '.join(str(err).split())})") from None

    # --- episodes ----------------------------------------------------------------------------------------

    def _episodes(self, info: dict) -> dict[int, Where]:
        """Each episode's files, by its index."""
        if self.videos and not isinstance(info.get("video_path"), str):
            raise ImportDataError(f"{self.info_path}: features {self.videos[0]} is a video, and video_path is "
                                  f"{info.get('video_path')!r}")
        out: dict[int, Where] = {}
        if self.version == "v3.0":
            folder = self._inside("meta/episodes", "the episodes' index")
            files = sorted(folder.glob("*/*.parquet"))
            if not files:
                raise ImportDataError(f"{folder} holds no chunk-*/file-*.parquet: LeRobot v3.0 lists the episodes "
                                      "there")
            columns = ["episode_index", "data/chunk_index", "data/file_index", *(
                f"videos/{k}/{c}" for k in self.videos for c in ("chunk_index", "file_index", "from_timestamp"))]
            for path in files:
                self._inside(str(path.relative_to(self.root)), "the episodes' index")
                for row in self._parquet(path, columns).to_pylist():
                    index = self._index(row["episode_index"], out, path)
                    data = self._template(info, "data_path", chunk_index=row["data/chunk_index"],
                                          file_index=row["data/file_index"])
                    videos = {k: (self._template(info, "video_path", video_key=k,
                                                 chunk_index=row[f"videos/{k}/chunk_index"],
                                                 file_index=row[f"videos/{k}/file_index"]),
                                  self._start(row[f"videos/{k}/from_timestamp"], path, index, k))
                              for k in self.videos}
                    out[index] = Where(data, videos)
            return out
        path = self._inside("meta/episodes.jsonl", "the episodes' index")
        try:
            lines = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        except FileNotFoundError:
            raise ImportDataError(f"{path} not found: LeRobot {self.version} lists the episodes there") from None
        except (OSError, ValueError) as err:
            raise ImportDataError(f"{path}: not JSON lines ({' '.join(str(err).split())})") from None
        chunks = info.get("chunks_size", 1000)
        if isinstance(chunks, bool) or not isinstance(chunks, int) or chunks < 1:
            raise ImportDataError(f"{self.info_path}: chunks_size {chunks!r}: the episodes per chunk, an integer >= 1")
        for line in lines:
            index = self._index(line.get("episode_index") if isinstance(line, dict) else line, out, path)
            chunk = index // chunks
            out[index] = Where(self._template(info, "data_path", episode_chunk=chunk, episode_index=index),
                               {k: (self._template(info, "video_path", episode_chunk=chunk, video_key=k,
                                                   episode_index=index), 0.0) for k in self.videos})
        return out

    @staticmethod
    def _start(value, path: Path, index: int, key: str) -> float:
        """Where episode ``index`` starts in camera ``key``'s video (s), as the episodes' index gives it."""
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
            raise ImportDataError(f"{path}: episode {index}: videos/{key}/from_timestamp {value!r}: the second of the "
                                  "video the episode starts at, a number >= 0")
        return float(value)

    @staticmethod
    def _index(index, out: dict[int, Where], path: Path) -> int:
        """An episode's index as its index file gives it, refused where it is not one or is given twice."""
        if isinstance(index, bool) or not isinstance(index, int) or index < 0:
            raise ImportDataError(f"{path}: episode_index {index!r}: an episode's index is an integer >= 0")
        if index in out:
            raise ImportDataError(f"{path}: episode {index} is listed twice")
        return index

    def episodes(self) -> list[tuple[int, str]]:
        """(index, name) of every episode, ascending."""
        return [(index, f"episode_{index:06d}") for index in sorted(self.where)]

    def splits(self) -> dict[str, str] | None:
        """episode name -> its split by info.json's splits ("START:STOP" episode ranges); None where it has none."""
        if not self.split_ranges:
            return None
        out: dict[str, str] = {}
        for name, span in self.split_ranges.items():
            if name not in SPLITS:
                raise ImportDataError(f"{self.info_path}: splits.{name}: one of {', '.join(SPLITS)}, or set `split: "
                                      "random` in the mapping")
            try:
                start, stop = (int(part) for part in str(span).split(":"))
            except ValueError:
                raise ImportDataError(f"{self.info_path}: splits.{name} {span!r}: a range of episodes, START:STOP") \
                    from None
            for index, episode in self.episodes():
                if start <= index < stop:
                    out[episode] = SPLITS[name]
        if unnamed := [episode for _, episode in self.episodes() if episode not in out]:
            raise ImportDataError(f"{self.info_path}: {unnamed[0]} is in none of its splits: write it into one, or "
                                  "set `split: random` in the mapping")
        return out

    def locate(self, index: int, key: str, kind: str) -> str:
        where = self.where[index]
        if key in where.videos:
            return f"{where.videos[key][0]}: episode {index} ({key})"
        return f"{where.data}: episode {index}: {key}"

    # --- one episode -------------------------------------------------------------------------------------

    def read(self, index: int, name: str, mapping: ImportMapping) -> Raw:
        """The arrays the mapping declares of episode ``index`` (those it has): observations of its N frames,
        per-transition columns of its first N - 1."""
        where = self.where[index]
        present = set(self._columns(where.data))
        observations = [k for keys in mapping.observations().values() for k in keys]
        per_step = list(mapping.transitions().values())
        columns = sorted({k for k in [*observations, *per_step] if k in present and k not in self.videos})
        frames = self._frames(where.data, index, columns)
        held = sorted((present | set(self.videos)) - BOOKKEEPING)
        raw = Raw(name, index, locate=lambda key, kind: self.locate(index, key, kind),
                  held={"obs": held, "step": sorted(present - BOOKKEEPING)}, names=self.names)
        for key in observations:
            if key in self.videos:
                raw.now[key] = self._video(where, index, key, frames["timestamp"])
            elif key in columns:
                raw.now[key] = self._values(frames[key], key, raw.locate(key, "obs"))
        for key in per_step:
            if key in columns:
                raw.per_step[key] = self._values(frames[key], key, raw.locate(key, "step"))[:-1]
        return raw

    def _frames(self, path: Path, index: int, columns: list[str]) -> dict[str, np.ndarray | object]:
        """Episode ``index``'s rows of the parquet ``path`` in frame order: its ``columns`` (arrow arrays) and
        its frames' timestamps (s, numpy)."""
        wanted = (path, tuple(columns))
        if self._table is None or self._table[0] != wanted:  # a v3.0 file holds many episodes: read once
            self._table = (wanted, self._parquet(path, [*FRAME_COLUMNS, *columns]))
        table = self._table[1]
        rows = table.filter(self.pa.compute.equal(table["episode_index"], index))
        if rows.num_rows == 0:
            raise ImportDataError(f"{path} holds no frame of episode {index}")
        order = rows["frame_index"].to_numpy()
        if not np.array_equal(order, np.arange(len(order))):
            raise ImportDataError(f"{path}: episode {index}'s frame_index is not 0, 1, ... {len(order) - 1} in order: "
                                  "frames are missing or out of order")
        out = {k: rows[k].combine_chunks() for k in columns}
        return out | {"timestamp": rows["timestamp"].to_numpy().astype(np.float64)}

    def _values(self, column, key: str, where: str) -> np.ndarray:
        """A column as numpy: a vector per frame [N, C] (or a number, [N]), strings [N], or images [N, H, W, 3]."""
        types = self.pa.types
        kind = column.type
        if key in self.images or types.is_struct(kind):
            return self._images(column, where)
        if types.is_string(kind) or types.is_large_string(kind):
            return np.array(column.to_pylist(), dtype=str)
        vector = types.is_list(kind) or types.is_large_list(kind) or types.is_fixed_size_list(kind)
        values = column.flatten() if vector else column
        lengths = set(self.pa.compute.list_value_length(column).to_pylist()) if vector else {1}
        numbers = types.is_integer(values.type) or types.is_floating(values.type) or types.is_boolean(values.type)
        if not numbers or column.null_count or values.null_count or len(lengths) > 1:
            why = (f"the column holds {kind}" if not numbers else "some frames hold none"
                   if column.null_count or values.null_count else "its vectors differ in length")
            raise ImportDataError(f"{where}: an import reads a number, or a vector of numbers of one length, in every "
                                  f"frame; {why}")
        out = values.to_numpy(zero_copy_only=False)
        return out.reshape(len(column), lengths.pop()) if vector else out

    def _images(self, column, where: str) -> np.ndarray:
        """The images of a column of dtype image (LeRobot's struct of bytes and path), decoded to RGB."""
        import cv2

        kind = column.type
        if not self.pa.types.is_struct(kind) or kind.get_field_index("bytes") < 0:
            raise ImportDataError(f"{where}: an image feature's column holds each frame's image bytes; it holds {kind}")
        out = []
        for t, data in enumerate(column.field("bytes").to_pylist()):
            if data is None:
                raise ImportDataError(f"{where}, frame {t}: the image is given by a path, not its bytes: an import "
                                      "reads only what the dataset's files hold")
            image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            if image is None:
                raise ImportDataError(f"{where}, frame {t}: not a PNG or JPEG image")
            out.append(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
        if len({image.shape for image in out}) > 1:
            raise ImportDataError(f"{where}: the frames' images differ in size")
        return np.stack(out)

    def _video(self, where: Where, index: int, key: str, timestamps: np.ndarray) -> np.ndarray:
        """Camera ``key``'s frames of episode ``index`` at its frames' ``timestamps``, [N, H, W, 3] RGB: the
        video's frame nearest each, which is to lie within TOLERANCE_S of it."""
        path, start = where.videos[key]
        wanted = start + timestamps
        located = self.locate(index, key, "obs")
        times, frames = [], []
        try:
            # read as MP4 alone, its data references off: FFmpeg, left to guess the format from the bytes, would
            # follow a playlist or concat list to other files, and a MOV reference to another file's samples
            with self.av.open(str(path), format="mp4", options={"enable_drefs": "0"}) as container:
                stream = container.streams.video[0]
                container.seek(max(0, math.floor(wanted.min() / stream.time_base)), stream=stream, backward=True)
                for frame in container.decode(stream):
                    if frame.time is None or frame.time < wanted.min() - TOLERANCE_S:
                        continue
                    times.append(frame.time)
                    frames.append(frame.to_ndarray(format="rgb24"))
                    if frame.time >= wanted.max() - TOLERANCE_S:
                        break
        except FileNotFoundError:
            raise ImportDataError(f"{located}: the video file is not there") from None
        except IndexError:
            raise ImportDataError(f"{located}: the file holds no video stream") from None
        except (self.av.FFmpegError, OSError, ValueError) as err:
            why = getattr(err, "strerror", None) or " ".join(str(err).split())
            raise ImportDataError(f"{located}: not a readable MP4 video ({why})") from None
        if not frames:
            raise ImportDataError(f"{located}: the video holds no frame from {wanted.min():.4f} s on")
        times = np.asarray(times)
        nearest = np.abs(wanted[:, None] - times[None, :]).argmin(1)
        if (gap := np.abs(times[nearest] - wanted)).max() > TOLERANCE_S:
            t = int(gap.argmax())
            raise ImportDataError(f"{located}, frame {t}: the video has no frame within {TOLERANCE_S} s of its "
                                  f"timestamp {timestamps[t]:.4f} s (the nearest is {times[nearest[t]] - start:.4f} s)")
        return np.stack([frames[j] for j in nearest])

    def close(self) -> None:
        self._table = None
