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
import io
import json
import logging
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

from relformer_ros.atomic import atomic_write_text, remove_stale_temp_files_in
from relformer_ros.config import to_dict
from relformer_ros.data.datasets import load_frames, scene_dirs
from relformer_ros.data.frame import PosedFrame
from relformer_ros.data.pairs import PairMiningConfig, mine_pairs
from relformer_ros.geometry.errors import pose_errors
from relformer_ros.geometry.poses import apply_relative_pose, relative_pose
from relformer_ros.model.checkpoint import load_checkpoint, save_checkpoint
from relformer_ros.model.inference import BF16_FLAGS, cpu_bf16_flags
from relformer_ros.model.losses import build_loss
from relformer_ros.model.relformer import Features, Relformer, build_model
from relformer_ros.training.config import TrainConfig
from relformer_ros.training.feature_bank import FeatureBank, cached_bank, predict_on_bank
from relformer_ros.training.train_state import (
    RunPaths,
    TrainState,
    check_resumable,
    finished_run,
)

logger = logging.getLogger(__name__)

LOG_EVERY = 20
"""Steps between rows of train_log.csv (and the bar's loss); every epoch's last step too."""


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
        raise ValueError("device 'cuda' requested but CUDA is not available")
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


@dataclasses.dataclass(frozen=True)
class TrainingData:
    """The training bank and its pair pools: ``neighbours[i]`` are the bank images query ``i``
    pairs with; ``queries`` those with a pool; ``view_poses`` every (image, copy) pose."""

    bank: FeatureBank
    neighbours: list[np.ndarray]
    queries: np.ndarray
    view_poses: Tensor


@dataclasses.dataclass(frozen=True)
class ValidationData:
    bank: FeatureBank
    pairs: PairSet


class RunExistsError(FileExistsError):
    """A fresh run was asked for in a folder that holds another run's checkpoints."""


def run_checkpoints(out: pathlib.Path) -> list[pathlib.Path]:
    """The checkpoints and state a run left in ``out`` (its logs a new run rewrites; the
    feature cache is shared)."""
    found = [out / n for n in ("last.pt", "best.pt", "last.state.pt") if (out / n).is_file()]
    return found + sorted(out.glob("epoch-[0-9][0-9][0-9]*.pt"))


def _start_fresh(paths: RunPaths, overwrite: bool, is_main: bool) -> None:
    """Refuse a fresh run over another one's checkpoints, or with ``overwrite`` remove them
    first (rank 0), so that no file of the old run is left beside the new run's."""
    old = run_checkpoints(paths.out)
    if not old:
        return
    if not overwrite:
        raise RunExistsError(
            f"{paths.out} holds a run ({', '.join(p.name for p in old[:4])}"
            f"{', …' if len(old) > 4 else ''}): --resume continues it, --overwrite replaces it, "
            "or give another output_dir"
        )
    if is_main:
        logger.warning("overwrite: removing the previous run's %s", [p.name for p in old])
        for f in old:
            f.unlink(missing_ok=True)


