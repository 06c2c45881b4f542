"""Inference precision on CPU: fp32, bf16 (branches), bf16_full (backbone too), int8, auto.

What changes is where the time goes: the backbone (60-70 % of the default model's frame) and
the pair projection, aggregator and heads of both branches (90 % of the paper-size model's):

- ``fp32``: the reference.
- ``bf16``: the branch weights are cast to bfloat16 once (no per-call autocast casting), their
  inputs are cast on the way in; the backbone stays fp32; rotation decoding is float32.
- ``bf16_full``: ``bf16`` and the backbone too, its weights bfloat16 and its layout channels-last
  (oneDNN's fast layout); features and descriptors come out float32.
- Both bf16 paths are fast only where the CPU has native bf16 (AVX512-BF16 or AMX); elsewhere it
  is emulated, so they fall back to fp32 there, with a warning.
- ``int8``: dynamic quantisation of every ``nn.Linear`` in the branches (int8 weights, int8
  activations quantised per call); the backbone and convolutions stay fp32.
- ``auto``: ``AUTO_BF16`` where the CPU has native bf16, else ``fp32``: the fastest path that
  passed the accuracy check of benchmarks/bench_realtime.py (docs/performance.md). The node's
  default.

Outputs are float32 whatever the precision; test/model/test_inference.py checks each against
fp32 with the shipped model, within stated tolerances.

The network can run under ONNX Runtime instead of PyTorch (``backend``; ``model.onnx_graph``):

- ``torch``: eager PyTorch, the reference.
- ``onnxruntime``: the backbone exported and run by ONNX Runtime (fp32; about 2-3x faster on
  CPUs without native bf16), and with ``fp32`` the branches' pair stage too
  (``model.onnx_branches``; the variants it supports); an error when the backbone cannot (not
  installed, export failed, outputs that disagree with PyTorch); branches it cannot export stay
  in PyTorch, with a warning.
- ``auto``: ``onnxruntime`` unless the precision is ``bf16_full`` (PyTorch's native-bf16
  backbone) or ONNX Runtime cannot run it (then ``torch``, with a warning).
"""

from __future__ import annotations

import copy
import logging
import warnings
from typing import Literal

import torch
from torch import Tensor, nn

from relformer_ros.cpu import this_cpu
from relformer_ros.model.calibration import TranslationShrink
from relformer_ros.model.onnx_backbone import OnnxBackbone
from relformer_ros.model.onnx_branches import OnnxBranches, supported
from relformer_ros.model.onnx_graph import OnnxGraphError
from relformer_ros.model.relformer import Features, ProjectedReference, Relformer
from relformer_ros.model.rotation_params import params_to_matrix
from relformer_ros.model.symmetric import combine_directions

logger = logging.getLogger(__name__)

InferencePrecision = Literal["auto", "fp32", "bf16", "bf16_full", "int8"]
PRECISIONS: tuple[str, ...] = ("auto", "fp32", "bf16", "bf16_full", "int8")
AUTO_BF16 = "bf16_full"
InferenceBackend = Literal["auto", "torch", "onnxruntime"]
BACKENDS: tuple[str, ...] = ("auto", "torch", "onnxruntime")
BF16_FLAGS = ("avx512_bf16", "amx_bf16")


def cpu_flags(wanted: tuple[str, ...] = (*BF16_FLAGS, "amx_tile")) -> tuple[str, ...]:
    """Which of ``wanted`` this CPU advertises (``relformer_ros.cpu``; empty off Linux)."""
    return this_cpu().has(*wanted)


def cpu_bf16_flags() -> tuple[str, ...]:
    """The native-bf16 CPU flags of this machine (``BF16_FLAGS`` it has)."""
    return cpu_flags(BF16_FLAGS)


def resolve_precision(requested: str, bf16_native: bool | None = None) -> str:
    """The precision that will run for ``requested`` on this CPU (not ``auto``).

    bf16_native: override the CPU check (tests); default: ``cpu_bf16_flags()`` is non-empty.
    """
    if requested not in PRECISIONS:
        raise ValueError(f"unknown inference precision {requested!r}; expected one of {PRECISIONS}")
    native = bool(cpu_bf16_flags()) if bf16_native is None else bf16_native
    if requested == "auto":
        return AUTO_BF16 if native else "fp32"
    if requested.startswith("bf16") and not native:
        logger.warning(
            "inference precision %s requested but this CPU has no native bf16 (%s): using fp32",
            requested,
            " / ".join(BF16_FLAGS),
        )
        return "fp32"
    return requested


