"""The training loop: pairs from mined pools, the paper's optimiser, validation, resume, DDP.

``train(cfg)`` runs one training job end to end and returns its summary. Outputs in
``cfg.output_dir``:

- ``last.pt`` / ``best.pt``: model checkpoints (``relformer_ros.model.checkpoint`` format);
  ``best`` by the validation score (median errors relative to the nearest-anchor baseline).
- ``epoch-NNN.pt``: every ``checkpoint_every_epochs`` epochs, when set.
- ``last.state.pt``: weights, optimiser, schedule, loss weights and RNG states for ``resume``.
- ``train_log.csv``: one row per logged step; ``history.json``: one record per epoch.
- ``config.yaml``: the resolved training config.

Multi-GPU: launched with ``torchrun --nproc_per_node N``, each process takes every N-th pair of
the epoch and DistributedDataParallel averages the gradients; only rank 0 writes files.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import os
import pathlib
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import yaml
from torch import Tensor, nn
from tqdm import tqdm

from relformer_ros.atomic import atomic_torch_save, atomic_write_text
from relformer_ros.config import to_dict
from relformer_ros.data.frame import PosedFrame
from relformer_ros.data.pairs import PairMiningConfig, mine_pairs
from relformer_ros.geometry.errors import pose_errors
from relformer_ros.geometry.poses import apply_relative_pose, relative_pose
from relformer_ros.model.checkpoint import load_checkpoint, save_checkpoint
from relformer_ros.model.config import ModelConfig
from relformer_ros.model.inference import BF16_FLAGS, cpu_bf16_flags
from relformer_ros.model.losses import build_loss
from relformer_ros.model.relformer import Features, Relformer, build_model
from relformer_ros.training.config import TrainConfig
from relformer_ros.training.feature_bank import FeatureBank, cached_bank, predict_on_bank
from relformer_ros.training.frames import load_frames

logger = logging.getLogger(__name__)

LOG_EVERY = 20


@dataclasses.dataclass(frozen=True)
class PairSet:
    """Index pairs into one FeatureBank with their ground truth.

    query, ref: (P,) image indices; world_from_query / world_from_ref: (P, 4, 4) float64;
    t_rel (P, 3), R_rel (P, 3, 3): targets in the model's translation frame.
    """

    query: np.ndarray
    ref: np.ndarray
    world_from_query: np.ndarray
    world_from_ref: np.ndarray
    t_rel: np.ndarray
    R_rel: np.ndarray

    @classmethod
    def of(cls, frames: Sequence[PosedFrame], q: np.ndarray, r: np.ndarray, frame: str) -> PairSet:
        poses = np.stack([f.world_from_cam for f in frames])
        wq, wr = poses[q], poses[r]
        R_rel, t_rel = relative_pose(wr, wq, frame=frame)
        return cls(q, r, wq, wr, np.asarray(t_rel), np.asarray(R_rel))

    def __len__(self) -> int:
        return int(self.query.shape[0])


class _PairModule(nn.Module):
    """``forward(query, ref) = model.relative_pose`` so DDP's gradient hooks see the call."""

    def __init__(self, model: Relformer) -> None:
        super().__init__()
        self.model = model

    def forward(self, query: Features, ref: Features) -> dict[str, Tensor]:
        return self.model.relative_pose(query, ref)


@dataclasses.dataclass(frozen=True)
class TrainResult:
    """Paths and figures of a finished run."""

    output_dir: pathlib.Path
    last_checkpoint: pathlib.Path
    best_checkpoint: pathlib.Path
    steps: int
    epochs: int
    history: list[dict[str, Any]]


def _device(name: str) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device 'cuda' requested but CUDA is not available")
    return torch.device(name)


