"""The planners' models: what candidate action sequences lead to, from the state now.

Both answer ``rollout(reading, actions [N, H, 3]) -> Outcome`` (predicted proprioception and per-link force
after each of the H steps, each link's probability of contact where the model tells it, and the standard
deviation of each link's force where it has a variance head), the actions already as executed (within the
arm's limits, ``Scene.clip``).

- ``LearnedModel``: a checkpoint's feedback rollouts (vtp.analysis.rollouts, Fig. 5E), all N candidates
  as one batch per step, in standardised units: predicted proprioception is fed back, velocity is its
  predicted change, vision is held (its code computed once per reading) or, for a model with a flow output and
  ``vision_feedback="warp"``, warped by the predicted flow. Force is the predicted mean over the next 0.1 s.
  Of the optional fields, it computes those named in ``reads`` (the task's ``reads``; each costs a head's
  pass per candidate and step): ``contact``, a contact head's probabilities; ``force_std``, what a variance
  head expects the force prediction to be off by at that step (the tasks then score the expected cost under
  it: vtp.control.tasks); ``distance``, each link's distance to the nearest box after each step: a
  next-distance head's on the step's conditioned latent where the checkpoint has one (foreseen from the state
  before and the action), else a distance head's on the encoded latent of each step's predicted state (which
  reads a contact off the finger's bend, and a predicted finger has not bent: docs/results/control/foresight).
  A field whose head the checkpoint lacks stays None, except ``distance``, which the tasks read only when asked
  to.
- ``OffsetCorrected``: a model with offset-free correction (a constant output disturbance, as offset-free
  MPC estimates it: Muske & Badgwell 2002, Pannocchia & Rawlings 2003): each step, the per-link force the
  wrapped model predicted for the step just executed is compared with the force measured, and that residual
  is added to every force it predicts next. The model then predicts the change from a force the loop has
  measured, not the force from scratch, so the planner cannot steer into a contact the model under-predicts
  for long.
- ``Ensemble``: several learned models as one (PETS, Chua et al. 2018): every candidate is rolled out
  by each member, the outcome holds the members as a leading dimension, the task's cost is computed for each
  and the planner averages it. An action is then good only where the members agree that it is: where the
  data left them apart, the planner's search for low predicted cost cannot exploit one model's error.
- ``SimulatorModel``: the privileged model, the simulator itself: each candidate is played in the same
  PyBullet world from a saved state, which is restored after each, as the scene steps (the same physics);
  its contact is 1 where a link's force is above the contact threshold, else 0.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch
from torch import Tensor

from vtp.control.config import ControlError
from vtp.control.scene import Reading, Scene
from vtp.core.modalities import IMAGE, MODALITIES
from vtp.core.schema import CONTACT_THRESHOLD_N
from vtp.model.blocks import inference_copy


@dataclass
class Outcome:
    """What H steps of N candidates lead to; an ensemble's outcome has its M members first: [M, N, H, ...]."""

    # P proprio channels and L links: the default finger's 23 and 20 (vtp.sim.layout.FINGER)
    proprio: Tensor  # [N, H, P] rad and m
    force: Tensor  # [N, H, L] N, >= 0
    contact: Tensor | None = None  # [N, H, L] each link's probability of contact; None: the model has no head
    force_std: Tensor | None = None  # [N, H, L] N, the force's predicted standard deviation; None: no variance head
    distance: Tensor | None = None  # [N, H, L] m, each link's predicted distance to the nearest box; None: not asked

    def mean_force(self) -> Tensor:
        """[N, H, L]: the force, averaged over an ensemble's members."""
        return _members_mean(self.force)

    def mean_distance(self) -> Tensor | None:
        """[N, H, L]: the predicted distance, averaged over an ensemble's members; None where not asked."""
        return None if self.distance is None else _members_mean(self.distance)

    def total_std(self) -> Tensor | None:
        """[N, H, L]: the force's standard deviation, over an ensemble's members by the law of total variance
        (their mean variance plus the variance of their means); None without a variance head."""
        if self.force_std is None:
            return None
        if self.force.dim() < 4:
            return self.force_std
        return (self.force_std.square().mean(0) + self.force.var(0, unbiased=False)).sqrt()


def _members_mean(field: Tensor) -> Tensor:
    """An outcome field [N, H, L], or an ensemble's [M, N, H, L] averaged over its members."""
    return field.mean(0) if field.dim() == 4 else field


OPTIONAL_FIELDS = frozenset({"contact", "force_std", "distance"})  # the Outcome fields a model computes when asked