def train(
    cfg: TrainConfig, resume: bool = False, progress: bool = True, overwrite: bool = False
) -> TrainResult:
    """Run (or resume) the training job ``cfg``; see the module docstring for its outputs.

    Raises (before any feature is computed or file written):
        FileNotFoundError: a training or validation data root that is not a folder.
        RunExistsError: a fresh run in a folder holding a run, without ``overwrite``.
        FileNotFoundError, CheckpointError, ResumeError: a resume that cannot continue the
            run in ``output_dir`` as it began (``train_state.check_resumable``).
    """
    for data_cfg in (cfg.train_data, cfg.val_data):  # a typo before the long feature pass
        if data_cfg is not None:
            scene_dirs(data_cfg)
    rank, world, device = _setup(cfg)
    paths, is_main = RunPaths(pathlib.Path(cfg.output_dir)), rank == 0
    if is_main and paths.out.is_dir():
        remove_stale_temp_files_in(paths.out)  # a killed run's half-written checkpoint
    if resume:
        check_resumable(paths, cfg)
        done = finished_run(paths, cfg.model, cfg.epochs, cfg.max_steps)
        if done is not None:  # nothing left to train: no features to compute either
            logger.info("%s already trained %d of %d epochs (step %d, max_steps %d): nothing "
                        "to do", paths.out, len(done[1]), cfg.epochs, done[0],
                        cfg.max_steps)  # fmt: skip
            return TrainResult(paths.out, paths.last, paths.best, done[0], len(done[1]), done[1])
    else:
        _start_fresh(paths, overwrite, is_main)
    if is_main:
        paths.out.mkdir(parents=True, exist_ok=True)

    torch.manual_seed(cfg.seed)
    model = _initial_model(cfg, resume).to(device)
    loss_fn = build_loss(cfg.loss, cfg.model.rotation_repr).to(device)
    cache = pathlib.Path(cfg.feature_cache_dir) if cfg.feature_cache_dir else paths.out / "cache"
    data = training_data(cfg, model, cache, device, progress)
    val = validation_data(cfg, model, cache, device, progress) if is_main else None
    state = TrainState.new(model, loss_fn, cfg.optim)
    if resume:
        state.restore(paths)
        _warn_if_cut_short(state)
    if is_main:  # after the resume checks: a refused resume leaves the run's config as it was
        atomic_write_text(paths.out / "config.yaml", yaml.safe_dump(to_dict(cfg), sort_keys=False))
    pair_module: nn.Module = _PairModule(model)
    if world > 1:
        ids = [device.index] if device.type == "cuda" else None
        pair_module = nn.parallel.DistributedDataParallel(pair_module, device_ids=ids)
    best_written = resume and paths.best.is_file()
    step_fn = _Step(state, pair_module, cfg, device)
    resumed_at = state.step if resume else None
    with _TrainLog(paths.out / "train_log.csv", resumed_at, enabled=is_main) as log:
        for epoch in range(state.epoch, cfg.epochs):
            bar = progress and is_main
            record, stop = train_one_epoch(step_fn, data, epoch, (rank, world), log, bar)
            state.epoch = epoch + 1
            if is_main:
                log.flush()  # the epoch's rows are out before the state that counts them
                last = state.epoch == cfg.epochs or stop
                end_epoch(state, record, cfg, val, device, paths, best_written, last)
                best_written = True  # end_epoch writes best.pt if no epoch of this run has
            if stop:
                break
    return TrainResult(
        paths.out, paths.last, paths.best, state.step, len(state.history), state.history
    )


def _warn_if_cut_short(state: TrainState) -> None:
    last = state.history[-1] if state.history else {}
    if last.get("cut_short"):
        logger.warning(
            "epoch %d of this run was cut short by max_steps at step %d: the resume goes on "
            "with epoch %d, so the run is not the one an uninterrupted run would have given",
            last["epoch"], last["step"], last["epoch"] + 1,
        )  # fmt: skip


def _setup(cfg: TrainConfig) -> tuple[int, int, torch.device]:
    """(rank, world size, device) of this process; torch's threads as configured."""
    rank, world = _dist()
    device = _device(cfg.device)
    if world > 1 and device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(device)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    return rank, world, device


def _initial_model(cfg: TrainConfig, resume: bool) -> Relformer:
    """The model to train: fresh, or with ``init_checkpoint``'s weights (not on resume, which
    restores its own)."""
    model = build_model(cfg.model)
    if cfg.init_checkpoint and not resume:
        start, _, meta = load_checkpoint(cfg.init_checkpoint, expected=cfg.model)
        model.load_state_dict(start.state_dict())
        logger.info(
            "weights from %s (fingerprint %s)", cfg.init_checkpoint, meta["fingerprint"][:12]
        )
    return model


def _dtype(cfg: TrainConfig) -> torch.dtype:
    return torch.float16 if cfg.feature_dtype == "float16" else torch.float32


def training_data(
    cfg: TrainConfig, model: Relformer, cache: pathlib.Path, device: torch.device, progress: bool
) -> TrainingData:
    """The features of every training dataset (cached) and their mined pair pools. Every rank
    needs the whole bank (concurrent cache saves are atomic renames)."""
    frames_all: list[PosedFrame] = []
    parts: list[FeatureBank] = []
    neighbours: list[np.ndarray] = []
    for i, data in enumerate((cfg.train_data, *cfg.extra_train_data)):
        where = "train_data" if i == 0 else f"extra_train_data[{i - 1}]"
        frames = load_frames(data)
        desc = "train features" if i == 0 else f"train features {i + 1}"
        bank = cached_bank(cache, model, frames, cfg.feature_copies, cfg.seed, _dtype(cfg),
                           device, desc, progress, cfg.view_rotation,
                           crop_shift=cfg.crop_shift)  # fmt: skip
        pool = mine_pairs(frames, bank.descriptors(), cfg=data.mining)
        if len(pool.query_indices) == 0:
            raise ValueError(f"pair mining found no training pairs: loosen {where}.mining bounds")
        offset = len(frames_all)  # this part's images follow the previous parts' in the bank
        neighbours += [n + offset for n in pool.neighbours]
        frames_all += frames
        parts.append(bank)
    bank = FeatureBank.cat(parts) if len(parts) > 1 else parts[0]
    queries = np.array([i for i, n in enumerate(neighbours) if len(n)], dtype=np.int64)
    logger.info("%d training queries with a pool (mean pool %.1f)", len(queries),
                np.mean([len(neighbours[q]) for q in queries]))  # fmt: skip
    # every view's pose: a turned copy (cfg.view_rotation) is a camera turned about its centre
    poses = torch.as_tensor(np.stack([f.world_from_cam for f in frames_all]))
    return TrainingData(bank, neighbours, queries, bank.view_poses(poses))