def _dist() -> tuple[int, int]:
    """(rank, world size); initialises the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    if not torch.distributed.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        torch.distributed.init_process_group(backend=backend)
    return torch.distributed.get_rank(), world


def validation_pairs(
    frames: Sequence[PosedFrame],
    bank: FeatureBank,
    count: int,
    seed: int,
    frame: str,
    overlap: tuple[float, float] | None = (1.0, 30.0),
) -> PairSet:
    """Up to ``count`` queries, each with the most similar frame of another sequence.

    overlap: (metres, degrees) bounds on the reference's pose relative to the query's;
        None: pure descriptor retrieval.
    """
    if overlap is None:
        cfg = PairMiningConfig(num_neighbors=1, max_distance=None, max_angle_deg=None,
                               exclude_same_sequence=True)  # fmt: skip
    else:
        cfg = PairMiningConfig(num_neighbors=len(frames), max_distance=overlap[0],
                               max_angle_deg=overlap[1], exclude_same_sequence=True)  # fmt: skip
    pool = mine_pairs(frames, bank.descriptors(), cfg=cfg)
    queries = pool.query_indices
    if len(queries) == 0:
        raise ValueError(
            "no validation pairs: every scene needs two sequences that overlap within val_overlap"
        )
    rng = np.random.default_rng([seed, 7])
    if len(queries) > count:
        queries = np.sort(rng.choice(queries, count, replace=False))
    refs = np.array([pool.neighbours[q][0] for q in queries])
    return PairSet.of(frames, queries, refs, frame)


def evaluate_pairs(
    model: Relformer,
    bank: FeatureBank,
    pairs: PairSet,
    device: torch.device,
    symmetric: bool = False,
) -> dict[str, float]:
    """Median errors of the recovered query poses and of the nearest-anchor baseline.

    symmetric: the model's predictions averaged over both pair orders.
    """
    t, R = predict_on_bank(model, bank, pairs.query, pairs.ref, device, symmetric=symmetric)
    est = np.asarray(
        apply_relative_pose(pairs.world_from_ref, R, t, frame=model.cfg.translation_frame)
    )
    pos, rot = pose_errors(est, pairs.world_from_query)
    base_pos, base_rot = pose_errors(pairs.world_from_ref, pairs.world_from_query)
    return {
        "val_median_position_m": float(np.median(pos)),
        "val_median_rotation_deg": float(np.median(rot)),
        "nearest_median_position_m": float(np.median(base_pos)),
        "nearest_median_rotation_deg": float(np.median(base_rot)),
        "val_pairs": len(pairs),
    }


def _score(metrics: dict[str, float]) -> float:
    """Lower is better: median errors relative to the nearest-anchor baseline, summed."""
    p = metrics["val_median_position_m"] / max(metrics["nearest_median_position_m"], 1e-9)
    r = metrics["val_median_rotation_deg"] / max(metrics["nearest_median_rotation_deg"], 1e-9)
    return p + r


def warmup_factor(step: int, warmup_steps: int) -> float:
    """Linear learning-rate warm-up: (step + 1) / warmup_steps for the first steps, then 1."""
    return 1.0 if warmup_steps <= 0 else min(1.0, (step + 1) / warmup_steps)


def _epoch_pairs(
    pool_neighbours: Sequence[np.ndarray],
    queries: np.ndarray,
    count: int,
    copies: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, ...]:
    """(query, ref, query copy, ref copy) index arrays of one epoch's pairs."""
    if count > 0:
        q = rng.choice(queries, count, replace=len(queries) < count)
    else:
        q = rng.permutation(queries)
    r = np.array([rng.choice(pool_neighbours[i]) for i in q], dtype=np.int64)
    cq = rng.integers(0, copies, len(q))
    cr = rng.integers(0, copies, len(q))
    return q.astype(np.int64), r, cq, cr


def bf16_autocast(precision: str, device: torch.device) -> bool:
    """Whether ``precision`` runs the branches under bf16 autocast on ``device``: not on a CPU
    without native bf16, where it is emulated (6.7 s per step of the shipped recipe on a 2-core
    AMD EPYC against 0.35 s in fp32), so it trains in fp32 there, with a warning."""
    if precision != "bf16":
        return False
    if device.type == "cpu" and not cpu_bf16_flags():
        logger.warning(
            "precision bf16 requested but this CPU has no native bf16 (%s): bf16 autocast would "
            "be emulated, many times slower; training in fp32",
            " / ".join(BF16_FLAGS),
        )
        return False
    return True


