"""The Relformer relative pose regressor, split into extract / project_reference / relative_pose.

Which image is which: the *reference* has a known pose (the paper's I1), the *query* is the
image to localize (I2). Outputs are ``ref_from_query`` targets, consistent with
``geometry.poses.relative_pose(world_from_ref, world_from_query, cfg.translation_frame)``:

- ``R`` (B, 3, 3) = R_refᵀ R_query, so R_query = R_ref R (the paper's Eq. 2);
- ``t`` (B, 3) = t_query − t_ref (``world``) or R_refᵀ (t_query − t_ref) (``reference``).

Stages, so that the localizer computes features once per image and reuses them:
``extract(images) -> Features``; ``project_reference(ref_features) -> ProjectedReference``
(optional, per anchor); ``relative_pose(query_features, ref) -> dict`` with broadcasting of
batch size 1 against k. ``forward(batch)`` runs all stages for training.
"""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F  # noqa: N812 (the torch idiom)
from torch import Tensor, nn

from relformer_ros.model.aggregation import ConvAggregator, PairProjection, TransformerAggregator
from relformer_ros.model.backbone import EfficientNetBackbone, build_backbone
from relformer_ros.model.config import (
    GLOBAL_DIM,
    BranchConfig,
    ModelConfig,
    branch_channels,
    branch_map_size,
)
from relformer_ros.model.correlation import (
    local_correlation,
    normalize_map,
    num_displacements,
    pool_volume,
)
from relformer_ros.model.heads import MLPHead
from relformer_ros.model.rotation_params import (
    PARAM_DIMS,
    finalize_params,
    matrix_to_params,
    params_to_matrix,
)

_BRANCHES = ("trans", "rot")


@dataclasses.dataclass
class Features:
    """Per-image backbone features; any field is None when the variant does not need it.

    trans: (B, C_t, H_t, W_t) translation endpoint map (reduced per ``cfg.trans.pool``).
    rot: (B, C_r, H_r, W_r) rotation endpoint map (reduced per ``cfg.rot.pool``).
    global_desc: (B, 1280) average-pooled head features (baseline input; also for retrieval).
    match: (B, C_c, H_c, W_c) unit-length map for the local correlation (only when
        ``cfg.correlation`` is on).
    """

    trans: Tensor | None = None
    rot: Tensor | None = None
    global_desc: Tensor | None = None
    match: Tensor | None = None

    def __len__(self) -> int:
        for t in (self.trans, self.rot, self.global_desc, self.match):
            if t is not None:
                return t.shape[0]
        return 0

    def map(self, fn) -> Features:
        """A copy with ``fn`` applied to every present tensor (e.g. ``lambda t: t[i:j]``)."""
        return type(self)(**{k: None if v is None else fn(v) for k, v in self._items()})

    def take(self, index: Tensor | slice | int) -> Features:
        """Rows ``index`` of the batch (a slice, an int kept as batch 1, or an index tensor)."""
        if isinstance(index, int):
            index = slice(index, index + 1)
        return self.map(lambda t: t[index])

    def to(self, *args, **kwargs) -> Features:
        return self.map(lambda t: t.to(*args, **kwargs))

    def _items(self):
        return ((f.name, getattr(self, f.name)) for f in dataclasses.fields(self))

    @classmethod
    def cat(cls, items: list[Features]) -> Features:
        """Concatenate along the batch dimension."""
        out = {}
        for f in dataclasses.fields(cls):
            vals = [getattr(x, f.name) for x in items]
            out[f.name] = None if vals[0] is None else torch.cat(vals, dim=0)
        return cls(**out)


@dataclasses.dataclass
class ProjectedReference(Features):
    """Reference features after the reference half of each branch's 1×1 projection.

    trans / rot: (B, C_h, H_f, W_f) = W_r·F_ref (no bias); global_desc and match (the
    correlation needs the unprojected map) as in ``Features``.
    """


