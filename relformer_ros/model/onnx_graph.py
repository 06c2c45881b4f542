"""A module of the model under ONNX Runtime: exported locally, cached by key, checked, or refused.

On CPUs without native bf16 (AVX2-only x86, most robots) ONNX Runtime's CPU kernels run the
model's graphs faster than eager PyTorch (docs/performance.md). A graph is exported here from
the module in memory (never downloaded) and cached under a key of everything that shapes it:
the module's weights and type, what the caller says fixes its graph (endpoints, sizes), the
versions of torch, onnxruntime and this format. A cached file is never trusted: each load runs
a fixed probe through both PyTorch and the session, and a file that fails to load or to agree
is rebuilt once (then ``OnnxGraphError``: the caller falls back to PyTorch).
"""

from __future__ import annotations

import copy
import hashlib
import io
import logging
import os
import pathlib
import warnings

import numpy as np
import torch
from torch import Tensor, nn

from relformer_ros.atomic import atomic_write

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1
OPSET = 17
# Agreement of every output with PyTorch on the probe: |ort - torch| <= ATOL + RTOL * max|torch|
# (measured: ~5e-5 on backbone endpoints up to ~30, ~5e-7 on relative poses, shipped model).
ATOL, RTOL = 1e-3, 1e-4

# Sessions checked in this process, by (file, threads): later models with the same key reuse
# them without a second check.
_CHECKED: dict[tuple[pathlib.Path, int], object] = {}


class OnnxGraphError(RuntimeError):
    """ONNX Runtime cannot run this module (not installed, export failed, disagreement)."""


def default_cache_dir() -> pathlib.Path:
    """``$XDG_CACHE_HOME/relformer_ros/onnx`` (``~/.cache`` when unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "relformer_ros" / "onnx"


def cache_key(module: nn.Module, shape: str) -> str:
    """sha256 of the module's type and weights, ``shape`` (what else fixes the graph) and the
    versions of torch, onnxruntime and this format."""
    import onnxruntime

    h = hashlib.sha256()
    h.update(
        f"v{FORMAT_VERSION}|opset{OPSET}|{torch.__version__}|{onnxruntime.__version__}|".encode()
    )
    h.update(f"{type(module).__name__}|{getattr(module, 'name', '')}|{shape}|".encode())
    for name, t in sorted(module.state_dict().items()):
        t = t.detach().cpu().contiguous()
        h.update(f"\n{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def export_graph(module: nn.Module, probe: dict[str, Tensor], outputs: tuple[str, ...]) -> bytes:
    """The ONNX graph of ``module(*probe.values())``, every input and output dynamic in dim 0."""
    buf = io.BytesIO()
    axes = {name: {0: f"batch_{name}"} for name in (*probe, *outputs)}
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notes
        torch.onnx.export(
            module,
            tuple(probe.values()),
            buf,
            dynamo=False,
            input_names=list(probe),
            output_names=list(outputs),
            opset_version=OPSET,
            dynamic_axes=axes,
        )
    return buf.getvalue()


class CheckedGraph:
    """``module`` run by ONNX Runtime: ``__call__(*arrays) -> list of float32 arrays``.

    module: returns a tensor or a tuple of tensors (named ``outputs``); a copy in eval mode is
        exported (export restores the training flag it found, on every submodule).
    probe: named example inputs (batch 2 or more, so the dynamic batch is exercised); they are
        also the agreement check of every load.
    kind / shape: the cache file's prefix and what, besides the weights, fixes the graph.
    """

    def __init__(
        self,
        module: nn.Module,
        kind: str,
        shape: str,
        probe: dict[str, Tensor],
        outputs: tuple[str, ...],
        threads: int = 1,
        cache_dir: str | os.PathLike | None = None,
    ) -> None:
        try:
            import onnxruntime
        except ImportError as e:
            raise OnnxGraphError(f"onnxruntime is not installed: {e}") from e
        self._ort = onnxruntime
        self.kind, self.outputs, self.threads = kind, tuple(outputs), threads
        self._module = copy.deepcopy(module).eval()
        self._probe = probe
        root = pathlib.Path(cache_dir) if cache_dir else default_cache_dir()
        self.path = root / f"{kind}-{cache_key(module, shape)[:24]}.onnx"
        key = (self.path, threads)
        if key not in _CHECKED:
            _CHECKED[key] = self._load_checked()
        self.session = _CHECKED[key]
        self._inputs = tuple(i.name for i in self.session.get_inputs())

    def _session(self, model: bytes):
        opts = self._ort.SessionOptions()
        opts.intra_op_num_threads = max(self.threads, 0)
        opts.inter_op_num_threads = 1
        opts.graph_optimization_level = self._ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.log_severity_level = 3
        return self._ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])

    def _load_checked(self):
        """The session of the cached graph if it loads and agrees, else of a fresh export."""
        if self.path.is_file():
            try:
                session = self._session(self.path.read_bytes())
                self._check(session)
                logger.info("ONNX Runtime %s from cache %s", self.kind, self.path)
                return session
            except Exception as e:  # a corrupt, foreign or stale file: rebuild it
                logger.warning(
                    "ONNX %s cache %s unusable (%s): rebuilding", self.kind, self.path, e
                )
        try:
            model = export_graph(self._module, self._probe, self.outputs)
            session = self._session(model)
        except Exception as e:
            raise OnnxGraphError(f"exporting the {self.kind} to ONNX failed: {e}") from e
        self._check(session)
        try:
            atomic_write(self.path, lambda f: f.write(model))
            logger.info("ONNX Runtime %s exported to %s", self.kind, self.path)
        except OSError as e:  # a read-only cache still runs, it just exports at each start
            logger.warning("cannot cache the ONNX %s at %s: %s", self.kind, self.path, e)
        return session

    def _check(self, session) -> None:
        with torch.no_grad():
            ref = self._module(*self._probe.values())
        ref = (ref,) if isinstance(ref, Tensor) else tuple(ref)
        names = [i.name for i in session.get_inputs()]
        if names != list(self._probe):
            raise OnnxGraphError(f"graph inputs {names} are not {list(self._probe)}")
        feed = {name: t.numpy() for name, t in self._probe.items()}
        got = session.run(None, feed)
        for name, r, g in zip(self.outputs, ref, got, strict=True):
            r = r.numpy()
            if g.shape != r.shape:
                raise OnnxGraphError(f"{name}: ONNX shape {g.shape} != PyTorch {r.shape}")
            err = float(np.max(np.abs(g - r)))
            bound = ATOL + RTOL * float(np.max(np.abs(r)))
            if not err <= bound:
                raise OnnxGraphError(
                    f"{name}: ONNX differs from PyTorch by {err:.2e} > {bound:.2e}"
                )

    def __call__(self, *inputs: Tensor) -> list[Tensor]:
        feed = {
            name: np.ascontiguousarray(x.detach().float().cpu().numpy())
            for name, x in zip(self._inputs, inputs, strict=True)
        }
        return [torch.from_numpy(o) for o in self.session.run(None, feed)]
