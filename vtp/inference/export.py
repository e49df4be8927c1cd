"""`vtp export`: a checkpoint's deterministic predictor as one ONNX or TorchScript file.

The file computes what [`Predictor`][vtp.inference.predictor.Predictor] does, the statistics folded in: the inputs in
the dtypes and physical units the shards store (``rgb`` uint8 [B, 64, 64, 3], ``proprio`` float32 [B, 23], ...
``action`` float32 [B, 3]: only the modalities the model takes, in ``Predictor.inputs`` order), the outputs in
physical units under the names the Predictor returns (``next_proprio``, ``next_force``, ``flow`` where
trained, then the ``encoded`` and ``conditioned`` latents); the latent is its mean, the batch size free.

ONNX goes through ``torch.onnx.export(dynamo=True)`` (torch.export with a dynamic batch dimension; the
weights inside the file). TorchScript is ``torch.jit.trace`` of the same module, returning a dict by output
name. Both files carry a ``vtp`` JSON entry (ONNX metadata_props, a TorchScript extra file) naming the
inputs, outputs and checkpoint. After writing, the command runs the file on a batch of another size than
the one it was traced at and prints its largest difference from the Predictor.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import logging
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import torch
from torch import nn

from vtp.inference.predictor import Predictor

FORMATS = {"onnx": ".onnx", "torchscript": ".pt"}
EXAMPLE_BATCH = 2  # the batch size traced at; the files take any
CHECK_BATCH = 3  # the batch size the written file is checked at
PARITY_TOLERANCE = 1e-4
METADATA_KEY = "vtp"
# torch 2.13 deprecates torch.jit's trace, save and load; TorchScript is still what the format asks for
JIT_DEPRECATION = r"`torch\.jit\.\w+` is deprecated"


def metadata(predictor: Predictor, ckpt_path: str | Path | None = None) -> dict:
    from vtp.core.version import __version__

    return {
        "vtp_version": __version__,
        "checkpoint": str(ckpt_path) if ckpt_path is not None else None,
        "inputs": [{"name": s.name, "dtype": s.dtype.name, "shape": ["B", *s.shape], "unit": s.unit}
                   for s in predictor.specs],
        "outputs": list(predictor.outputs),
        "model_inputs": list(predictor.graph.keys[:-1]),
        "model_outputs": list(predictor.graph.outputs),
        "layout": predictor.layout.to_json(),
    }


def _cpu_graph(predictor: Predictor) -> nn.Module:
    return copy.deepcopy(predictor.graph).cpu().eval()


def _example(predictor: Predictor) -> tuple[torch.Tensor, ...]:
    inputs = predictor.example_inputs(EXAMPLE_BATCH, seed=0)
    return tuple(torch.from_numpy(inputs[name]) for name in predictor.inputs)


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Without the exporters' notes to themselves (torchvision ops not registered, deprecations of theirs)."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=JIT_DEPRECATION, category=DeprecationWarning)
            warnings.filterwarnings("ignore", message=r".*LeafSpec.*", category=FutureWarning)
            warnings.filterwarnings("ignore", message=r"# The axis name: .* will not be used", category=UserWarning)
            # GroupNorm's check that a batch holds more than one value per channel: a constant in the trace,
            # which only drops that check (the command checks the file at another batch size after writing)
            warnings.filterwarnings("ignore", message="Converting a tensor to a Python boolean",
                                    category=torch.jit.TracerWarning)
            yield
    finally:
        logger.setLevel(level)


def export_onnx(predictor: Predictor, path: str | Path, ckpt_path: str | Path | None = None) -> Path:
    """Write the predictor as one ONNX file: ``torch.onnx.export(dynamo=True)`` with a dynamic batch dimension,
    the weights inside, the ``vtp`` entry in its metadata_props. Written in place: use
    [`export`][vtp.inference.export.export] for a file that appears only when complete.

    Args:
        predictor: the model to export (vtp.inference.predictor.Predictor).
        path: the file to write.
        ckpt_path: the checkpoint it came from, recorded in the file's ``vtp`` entry; None: not recorded.

    Returns:
        ``path``.
    """
    from torch.export import Dim

    path = Path(path)
    graph, example = _cpu_graph(predictor), _example(predictor)
    batch = Dim("batch", min=1)
    with _quiet():
        program = torch.onnx.export(
            graph, example, input_names=predictor.inputs, output_names=predictor.outputs, dynamo=True,
            dynamic_shapes=(tuple({0: batch} for _ in example),),  # forward(*inputs): one entry, the tuple
            verbose=False,
        )
    program.model.metadata_props[METADATA_KEY] = json.dumps(metadata(predictor, ckpt_path))
    path.parent.mkdir(parents=True, exist_ok=True)
    program.save(path, external_data=False)
    return path


class NamedOutputs(nn.Module):
    """The predictor graph returning a dict by output name (TorchScript has no output names of its own)."""

    def __init__(self, graph: nn.Module):
        super().__init__()
        self.graph, self.names = graph, list(graph.output_names)

    def forward(self, *inputs: torch.Tensor) -> dict[str, torch.Tensor]:
        return dict(zip(self.names, self.graph(*inputs)))


def export_torchscript(predictor: Predictor, path: str | Path, ckpt_path: str | Path | None = None) -> Path:
    """Write the predictor as one TorchScript file: ``torch.jit.trace`` of the same graph, returning a dict by
    output name, the ``vtp`` entry as an extra file. Written in place: use
    [`export`][vtp.inference.export.export] for a file that appears only when complete.

    Args:
        predictor: the model to export (vtp.inference.predictor.Predictor).
        path: the file to write.
        ckpt_path: the checkpoint it came from, recorded in the file's ``vtp`` entry; None: not recorded.

    Returns:
        ``path``.
    """
    path = Path(path)
    module, example = NamedOutputs(_cpu_graph(predictor)).eval(), _example(predictor)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _quiet(), torch.no_grad():
        traced = torch.jit.trace(module, example, strict=False, check_trace=False)
        extra = {f"{METADATA_KEY}.json": json.dumps(metadata(predictor, ckpt_path))}
        buffer = io.BytesIO()  # torch.jit.save into a file aborts the process (a C++ terminate) on a full disk
        torch.jit.save(traced, buffer, _extra_files=extra)
    path.write_bytes(buffer.getvalue())
    return path


EXPORTERS: dict[str, Callable[..., Path]] = {"onnx": export_onnx, "torchscript": export_torchscript}


def export(predictor: Predictor, path: str | Path, format: str = "onnx", ckpt_path: str | Path | None = None) -> Path:
    """Write ``predictor`` as one ONNX or TorchScript file, as `vtp export` does: under a temporary name in its
    folder, renamed when complete, so a failure leaves nothing under ``path``.

    Args:
        predictor: the model to export (vtp.inference.predictor.Predictor).
        path: the file to write; not ``ckpt_path``.
        ckpt_path: the checkpoint it came from, recorded in the file's ``vtp`` entry; None: not recorded.
        format: "onnx" or "torchscript".

    Returns:
        ``path``.

    Raises:
        ValueError: an unknown format.
        OutputError: ``path`` is the checkpoint.
        DiskFullError: the disk full (vtp.core.files), in one line naming ``path``.
    """
    from vtp.core.files import atomic_path, refuse_input

    if format not in EXPORTERS:
        raise ValueError(f"format must be one of {', '.join(EXPORTERS)}, got {format!r}")
    path = Path(path)
    refuse_input(path, [("the checkpoint", ckpt_path)])
    with atomic_path(path) as tmp:
        EXPORTERS[format](predictor, tmp, ckpt_path)
    return path


def onnx_session(path: str | Path, threads: int = 1):
    """An ONNX Runtime session of an exported file on the CPU, ``threads`` intra-op threads, sequential."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads, options.inter_op_num_threads = threads, 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def load_exported(path: str | Path, format: str | None = None,
                  threads: int = 1) -> Callable[..., dict[str, np.ndarray]]:
    """Load an exported file as a function: ONNX through ONNX Runtime on the CPU, TorchScript through
    ``torch.jit.load``.

    Args:
        path: the exported file.
        format: "onnx" or "torchscript"; None: by the suffix (.onnx, else TorchScript).
        threads: ONNX Runtime's intra-op threads.

    Returns:
        A function of batch arrays by input name, returning arrays by output name.
    """
    path = Path(path)
    format = format or ("onnx" if path.suffix == ".onnx" else "torchscript")
    if format == "onnx":
        session = onnx_session(path, threads)
        names = [o.name for o in session.get_outputs()]
        return lambda **inputs: dict(zip(names, session.run(None, inputs)))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=JIT_DEPRECATION, category=DeprecationWarning)
        module = torch.jit.load(str(path), map_location="cpu")
    order = [i["name"] for i in read_metadata(path, "torchscript")["inputs"]]

    def run(**inputs: np.ndarray) -> dict[str, np.ndarray]:
        with torch.no_grad():
            out = module(*(torch.from_numpy(np.ascontiguousarray(inputs[n])) for n in order))
        return {k: v.numpy() for k, v in out.items()}

    return run


