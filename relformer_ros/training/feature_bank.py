"""Frozen-backbone features of every training image, computed once (with augmented copies).

With a frozen backbone the per-image features do not change during training, so they are
computed once: copy 0 of each image is the test-time view (resize + centre crop), copies 1.. are
train-time views (crop up to ``crop_shift`` px from the centre, centred by default, + colour
jitter, seeded by (seed, image, copy)). Training then
runs only the branches, which makes CPU training practical. The bank is cached on disk under a
key of everything it depends on, so a resumed run does not recompute it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import pathlib
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from relformer_ros.atomic import atomic_torch_save
from relformer_ros.config import to_dict
from relformer_ros.data.format_error import DataFormatError
from relformer_ros.data.frame import PosedFrame
from relformer_ros.data.image_io import read_rgb
from relformer_ros.data.intrinsics import Intrinsics, same_view
from relformer_ros.data.transforms import build_transform
from relformer_ros.data.view_rotation import ViewRotationConfig, rotate_view, sample_view_rotation
from relformer_ros.model.calibration import TranslationShrink
from relformer_ros.model.config import BranchConfig, ModelConfig
from relformer_ros.model.input_transform import DEFAULT_CROP_SHIFT, transform_config
from relformer_ros.model.relformer import Features, Relformer
from relformer_ros.model.symmetric import combine_directions

logger = logging.getLogger(__name__)

# 2: train-time views are centred crops (max_shift 0); 3: key by maps; 4: key by image size
# and pose too (a dataset re-rendered in place must not reuse the old features)
BANK_VERSION = 4
_BANK_TENSORS = ("trans", "rot", "global_desc", "match", "view_rotations")


@dataclasses.dataclass
class FeatureBank:
    """Features of N images × ``copies`` views; row ``i * copies + c`` is image i, view c.

    trans, rot: (N·copies, C, H, W) maps (None for the baseline variant); global_desc:
    (N·copies, 1280); match: the correlation map (None unless the model correlates). Stored in
    the bank's dtype; ``gather`` returns float32 ``Features``. view_rotations: (N·copies, 3, 3)
    float64 ``cam_from_virtual`` of each view (identity unless copies were turned,
    ``data.view_rotation``); None: all identity.
    """

    copies: int
    trans: Tensor | None
    rot: Tensor | None
    global_desc: Tensor
    match: Tensor | None = None
    view_rotations: Tensor | None = None

    @property
    def num_images(self) -> int:
        return self.global_desc.shape[0] // self.copies

    def gather(self, images: Tensor, copies: Tensor, device: torch.device | str) -> Features:
        """Features of (image, copy) index pairs, as float32 on ``device``."""
        rows = images * self.copies + copies

        def take(t: Tensor | None) -> Tensor | None:
            return None if t is None else t.index_select(0, rows).to(device, torch.float32)

        return Features(
            trans=take(self.trans),
            rot=take(self.rot),
            global_desc=take(self.global_desc),
            match=take(self.match),
        )

    def view_poses(self, world_from_cam: Tensor) -> Tensor:
        """(N, copies, 4, 4) poses of every view: ``world_from_cam · [cam_from_virtual | 0]``."""
        n = self.num_images
        poses = world_from_cam.to(torch.float64)[:, None].expand(n, self.copies, 4, 4).clone()
        if self.view_rotations is not None:
            turn = self.view_rotations.to(torch.float64).reshape(n, self.copies, 3, 3)
            poses[..., :3, :3] = poses[..., :3, :3] @ turn
        return poses

    @classmethod
    def cat(cls, banks: Sequence[FeatureBank]) -> FeatureBank:
        """One bank of the images of ``banks`` in order (same copies and stored maps)."""
        if not banks:
            raise ValueError("no banks to concatenate")
        copies = {b.copies for b in banks}
        if len(copies) != 1:
            raise ValueError(f"banks with different copies per image: {sorted(copies)}")

        def join(name: str) -> Tensor | None:
            parts = [getattr(b, name) for b in banks]
            if all(p is None for p in parts):
                return None
            if any(p is None for p in parts):
                raise ValueError(f"some banks store {name} maps and some do not")
            return torch.cat(parts)

        def turns(b: FeatureBank) -> Tensor:  # a bank without turns has identity ones
            if b.view_rotations is not None:
                return b.view_rotations.to(torch.float64)
            return torch.eye(3, dtype=torch.float64).expand(len(b.global_desc), 3, 3)

        any_turned = any(b.view_rotations is not None for b in banks)
        return cls(
            copies=copies.pop(),
            trans=join("trans"),
            rot=join("rot"),
            global_desc=join("global_desc"),
            match=join("match"),
            view_rotations=torch.cat([turns(b) for b in banks]) if any_turned else None,
        )

    def descriptors(self) -> np.ndarray:
        """(N, 1280) float32 global descriptors of the test-time view (for pair mining)."""
        return self.global_desc[:: self.copies].float().numpy()


def _turns_copies(view_rotation: ViewRotationConfig | None, copies: int) -> bool:
    """Whether the train-time copies (1..) are turned views."""
    return view_rotation is not None and view_rotation.enabled and copies > 1


def _map_key(b: BranchConfig) -> list:
    """What a branch's stored map depends on (the default pool mode keeps the older keys)."""
    key: list = [b.endpoint, b.pool]
    return key if b.pool_mode == "average" or b.pool == 1 else [*key, b.pool_mode]


