"""`vtp analyze latent` and `vtp analyze generative`."""

from __future__ import annotations

import sys

USAGE = """usage: vtp analyze {latent,generative} --ckpt_path CKPT [--data DIR] [--out DIR] ...

  latent       mutual information, t-SNE, PCA of the encoded and conditioned latent spaces (Table 1, Fig. 4)
  generative   sampling stability, action probes, synthetic inputs, rollouts, feature importance (Fig. 5)
"""


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0
    if argv[0] == "latent":
        from vtp.analysis.latent_report import main as latent_main

        return latent_main(argv[1:])
    if argv[0] == "generative":
        from vtp.analysis.generative_report import main as generative_main

        return generative_main(argv[1:])
    print(f"vtp analyze: unknown analysis '{argv[0]}'\n{USAGE}", file=sys.stderr)
    return 2
