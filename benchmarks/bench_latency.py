"""Prediction latency of one sample on one CPU thread (eval mode), and batched predictions per second.

Reference: the paper reports 78 ms per prediction (laptop, RTX 3060). Target (issue #3): under 2 ms for
vision_prop, judged on the best of 5 rounds (each round's figure is its median call).

    python benchmarks/bench_latency.py [--repeats 300] [--batch 256]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from vtp.cases import CASES
from vtp.model.module import PerceptionModule

PAPER_MS = 78.0
TARGET_MS = 2.0


def batch_of(n: int) -> dict:
    return {"vision": torch.randn(n, 3, 64, 64), "proprio": torch.randn(n, 23), "force": torch.randn(n, 20),
            "action": torch.randn(n, 3)}


@torch.inference_mode()
def per_call_seconds(model: PerceptionModule, batch: dict, repeats: int, rounds: int = 5) -> tuple[float, float]:
    """Median seconds per call in each of ``rounds`` rounds: the best round and the median round.

    The best round is what the code costs (as timeit advises: noise only ever adds time); on a shared
    machine the median round also holds the other tenants' load.
    """
    for _ in range(10):
        model.predict_step(batch, 0)
    medians = []
    for _ in range(rounds):
        times = []
        for _ in range(max(1, repeats // rounds)):
            start = time.perf_counter()
            model.predict_step(batch, 0)
            times.append(time.perf_counter() - start)
        medians.append(statistics.median(times))
    return min(medians), statistics.median(medians)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=300)
    p.add_argument("--batch", type=int, default=256)
    a = p.parse_args()
    torch.set_num_threads(1)
    print(f"one CPU thread, eval mode, latent 64; paper: {PAPER_MS:g} ms per prediction")
    for name, (inputs, outputs) in CASES.items():
        model = PerceptionModule(inputs=list(inputs), outputs=list(outputs)).eval()
        best, typical = (t * 1e3 for t in per_call_seconds(model, batch_of(1), a.repeats))
        batched = a.batch / per_call_seconds(model, batch_of(a.batch), max(5, a.repeats // 30))[0]
        flag = f"target < {TARGET_MS:g} ms: {'met' if best < TARGET_MS else 'MISSED'}" if name == "vision_prop" else ""
        print(f"{name:17s} {best:6.2f} ms/sample, median round {typical:5.2f} ({PAPER_MS / best:4.0f}x faster than "
              f"the paper) | {batched:8.0f} samples/s at batch {a.batch}  {flag}")

if __name__ == "__main__":
    main()
