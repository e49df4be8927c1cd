"""The paper's numbers and findings (Fig. 8A, Table 1), and whether a study's summary reproduces each."""

from __future__ import annotations

import math

from vtp.core.cases import CASE_LABELS
from vtp.study.summary import MI_EPS, find_cell

PAPER_LATENTS = (16, 64, 128)
PAPER_TABLE1 = {  # Table 1 of the paper: encoded MI, and the conditioned space's gain in percent
    "proprio": {"encoded": (0.32, 0.33, 0.30), "gain": (9, -3, 7)},
    "vision_prop": {"encoded": (0.17, 0.07, 0.04), "gain": (88, 285, 650)},
    "vision_prop_flow": {"encoded": (0.11, 0.04, 0.04), "gain": (91, 350, 250)},
}
NEGLIGIBLE_GAIN = 20.0  # percent: the paper calls +9 / -3 / +7 % "nearly negligible"
CAMERA_CASES = ("vision_prop", "vision_prop_flow")  # the paper's cases given the camera, compared with "proprio"


def _verdict(hits: int, total: int) -> str:
    if total == 0:
        return "Cannot tell"
    return "Reproduced" if hits == total else ("Partly reproduced" if hits else "Not reproduced")


def _seed_spread(a: dict, b: dict) -> float:
    """The combined seed spread of two cells' metric, sqrt(std_a² + std_b²) (0 with one seed each)."""
    return math.hypot(a["std"] or 0.0, b["std"] or 0.0)


def _clearly_below(a: dict, b: dict) -> bool:
    """Mean ``a`` below mean ``b`` by more than their combined seed spread (any amount with one seed each)."""
    return a["mean"] < b["mean"] - _seed_spread(a, b)


def _compare(summary, key: str, case: str, ref: str, latents) -> tuple[list[str], int, int, int]:
    """Percent differences of ``case`` against ``ref`` per latent size; how many clearly lower (beyond the
    seed spread), how many compared, how many within the spread."""
    parts, lower, total, within = [], 0, 0, 0
    for latent in latents:
        a, b = find_cell(summary, case, latent), find_cell(summary, ref, latent)
        if a is None or b is None or not a[key]["n"] or not b[key]["n"]:
            continue
        diff = 100.0 * (a[key]["mean"] - b[key]["mean"]) / b[key]["mean"]
        total += 1
        lower += _clearly_below(a[key], b[key])
        within += abs(a[key]["mean"] - b[key]["mean"]) <= _seed_spread(a[key], b[key])
        parts.append(f"{diff:+.1f}% at {latent}")
    return parts, lower, total, within