class LearnedModel:
    name = "learned"

    def __init__(self, predictor, vision_feedback: str = "hold", reads=("contact", "force_std"), packed: bool = True):
        self.predictor = predictor
        # the same function, its linear layers faster (vtp.model.blocks.PackedLinear); packed False: the
        # checkpoint's own modules (benchmarks/bench_control.py's reference)
        self.cvae = inference_copy(predictor.graph.cvae) if packed else predictor.graph.cvae.eval()
        self.norm = predictor.graph.normalization()
        self.inputs, self.outputs = list(self.cvae.inputs), list(self.cvae.outputs)
        missing = {"proprio", "force"} - set(self.outputs)
        if missing:
            raise ControlError(f"the planner reads predicted proprio and force; this model predicts {self.outputs}")
        read = {f.name for f in fields(Reading)}  # an input is the scene's reading of its argument's name (rgb, ...)
        if unknown := {m for m in self.inputs if MODALITIES[m].argument_name not in read}:
            raise ControlError(f"the scene cannot give the model's inputs {sorted(unknown)}")
        if vision_feedback not in ("hold", "warp"):
            raise ControlError(f"vision_feedback must be 'hold' or 'warp', got {vision_feedback!r}")
        if vision_feedback == "warp" and "flow" not in self.outputs:
            raise ControlError("vision_feedback 'warp' needs a model that predicts flow")
        if unknown := set(reads) - OPTIONAL_FIELDS:
            raise ControlError(f"no outcome field {sorted(unknown)}; the optional ones: "
                               f"{', '.join(sorted(OPTIONAL_FIELDS))}")
        if "distance" in reads and not self.cvae.predicts_distance:
            raise ControlError("the task scores each link's predicted distance to the boxes: this model has no "
                               "distance head (vtp fit ... --model.init_args.network.heads.next_distance_weight 30)")
        self.contact_head = self.cvae.contact_head if "contact" in reads else None
        self.variance = self.cvae.variance_head is not None and "force_std" in reads
        self.next_distance = self.cvae.next_distance_head if "distance" in reads else None
        self.distance = "distance" in reads and self.next_distance is None  # the state's head, on encoded latents
        self.needs_rgb = any(MODALITIES[m].kind == IMAGE for m in self.inputs)
        self.warp = self.needs_rgb and vision_feedback == "warp"
        self._started = None  # (reading, what _start computed of it)

    def _state(self, reading: Reading) -> dict[str, Tensor]:
        """The reading as a standardised batch of one, as the data module hands it to the model."""
        raw = {}
        for m in self.inputs:
            value = getattr(reading, MODALITIES[m].argument_name)
            if value is None:
                raise ControlError("this model sees the camera: the scene must render (Scene(render=True))")
            raw[m] = torch.from_numpy(np.ascontiguousarray(value))[None]
        return self.norm.standardize_batch(raw)

    def _mu(self, state: dict[str, Tensor], fixed: dict[str, Tensor], n: int) -> Tensor:
        """The encoded latent's mean, as PerceptionCVAE.encode, with the codes in ``fixed`` reused."""
        codes = [fixed[m].expand(n, -1) if m in fixed else self.cvae.encoders[m](state[m]) for m in self.inputs]
        return self.cvae.fusion(torch.cat(codes, dim=-1)).chunk(2, dim=-1)[0]

    def _start(self, reading: Reading) -> tuple[dict[str, Tensor], dict[str, Tensor], Tensor]:
        """The reading's standardised state, the codes held for every candidate and step (a held frame's) and
        its encoded latent [1, latent]: computed once per reading, as the planner rolls out from the same
        reading in each of its iterations."""
        if self._started is None or self._started[0] is not reading:
            state, fixed = self._state(reading), {}
            if self.needs_rgb and not self.warp:
                fixed["vision"] = self.cvae.encoders["vision"](state["vision"])
            self._started = (reading, state, fixed, self._mu(state, fixed, 1))
        return self._started[1:]

    @torch.inference_mode()
    def rollout(self, reading: Reading, actions: Tensor) -> Outcome:
        n, horizon = actions.shape[:2]
        state, fixed, mu = self._start(reading)
        action = self.norm.standardize("action", actions.float())
        proprio, force, contact, logvar, distance = [], [], [], [], []
        head = self.contact_head
        for k in range(horizon):
            if k == 0:  # every candidate starts from the same state
                mu = mu.expand(n, -1)
                state = {m: v.expand(n, *v.shape[1:]) for m, v in state.items()}
            else:
                mu = self._mu(state, fixed, n)
                if self.distance:  # the state the last step led to
                    distance.append(self._distance(mu))
            c = self.cvae.condition(mu, action[:, k])
            if self.next_distance is not None:
                distance.append(self.norm.distance_m(self.next_distance(c)))
            pred = self.cvae.decode(c, state)
            proprio.append(pred["proprio"])
            force.append(pred["force"])
            if head is not None:
                contact.append(torch.sigmoid(head(c)))
            if self.variance:
                logvar.append(self.cvae.force_logvar(c))
            if k + 1 < horizon or self.distance:
                state = self._feedback(state, pred)
        if self.distance:
            distance.append(self._distance(self._mu(state, fixed, n)))
        std = self.norm.std_from_logvar("force", torch.stack(logvar, 1)) if logvar else None
        return Outcome(self.norm.destandardize("proprio", torch.stack(proprio, 1)),
                       self.norm.destandardize("force", torch.stack(force, 1)).clamp_min(0.0),
                       torch.stack(contact, 1) if contact else None, std,
                       torch.stack(distance, 1) if distance else None)

    def _distance(self, mu: Tensor) -> Tensor:
        """[N, L] m: the distance head on encoded latents."""
        return self.norm.distance_m(self.cvae.distance_head(mu))

    def _feedback(self, state: dict[str, Tensor], pred: dict[str, Tensor]) -> dict[str, Tensor]:
        """The next step's inputs, as vtp.analysis.rollouts.rollout_predictions feeds them back."""
        nxt = {}
        for m in self.inputs:
            if m in pred:
                nxt[m] = pred[m]
            elif (source := MODALITIES[m].source) is not None:  # standardised alike: the change of the source's
                nxt[m] = pred[source] - state[source]
            elif MODALITIES[m].kind == IMAGE and self.warp:
                nxt[m] = warp_frames(self.norm, state[m], pred["flow"])
            else:
                nxt[m] = state[m]
        return nxt