class Branch(nn.Module):
    """One regression target: pair projection + aggregator + MLP head (head only for baseline)."""

    def __init__(self, cfg: ModelConfig, name: str, out_dim: int, bias_init: Tensor) -> None:
        super().__init__()
        b = getattr(cfg, name)
        d = b.transformer.d_model
        self.proj: PairProjection | None = None
        self.agg: nn.Module | None = None
        self.corr: nn.Conv2d | None = None  # correlation volume -> C_h (cfg.correlation)
        if cfg.variant == "baseline":
            self.head = MLPHead(2 * GLOBAL_DIM, out_dim, bias_init)
            return
        self.proj = PairProjection(branch_channels(cfg, name), d, b.pair_kernel)
        if cfg.correlation.enabled:
            self.corr = nn.Conv2d(num_displacements(cfg.correlation.radius), d, kernel_size=1)
            nn.init.xavier_uniform_(self.corr.weight)
            nn.init.zeros_(self.corr.bias)
        if cfg.variant == "transformer":
            h, w = branch_map_size(cfg, name)
            self.agg = TransformerAggregator(h, w, b.transformer)
        else:
            self.agg = ConvAggregator(d)
        self.head = MLPHead(d, out_dim, bias_init)


class Relformer(nn.Module):
    """Siamese backbone + translation and rotation branches (variant per ``cfg.variant``)."""

    def __init__(self, cfg: ModelConfig, backbone: EfficientNetBackbone | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = (
            backbone if backbone is not None else build_backbone(cfg.backbone, cfg.input_size)
        )
        rep = cfg.rotation_repr
        identity = matrix_to_params(torch.eye(3, dtype=torch.float32), rep).reshape(-1)
        # Relative rotations are small: start the rotation head at the identity.
        self.trans = Branch(cfg, "trans", 3, torch.zeros(3))
        self.rot = Branch(cfg, "rot", PARAM_DIMS[rep], identity)

    # -- stage 1: per-image features -------------------------------------------------------------
    def needed_endpoints(self, with_global: bool | None = None) -> tuple[str, ...]:
        """Backbone endpoints ``extract`` computes (``with_global`` as in ``extract``)."""
        cfg = self.cfg
        if with_global is None:
            with_global = cfg.variant == "baseline"
        eps = [] if cfg.variant == "baseline" else [cfg.trans.endpoint, cfg.rot.endpoint]
        if cfg.correlation.enabled:
            eps.append(cfg.correlation.endpoint)
        if with_global:
            eps.append("reduction_6")
        return tuple(dict.fromkeys(eps))

    def extract(self, images: Tensor, with_global: bool | None = None) -> Features:
        """Args: images (B, 3, H, W), normalised, (H, W) = cfg.input_size.

        with_global: also compute the 1280-d global descriptor (default: only for baseline;
            it costs the last backbone stages and the head convolution).
        """
        self.check_images(images)
        return self.features_from_endpoints(
            self.backbone(images, self.needed_endpoints(with_global))
        )

    def check_images(self, images: Tensor) -> None:
        """Raise ValueError unless ``images`` is (B, 3, H, W) with (H, W) = cfg.input_size."""
        h, w = self.cfg.input_size
        if images.dim() != 4 or tuple(images.shape[1:]) != (3, h, w):
            raise ValueError(f"images must be (B, 3, {h}, {w}), got {tuple(images.shape)}")

    def features_from_endpoints(self, eps: dict[str, Tensor]) -> Features:
        """The ``Features`` of backbone endpoints (those of ``needed_endpoints``)."""
        feats = Features()
        if self.cfg.variant != "baseline":
            for name in _BRANCHES:
                b = getattr(self.cfg, name)
                setattr(feats, name, _reduce(eps[b.endpoint], b))
        c = self.cfg.correlation
        if c.enabled:
            x = eps[c.endpoint]
            feats.match = normalize_map(F.avg_pool2d(x, c.pool) if c.pool > 1 else x)
        if "reduction_6" in eps:
            feats.global_desc = eps["reduction_6"].mean(dim=(2, 3))
        return feats

    # -- stage 2 (optional): per-anchor precomputation -------------------------------------------
    def project_reference(self, ref: Features) -> ProjectedReference:
        """Reference half of each branch's pair projection, computed once per anchor."""
        out = ProjectedReference(global_desc=ref.global_desc)
        if self.cfg.correlation.enabled:
            out.match = self._check_map(ref, "match", "reference")
        if self.cfg.variant != "baseline":
            for name in _BRANCHES:
                x = self._check_map(ref, name, "reference")
                setattr(out, name, getattr(self, name).proj.project_reference(x))
        return out

    # -- stage 3: pairs --------------------------------------------------------------------------
    def relative_pose(
        self, query: Features, ref: Features | ProjectedReference
    ) -> dict[str, Tensor]:
        """Relative pose ``ref_from_query`` for each (query, reference) pair.

        Batch sizes must match, or one side has batch 1 and is broadcast (1 query vs k anchors).
        Returns 't' (B, 3), 'rot_params' (B, d) and 'R' (B, 3, 3).
        """
        n = _pair_batch(query, ref)
        out: dict[str, Tensor] = {}
        if self.cfg.variant == "baseline":
            gq, gr = query.global_desc, ref.global_desc
            if gq is None or gr is None:
                raise ValueError("baseline needs Features.global_desc on both sides")
            z = torch.cat([gq.expand(n, -1), gr.expand(n, -1)], dim=1)
            latents = {"trans": z, "rot": z}
        else:
            latents = {}
            volume = None
            if self.cfg.correlation.enabled:
                volume = local_correlation(
                    self._check_map(query, "match", "query"),
                    self._check_map(ref, "match", "reference"),
                    self.cfg.correlation.radius,
                )
            for name in _BRANCHES:
                branch: Branch = getattr(self, name)
                q = self._check_map(query, name, "query")
                if isinstance(ref, ProjectedReference):
                    r = getattr(ref, name)
                else:
                    r = branch.proj.project_reference(self._check_map(ref, name, "reference"))
                paired = (branch.proj.project_query(q) + r).expand(n, -1, -1, -1)
                if volume is not None:
                    v = pool_volume(volume, tuple(paired.shape[2:]))
                    paired = paired + branch.corr(v.to(paired.dtype))
                latents[name] = branch.agg(paired)
        out["t"] = self.trans.head(latents["trans"])
        rep = self.cfg.rotation_repr
        out["rot_params"] = finalize_params(self.rot.head(latents["rot"]), rep)
        params = out["rot_params"]
        with torch.autocast(params.device.type, enabled=False):  # orthonormal in float32
            out["R"] = params_to_matrix(params.float(), rep)
        return out

    def pair_inputs(
        self, query: Features, ref: Features | ProjectedReference
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The checked maps of a pair batch as the exported pair stage takes them
        (``model.onnx_branches``): query trans, query rot, projected reference trans, rot."""
        _pair_batch(query, ref)
        if not isinstance(ref, ProjectedReference):
            ref = self.project_reference(ref)
        q = tuple(self._check_map(query, name, "query") for name in _BRANCHES)
        return (*q, ref.trans, ref.rot)

    def forward(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """Training forward. batch: 'query' and 'reference' images (B, 3, H, W), normalised.

        Both images go through the backbone as one 2B batch (shared weights).
        """
        query, ref = batch["query"], batch["reference"]
        if query.shape != ref.shape:
            raise ValueError(f"query {tuple(query.shape)} and reference {tuple(ref.shape)} differ")
        b = query.shape[0]
        feats = self.extract(torch.cat([query, ref], dim=0))
        return self.relative_pose(feats.take(slice(0, b)), feats.take(slice(b, None)))

    def _check_map(self, feats: Features, name: str, side: str) -> Tensor:
        x = getattr(feats, name)
        cfg_name = "correlation" if name == "match" else name
        h, w = branch_map_size(self.cfg, cfg_name)
        c = branch_channels(self.cfg, cfg_name)
        if x is None or x.dim() != 4 or tuple(x.shape[1:]) != (c, h, w):
            got = None if x is None else tuple(x.shape)
            raise ValueError(f"{side} features.{name} must be (B, {c}, {h}, {w}), got {got}")
        return x


def _pair_batch(query: Features, ref: Features) -> int:
    """The batch of a pair: equal sizes, or one side of 1 broadcast against the other."""
    bq, br = len(query), len(ref)
    if bq != br and 1 not in (bq, br):
        raise ValueError(f"query batch {bq} and reference batch {br} do not broadcast")
    return max(bq, br)


def _reduce(x: Tensor, b: BranchConfig) -> Tensor:
    """A branch's endpoint map reduced by ``b.pool`` as ``b.pool_mode`` says."""
    if b.pool == 1:
        return x
    if b.pool_mode == "unshuffle":
        return F.pixel_unshuffle(x, b.pool)
    return F.avg_pool2d(x, b.pool)


def build_model(cfg: ModelConfig) -> Relformer:
    """Relformer from its config (stays on CPU in train mode: callers move it and call .eval())."""
    return Relformer(cfg)
