"""Prediction latency of one sample on one CPU thread (eval mode), batched predictions per second, and the
exported ONNX file on ONNX Runtime beside PyTorch eager.

Reference: the paper reports 78 ms per prediction (laptop, RTX 3060). Targets (issue #3): under 2 ms for
vision_prop in PyTorch, and at most 1 ms for its `vtp export` ONNX file on ONNX Runtime (batch 1, one
intra-op thread); each judged on the best of 5 rounds (each round's figure is its median call). ONNX
Runtime is measured against PyTorch eager running the same computation (vtp.Predictor's graph: inputs in
physical units, the statistics folded in, mean latent), in the same run.

    python benchmarks/bench_latency.py [--repeats 300] [--batch 256]
    python benchmarks/bench_latency.py --smoke   # tiny sizes, one round: that it runs
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Callable
from pathlib import Path

import torch
from timing import round_medians

from vtp.core.cases import CASES
from vtp.inference.export import export_onnx, onnx_session
from vtp.inference.predictor import Predictor
from vtp.model.cvae import CVAEConfig
from vtp.model.module import PerceptionModule
from vtp.sim.layout import FINGER

PAPER_MS = 78.0
TARGET_MS = 2.0
ONNX_TARGET_MS = 1.0
ROUNDS, WARMUP = 5, 10  # --smoke: 1 round, 1 warm-up call


def batch_of(n: int) -> dict:
    return {"vision": torch.randn(n, 3, 64, 64), "proprio": torch.randn(n, 23), "force": torch.randn(n, 20),
            "action": torch.randn(n, 3)}


def per_call_seconds(call: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Seconds per call, best and median round, over ``repeats`` calls in ROUNDS rounds (timing.round_medians)."""
    return round_medians(call, max(1, repeats // ROUNDS), ROUNDS, warmup=WARMUP)


@torch.inference_mode()
def eager_seconds(call: Callable[[], object], repeats: int) -> tuple[float, float]:
    return per_call_seconds(call, repeats)


def onnx_vs_eager(model: PerceptionModule, folder: Path, repeats: int) -> tuple[float, float]:
    """Best-round ms per batch-1 prediction: (ONNX Runtime, PyTorch eager) on the same inputs, one thread."""
    predictor = Predictor(model)
    session = onnx_session(export_onnx(predictor, folder / "model.onnx"), threads=1)
    feed = predictor.example_inputs(1)
    tensors = [torch.from_numpy(feed[name]) for name in predictor.inputs]
    onnx_best, _ = per_call_seconds(lambda: session.run(None, feed), repeats)
    eager_best, _ = eager_seconds(lambda: predictor.graph(*tensors), repeats)
    return onnx_best * 1e3, eager_best * 1e3


def eager_ms(model: PerceptionModule, batch: int, repeats: int) -> tuple[float, float, float]:
    """Best and median round's ms per batch-1 prediction_step, and samples/s at ``batch``."""
    one, big = batch_of(1), batch_of(batch)
    best, typical = (t * 1e3 for t in eager_seconds(lambda: model.predict_step(one, 0), repeats))
    batched = batch / eager_seconds(lambda: model.predict_step(big, 0), max(5, repeats // 30))[0]
    return best, typical, batched


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=300)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES), help="default: all")
    p.add_argument("--smoke", action="store_true",
                   help="vision_prop alone, 2 calls in 1 round, batch 4: that it runs (the test suite's)")
    a = p.parse_args()
    if a.smoke:
        global ROUNDS, WARMUP
        ROUNDS, WARMUP, a.repeats, a.batch, a.cases = 1, 1, 2, 4, ["vision_prop"]
    torch.set_num_threads(1)
    print(f"one CPU thread, eval mode, latent 64; paper: {PAPER_MS:g} ms per prediction")
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.cases:
            inputs, outputs = CASES[name]
            model = PerceptionModule(CVAEConfig(inputs=list(inputs), outputs=list(outputs)),
                                     layout=FINGER.to_json()).eval()
            best, typical, batched = eager_ms(model, a.batch, a.repeats)
            flag = (f"target < {TARGET_MS:g} ms: {'met' if best < TARGET_MS else 'MISSED'}"
                    if name == "vision_prop" else "")
            print(f"{name:17s} {best:6.2f} ms/sample, median round {typical:5.2f} ({PAPER_MS / best:4.0f}x faster than "
                  f"the paper) | {batched:8.0f} samples/s at batch {a.batch}  {flag}")
            onnx_ms, torch_ms = onnx_vs_eager(model, Path(tmp), a.repeats)
            flag = (f"target <= {ONNX_TARGET_MS:g} ms: {'met' if onnx_ms <= ONNX_TARGET_MS else 'MISSED'}"
                    if name == "vision_prop" else "")
            print(f"{'':17s} ONNX Runtime {onnx_ms:6.3f} ms/sample, PyTorch eager {torch_ms:6.3f} on the same inputs: "
                  f"{torch_ms / onnx_ms:4.2f}x faster  {flag}")


if __name__ == "__main__":
    main()