class OffsetCorrected:
    """``model`` with its last one-step force residual added to its predictions (see the module's docstring);
    ``gain`` in (0, 1] filters the residual (1: the last one alone)."""

    def __init__(self, model, gain: float = 1.0):
        self.model, self.gain = model, gain
        self.name = model.name
        self.reset()

    def reset(self) -> None:
        """A new episode: nothing measured yet."""
        self.previous: Reading | None = None
        self.current: Reading | None = None
        self.offset: Tensor | None = None

    def _observe(self, reading: Reading) -> None:
        """Update the offset once per new reading (the planner rolls out from the same one several times)."""
        if reading is self.current:
            return
        self.previous, self.current = self.current, reading
        if self.previous is None:
            return
        executed = torch.as_tensor(reading.command - self.previous.command)[None, None]
        predicted = self.model.rollout(self.previous, executed).mean_force()[0, 0]
        residual = torch.as_tensor(reading.force, dtype=predicted.dtype) - predicted
        self.offset = residual if self.offset is None else self.offset + self.gain * (residual - self.offset)

    def rollout(self, reading: Reading, actions: Tensor) -> Outcome:
        self._observe(reading)
        out = self.model.rollout(reading, actions)
        if self.offset is not None:
            out.force = (out.force + self.offset).clamp_min(0.0)
        return out


class Ensemble:
    """Learned models rolled out together (see the module's docstring); ``members`` answer ``rollout``."""

    name = "learned"

    def __init__(self, members: list):
        if len(members) < 2:
            raise ControlError("an ensemble needs at least two checkpoints")
        self.members = members

    def rollout(self, reading: Reading, actions: Tensor) -> Outcome:
        outs = [m.rollout(reading, actions) for m in self.members]

        def stacked(field: str) -> Tensor | None:
            parts = [getattr(o, field) for o in outs]
            return torch.stack(parts) if all(p is not None for p in parts) else None

        return Outcome(stacked("proprio"), stacked("force"), stacked("contact"), stacked("force_std"),
                       stacked("distance"))


def warp_frames(norm, vision: Tensor, flow: Tensor) -> Tensor:
    """Standardised frames [N, 3, H, W] forward-warped by standardised flow [N, 2, H, W]."""
    from vtp.sim.flow import forward_warp

    img = norm.destandardize("vision", vision).permute(0, 2, 3, 1).numpy()
    px = norm.destandardize("flow", flow).permute(0, 2, 3, 1).numpy()
    warped = np.stack([np.clip(forward_warp(i, f), 0.0, 1.0) for i, f in zip(img, px)])
    return norm.standardize("vision", torch.from_numpy(warped).reshape(img.shape).permute(0, 3, 1, 2))


class SimulatorModel:
    """The simulator as the planner's model (privileged: it knows the boxes and the physics exactly)."""

    name = "privileged"

    def __init__(self, scene: Scene):
        self.scene = scene

    def rollout(self, reading: Reading, actions: Tensor) -> Outcome:
        scene = self.scene
        acts = actions.double().numpy()
        n, horizon = acts.shape[:2]
        dims = scene.layout.dims
        proprio = np.zeros((n, horizon, dims["proprio"]), np.float32)
        force = np.zeros((n, horizon, dims["force"]), np.float32)
        snap = scene.save()
        try:
            for i in range(n):
                scene.restore(snap)
                for k in range(horizon):
                    r = scene.step(acts[i, k], render=False)
                    proprio[i, k], force[i, k] = r.proprio, r.force
        finally:
            scene.restore(snap)
            scene.forget(snap)
        return Outcome(torch.from_numpy(proprio), torch.from_numpy(force),
                       torch.from_numpy((force > CONTACT_THRESHOLD_N).astype(np.float32)))