def validation_data(
    cfg: TrainConfig, model: Relformer, cache: pathlib.Path, device: torch.device, progress: bool
) -> ValidationData | None:
    """The validation features and fixed pairs (None without ``val_data``)."""
    if cfg.val_data is None:
        return None
    frames = load_frames(cfg.val_data)
    bank = cached_bank(
        cache, model, frames, 1, cfg.seed, _dtype(cfg), device, "val features", progress
    )
    frame = cfg.model.translation_frame
    return ValidationData(
        bank, validation_pairs(frames, bank, cfg.val_pairs, cfg.seed, frame, cfg.val_overlap)
    )


class _Step:
    """One optimiser step on a batch of pairs (warm-up scaled learning rate, gradient clip)."""

    def __init__(self, state: TrainState, pair_module: nn.Module, cfg: TrainConfig, device):
        self.state, self.pair_module, self.cfg, self.device = state, pair_module, cfg, device
        self.bf16 = bf16_autocast(cfg.precision, device)

    def __call__(self, qf: Features, rf: Features, t_rel: Tensor, R_rel: Tensor):
        """(losses, learning rate of this step)."""
        s, o = self.state, self.cfg.optim
        with torch.autocast(self.device.type, torch.bfloat16, enabled=self.bf16):
            pred = self.pair_module(qf, rf)
        pred = {k: v.float() for k, v in pred.items()}
        losses = s.loss_fn(pred, t_rel.to(self.device), R_rel.to(self.device))
        s.opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        if o.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(s.params, o.grad_clip)
        bases = s.sched.get_last_lr()
        warm = warmup_factor(s.step, o.warmup_steps)
        for group, base in zip(s.opt.param_groups, bases, strict=True):
            group["lr"] = base * warm
        s.opt.step()
        for group, base in zip(s.opt.param_groups, bases, strict=True):
            group["lr"] = base  # the epoch schedule never sees the warm-up factor
        s.step += 1
        return losses, bases[0] * warm


def train_one_epoch(
    step: _Step,
    data: TrainingData,
    epoch: int,
    rank_world: tuple[int, int],
    log: _TrainLog,
    progress: bool,
) -> tuple[dict[str, Any], bool]:
    """One epoch of pairs (this rank's share), then the schedule's step: (the epoch's record,
    whether ``max_steps`` stopped it)."""
    cfg, s, bank = step.cfg, step.state, data.bank
    rank, world = rank_world
    rng = np.random.default_rng([cfg.seed, epoch])
    q, r, cq, cr = _epoch_pairs(data.neighbours, data.queries, cfg.pairs_per_epoch, bank.copies,
                                rng)  # fmt: skip
    q, r, cq, cr = (a[rank::world] for a in (q, r, cq, cr))
    frame = cfg.model.translation_frame
    R_rel, t_rel = relative_pose(data.view_poses[r, cr], data.view_poses[q, cq], frame=frame)
    R_rel, t_rel = R_rel.float(), t_rel.float()
    s.model.train()
    bs = cfg.optim.batch_size
    sums, done, dir_sum, stop, cut_short = np.zeros(3), 0, 0.0, False, False
    batches = len(q) // bs
    bar = tqdm(range(batches), desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress,
               leave=False)  # fmt: skip
    for b in bar:
        sl = slice(b * bs, (b + 1) * bs)
        qf = bank.gather(torch.as_tensor(q[sl]), torch.as_tensor(cq[sl]), step.device)
        rf = bank.gather(torch.as_tensor(r[sl]), torch.as_tensor(cr[sl]), step.device)
        losses, lr = step(qf, rf, t_rel[sl], R_rel[sl])
        vals = [float(losses[k].detach()) for k in ("loss", "loss_t", "loss_rot")]
        sums += vals
        dir_sum += float(losses["loss_dir"])
        done += 1
        if s.step % LOG_EVERY == 0 or b + 1 == batches:  # an epoch's last step too
            log.row(s.step, epoch + 1, lr, vals, float(losses["s_x"]), float(losses["s_q"]))
            bar.set_postfix(loss=f"{vals[0]:.3f}", t=f"{vals[1]:.3f}", rot=f"{vals[2]:.3f}")
        if cfg.max_steps and s.step >= cfg.max_steps:
            stop, cut_short = True, b + 1 < batches  # the rest of it is never trained
            break
    s.sched.step()
    n = max(done, 1)
    record: dict[str, Any] = {
        "epoch": epoch + 1,
        "step": s.step,
        "lr": s.opt.param_groups[0]["lr"],
        "train_loss": float(sums[0] / n),
        "train_loss_t": float(sums[1] / n),
        "train_loss_rot": float(sums[2] / n),
        "train_loss_dir": dir_sum / n,  # 1 - cos of the Δx directions
        "s_x": float(s.loss_fn.s_x.detach()),
        "s_q": float(s.loss_fn.s_q.detach()),
        "time": time.time(),
    }
    if cut_short:
        record["cut_short"] = True
    return record, stop