class InferenceModel:
    """A Relformer prepared for inference at one precision; the localizer's hot path.

    Same three stages as ``Relformer`` (``extract``, ``project_reference``, ``relative_pose``),
    plus ``symmetric_relative_pose`` (both pair orders averaged).
    Features come out in float32, projected references in ``compute_dtype``, poses in float32;
    inputs of any float dtype are cast on the way in.
    The wrapped model is copied, never modified.
    """

    def __init__(
        self,
        model: Relformer,
        precision: str = "fp32",
        bf16_native: bool | None = None,
        backend: str = "torch",
        threads: int = 1,
        cache_dir: str | None = None,
    ) -> None:
        self.requested = precision
        self.precision = resolve_precision(precision, bf16_native)
        self.cfg = model.cfg
        net = model.eval()
        if self.precision != "fp32":
            net = copy.deepcopy(net)
            for name in ("trans", "rot"):
                setattr(net, name, _prepare_branch(getattr(net, name), self.precision))
            if self.precision == "bf16_full":
                net.backbone.to(dtype=torch.bfloat16, memory_format=torch.channels_last)
        self.net = net
        bf16 = self.precision.startswith("bf16")
        self.compute_dtype = torch.bfloat16 if bf16 else torch.float32
        self._onnx_args = (threads, cache_dir)
        self._onnx: dict[tuple[str, ...], OnnxBackbone] = {}
        self.backend = self._resolve_backend(backend)
        self._branches = self._onnx_branches() if self.backend == "onnxruntime" else None

    @property
    def branches_backend(self) -> str:
        """What runs the branches' pair stage: ``onnxruntime`` or ``torch``."""
        return "torch" if self._branches is None else "onnxruntime"

    def describe(self) -> str:
        """One line for logs and diagnostics: what runs each stage, at which precision."""
        return f"backbone {self.backend}, branches {self.branches_backend}, {self.precision}" + (
            "" if self.requested == self.precision else f" (requested {self.requested})"
        )

    def _onnx_branches(self) -> OnnxBranches | None:
        """The pair stage under ONNX Runtime where it exports and runs fp32, else None."""
        why = supported(self.net) or (
            None if self.precision == "fp32" else f"{self.precision} branches run in PyTorch"
        )
        if why is None:
            try:
                return OnnxBranches(self.net, *self._onnx_args)
            except OnnxGraphError as e:
                why = str(e)
                logger.warning("ONNX Runtime cannot run the branches (%s): using PyTorch", e)
        logger.info("branches in PyTorch: %s", why)
        return None

    def _resolve_backend(self, backend: str) -> str:
        """The backend that runs the backbone (``torch`` or ``onnxruntime``), built now."""
        if backend not in BACKENDS:
            raise ValueError(f"unknown inference backend {backend!r}; expected one of {BACKENDS}")
        if backend == "torch" or (backend == "auto" and self.precision == "bf16_full"):
            return "torch"
        try:
            self._onnx_backbone(self.net.needed_endpoints(True))
        except OnnxGraphError as e:
            if backend == "onnxruntime":
                raise
            logger.warning("ONNX Runtime cannot run the backbone (%s): using PyTorch", e)
            return "torch"
        if self.precision == "bf16_full":
            logger.info("backend onnxruntime: the backbone runs in fp32 (bf16_full's is PyTorch)")
        return "onnxruntime"

    def _onnx_backbone(self, endpoints: tuple[str, ...]) -> OnnxBackbone:
        if endpoints not in self._onnx:
            threads, cache_dir = self._onnx_args
            backbone = self.net.backbone
            if self.precision == "bf16_full":  # export the fp32 weights
                backbone = copy.deepcopy(backbone).to(
                    torch.float32, memory_format=torch.contiguous_format
                )
            self._onnx[endpoints] = OnnxBackbone(
                backbone, endpoints, self.cfg.input_size, threads, cache_dir
            )
        return self._onnx[endpoints]

    def _cast(self, feats: Features) -> Features:
        maps = {
            name: None
            if getattr(feats, name) is None
            else getattr(feats, name).to(self.compute_dtype)
            for name in ("trans", "rot", "match")
        }
        return type(feats)(**maps, global_desc=feats.global_desc)

    @torch.no_grad()
    def extract(self, images: Tensor, with_global: bool | None = None) -> Features:
        """Backbone features, float32 whatever the backbone computed in."""
        if self.backend == "onnxruntime":
            self.net.check_images(images)
            eps = self._onnx_backbone(self.net.needed_endpoints(with_global))(images)
            return self.net.features_from_endpoints(eps)
        if self.precision != "bf16_full":
            return self.net.extract(images, with_global)
        x = images.to(dtype=torch.bfloat16, memory_format=torch.channels_last)
        return self.net.extract(x, with_global).map(lambda t: t.float().contiguous())

    @torch.no_grad()
    def project_reference(self, ref: Features) -> ProjectedReference:
        """The reference half of the pair projections, in ``compute_dtype``."""
        return self.net.project_reference(self._cast(ref))

    @torch.no_grad()
    def relative_pose(
        self, query: Features, ref: Features | ProjectedReference
    ) -> dict[str, Tensor]:
        """As ``Relformer.relative_pose``; 't', 'rot_params' and 'R' in float32."""
        if self._branches is not None:
            t, params = self._branches(*self.net.pair_inputs(query, ref))
            return {"t": t, "rot_params": params, "R": _matrices(params, self.cfg.rotation_repr)}
        out = self.net.relative_pose(self._cast(query), self._cast(ref))
        return {k: v.float() for k, v in out.items()}

    @torch.no_grad()
    def symmetric_relative_pose(
        self,
        query: Features,
        ref: Features,
        ref_projected: ProjectedReference | None = None,
        shrink: TranslationShrink | None = None,
        forward: dict[str, Tensor] | None = None,
    ) -> dict[str, Tensor]:
        """``ref_from_query`` averaged over both pair orders (``model.symmetric``), float32.

        ref: the references' backbone features (the query side of the swapped pass);
        ref_projected: their ``project_reference`` output if cached (else computed here);
        shrink: the model's calibrated translation shrink (``combine_directions``);
        forward: ``relative_pose(query, ref)`` if it already ran (only the swapped pass runs).
        """
        if forward is None:
            forward = self.relative_pose(query, ref if ref_projected is None else ref_projected)
        backward = self.relative_pose(ref, query)
        return combine_directions(forward, backward, self.cfg.translation_frame, shrink)