def _size(path: pathlib.Path) -> int:
    try:
        return os.stat(path).st_size
    except OSError:
        return -1  # missing: reading it fails later with the reader's own error


def bank_key(
    model_cfg: ModelConfig,
    frames: Sequence[PosedFrame],
    copies: int,
    seed: int,
    view_rotation: ViewRotationConfig | None = None,
    crop_shift: int | None = DEFAULT_CROP_SHIFT,
) -> str:
    """Hash of everything the bank depends on (backbone, input, images, views).

    ``crop_shift`` enters the key only where train-time copies exist and it is not the default,
    so banks made before it existed keep their keys.
    """
    turned = _turns_copies(view_rotation, copies)
    shifted = copies > 1 and crop_shift != DEFAULT_CROP_SHIFT
    backbone = to_dict(model_cfg.backbone)
    payload = {
        "version": BANK_VERSION,
        "backbone": backbone,
        "input_size": list(model_cfg.input_size),
        "mean": list(model_cfg.normalization_mean),
        "std": list(model_cfg.normalization_std),
        "trans": _map_key(model_cfg.trans),
        "rot": _map_key(model_cfg.rot),
        # the transformer and conv variants read the same maps; the baseline stores none
        "maps": model_cfg.variant != "baseline",
        **(
            {"match": [model_cfg.correlation.endpoint, model_cfg.correlation.pool]}
            if model_cfg.correlation.enabled
            else {}
        ),
        **({"view_rotation": to_dict(view_rotation)} if turned else {}),
        **({"crop_shift": crop_shift} if shifted else {}),
        "copies": copies,
        "seed": seed,
        "images": [str(f.image_path) for f in frames],
        # what changes when a dataset is written again in place (paths stay the same)
        "sizes": [_size(f.image_path) for f in frames],
        "poses": hashlib.sha256(
            np.ascontiguousarray([f.world_from_cam for f in frames], dtype=np.float64).tobytes()
        ).hexdigest(),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


@torch.no_grad()
def compute_bank(
    model: Relformer,
    frames: Sequence[PosedFrame],
    copies: int = 1,
    seed: int = 0,
    dtype: torch.dtype = torch.float16,
    batch_size: int = 16,
    device: torch.device | str = "cpu",
    desc: str = "features",
    progress: bool = True,
    view_rotation: ViewRotationConfig | None = None,
    crop_shift: int | None = DEFAULT_CROP_SHIFT,
) -> FeatureBank:
    """Run the (frozen) backbone over ``frames`` × ``copies`` views.

    view_rotation: turn each train-time copy (1..) by a random rotation about the camera centre
        (``data.view_rotation``; needs the frames' intrinsics); the turns are stored.
    crop_shift: the train-time copies' crop offset from the centre in pixels of the resized
        image (``TransformConfig.max_shift``): 0 centred, None the paper's random crop.
    """
    if not frames:
        raise ValueError("no frames to extract features from")
    turned = _turns_copies(view_rotation, copies)
    tcfg = transform_config(model.cfg, max_shift=crop_shift)
    test_tf, train_tf = build_transform(tcfg, train=False), build_transform(tcfg, train=True)
    was_training = model.training
    model.eval()
    out: dict[str, list[Tensor]] = {"trans": [], "rot": [], "global_desc": [], "match": []}
    views: list[Tensor] = []
    turns = np.tile(np.eye(3), (len(frames) * copies, 1, 1)) if turned else None

    def flush() -> None:
        feats = model.extract(torch.stack(views).to(device), with_global=True)
        for name in out:
            t = getattr(feats, name)
            if t is not None:
                out[name].append(t.to("cpu", dtype))
        views.clear()

    for i, frame in enumerate(
        tqdm(frames, desc=desc, unit="img", leave=False, disable=not progress)
    ):
        image = read_rgb(frame.image_path)
        for c in range(copies):
            if c == 0:
                views.append(test_tf(image))
                continue
            if turns is not None:
                intr = _intrinsics(frame, image)
                R = sample_view_rotation(
                    view_rotation,
                    intr,
                    tcfg.crop / tcfg.resize,
                    np.random.default_rng([seed, i, c, 1]),
                )
                turns[i * copies + c] = R
                view = rotate_view(image, intr, R)
            else:
                view = image
            views.append(train_tf(view, np.random.default_rng([seed, i, c])))
        if len(views) >= batch_size:
            flush()
    if views:
        flush()
    model.train(was_training)
    return FeatureBank(
        copies=copies,
        **{name: torch.cat(parts) if parts else None for name, parts in out.items()},
        view_rotations=None if turns is None else torch.from_numpy(turns),
    )


def _intrinsics(frame: PosedFrame, image: np.ndarray) -> Intrinsics:
    if frame.intrinsics is None:
        raise ValueError(f"{frame.image_path}: turned views need the camera intrinsics")
    h, w = image.shape[:2]
    intr = frame.intrinsics
    if (intr.width, intr.height) == (w, h):
        return intr
    if not same_view((w, h), (intr.width, intr.height)):  # scaled per axis: non-square pixels
        raise DataFormatError(
            frame.image_path,
            f"image {w}x{h} is not the camera's {intr.width}x{intr.height} view rescaled "
            "(another aspect ratio): its intrinsics are unknown",
        )
    return intr.scaled(w, h)


def cached_bank(
    cache_dir: str | pathlib.Path,
    model: Relformer,
    frames: Sequence[PosedFrame],
    copies: int,
    seed: int,
    dtype: torch.dtype,
    device: torch.device | str,
    desc: str,
    progress: bool = True,
    view_rotation: ViewRotationConfig | None = None,
    crop_shift: int | None = DEFAULT_CROP_SHIFT,
) -> FeatureBank:
    """``compute_bank`` through an on-disk cache keyed by ``bank_key``."""
    key = bank_key(model.cfg, frames, copies, seed, view_rotation, crop_shift)
    path = pathlib.Path(cache_dir) / f"features-{key}.pt"
    if path.is_file():
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
            if data.get("key") == key and data["global_desc"].dtype == dtype:
                logger.info("loaded cached features %s", path)
                maps = {n: data.get(n) for n in _BANK_TENSORS}
                return FeatureBank(copies=data["copies"], **maps)
        except Exception as e:  # a corrupt cache is recomputed, never trusted
            logger.warning("ignoring unreadable feature cache %s: %s", path, e)
    bank = compute_bank(
        model,
        frames,
        copies,
        seed,
        dtype,
        device=device,
        desc=desc,
        progress=progress,
        view_rotation=view_rotation,
        crop_shift=crop_shift,
    )
    atomic_torch_save(
        {"key": key, "copies": bank.copies, **{n: getattr(bank, n) for n in _BANK_TENSORS}},
        path,
    )
    return bank


@torch.no_grad()
def predict_on_bank(
    model: Relformer,
    bank: FeatureBank,
    query_rows: np.ndarray,
    ref_rows: np.ndarray,
    device: torch.device | str = "cpu",
    batch: int = 64,
    symmetric: bool = False,
    shrink: TranslationShrink | None = None,
    outputs: tuple[str, ...] = ("t", "R"),
) -> tuple[np.ndarray, ...]:
    """Predictions float64 for image pairs of the bank's test-time view, one array per name in
    ``outputs``: by default (t (P, 3), R (P, 3, 3)); symmetric predictions also have
    'disagreement' (P,) and 't_forward', 'R_forward' (``combine_directions``).

    symmetric: average both pair orders (``relformer_ros.model.symmetric``), as the localizer
        does by default; shrink: then apply the model's calibrated translation shrink.
    Runs in eval mode (restoring the previous mode) in batches of ``batch``.
    """
    if shrink is not None and not symmetric:
        raise ValueError("a translation shrink applies to symmetric predictions only")
    was = model.training
    model.eval()
    parts: dict[str, list[np.ndarray]] = {name: [] for name in outputs}
    q_all, r_all = torch.as_tensor(query_rows), torch.as_tensor(ref_rows)
    for s in range(0, len(q_all), batch):
        q, r = q_all[s : s + batch], r_all[s : s + batch]
        view = torch.zeros(len(q), dtype=torch.long)
        fq, fr = bank.gather(q, view, device), bank.gather(r, view, device)
        out = model.relative_pose(fq, fr)
        if symmetric:
            back = model.relative_pose(fr, fq)
            out = combine_directions(out, back, model.cfg.translation_frame, shrink)
        for name in outputs:
            if name not in out:
                raise ValueError(f"no prediction output {name!r}; these exist: {sorted(out)}")
            parts[name].append(out[name].double().cpu().numpy())
    model.train(was)
    return tuple(np.concatenate(parts[name]) for name in outputs)
