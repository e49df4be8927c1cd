"""`vtp analyze latent` and `vtp analyze generative`: their options, messages and exit codes.

The analyses themselves are ``vtp.analysis.latent.analyze_checkpoint`` and ``vtp.analysis.generative_report.run``;
they return their summary or raise ``InputError``, which ends the command with one line and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

from vtp.cli.args import ArgumentParser, comma_list, integer, number

USAGE = """usage: vtp analyze {latent,generative} --ckpt_path CKPT [--data DIR] [--out DIR] ...

  latent       mutual information, t-SNE, PCA of the encoded and conditioned latent spaces (Table 1, Fig. 4)
  generative   sampling stability, action probes, synthetic inputs, rollouts, feature importance (Fig. 5)
"""


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0
    if argv[0] == "latent":
        return latent_main(argv[1:])
    if argv[0] == "generative":
        return generative_main(argv[1:])
    print(f"vtp analyze: unknown analysis '{argv[0]}'\n{USAGE}", file=sys.stderr)
    return 2


def _one_line(analysis: str, run: Callable[[], dict]) -> dict | None:
    """``run()``'s summary, or None after the one line of the InputError it raised."""
    from vtp.analysis.loading import InputError

    try:
        return run()
    except InputError as err:
        print(f"vtp analyze {analysis}: error: {err}", file=sys.stderr)
        return None


def latent_parser() -> argparse.ArgumentParser:
    """The options of `vtp analyze latent`."""
    from vtp.analysis.latent import DEFAULT_PERPLEXITIES, FORCE_SUMMARIES, PERPLEXITY_RULES

    p = ArgumentParser(
        prog="vtp analyze latent",
        description="Mutual information, t-SNE and PCA of the encoded and conditioned latent spaces (Table 1, Fig. 4).",
    )
    p.add_argument("--ckpt_path", required=True, type=Path, help="a checkpoint written by `vtp fit`")
    p.add_argument("--data", type=Path, default=None,
                   help="a `vtp data` folder (default: the one the model was trained on)")
    p.add_argument("--split", default="test", choices=["train", "val", "test"])
    p.add_argument("--out", type=Path, default=None, help="output folder (default: <run>/analysis/latent)")
    p.add_argument("--max_samples", type=integer(min=0), default=2000,
                   help="the first N samples of the split (fixed order); 0: all")
    p.add_argument("--force_summary", default="total", choices=sorted(FORCE_SUMMARIES),
                   help="force per sample: sum or max over links")
    p.add_argument("--tsne_rule", default="penalized", choices=PERPLEXITY_RULES,
                   help="perplexity choice: Cao & Wang's penalised KL, or the paper's lowest KL (drifts to the "
                        "largest)")
    p.add_argument("--perplexities", type=number(gt=0), nargs="+", default=list(DEFAULT_PERPLEXITIES),
                   help="t-SNE perplexities to sweep (those >= the number of points are dropped)")
    p.add_argument("--tsne_max_points", type=integer(min=4), default=2000, help="seeded subsample embedded by t-SNE")
    p.add_argument("--tsne_iter", type=integer(min=250), default=None,
                   help="t-SNE iterations, >= 250 (default: sklearn's 1000)")
    p.add_argument("--threads", type=integer(min=0), default=1,
                   help="BLAS/OpenMP threads of t-SNE, PCA, MI (0: no cap, all cores)")
    p.add_argument("--no_tsne", action="store_true", help="skip t-SNE: MI, PCA and Fig. 4C only")
    p.add_argument("--n_bins", type=integer(min=1), default=10, help="force bins of Fig. 4C")
    p.add_argument("--batch_size", type=integer(min=1), default=256)
    p.add_argument("--seed", type=integer(min=0), default=0)
    p.add_argument("--no_progress", action="store_true", help="no progress bars")
    return p


def latent_main(argv: list[str]) -> int:
    """`vtp analyze latent`: Table 1's cells on stdout, the figures and files in the output folder."""
    args = latent_parser().parse_args(argv)
    from vtp.analysis.latent import analyze_checkpoint, table1_markdown

    summary = _one_line("latent", lambda: analyze_checkpoint(
        args.ckpt_path, args.data, args.split, args.out, batch_size=args.batch_size,
        max_samples=args.max_samples or None, force_summary=args.force_summary, tsne_rule=args.tsne_rule,
        perplexities=args.perplexities, tsne_max_points=args.tsne_max_points, tsne_iter=args.tsne_iter,
        threads=args.threads or None, seed=args.seed, n_bins=args.n_bins, tsne=not args.no_tsne,
        progress=not args.no_progress,
    ))
    if summary is None:
        return 2
    print(table1_markdown(summary))
    print(f"wrote {summary['out']}")
    return 0