def _matrices(params: Tensor, rotation_repr: str) -> Tensor:
    """Rotation matrices of a pass's parameters (float32), decoded on numpy arrays (the torch
    dispatch of a few 3×3 matrices costs ~1 ms)."""
    return torch.from_numpy(params_to_matrix(params.numpy(), rotation_repr))


def _prepare_branch(branch: nn.Module, precision: str) -> nn.Module:
    if precision.startswith("bf16"):
        return _Bf16Branch(branch)
    if precision == "int8":
        with warnings.catch_warnings():  # torch.ao.quantization announces its move to torchao
            warnings.simplefilter("ignore")
            return torch.ao.quantization.quantize_dynamic(branch, {nn.Linear}, dtype=torch.qint8)
    raise ValueError(f"no branch preparation for {precision!r}")


class _Bf16Branch(nn.Module):
    """A branch whose weights are bfloat16; its head's output is returned as float32."""

    def __init__(self, branch: nn.Module) -> None:
        super().__init__()
        branch = branch.to(torch.bfloat16)
        self.proj, self.agg, self.corr = branch.proj, branch.agg, branch.corr
        self.head = _FloatOut(branch.head)


class _FloatOut(nn.Module):
    def __init__(self, module: nn.Module) -> None:
        super().__init__()
        self.module = module

    def forward(self, x: Tensor) -> Tensor:
        return self.module(x.to(torch.bfloat16)).float()
