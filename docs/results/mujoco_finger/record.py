"""Record the MuJoCo finger of finger.xml (beside this script) as a vtp dataset, through vtp's DatasetWriter.

A robot from another physics engine, written as another lab would: three hinge joints driven by normalised
torques at 50 Hz (physics at 500 Hz), a touch sensor on each link (one normal force each, N) and a fixed 64x64
camera, pressing a free box on a plane. Each episode puts the box on either side of the finger and the joints
at random angles, then holds random torques for a few steps at a time, the base joint's leaning toward the
box. The layout holds each joint's angle (rad) and rate (rad/s), the torques (dimensionless), the touch
forces (N, never below 0), the images and their optical flow (OpenCV's Farneback); no mirror image and no
distance to the box. The same seed records the same samples.

    python docs/results/mujoco_finger/record.py --out data/mujoco_finger [--episodes 150] [--steps 50] [--seed 0]

Needs mujoco (`pip install 'vtp[mujoco]'`). The camera renders offscreen through EGL (MUJOCO_GL=egl, the
default here); where EGL is missing, MUJOCO_GL=osmesa with Debian's libosmesa6, or --no_camera records
without it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

from vtp.cli.args import ArgumentParser, integer
from vtp.core.config import ConfigError
from vtp.core.files import OutputError
from vtp.core.layout import Channels, Layout, LayoutError
from vtp.data import DatasetWriter
from vtp.data.dataset_writer import EpisodeError

MODEL = Path(__file__).with_name("finger.xml")
CONTROL_HZ = 50
IMAGE_SIZE = 64
CAMERA = "side"
BOX_SIDE = (0.05, 0.12)  # the box's centre lies this far (m) to the left or right of the finger's base
START_ANGLE = 0.6  # each joint starts at an angle drawn from +-this (rad)
HOLD_STEPS = (3, 12)  # each random torque is held for this many control steps (the upper bound excluded)
LEAN = 0.4  # the base joint's torques lean this much toward the box's side, so that the finger presses it often
START_TRIES = 1000  # starts drawn for one episode before giving up on one that does not overlap the box or floor
# what to try where a MUJOCO_GL backend cannot render: the other headless one, and the library it needs
OTHER_GL = {"egl": "try MUJOCO_GL=osmesa (Debian: apt-get install libosmesa6)",
            "osmesa": "install OSMesa (Debian: apt-get install libosmesa6), or try MUJOCO_GL=egl",
            "": "try MUJOCO_GL=egl, or MUJOCO_GL=osmesa (Debian: apt-get install libosmesa6)"}


class Finger:
    """The finger of finger.xml in MuJoCo, stepped at ``CONTROL_HZ``; with a camera, rendered offscreen."""

    def __init__(self, camera: bool = True):
        import mujoco

        self.mujoco = mujoco
        self.model = mujoco.MjModel.from_xml_path(str(MODEL))
        self.data = mujoco.MjData(self.model)
        self.substeps = round(1 / (CONTROL_HZ * self.model.opt.timestep))
        hinge = mujoco.mjtJoint.mjJNT_HINGE
        self.joints = [self.model.joint(j).name for j in range(self.model.njnt) if self.model.jnt_type[j] == hinge]
        self.box = self.model.joint("box").qposadr[0]
        self.renderer = None
        if camera:
            try:
                self.renderer = mujoco.Renderer(self.model, IMAGE_SIZE, IMAGE_SIZE)
            except Exception as err:  # no OpenGL context: what each backend raises differs
                gl = os.environ.get("MUJOCO_GL", "")
                raise ConfigError(f"MuJoCo cannot render offscreen with MUJOCO_GL={gl} ({str(err).splitlines()[0]}): "
                                  f"{OTHER_GL.get(gl, OTHER_GL[''])}, or record --no_camera") from None

    def layout(self) -> Layout:
        """What each sample of this finger holds: the joints' angles and rates, the torques, the touch forces and,
        with a camera, the image and its flow."""
        m, names = self.model, self.joints
        rates = tuple(f"{j}_rate" for j in names)
        return Layout(
            proprio=Channels((*names, *rates), ("rad",) * len(names) + ("rad/s",) * len(rates)),
            action=Channels(tuple(m.actuator(i).name for i in range(m.nu)), ("1",) * m.nu),
            force=Channels(tuple(m.sensor(i).name for i in range(m.nsensor)), ("N",) * m.nsensor,
                           low=(0.0,) * m.nsensor),  # a touch sensor reads a normal force, never below 0
            image_size=IMAGE_SIZE if self.renderer else None,
            flow=self.renderer is not None,
            commanded=tuple(range(m.nu)),  # motor i turns joint i
            robot=f"MuJoCo finger, {len(names)} joints",
        )

    def reset(self, rng: np.random.Generator) -> None:
        """The box on a random side of the finger, turned at random, and the joints at random angles at rest,
        drawn again until nothing overlaps."""
        m, d = self.model, self.data
        for _ in range(START_TRIES):
            self.mujoco.mj_resetData(m, d)
            d.qpos[:len(self.joints)] = rng.uniform(-START_ANGLE, START_ANGLE, len(self.joints))
            yaw = rng.uniform(-np.pi, np.pi)
            half = m.geom("box").size[2]
            d.qpos[self.box:self.box + 7] = [rng.choice([-1, 1]) * rng.uniform(*BOX_SIDE), 0, half,
                                             np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
            self.mujoco.mj_forward(m, d)
            if all(d.contact[i].dist > -1e-4 for i in range(d.ncon)):  # the box resting on the floor touches it
                return
        raise RuntimeError(f"no start in {START_TRIES} draws leaves the finger clear of the box and the floor")

    def observe(self) -> dict[str, np.ndarray]:
        """The present state: proprio (angles, rates), the touch forces and, with a camera, the image."""
        d, n = self.data, len(self.joints)
        out = {"proprio": np.concatenate([d.qpos[:n], d.qvel[:n]]), "force": d.sensordata.copy()}
        if self.renderer is not None:
            self.renderer.update_scene(d, camera=CAMERA)
            out["rgb"] = self.renderer.render().copy()
        return out

    def step(self, action: np.ndarray) -> None:
        """Apply the normalised torques for one control step."""
        self.data.ctrl[:] = action
        for _ in range(self.substeps):
            self.mujoco.mj_step(self.model, self.data)
        self.mujoco.mj_forward(self.model, self.data)  # the sensors of the state reached, not of the one before

    def episode(self, rng: np.random.Generator, steps: int) -> dict[str, np.ndarray]:
        """One episode: ``steps`` random held torques, the states of steps 0..steps (DatasetWriter's arrays)."""
        self.reset(rng)
        lean = np.zeros(self.model.nu)
        lean[0] = -LEAN * np.sign(self.data.qpos[self.box])  # the hinges turn about +y: a positive torque swings -x
        actions = held_torques(rng, steps, lean)
        states = [self.observe()]
        for action in actions:
            self.step(action)
            states.append(self.observe())
        return {"action": actions, **{k: np.stack([s[k] for s in states]) for k in states[0]}}


def held_torques(rng: np.random.Generator, steps: int, lean: np.ndarray) -> np.ndarray:
    """``steps`` normalised torques, each drawn uniformly in [-1, 1] plus ``lean`` (one per channel), clipped to
    [-1, 1], and held for ``HOLD_STEPS`` steps."""
    out = np.empty((steps, len(lean)))
    t = 0
    while t < steps:
        hold = rng.integers(*HOLD_STEPS)
        out[t:t + hold] = np.clip(rng.uniform(-1, 1, len(lean)) + lean, -1, 1)
        t += hold
    return out


def parse(argv: list[str] | None):
    p = ArgumentParser(prog="record.py", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="the dataset folder to write (data/mujoco_finger)")
    p.add_argument("--episodes", type=integer(min=3), default=150, help="episodes to record (%(default)s)")
    p.add_argument("--steps", type=integer(min=1), default=50, help="transitions per episode (%(default)s)")
    p.add_argument("--seed", type=integer(min=0), default=0, help="the seed of the starts, torques and split")
    p.add_argument("--shard_size", type=integer(min=1), default=1000, help="samples per shard, about (%(default)s)")
    p.add_argument("--min_shards", type=integer(min=1), default=4, help="shards per split at least (%(default)s)")
    p.add_argument("--no_camera", action="store_true", help="record without the camera (no images, no flow)")
    p.add_argument("--overwrite", action="store_true", help="replace an --out that is a vtp dataset")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    a = parse(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")  # read when mujoco is imported: headless rendering
    try:
        import mujoco
    except ImportError as err:
        print(f"record.py: error: mujoco cannot be imported ({err}): pip install 'vtp[mujoco]'", file=sys.stderr)
        return 2
    from tqdm import tqdm

    try:
        finger = Finger(camera=not a.no_camera)
        source = {"simulator": {"engine": "mujoco", "version": mujoco.__version__, "model": MODEL.name},
                  "control_hz": CONTROL_HZ, "physics_hz": round(1 / finger.model.opt.timestep),
                  "recorder": {"seed": a.seed, "episodes": a.episodes, "steps": a.steps}}
        with DatasetWriter(a.out, finger.layout(), seed=a.seed, shard_size=a.shard_size, min_shards=a.min_shards,
                           flow="farneback" if finger.renderer else "none", source=source, overwrite=a.overwrite,
                           progress=not a.quiet) as writer:
            for episode in tqdm(range(a.episodes), desc="recording", unit="episode", disable=a.quiet):
                writer.add_episode(finger.episode(np.random.default_rng([a.seed, episode]), a.steps), episode)
        manifest = writer.close()
    except (ConfigError, OutputError, LayoutError, EpisodeError) as err:
        print(f"record.py: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # the writer dropped what it had buffered
        print(f"record.py: interrupted: {a.out} left as it was", file=sys.stderr)
        return 130
    counts = ", ".join(f"{split} {manifest['splits'][split]['samples']}" for split in manifest["splits"])
    print(f"wrote {a.out}: {a.episodes} episodes of {a.steps} steps ({counts} samples; in contact: "
          f"{manifest['contact_share']:.0%}), mujoco {mujoco.__version__}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
