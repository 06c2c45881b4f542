"""Experiment (docs/lab/notebook.md item 19): fine-tune the backbone stage under the
translation map.

Starts from the shipped ``relformer_ros/weights/default.pt`` (trained on
``config/train/turned.yaml``, frozen backbone). The backbone stays frozen up to MBConv block 7;
its 14×14×80 output is computed once for the recipe's 3 views of every training image (the same
turned views as the recipe's feature bank) and for the validation images. Blocks 8-10 (the stage
whose output is ``reduction_4``, the translation map) and the translation branch are trained on
the recipe's L1 translation loss; the rotation branch is frozen, so rotations stay the shipped
model's. Validation: the recipe's 256 validation pairs, forward and symmetric, before the first
and after every epoch. The recipe's own cached features (``runs/turned*/cache``) are reused for
pair mining and the rotation maps when present, else computed into OUT_DIR.

    python experiments/scripts/finetune_translation_stage.py runs/finetune_stage5 --epochs 1

Not a product path: it uses the trainer's internals, and a fine-tuned stage also changes the
global descriptor the localizer retrieves with (``reduction_6`` lies after it).
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 (the torch idiom)
from tqdm import tqdm

from relformer_ros.atomic import atomic_torch_save, atomic_write_text
from relformer_ros.data.datasets import load_frames
from relformer_ros.data.pairs import mine_pairs
from relformer_ros.geometry.poses import relative_pose
from relformer_ros.model.checkpoint import load_checkpoint, save_checkpoint
from relformer_ros.model.relformer import Features
from relformer_ros.training.config import load_train_config
from relformer_ros.training.feature_bank import FeatureBank, bank_key, cached_bank, compute_bank
from relformer_ros.training.trainer import (
    _epoch_pairs,
    evaluate_pairs,
    validation_pairs,
    warmup_factor,
)

SPLIT = 8  # blocks [SPLIT, 11) are fine-tuned; 11 starts the stage after reduction_4
LR_STAGE, LR_BRANCH = 1e-4, 2.5e-4  # the recipe's last learning rate for the branch


class _Stem(torch.nn.Module):
    """``extract`` returns the output of block SPLIT - 1 as ``trans`` (for ``compute_bank``)."""

    def __init__(self, model) -> None:
        super().__init__()
        self.model = model
        self.cfg = model.cfg

    @torch.no_grad()
    def extract(self, images, with_global=True):
        net = self.model.backbone.net
        x = net._swish(net._bn0(net._conv_stem(images)))
        for block in net._blocks[:SPLIT]:
            x = block(x)
        return Features(trans=x)


def _tail(model, x, pool: int):
    """Blocks SPLIT..10 -> reduction_4 -> the translation map (average-pooled by ``pool``)."""
    for block in model.backbone.net._blocks[SPLIT:11]:
        x = block(x)
    return F.avg_pool2d(x, pool)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=pathlib.Path)
    p.add_argument("--epochs", type=int, default=1)
    p.add_argument("--max-steps", type=int, default=0, help="stop each epoch early (smoke test)")
    p.add_argument("--config", default="config/train/turned.yaml")
    p.add_argument("--model", default="relformer_ros/weights/default.pt")
    args = p.parse_args()
    torch.set_num_threads(2)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    cfg = load_train_config(args.config)
    model, _, _ = load_checkpoint(args.model)
    pool = cfg.model.trans.pool
    caches = [pathlib.Path(c) for c in ("runs/turned/cache", "runs/turned_mixed/cache")]

    def recipe_bank(frames, copies, view_rotation):
        key = bank_key(model.cfg, frames, copies, cfg.seed, view_rotation)
        for folder in caches:
            path = folder / f"features-{key}.pt"
            if path.is_file():
                data = torch.load(path, weights_only=True)
                maps = ("trans", "rot", "global_desc", "match", "view_rotations")
                return FeatureBank(copies=data["copies"], **{n: data.get(n) for n in maps})
        return cached_bank(
            out, model, frames, copies, cfg.seed, torch.float16, "cpu", "features", True,
            view_rotation,
        )  # fmt: skip

    def stem_maps(frames, copies, view_rotation):
        key = bank_key(model.cfg, frames, copies, cfg.seed, view_rotation)
        path = out / f"stem-{SPLIT}-{key}.pt"
        if path.is_file():
            return torch.load(path, weights_only=True)
        bank = compute_bank(
            _Stem(model), frames, copies, cfg.seed, torch.float16, 16, "cpu", "stem maps", True,
            view_rotation,
        )  # fmt: skip
        atomic_torch_save(bank.trans, path)
        return bank.trans

    frames = load_frames(cfg.train_data)
    bank = recipe_bank(frames, cfg.feature_copies, cfg.view_rotation)
    stem = stem_maps(frames, cfg.feature_copies, cfg.view_rotation)
    val_frames = load_frames(cfg.val_data)
    val_bank = recipe_bank(val_frames, 1, None)
    val_stem = stem_maps(val_frames, 1, None)
    mined = mine_pairs(frames, bank.descriptors(), cfg=cfg.train_data.mining)
    queries = np.array([i for i, n in enumerate(mined.neighbours) if len(n)], dtype=np.int64)
    frame = cfg.model.translation_frame
    val_pairs = validation_pairs(
        val_frames, val_bank, cfg.val_pairs, cfg.seed, frame, cfg.val_overlap
    )

    def validate() -> dict:
        model.eval()
        with torch.no_grad():
            trans = torch.cat(
                [
                    _tail(model, val_stem[s : s + 64].float(), pool)
                    for s in range(0, len(val_stem), 64)
                ]
            )
        vb = FeatureBank(copies=1, trans=trans, rot=val_bank.rot, global_desc=val_bank.global_desc)
        return {
            "forward": evaluate_pairs(model, vb, val_pairs, "cpu", False),
            "symmetric": evaluate_pairs(model, vb, val_pairs, "cpu", True),
        }

    history = [{"epoch": 0, **validate()}]
    print(json.dumps(history[-1]), flush=True)
    for param in model.parameters():
        param.requires_grad_(False)
    stage = [q for b in model.backbone.net._blocks[SPLIT:11] for q in b.parameters()]
    branch = list(model.trans.parameters())
    for param in stage + branch:
        param.requires_grad_(True)
    opt = torch.optim.Adam(
        [{"params": stage, "lr": LR_STAGE}, {"params": branch, "lr": LR_BRANCH}],
        betas=cfg.optim.betas, eps=cfg.optim.eps, weight_decay=cfg.optim.weight_decay,
    )  # fmt: skip
    view_poses = bank.view_poses(torch.as_tensor(np.stack([f.world_from_cam for f in frames])))
    copies, bs, step = bank.copies, cfg.optim.batch_size, 0
    for epoch in range(args.epochs):
        rng = np.random.default_rng([cfg.seed, 100 + epoch])  # pairs the recipe never drew
        q, r, cq, cr = _epoch_pairs(mined.neighbours, queries, cfg.pairs_per_epoch, copies, rng)
        _, t_rel = relative_pose(view_poses[r, cr], view_poses[q, cq], frame=frame)
        t_rel = t_rel.float()
        model.train()  # the frozen backbone's BatchNorm stays in eval (EfficientNetBackbone)
        total, n_batches = 0.0, len(q) // bs
        if args.max_steps:
            n_batches = min(n_batches, args.max_steps)
        bar = tqdm(range(n_batches), desc=f"epoch {epoch + 1}", mininterval=30)
        for b in bar:
            sl = slice(b * bs, (b + 1) * bs)
            rows = torch.cat(
                [
                    torch.as_tensor(q[sl]) * copies + torch.as_tensor(cq[sl]),
                    torch.as_tensor(r[sl]) * copies + torch.as_tensor(cr[sl]),
                ]
            )
            trans = _tail(model, stem.index_select(0, rows).float(), pool)
            rot = bank.rot.index_select(0, rows).float()
            n = len(rows) // 2
            pred = model.relative_pose(
                Features(trans=trans[:n], rot=rot[:n]), Features(trans=trans[n:], rot=rot[n:])
            )
            loss = (pred["t"] - t_rel[sl]).abs().sum(-1).mean()  # the recipe's L1 on Δx
            for group, base in zip(opt.param_groups, (LR_STAGE, LR_BRANCH), strict=True):
                group["lr"] = base * warmup_factor(step, 100)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            total += float(loss.detach())
            bar.set_postfix(loss=f"{total / (b + 1):.3f}", refresh=False)
        history.append({"epoch": epoch + 1, "train_loss_t": total / n_batches, **validate()})
        print(json.dumps(history[-1]), flush=True)
        save_checkpoint(
            out / f"epoch-{epoch + 1:03d}.pt",
            model,
            extra={"experiment": f"default.pt + blocks {SPLIT}-10 and translation branch tuned"},
        )
        atomic_write_text(out / "history.json", json.dumps(history, indent=1))


if __name__ == "__main__":
    main()
