"""The backbone under ONNX Runtime: exported locally, cached by key, checked against PyTorch.

On CPUs without native bf16 (AVX2-only x86, most robots) the EfficientNet backbone is the
largest cost of a frame, and ONNX Runtime's CPU kernels run it about 3x faster than eager
PyTorch. The graph is exported here from the model in memory (never downloaded) with the
endpoints the model needs, and cached under a key of everything that shapes it: the backbone's
weights and architecture, the endpoints, the input size and the versions of torch,
onnxruntime and this format. A cached file is never trusted: each load runs a fixed probe
batch through both PyTorch and the session, and a file that fails to load or to agree is
rebuilt once (then the caller falls back to PyTorch).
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
# Agreement of every endpoint with PyTorch on the probe: |ort - torch| <= ATOL + RTOL * max|torch|
# (measured: ~5e-5 on endpoints up to ~30 with the shipped model).
ATOL, RTOL = 1e-3, 1e-4


# Sessions checked in this process, by (file, threads): later models with the same key reuse
# them without a second check.
_CHECKED: dict[tuple[pathlib.Path, int], object] = {}


class OnnxBackboneError(RuntimeError):
    """ONNX Runtime cannot run this backbone (not installed, export failed, disagreement)."""


def default_cache_dir() -> pathlib.Path:
    """``$XDG_CACHE_HOME/relformer_ros/onnx`` (``~/.cache`` when unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "relformer_ros" / "onnx"


class _Endpoints(nn.Module):
    """The backbone as a function of images alone, its endpoints as a tuple (for export)."""

    def __init__(self, backbone: nn.Module, endpoints: tuple[str, ...]) -> None:
        super().__init__()
        self.backbone, self.endpoints = backbone, endpoints

    def forward(self, images: Tensor) -> tuple[Tensor, ...]:
        out = self.backbone(images, self.endpoints)
        return tuple(out[e] for e in self.endpoints)


def cache_key(backbone: nn.Module, endpoints: tuple[str, ...], input_size) -> str:
    """sha256 of the backbone's weights, the endpoints, the input size and the versions."""
    import onnxruntime

    h = hashlib.sha256()
    h.update(
        f"v{FORMAT_VERSION}|opset{OPSET}|{torch.__version__}|{onnxruntime.__version__}|".encode()
    )
    h.update(f"{type(backbone).__name__}|{getattr(backbone, 'name', '')}|".encode())
    h.update(f"{','.join(endpoints)}|{tuple(input_size)}|".encode())
    for name, t in sorted(backbone.state_dict().items()):
        t = t.detach().cpu().contiguous()
        h.update(f"\n{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def _export(module: _Endpoints, input_size) -> bytes:
    buf = io.BytesIO()
    probe = torch.zeros(1, 3, *input_size)
    module.eval()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notes
        torch.onnx.export(
            module,
            (probe,),
            buf,
            dynamo=False,
            input_names=["images"],
            output_names=list(module.endpoints),
            opset_version=OPSET,
            dynamic_axes={"images": {0: "batch"}},
        )
    return buf.getvalue()


def _probe(input_size) -> Tensor:
    g = torch.Generator().manual_seed(20261217)
    return torch.randn(2, 3, *input_size, generator=g)


class OnnxBackbone:
    """``__call__(images (B, 3, H, W) float32) -> {endpoint: (B, C, h, w) float32 tensor}``."""

    def __init__(
        self,
        backbone: nn.Module,
        endpoints: tuple[str, ...],
        input_size: tuple[int, int],
        threads: int = 1,
        cache_dir: str | os.PathLike | None = None,
    ) -> None:
        try:
            import onnxruntime
        except ImportError as e:
            raise OnnxBackboneError(f"onnxruntime is not installed: {e}") from e
        self._ort = onnxruntime
        self.endpoints = tuple(endpoints)
        self.input_size = tuple(input_size)
        self.threads = threads
        # a copy in eval mode: export restores the training flag it found, on every submodule
        self._module = _Endpoints(copy.deepcopy(backbone), self.endpoints).eval()
        root = pathlib.Path(cache_dir) if cache_dir else default_cache_dir()
        self.path = root / f"backbone-{cache_key(backbone, self.endpoints, input_size)[:24]}.onnx"
        key = (self.path, threads)
        if key not in _CHECKED:
            _CHECKED[key] = self._load_checked()
        self.session = _CHECKED[key]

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
                logger.info("ONNX Runtime backbone from cache %s", self.path)
                return session
            except Exception as e:  # a corrupt, foreign or stale file: rebuild it
                logger.warning("ONNX backbone cache %s unusable (%s): rebuilding", self.path, e)
        try:
            model = _export(self._module, self.input_size)
            session = self._session(model)
        except Exception as e:
            raise OnnxBackboneError(f"exporting the backbone to ONNX failed: {e}") from e
        self._check(session)
        try:
            atomic_write(self.path, lambda f: f.write(model))
            logger.info("ONNX Runtime backbone exported to %s", self.path)
        except OSError as e:  # a read-only cache still runs, it just exports at each start
            logger.warning("cannot cache the ONNX backbone at %s: %s", self.path, e)
        return session

    def _check(self, session) -> None:
        x = _probe(self.input_size)
        with torch.no_grad():
            ref = self._module(x)
        got = session.run(None, {"images": x.numpy()})
        for name, r, g in zip(self.endpoints, ref, got, strict=True):
            r = r.numpy()
            if g.shape != r.shape:
                raise OnnxBackboneError(f"{name}: ONNX shape {g.shape} != PyTorch {r.shape}")
            err = float(np.max(np.abs(g - r)))
            bound = ATOL + RTOL * float(np.max(np.abs(r)))
            if not err <= bound:
                raise OnnxBackboneError(
                    f"{name}: ONNX differs from PyTorch by {err:.2e} > {bound:.2e}"
                )

    def __call__(self, images: Tensor) -> dict[str, Tensor]:
        x = np.ascontiguousarray(images.detach().float().cpu().numpy())
        out = self.session.run(None, {"images": x})
        return {name: torch.from_numpy(o) for name, o in zip(self.endpoints, out, strict=True)}
