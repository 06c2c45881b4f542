"""The relative-pose stage under ONNX Runtime (``model.onnx_graph``): both branches of a pair.

What runs here is the per-pair cost of a frame: each branch's query projection, the paired map,
its aggregator (Transformer Encoder or convolutions) and its head, for a query against k
projected references (or k references against one, the swapped pass of symmetric inference:
the graph broadcasts either side). The reference half of the projection stays in PyTorch (it is
computed once per anchor); rotation parameters become matrices in PyTorch (float32). The
variants with the local correlation volume and the baseline stay in PyTorch.
"""

from __future__ import annotations

import os

import torch
from torch import Tensor, nn

from relformer_ros.model.config import branch_channels, branch_map_size
from relformer_ros.model.onnx_graph import CheckedGraph, OnnxGraphError
from relformer_ros.model.relformer import Relformer
from relformer_ros.model.rotation_params import finalize_params

INPUTS = ("query_trans", "query_rot", "ref_trans", "ref_rot")
OUTPUTS = ("t", "rot_params")


class _PairStage(nn.Module):
    """Both branches of (query maps, projected reference maps) -> (t, rotation parameters)."""

    def __init__(self, net: Relformer) -> None:
        super().__init__()
        self.trans, self.rot = net.trans, net.rot
        self.rotation_repr = net.cfg.rotation_repr

    def forward(self, q_trans: Tensor, q_rot: Tensor, r_trans: Tensor, r_rot: Tensor):
        t = self.trans.head(self.trans.agg(self.trans.proj.project_query(q_trans) + r_trans))
        rot = self.rot.head(self.rot.agg(self.rot.proj.project_query(q_rot) + r_rot))
        return t, finalize_params(rot, self.rotation_repr)


def supported(net: Relformer) -> str | None:
    """None when the pair stage of ``net`` exports, else why not."""
    if net.cfg.variant == "baseline":
        return "the baseline variant has no pair stage"
    if net.cfg.correlation.enabled:
        return "the correlation volume stays in PyTorch"
    return None


def _probe(net: Relformer) -> dict[str, Tensor]:
    """One query against three references, the references projected as the model does."""
    g = torch.Generator().manual_seed(20261218)
    cfg = net.cfg
    maps = {}
    for side, batch in (("query", 1), ("ref", 3)):
        for name in ("trans", "rot"):
            shape = (batch, branch_channels(cfg, name), *branch_map_size(cfg, name))
            maps[f"{side}_{name}"] = torch.randn(*shape, generator=g)
    with torch.no_grad():
        for name in ("trans", "rot"):
            maps[f"ref_{name}"] = getattr(net, name).proj.project_reference(maps[f"ref_{name}"])
    return {k: maps[k] for k in INPUTS}


class OnnxBranches:
    """``__call__(query_trans, query_rot, ref_trans, ref_rot) -> (t (n, 3), rot_params (n, d))``
    with the maps of ``Relformer.pair_inputs`` (batch 1 against n, n against 1, or n and n)."""

    def __init__(
        self, net: Relformer, threads: int = 1, cache_dir: str | os.PathLike | None = None
    ) -> None:
        why = supported(net)
        if why is not None:
            raise OnnxGraphError(why)
        cfg = net.cfg
        shape = "|".join(
            [cfg.variant, cfg.rotation_repr]
            + [f"{n}:{branch_channels(cfg, n)}x{branch_map_size(cfg, n)}" for n in ("trans", "rot")]
        )
        self.graph = CheckedGraph(
            _PairStage(net), "branches", shape, _probe(net), OUTPUTS, threads, cache_dir
        )
        self.path = self.graph.path

    def __call__(self, *maps: Tensor) -> tuple[Tensor, Tensor]:
        t, params = self.graph(*maps)
        return t, params
