"""The backbone under ONNX Runtime (``model.onnx_graph``): its endpoints from images.

On CPUs without native bf16 (AVX2-only x86, most robots) the EfficientNet backbone is the
largest cost of a frame, and ONNX Runtime's CPU kernels run it about 3x faster than eager
PyTorch. The graph holds exactly the endpoints the model needs; its cache key covers them, the
input size and the backbone's weights.
"""

from __future__ import annotations

import os

import torch
from torch import Tensor, nn

from relformer_ros.model import onnx_graph
from relformer_ros.model.onnx_graph import CheckedGraph


class _Endpoints(nn.Module):
    """The backbone as a function of images alone, its endpoints as a tuple (for export)."""

    def __init__(self, backbone: nn.Module, endpoints: tuple[str, ...]) -> None:
        super().__init__()
        self.backbone, self.endpoints = backbone, endpoints

    def forward(self, images: Tensor) -> tuple[Tensor, ...]:
        out = self.backbone(images, self.endpoints)
        return tuple(out[e] for e in self.endpoints)


def _shape(backbone: nn.Module, endpoints: tuple[str, ...], input_size) -> str:
    name = f"{type(backbone).__name__}:{getattr(backbone, 'name', '')}"
    return f"{name}|{','.join(endpoints)}|{tuple(input_size)}"


def cache_key(backbone: nn.Module, endpoints: tuple[str, ...], input_size) -> str:
    """The cache key of the backbone graph with these endpoints at this input size."""
    return onnx_graph.cache_key(
        _Endpoints(backbone, tuple(endpoints)), _shape(backbone, endpoints, input_size)
    )


def _probe(input_size) -> dict[str, Tensor]:
    g = torch.Generator().manual_seed(20261217)
    return {"images": torch.randn(2, 3, *input_size, generator=g)}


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
        self.endpoints = tuple(endpoints)
        self.input_size = tuple(input_size)
        self.graph = CheckedGraph(
            _Endpoints(backbone, self.endpoints),
            "backbone",
            _shape(backbone, self.endpoints, input_size),
            _probe(input_size),
            self.endpoints,
            threads,
            cache_dir,
        )
        self.path = self.graph.path

    def __call__(self, images: Tensor) -> dict[str, Tensor]:
        return dict(zip(self.endpoints, self.graph(images), strict=True))
