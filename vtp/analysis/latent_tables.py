"""`vtp analyze latent`'s latent.json and table1.md (this model's cells of the paper's Table 1), from its results."""

from __future__ import annotations

import numpy as np

from vtp.analysis.latent import jsonable
from vtp.core.cases import modality_label
from vtp.core.schema import CONTACT_THRESHOLD_N


def results_json(results: dict) -> dict:
    """The JSON part of ``latent_results`` (t-SNE embeddings and per-sample arrays left out)."""
    tsne = None
    if results["tsne"] is not None:
        tsne = {s: {k: v for k, v in r.to_dict().items() if k not in ("embedding", "indices")}
                for s, r in results["tsne"].items()}
    contact = np.asarray(results["contact"])
    return jsonable({
        "n_samples": results["n_samples"],
        "force_summary": results["force_summary"],
        "mi": results["mi"],
        "mi_encoded": results["mi"]["mi_encoded"],
        "mi_conditioned": results["mi"]["mi_conditioned"],
        "gain_percent": results["mi"]["gain_percent"],
        "force": {"mean": float(np.mean(results["force_values"])), "max": float(np.max(results["force_values"])),
                  "contact_fraction": float(contact.mean()), "contact_threshold_N": CONTACT_THRESHOLD_N},
        "tsne_settings": results["tsne_settings"],
        "tsne": tsne,
        "chosen_perplexity": None if tsne is None else {s: r["perplexity"] for s, r in tsne.items()},
        "pca": results["pca"],
        "distance_force": {s: b.to_dict() for s, b in results["distance_force"].items()},
    })


def format_gain(mi: dict) -> str:
    """The conditioned space's cell of Table 1: its gain over the encoded MI, or, where the encoded MI is 0 (the
    estimator clips it there) and a gain relative to it is undefined, the conditioned MI itself and why."""
    if mi["gain_percent"] is None:
        return f"undefined: encoded MI 0, conditioned MI {mi['mi_conditioned']:.2f}"
    return f"{mi['gain_percent']:+.0f}%"


def table1_markdown(summary: dict) -> str:
    """This model's two cells of Table 1: encoded MI (nats) and the conditioned space as a gain in percent."""
    hp = summary.get("hparams") or {}
    dim = hp.get("latent_dim", "?")
    label = modality_label(hp.get("inputs", []), hp.get("outputs", []))
    mi = summary["mi"]
    return "\n".join([
        f"Mutual information (nats) between the distance from the latent centroid and the {summary['force_summary']}"
        f" ({summary.get('split', '?')} split, {summary['n_samples']} samples); the conditioned space as the gain"
        " over the encoded one.",
        "",
        f"| input modalities | latent space dimension {dim} | latent space |",
        "| --- | --- | --- |",
        f"| {label} | {mi['mi_encoded']:.2f} | encoded |",
        f"|  | {format_gain(mi)} | conditioned |",
        "",
        f"mi_conditioned = {mi['mi_conditioned']:.4f}, mi_encoded = {mi['mi_encoded']:.4f}"
        + (f"; checkpoint: {summary['checkpoint']}" if summary.get("checkpoint") else ""),
        "",
    ])