def generative_parser() -> argparse.ArgumentParser:
    """The options of `vtp analyze generative`."""
    from vtp.analysis.generative_report import PROBES

    p = ArgumentParser(prog="vtp analyze generative",
                       description="`vtp analyze generative`: every generative probe (Fig. 5) and feature "
                                   "importance, with one report.md.")
    p.add_argument("--ckpt_path", nargs="+", required=True, help="checkpoint(s); the first runs every probe")
    p.add_argument("--data", default=None,
                   help="data folder (default: the one the first checkpoint was trained on)")
    p.add_argument("--split", default="test", choices=("train", "val", "test"), help="default: test")
    p.add_argument("--out", default=None,
                   help="output folder (default: <run of the first checkpoint>/analysis/generative)")
    p.add_argument("--max_samples", type=integer(min=1), default=None, help="use the first N samples of the split")
    p.add_argument("--seed", type=integer(min=0), default=0, help="seeds every draw and permutation (default: 0)")
    p.add_argument("--horizon", type=integer(min=1), default=5, help="rollout steps K (default: 5)")
    p.add_argument("--probes", default=",".join(PROBES),
                   help=f"comma-separated subset of {','.join(PROBES)} (default: all)")
    p.add_argument("--n_latent_samples", type=comma_list(integer(min=1)), default="1,2,4,8,16,32",
                   help="n for sampling stability (default: 1,2,4,8,16,32)")
    p.add_argument("--noise_scales", type=comma_list(number(min=0)), default="0,0.1,0.5,1,2",
                   help="latent noise scales, x latent std (default: 0,0.1,0.5,1,2)")
    p.add_argument("--grid", type=integer(min=2), default=5,
                   help="points per action axis for synthetic actions (default: 5)")
    p.add_argument("--example", type=integer(min=0), default=None,
                   help="index (in the split) of the sample held in D and drawn first in C (default: the largest "
                        "force)")
    p.add_argument("--vision_feedback", default="hold", choices=("hold", "true"),
                   help="vision input in rollouts of a model without flow output: hold the first frame, or give the "
                        "true frames (default: hold)")
    p.add_argument("--max_windows", type=integer(min=1), default=None,
                   help="at most this many rollout start points, a seeded subset (default: all)")
    p.add_argument("--repeats", type=integer(min=1), default=2,
                   help="permutations per group for permutation importance (default: 2)")
    p.add_argument("--grad_samples", type=integer(min=1), default=None,
                   help="samples for gradient x input (default: all)")
    p.add_argument("--batch_size", type=integer(min=1), default=256, help="samples per forward pass (default: 256)")
    p.add_argument("--threads", type=integer(min=0), default=1,
                   help="torch CPU threads (default: 1; 0 keeps torch's default). The probes run many small "
                        "operations: on a shared CPU two threads that wait on each other are many times slower "
                        "than one")
    p.add_argument("--no_progress", action="store_true")
    return p


def _floats(text: str) -> list[float]:
    """A comma-separated option's values (``comma_list`` checked them)."""
    return [float(v) for v in text.split(",") if v.strip()]


def generative_main(argv: list[str]) -> int:
    """`vtp analyze generative`: the probes' files and report.md in the output folder, its path on stdout."""
    args = generative_parser().parse_args(argv)
    from vtp.analysis.generative_report import run

    summary = _one_line("generative", lambda: run(
        args.ckpt_path, args.data, args.split, args.out, max_samples=args.max_samples, seed=args.seed,
        horizon=args.horizon, probes=[p.strip() for p in args.probes.split(",") if p.strip()],
        n_latent_samples=[int(n) for n in _floats(args.n_latent_samples)],
        noise_scales=_floats(args.noise_scales), grid=args.grid, example=args.example,
        vision_feedback=args.vision_feedback, max_windows=args.max_windows, repeats=args.repeats,
        grad_samples=args.grad_samples, batch_size=args.batch_size, threads=args.threads,
        progress=not args.no_progress,
    ))
    if summary is None:
        return 2
    print(f"vtp analyze generative: {summary['out']}/report.md ({summary['seconds']['total']:.1f} s)")
    return 0