def end_epoch(
    state: TrainState,
    record: dict[str, Any],
    cfg: TrainConfig,
    val: ValidationData | None,
    device: torch.device,
    paths: RunPaths,
    best_written: bool,
    last: bool,
) -> None:
    """Validate (when due), then write the epoch's checkpoints, state and history (rank 0).
    ``best_written``: ``best.pt`` already holds this run's best; if not, and this epoch is not
    a new best, the epoch's model becomes ``best.pt``, so it is never a previous run's."""
    epoch, model = state.epoch, state.model
    if val is not None and (epoch % cfg.val_every_epochs == 0 or last):
        record.update(evaluate_pairs(model, val.bank, val.pairs, device, cfg.val_symmetric))
        record["val_score"] = _score(record)
        if record["val_score"] < state.best:
            state.best = record["val_score"]
            save_checkpoint(paths.best, model, extra=_extra(cfg, record))
            best_written = True
    state.history.append(record)
    rounded = {k: round(v, 4) if isinstance(v, float) else v for k, v in record.items()}
    logger.info("epoch %d: %s", epoch, rounded)
    fingerprint = save_checkpoint(paths.last, model, extra=_extra(cfg, record))
    every = cfg.checkpoint_every_epochs
    if every > 0 and epoch % every == 0:
        save_checkpoint(paths.epoch(epoch), model, extra=_extra(cfg, record))
    # the state carries its own weights: a crash between the two writes leaves a last.pt one
    # epoch ahead of it, and the run resumes from the state's epoch
    state.save(paths.state, fingerprint)
    atomic_write_text(paths.out / "history.json", json.dumps(state.history, indent=2))
    if not best_written:
        save_checkpoint(paths.best, model, extra=_extra(cfg, record))


class _TrainLog:
    """``train_log.csv``: one row per logged step (off on ranks > 0). A resume from the state
    of step ``resumed_at`` keeps the rows up to it (a run killed later wrote rows the resume
    logs again, the last perhaps torn) and appends."""

    HEADER = ("step", "epoch", "lr", "loss", "loss_t", "loss_rot", "s_x", "s_q")

    def __init__(self, path: pathlib.Path, resumed_at: int | None, enabled: bool) -> None:
        self._file = None
        if enabled:
            new = resumed_at is None or not path.is_file()
            if not new:
                self._keep_rows_up_to(path, resumed_at)
            self._file = path.open("w" if new else "a", newline="")
            self._writer = csv.writer(self._file)
            if new:
                self._writer.writerow(self.HEADER)

    @classmethod
    def _keep_rows_up_to(cls, path: pathlib.Path, step: int) -> None:
        """Rewrite ``path`` (atomically) with its header and its complete rows of steps up to
        ``step``."""
        rows = list(csv.reader(path.read_text(errors="replace").splitlines()))
        kept = [
            r
            for r in rows[1:]
            if len(r) == len(cls.HEADER) and r[0].isdigit() and int(r[0]) <= step
        ]
        out = io.StringIO()
        csv.writer(out).writerows([cls.HEADER, *kept])
        atomic_write_text(path, out.getvalue())

    def __enter__(self) -> _TrainLog:
        return self

    def __exit__(self, *exc) -> None:
        if self._file is not None:
            self._file.close()

    def row(self, step: int, epoch: int, lr: float, vals, s_x: float, s_q: float) -> None:
        if self._file is not None:
            values = (f"{v:.6g}" for v in vals)
            self._writer.writerow([step, epoch, lr, *values, f"{s_x:.4f}", f"{s_q:.4f}"])

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()


def _extra(cfg: TrainConfig, record: dict[str, Any]) -> dict[str, Any]:
    return {"train_config": json.dumps(to_dict(cfg)), "metrics": json.dumps(record)}