def train(cfg: TrainConfig, resume: bool = False, progress: bool = True) -> TrainResult:
    """Run (or resume) the training job ``cfg``; see the module docstring for its outputs."""
    if not cfg.precompute_features:
        raise NotImplementedError(
            "end-to-end training (precompute_features: false) is not implemented yet; "
            "set model.backbone.freeze and precompute_features"
        )
    rank, world = _dist()
    device = _device(cfg.device)
    if world > 1 and device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(device)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    out = pathlib.Path(cfg.output_dir)
    is_main = rank == 0
    if is_main:
        out.mkdir(parents=True, exist_ok=True)

    if resume:
        finished = _finished_run(cfg, out)
        if finished is not None:  # nothing left to train: no features to compute either
            return finished

    torch.manual_seed(cfg.seed)
    model = build_model(cfg.model)
    if cfg.init_checkpoint and not resume:
        start, _, meta = load_checkpoint(cfg.init_checkpoint, expected=cfg.model)
        model.load_state_dict(start.state_dict())
        logger.info(
            "weights from %s (fingerprint %s)", cfg.init_checkpoint, meta["fingerprint"][:12]
        )
    model = model.to(device)
    bf16 = bf16_autocast(cfg.precision, device)
    loss_fn = build_loss(cfg.loss, cfg.model.rotation_repr).to(device)
    frame = cfg.model.translation_frame
    dtype = torch.float16 if cfg.feature_dtype == "float16" else torch.float32

    # Features: every rank needs the whole bank (concurrent cache saves are atomic renames).
    cache = pathlib.Path(cfg.feature_cache_dir) if cfg.feature_cache_dir else out / "cache"
    train_frames: list[PosedFrame] = []
    parts: list[FeatureBank] = []
    neighbours: list[np.ndarray] = []
    for i, data in enumerate((cfg.train_data, *cfg.extra_train_data)):
        where = "train_data" if i == 0 else f"extra_train_data[{i - 1}]"
        frames = load_frames(data)
        bank = cached_bank(
            cache,
            model,
            frames,
            cfg.feature_copies,
            cfg.seed,
            dtype,
            device,
            "train features" if i == 0 else f"train features {i + 1}",
            progress,
            cfg.view_rotation,
            crop_shift=cfg.crop_shift,
        )
        pool = mine_pairs(frames, bank.descriptors(), cfg=data.mining)
        if len(pool.query_indices) == 0:
            raise ValueError(f"pair mining found no training pairs: loosen {where}.mining bounds")
        offset = len(train_frames)  # this part's images follow the previous parts' in the bank
        neighbours += [n + offset for n in pool.neighbours]
        train_frames += frames
        parts.append(bank)
    bank = FeatureBank.cat(parts) if len(parts) > 1 else parts[0]
    queries = np.array([i for i, n in enumerate(neighbours) if len(n)], dtype=np.int64)
    logger.info("%d training queries with a pool (mean pool %.1f)", len(queries),
                np.mean([len(neighbours[q]) for q in queries]))  # fmt: skip

    val_bank: FeatureBank | None = None
    val_pairs: PairSet | None = None
    if cfg.val_data is not None and is_main:
        val_frames = load_frames(cfg.val_data)
        val_bank = cached_bank(
            cache, model, val_frames, 1, cfg.seed, dtype, device, "val features", progress
        )
        val_pairs = validation_pairs(
            val_frames, val_bank, cfg.val_pairs, cfg.seed, frame, cfg.val_overlap
        )

    params = [p for p in model.parameters() if p.requires_grad]
    params += [p for p in loss_fn.parameters() if p.requires_grad]
    o = cfg.optim
    opt = torch.optim.Adam(params, lr=o.lr, betas=o.betas, eps=o.eps, weight_decay=o.weight_decay)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=o.step_epochs, gamma=o.gamma)
    pair_module: nn.Module = _PairModule(model)
    if world > 1:
        ids = [device.index] if device.type == "cuda" else None
        pair_module = nn.parallel.DistributedDataParallel(pair_module, device_ids=ids)

    start_epoch, step, best = 0, 0, math.inf
    history: list[dict[str, Any]] = []
    last_path, best_path, state_path = out / "last.pt", out / "best.pt", out / "last.state.pt"
    if resume:
        start_epoch, step, best, history = _resume(
            model, loss_fn, opt, sched, last_path, state_path
        )
        logger.info("resumed from %s at epoch %d, step %d", last_path, start_epoch, step)
    if is_main:  # after the resume checks: a refused resume leaves the run's config as it was
        atomic_write_text(out / "config.yaml", yaml.safe_dump(to_dict(cfg), sort_keys=False))
    # a fresh run in a used folder must not report the previous run's best.pt as its own
    best_written = resume and best_path.is_file()

    log_file = None
    writer = None
    if is_main:
        new_log = not (resume and (out / "train_log.csv").is_file())
        log_file = (out / "train_log.csv").open("w" if new_log else "a", newline="")
        writer = csv.writer(log_file)
        if new_log:
            writer.writerow(["step", "epoch", "lr", "loss", "loss_t", "loss_rot", "s_x", "s_q"])

    # every view's pose: a turned copy (cfg.view_rotation) is a camera turned about its centre
    view_poses = bank.view_poses(
        torch.as_tensor(np.stack([f.world_from_cam for f in train_frames]))
    )
    stop = False
    try:
        for epoch in range(start_epoch, cfg.epochs):
            rng = np.random.default_rng([cfg.seed, epoch])
            q, r, cq, cr = _epoch_pairs(neighbours, queries, cfg.pairs_per_epoch, bank.copies, rng)
            q, r, cq, cr = (a[rank::world] for a in (q, r, cq, cr))
            R_rel, t_rel = relative_pose(view_poses[r, cr], view_poses[q, cq], frame=frame)
            R_rel, t_rel = R_rel.float(), t_rel.float()
            model.train()
            bs = o.batch_size
            n_batches = len(q) // bs
            sums, done, dir_sum = np.zeros(3), 0, 0.0
            bar = tqdm(
                range(n_batches),
                desc=f"epoch {epoch + 1}/{cfg.epochs}",
                disable=not (progress and is_main),
                leave=False,
            )
            for b in bar:
                sl = slice(b * bs, (b + 1) * bs)
                qi, ri = torch.as_tensor(q[sl]), torch.as_tensor(r[sl])
                qf = bank.gather(qi, torch.as_tensor(cq[sl]), device)
                rf = bank.gather(ri, torch.as_tensor(cr[sl]), device)
                with torch.autocast(device.type, torch.bfloat16, enabled=bf16):
                    pred = pair_module(qf, rf)
                pred = {k: v.float() for k, v in pred.items()}
                losses = loss_fn(pred, t_rel[sl].to(device), R_rel[sl].to(device))
                opt.zero_grad(set_to_none=True)
                losses["loss"].backward()
                if o.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(params, o.grad_clip)
                bases = sched.get_last_lr()
                warm = warmup_factor(step, o.warmup_steps)
                for group, base in zip(opt.param_groups, bases, strict=True):
                    group["lr"] = base * warm
                opt.step()
                for group, base in zip(opt.param_groups, bases, strict=True):
                    group["lr"] = base  # the epoch schedule never sees the warm-up factor
                step += 1
                vals = [float(losses[k].detach()) for k in ("loss", "loss_t", "loss_rot")]
                sums += vals
                dir_sum += float(losses["loss_dir"])
                done += 1
                if writer is not None and step % LOG_EVERY == 0:
                    lr = bases[0] * warm
                    s_x, s_q = float(losses["s_x"]), float(losses["s_q"])
                    row = [step, epoch, lr, *(f"{v:.6g}" for v in vals), f"{s_x:.4f}", f"{s_q:.4f}"]
                    writer.writerow(row)
                    bar.set_postfix(loss=f"{vals[0]:.3f}", t=f"{vals[1]:.3f}", rot=f"{vals[2]:.3f}")
                if cfg.max_steps and step >= cfg.max_steps:
                    stop = True
                    break
            sched.step()
            record: dict[str, Any] = {
                "epoch": epoch + 1,
                "step": step,
                "lr": opt.param_groups[0]["lr"],
                "train_loss": float(sums[0] / max(done, 1)),
                "train_loss_t": float(sums[1] / max(done, 1)),
                "train_loss_rot": float(sums[2] / max(done, 1)),
                "train_loss_dir": dir_sum / max(done, 1),  # 1 - cos of the Δx directions
                "s_x": float(loss_fn.s_x.detach()),
                "s_q": float(loss_fn.s_q.detach()),
                "time": time.time(),
            }
            last_epoch = epoch + 1 == cfg.epochs or stop
            if is_main:
                if val_pairs is not None and (
                    (epoch + 1) % cfg.val_every_epochs == 0 or last_epoch
                ):
                    record.update(
                        evaluate_pairs(model, val_bank, val_pairs, device, cfg.val_symmetric)
                    )
                    score = _score(record)
                    record["val_score"] = score
                    if score < best:
                        best = score
                        save_checkpoint(best_path, model, extra=_extra(cfg, record))
                        best_written = True
                history.append(record)
                logger.info(
                    "epoch %d: %s",
                    epoch + 1,
                    {k: round(v, 4) if isinstance(v, float) else v for k, v in record.items()},
                )
                fp = save_checkpoint(last_path, model, extra=_extra(cfg, record))
                every = cfg.checkpoint_every_epochs
                if every > 0 and (epoch + 1) % every == 0:
                    save_checkpoint(
                        out / f"epoch-{epoch + 1:03d}.pt", model, extra=_extra(cfg, record)
                    )
                # the state carries its own weights: a crash between the two writes leaves a
                # last.pt one epoch ahead of it, and the run resumes from the state's epoch
                state = {
                    "epoch": epoch + 1, "step": step, "best": best, "fingerprint": fp,
                    "model": model.state_dict(), "optimizer": opt.state_dict(),
                    "scheduler": sched.state_dict(),
                    "loss": loss_fn.state_dict(), "torch_rng": torch.get_rng_state(),
                    "history": json.dumps(history),
                }  # fmt: skip
                atomic_torch_save(state, state_path)
                atomic_write_text(out / "history.json", json.dumps(history, indent=2))
                if not best_written:
                    save_checkpoint(best_path, model, extra=_extra(cfg, record))
                    best_written = True
                log_file.flush()
            if stop:
                break
    finally:
        if log_file is not None:
            log_file.close()
    return TrainResult(out, last_path, best_path, step, len(history), history)


