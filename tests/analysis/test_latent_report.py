"""`vtp analyze latent` and the latent passes of vtp.analysis.loading on a real checkpoint (tiny data); the same
figures during a fit: tests/training/test_latent_callback.py."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from vtp.analysis.latent import FIGURE_FILES, analyze_latent, default_out_dir
from vtp.analysis.loading import (
    PHYSICAL_KEYS,
    MissingForce,
    analysis_keys,
    collect_latents,
    load_datamodule,
    ordered_batches,
)
from vtp.cli import main
from vtp.inference.loading import load_model

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TINY_VAL, TINY_TEST, TINY_LATENT = 12, 12, 8  # tests/conf: 6 episodes x 12 steps, latent_dim 8


def finite(x) -> bool:
    return x is not None and math.isfinite(x)


def test_ordered_batches_are_a_fixed_prefix_and_need_force(tiny_checkpoint):
    model, dm = load_model(tiny_checkpoint), load_datamodule(tiny_checkpoint, batch_size=5)
    keys = analysis_keys(model)
    assert "force" in keys and "vision" in keys and "next_force" not in keys

    def ids(max_samples):
        return [(int(e), int(s)) for b in ordered_batches(dm, "val", keys, batch_size=5, max_samples=max_samples)
                for e, s in zip(b["episode"], b["step"])]

    everything = ids(None)
    assert len(everything) == TINY_VAL and ids(7) == everything[:7] and ids(None) == everything
    latents = collect_latents(model, ordered_batches(dm, "val", keys, batch_size=5, max_samples=7))
    assert latents.encoded.shape == latents.conditioned.shape == (7, TINY_LATENT) and latents.force.shape == (7, 20)
    assert model.training is False
    # the force as the shards hold it, in N, exactly: not standardised and restored
    stored = collect_latents(model, ordered_batches(dm, "val", keys, batch_size=5, max_samples=7, stored=PHYSICAL_KEYS))
    np.testing.assert_array_equal(stored.force, dm.held("val")["force"][:7].numpy())
    np.testing.assert_allclose(stored.force, latents.force, atol=1e-5)
    no_force = ({k: v for k, v in b.items() if k != "force"} for b in ordered_batches(dm, "val", keys, max_samples=4))
    with pytest.raises(MissingForce):
        collect_latents(model, no_force)


def test_analyze_latent_function_gives_mi_without_writing(tiny_checkpoint):
    model, dm = load_model(tiny_checkpoint), load_datamodule(tiny_checkpoint)
    summary = analyze_latent(model, dm, "val", None, tsne=False, progress=False)
    assert summary["n_samples"] == TINY_VAL and summary["tsne"] is None
    assert finite(summary["mi_encoded"]) and finite(summary["mi_conditioned"])
    assert summary["hparams"] == {"inputs": ["vision", "proprio"], "outputs": ["proprio", "force"],
                                  "latent_dim": TINY_LATENT}


def test_vtp_analyze_latent_writes_figures_json_and_table(tiny_checkpoint, tmp_path):
    out = tmp_path / "latent"
    assert main(["analyze", "latent", "--ckpt_path", str(tiny_checkpoint), "--out", str(out),
                 "--perplexities", "2", "5", "30", "--no_progress"]) == 0
    for name in ("fig4a_encoded_tsne.png", "fig4b_conditioned_tsne.png", "fig4c_distance_force.png",
                 "pca_spectrum.png", "tsne_sweep.png", *FIGURE_FILES.values()):
        assert (out / name).read_bytes().startswith(PNG_MAGIC), name

    summary = json.loads((out / "latent.json").read_text())
    for key in ("checkpoint", "split", "hparams", "n_samples", "force_summary", "mi", "mi_encoded", "mi_conditioned",
                "gain_percent", "tsne", "tsne_settings", "chosen_perplexity", "pca", "distance_force"):
        assert key in summary, key
    assert summary["checkpoint"] == str(tiny_checkpoint) and summary["split"] == "test"
    assert summary["n_samples"] == TINY_TEST and summary["force_summary"] == "total_force_N"
    assert summary["hparams"]["latent_dim"] == TINY_LATENT
    assert finite(summary["mi_encoded"]) and finite(summary["mi_conditioned"])
    assert summary["gain_percent"] is None or finite(summary["gain_percent"])
    assert summary["tsne_settings"]["rule"] == "penalized"
    for space in ("encoded", "conditioned"):
        sweep = summary["tsne"][space]
        assert [r["perplexity"] for r in sweep["records"]] == [2.0, 5.0] and sweep["dropped_perplexities"] == [30.0]
        assert all(finite(r["kl_divergence"]) and finite(r["criterion"]) for r in sweep["records"])
        assert summary["chosen_perplexity"][space] in (2.0, 5.0) and sweep["rule"] == "penalized"
        ratios = summary["pca"][space]["explained_variance_ratio"]
        assert len(ratios) == TINY_LATENT and all(finite(r) for r in ratios)
        bins = summary["distance_force"][space]
        assert sum(bins["count"]) == TINY_TEST and finite(bins["distance_scale"])

    table = (out / "table1.md").read_text()
    assert "| with vision as input |" in table and "| encoded |" in table and "| conditioned |" in table
    assert f"latent space dimension {TINY_LATENT}" in table
    arrays = np.load(out / "latents.npz")
    assert arrays["encoded"].shape == (TINY_TEST, TINY_LATENT) and arrays["tsne_encoded"].shape == (TINY_TEST, 2)


def test_the_sweeps_mi_is_vtp_analyze_latents_mi(tiny_checkpoint, tmp_path):
    """One data pass (vtp.analysis.loading): a sweep trial's Table 1 cells equal `vtp analyze latent`'s."""
    from vtp.study.trial import latent_mi

    out = tmp_path / "latent"
    assert main(["analyze", "latent", "--ckpt_path", str(tiny_checkpoint), "--out", str(out), "--no_tsne",
                 "--max_samples", "10", "--no_progress"]) == 0
    cli = json.loads((out / "latent.json").read_text())
    sweep = latent_mi(tiny_checkpoint, split="test", max_samples=10, force_summary="total", seed=0)
    assert cli["n_samples"] == sweep["n_samples"] > 3
    for key in ("mi_encoded", "mi_conditioned", "gain_percent"):
        assert sweep[key] == cli[key], key
    assert latent_mi(tiny_checkpoint, max_samples=10, force="next_force")["n_samples"] == sweep["n_samples"]


def test_vtp_analyze_latent_errors_and_default_out(tmp_path, capsys):
    assert main(["analyze", "latent", "--ckpt_path", str(tmp_path / "missing.ckpt")]) == 2
    assert "checkpoint" in capsys.readouterr().err
    ckpt = tmp_path / "run" / "checkpoints" / "last.ckpt"
    ckpt.parent.mkdir(parents=True)
    torch.save({}, ckpt)
    assert main(["analyze", "latent", "--ckpt_path", str(ckpt), "--data", str(tmp_path / "nodata")]) == 2
    assert "not a `vtp data` folder" in capsys.readouterr().err
    assert default_out_dir(ckpt) == (tmp_path / "run" / "analysis" / "latent").resolve()
    assert default_out_dir(Path(tmp_path / "x.ckpt")) == (tmp_path / "analysis" / "latent").resolve()
