"""An episode of the data scene replayed, bit for bit, and branched at each step into copies of its next interval
whose boxes start a hair apart: how much of the next force the present state decides (vtp.evaluation.force_floor).

At step t, once the arm holds its new command and before the interval's physics runs, the state is saved
(Simulation.save: PyBullet's and the joints' Dahl friction, which PyBullet does not keep); each branch restores it,
moves every box the finger does not touch by a random horizontal offset of the given size (velocities kept; an
offset that would push it into the finger or another box drawn again), runs the interval and records its mean
force; then the saved state is restored and the episode goes on as `vtp data` ran it. One branch per step runs
without an offset: it must give the recorded next force exactly, or the replay is not the dataset's physics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vtp.sim._pybullet import pb
from vtp.sim.episode import PhysicsState, Simulation


@dataclass
class EpisodeBranches:
    episode: int
    steps: np.ndarray  # [n] the steps branched
    forces: dict[float, np.ndarray]  # jitter (m) -> [n, branches, links] next force (N) of each branch
    next_force: np.ndarray  # [steps, links] the episode's own next force at every step, as `vtp data` wrote it
    unperturbed_error: float  # max |force| difference (N) of the offset-free branch from the episode's own
    kept: int  # box moves given up for want of room (jitter_boxes), over all branches


def jitter_boxes(sim: Simulation, rng: np.random.Generator, jitter: float, tries: int = 20) -> int:
    """Move each box the finger does not touch by N(0, jitter) m along x and along y, keeping its height,
    orientation and velocity; return how many boxes stayed for want of room. A touched box stays: the
    finger's shape shows where it is, and moving it would press it into the finger. An offset that would put a
    box into the finger or another box is drawn again (up to ``tries`` times, else the box stays): the branches
    are states an episode could be in, the jitter's distribution on those."""
    c, finger, stayed = sim.client, sim.robot.uid, 0
    for box in sim.boxes:
        if pb.getContactPoints(bodyA=finger, bodyB=box.uid, physicsClientId=c):
            continue
        (x, y, z), quat = pb.getBasePositionAndOrientation(box.uid, physicsClientId=c)
        linear, angular = pb.getBaseVelocity(box.uid, physicsClientId=c)
        for _ in range(tries):
            dx, dy = rng.normal(0.0, jitter, size=2)
            pb.resetBasePositionAndOrientation(box.uid, (x + dx, y + dy, z), quat, physicsClientId=c)
            if not _overlaps(sim, box.uid):
                break
        else:
            pb.resetBasePositionAndOrientation(box.uid, (x, y, z), quat, physicsClientId=c)
            stayed += 1
        pb.resetBaseVelocity(box.uid, linear, angular, physicsClientId=c)
    return stayed


def _overlaps(sim: Simulation, uid: int) -> bool:
    """Whether body ``uid`` now penetrates the finger or another box (the ground it rests on is not asked)."""
    others = [sim.robot.uid] + [b.uid for b in sim.boxes if b.uid != uid]
    return any(pb.getClosestPoints(uid, other, 0.0, physicsClientId=sim.client) for other in others)


def branch_episode(sim: Simulation, seed: int, episode: int, steps: int, jitters: list[float], branches: int,
                   every: int = 1, rng: np.random.Generator | None = None) -> EpisodeBranches:
    """Run episode (seed, episode) of ``steps`` transitions as `vtp data` does, branching every ``every``-th step
    into ``branches`` copies per jitter."""
    rng = rng if rng is not None else np.random.default_rng([seed, episode])
    interval = sim.cfg.substeps
    branched: list[int] = []
    forces: dict[float, list[np.ndarray]] = {j: [] for j in jitters}
    unperturbed: list[np.ndarray] = []
    kept = 0

    def run_interval(saved: PhysicsState, jitter: float) -> np.ndarray:
        nonlocal kept
        sim.restore(saved)
        if jitter > 0:
            kept += jitter_boxes(sim, rng, jitter)
        return sim.step_forces(interval)[0]

    def branch(t: int) -> None:
        if t % every:
            return
        saved = sim.save()
        branched.append(t)
        unperturbed.append(run_interval(saved, 0.0))
        for j in jitters:
            forces[j].append(np.stack([run_interval(saved, j) for _ in range(branches)]))
        sim.restore(saved)
        sim.forget(saved)

    recorded = {s["meta.json"]["step"]: s["next_force.npy"] for s in sim.episode(seed, episode, steps, branch=branch)}
    error = max((float(np.abs(u - recorded[t]).max()) for t, u in zip(branched, unperturbed)), default=0.0)
    return EpisodeBranches(episode, np.array(branched), {j: np.stack(v) for j, v in forces.items()},
                           np.stack([recorded[t] for t in range(steps)]), error, kept)
