"""Running sums of a split's samples, mergeable across shards: the standardisation statistics.

Each modality with statistics of its own (vtp.core.modalities: ``own_stats``) is summed from its file, after its
fixed scale (the camera's /255). A spec's ``zero_centred`` modality (flow, force: zero means "no motion", "no
contact") is scaled, not shifted; a ``pooled`` one shares one scale over its channels (force: a per-link std
would blow up the rare contact of a link that seldom touches anything).
"""

from __future__ import annotations

import numpy as np

from vtp.core.modalities import SPECS
from vtp.core.schema import CONTACT_THRESHOLD_N

# scalar counters beside the moment sums
PARTNER_FIELDS = ("force_total", "object_force_total", "object_contacts", "object_onsets")


class SampleStats:
    """Per-channel sum and sum of squares of every modality, plus the contact counts.

    The contact partner (schema 2): ``force_total`` and ``object_force_total`` sum the force and its part
    from the boxes over all links and samples (N, at t); ``object_contacts`` counts the samples where some
    link's object force exceeds CONTACT_THRESHOLD_N at t, and ``object_onsets`` those with no such link at t
    but some at t+1.
    """

    def __init__(self):
        self.count = 0
        self.contacts = 0
        self.force_total = 0.0
        self.object_force_total = 0.0
        self.object_contacts = 0
        self.object_onsets = 0
        self.sums: dict[str, np.ndarray] = {}
        self.squares: dict[str, np.ndarray] = {}
        self.rows: dict[str, int] = {}  # values summed per channel (pixels for images)

    def _add(self, name: str, x: np.ndarray) -> None:
        x = x.astype(np.float64).reshape(-1, x.shape[-1])
        self.sums[name] = self.sums.get(name, 0) + x.sum(0)
        self.squares[name] = self.squares.get(name, 0) + (x**2).sum(0)
        self.rows[name] = self.rows.get(name, 0) + len(x)

    def add(self, sample: dict) -> None:
        """Count one sample (a dict of the shards' files): the modalities it holds, each optional but proprio
        and the action."""
        self.count += 1
        for spec in (s for s in SPECS.values() if s.contact):
            if spec.file in sample:
                self.contacts += int(sample[spec.file].sum() > CONTACT_THRESHOLD_N)
                self.force_total += float(sample[spec.file].astype(np.float64).sum())
            now, nxt = (f"{key}.npy" for key in spec.partners)  # the objects' part of it, at t and t+1
            if now in sample:
                touching = bool((sample[now] > CONTACT_THRESHOLD_N).any())
                self.object_force_total += float(sample[now].astype(np.float64).sum())
                self.object_contacts += int(touching)
                self.object_onsets += int(not touching and (sample[nxt] > CONTACT_THRESHOLD_N).any())
        for spec in (s for s in SPECS.values() if s.own_stats):
            if (file := spec.file or spec.next_file) in sample:
                x = sample[file]
                self._add(spec.name, x / spec.pixel_scale if spec.pixel_scale != 1.0 else x)

    def pixels(self, name: str) -> int:
        """The values each channel of ``name`` summed: one per sample for vectors, one per pixel for images."""
        return self.rows.get(name, 0)

    def to_dict(self) -> dict:
        return {
            "count": self.count, "contacts": self.contacts,
            **{k: getattr(self, k) for k in PARTNER_FIELDS},
            "sums": {k: v.tolist() for k, v in self.sums.items()},
            "squares": {k: v.tolist() for k, v in self.squares.items()},
            "rows": dict(self.rows),
        }

    @classmethod
    def merge(cls, parts: list[dict]) -> SampleStats:
        total = cls()
        for part in parts:
            total.count += part["count"]
            total.contacts += part["contacts"]
            for k in PARTNER_FIELDS:
                setattr(total, k, getattr(total, k) + part[k])
            for k in part["sums"]:
                total.sums[k] = total.sums.get(k, 0) + np.array(part["sums"][k])
                total.squares[k] = total.squares.get(k, 0) + np.array(part["squares"][k])
                total.rows[k] = total.rows.get(k, 0) + part["rows"][k]
        return total

    def shares(self) -> dict:
        """The contact partner's shares, each in [0, 1]: of the force (sum of object force / sum of total
        force), of the samples in contact with a box, and of the samples that are object-contact onsets."""
        n = max(self.count, 1)
        return {
            "object_force_share": self.object_force_total / self.force_total if self.force_total > 0 else 0.0,
            "object_contact_share": self.object_contacts / n,
            "object_onset_share": self.object_onsets / n,
        }

    def summary(self) -> dict:
        """What dataset.json says of a split (or of them all): its samples, the share in contact, and the contact
        partner's shares."""
        return {"samples": self.count, "contact_share": self.contacts / max(self.count, 1), **self.shares()}

    def mean_std(self) -> dict:
        out = {}
        for k in self.sums:
            n = self.pixels(k)
            mean = self.sums[k] / n
            std = np.sqrt(np.maximum(self.squares[k] / n - mean**2, 0))
            spec = SPECS.get(k)
            if spec is not None and spec.zero_centred:
                mean, std = np.zeros_like(mean), np.sqrt(self.squares[k] / n)
            if spec is not None and spec.pooled:
                std = np.full_like(std, np.sqrt(self.squares[k].sum() / (n * len(std))))
            out[k] = {"mean": mean.tolist(), "std": std.tolist()}
        return out