def read_metadata(path: str | Path, format: str | None = None) -> dict:
    """The ``vtp`` entry of an exported file.

    Args:
        path: the exported file.
        format: "onnx" or "torchscript"; None: by the suffix.

    Returns:
        vtp's version, the checkpoint, the inputs (name, dtype, shape, unit), the outputs and the layout.
    """
    path = Path(path)
    format = format or ("onnx" if path.suffix == ".onnx" else "torchscript")
    if format == "onnx":
        import onnx

        props = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
        return json.loads(props[METADATA_KEY])
    files = {f"{METADATA_KEY}.json": ""}
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=JIT_DEPRECATION, category=DeprecationWarning)
        torch.jit.load(str(path), map_location="cpu", _extra_files=files)
    return json.loads(files[f"{METADATA_KEY}.json"])


def parity(predictor: Predictor, path: str | Path, format: str | None = None, batch_size: int = CHECK_BATCH,
           seed: int = 1) -> dict[str, float]:
    """Compare an exported file with the predictor it came from, on random inputs of another batch size than
    the one it was traced at.

    Args:
        predictor: the model the file was exported from.
        path: the exported file.
        format: "onnx" or "torchscript"; None: by the suffix.
        batch_size: the inputs' batch size.
        seed: the inputs' seed ([`Predictor.example_inputs`][vtp.inference.predictor.Predictor.example_inputs]).

    Returns:
        Output name -> the largest absolute difference between the file's and the predictor's.
    """
    inputs = predictor.example_inputs(batch_size, seed=seed)
    expected = predictor.predict(**inputs)
    got = load_exported(path, format)(**inputs)
    return {name: float(np.abs(got[name] - expected[name]).max()) for name in predictor.outputs}