def findings(summary: list[dict]) -> tuple[list[str], list[str]]:
    """One sentence per finding of the paper (Fig. 8A, then Table 1): does this sweep reproduce it?"""
    latents = sorted({c["latent_dim"] for c in summary})
    cases = {c["case"] for c in summary}
    vision = [c for c in CAMERA_CASES if c in cases]
    fig, tab = [], []

    def spread_note(within, total):
        if not total:
            return ""
        return f" ({within} of {total} differences lie within the seed spread)" if within else ""

    for key, claim in (("test/rmse_proprio", "Vision slightly improves the proprioception prediction"),
                       ("test/rmse_force", "Vision enables a finer force estimation")):
        if "proprio" not in cases or not vision:
            fig.append(f"**{claim}.** Cannot tell: the sweep needs the only-proprioception case and a vision case.")
            continue
        for case in vision:
            parts, lower, total, within = _compare(summary, key, case, "proprio", latents)
            fig.append(f"**{claim}** ({CASE_LABELS[case]} vs only proprioception). {_verdict(lower, total)}: "
                       f"{key.removeprefix('test/')} {', '.join(parts) or 'no common latent size'}"
                       f"{spread_note(within, total)}.")
    if "proprio" in cases:
        parts, lower, total, _ = [], 0, 0, 0
        for latent in latents:
            cell = find_cell(summary, "proprio", latent)
            if cell and cell["test/rmse_proprio"]["n"] and cell["test/baseline_rmse_proprio"]["n"]:
                ours, base = cell["test/rmse_proprio"]["mean"], cell["test/baseline_rmse_proprio"]["mean"]
                total += 1
                lower += ours < base
                parts.append(f"{ours:.4g} vs {base:.4g} at {latent}")
        fig.append(f"**Proprioception is reliable without any fusion** (only-proprioception model vs the persistence "
                   f"baseline s_t+1 = s_t). {_verdict(lower, total)}: {', '.join(parts) or 'no data'}.")
    for case in vision:
        cells = [c for c in summary if c["case"] == case and c["test/rmse_force"]["n"]]
        claim = f"**A larger latent space improves force prediction, with more variance** ({CASE_LABELS[case]})."
        if len(cells) < 2:
            fig.append(f"{claim} Cannot tell: fewer than two latent sizes.")
            continue
        small, large = cells[0], cells[-1]
        improves = _clearly_below(large["test/rmse_force"], small["test/rmse_force"])
        s_small, s_large = small["test/rmse_force"]["std"], large["test/rmse_force"]["std"]
        text = (f"force RMSE {small['test/rmse_force']['mean']:.4g} at {small['latent_dim']} -> "
                f"{large['test/rmse_force']['mean']:.4g} at {large['latent_dim']}")
        if s_small is None or s_large is None:
            variance, var_text = None, "; variance: cannot tell with one seed"
        else:
            variance = s_large > s_small
            var_text = f"; std over seeds {s_small:.3g} -> {s_large:.3g}"
        verdict = ("Reproduced" if improves and variance else
                   "Partly reproduced (the improvement, not the variance)" if improves else
                   "Not reproduced (only the variance grows)" if variance else "Not reproduced")
        if variance is None:
            verdict = "Reproduced (improvement only)" if improves else "Not reproduced"
        fig.append(f"{claim} {verdict}: {text}{var_text}.")

    gains = {(c["case"], c["latent_dim"]): c["gain_of_means_percent"] for c in summary}
    if "proprio" in cases:
        values = [(latent, gains.get(("proprio", latent))) for latent in latents
                  if gains.get(("proprio", latent)) is not None]
        small = sum(abs(g) <= NEGLIGIBLE_GAIN for _, g in values)
        gains_text = ", ".join(f"{g:+.0f}% at {latent}" for latent, g in values) or "no finite gain (encoded MI ~ 0)"
        tab.append(f"**The information gain is nearly negligible with only proprioception** (paper +9/-3/+7%; we count "
                   f"|gain| <= {NEGLIGIBLE_GAIN:.0f}%). {_verdict(small, len(values))}: " + gains_text + ".")
    for case in vision:
        parts, hits, total = [], 0, 0
        for latent in latents:
            g, ref = gains.get((case, latent)), gains.get(("proprio", latent))
            if g is None or ref is None:
                continue
            total += 1
            hits += g > ref
            parts.append(f"{g:+.0f}% vs {ref:+.0f}% at {latent}")
        tab.append(f"**With vision the information gain increases notably** ({CASE_LABELS[case]} vs only "
                   f"proprioception). {_verdict(hits, total)}: {', '.join(parts) or 'no comparable finite gains'}.")
        parts, hits, total = [], 0, 0
        for latent in latents:
            a, b = find_cell(summary, case, latent), find_cell(summary, "proprio", latent)
            if a is None or b is None or a["mi_encoded"]["mean"] is None or b["mi_encoded"]["mean"] is None:
                continue
            total += 1
            hits += _clearly_below(a["mi_encoded"], b["mi_encoded"])
            parts.append(f"{a['mi_encoded']['mean']:.3f} vs {b['mi_encoded']['mean']:.3f} at {latent}")
        enc = [(c["latent_dim"], c["mi_encoded"]) for c in summary
               if c["case"] == case and c["mi_encoded"]["mean"] is not None]
        claim = (f"**With vision the encoded space holds less force topology, the less the larger it is** "
                 f"({CASE_LABELS[case]}; paper 0.17/0.07/0.04 and 0.11/0.04/0.04 vs 0.32/0.33/0.30).")
        if all(c["mi_encoded"]["mean"] is None or c["mi_encoded"]["mean"] <= MI_EPS for c in summary):
            tab.append(f"{claim} Cannot tell: the encoded MI estimate is 0 everywhere (too few test samples?).")
            continue
        falls = len(enc) >= 2 and _clearly_below(enc[-1][1], enc[0][1])
        trend = (f"; it {'falls' if falls else 'does not fall beyond the seed spread'} from {enc[0][1]['mean']:.3f} at "
                 f"{enc[0][0]} to {enc[-1][1]['mean']:.3f} at {enc[-1][0]}" if len(enc) >= 2
                 else "; the trend needs two latent sizes or more")
        verdict = _verdict(hits + falls, total + (len(enc) >= 2))
        tab.append(f"{claim} {verdict}: encoded MI {', '.join(parts) or 'not comparable'}{trend}.")
    return fig, tab