def _extra(cfg: TrainConfig, record: dict[str, Any]) -> dict[str, Any]:
    return {"train_config": json.dumps(to_dict(cfg)), "metrics": json.dumps(record)}


def _finished_run(cfg: TrainConfig, out: pathlib.Path) -> TrainResult | None:
    """The result of a run in ``out`` that already trained ``cfg.epochs`` epochs, else None."""
    last_path, state_path = out / "last.pt", out / "last.state.pt"
    if not (last_path.is_file() and state_path.is_file()):
        return None  # _resume reports what is missing
    state = torch.load(state_path, map_location="cpu", weights_only=True)
    if int(state["epoch"]) < cfg.epochs:
        return None
    _checked_last(cfg.model, last_path, state_path, state)
    history = json.loads(state["history"])
    logger.info(
        "%s already trained %d of %d epochs (step %d): nothing to do",
        out, int(state["epoch"]), cfg.epochs, int(state["step"]),
    )  # fmt: skip
    return TrainResult(out, last_path, out / "best.pt", int(state["step"]), len(history), history)


def _checked_last(
    model_cfg: ModelConfig, last_path: pathlib.Path, state_path: pathlib.Path, state: dict
) -> Relformer:
    """``last.pt`` as a model, after checking that ``state`` (last.state.pt) belongs to it."""
    saved, _, meta = load_checkpoint(last_path, expected=model_cfg)
    if meta["fingerprint"] != state["fingerprint"]:
        raise RuntimeError(
            f"cannot resume: {state_path} belongs to another checkpoint than {last_path}"
        )
    return saved


def _resume(model, loss_fn, opt, sched, last_path, state_path):
    if not (last_path.is_file() and state_path.is_file()):
        raise FileNotFoundError(f"cannot resume: {last_path} or {state_path} is missing")
    state = torch.load(state_path, map_location="cpu", weights_only=True)
    if "model" in state:
        # its own weights (since 2026-12-17); last.pt only has to hold the same model config
        load_checkpoint(last_path, expected=model.cfg)
        model.load_state_dict(state["model"])
    else:
        saved = _checked_last(model.cfg, last_path, state_path, state)
        model.load_state_dict(saved.state_dict())
    opt.load_state_dict(state["optimizer"])
    sched.load_state_dict(state["scheduler"])
    loss_fn.load_state_dict(state["loss"])
    torch.set_rng_state(state["torch_rng"])
    return state["epoch"], state["step"], float(state["best"]), json.loads(state["history"])
