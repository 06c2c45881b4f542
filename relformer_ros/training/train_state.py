"""What a training run carries from epoch to epoch, and how ``last.state.pt`` saves and resumes it.

``TrainState`` holds the model, the loss (its learned weights), the optimiser and the epoch
schedule with the counters (epochs done, optimiser steps, best validation score, the per-epoch
history). ``save`` writes all of it with the model's own weights, so a crash between writing
``last.pt`` and its state leaves a state that resumes exactly from its own epoch; ``restore``
reads it back after checking that ``last.pt`` holds the same model config.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import pathlib
from typing import Any

import torch
from torch import nn

from relformer_ros.atomic import atomic_torch_save
from relformer_ros.config import to_dict
from relformer_ros.model.checkpoint import load_checkpoint
from relformer_ros.model.config import ModelConfig
from relformer_ros.model.relformer import Relformer
from relformer_ros.training.config import OptimConfig, TrainConfig

logger = logging.getLogger(__name__)

RESUMABLE_KEYS = frozenset(
    {
        "epochs",
        "max_steps",
        "output_dir",
        "feature_cache_dir",
        "checkpoint_every_epochs",
        "threads",
        "device",
        "num_workers",
    }
)
"""Recipe keys a resume may change: how long and where it runs, not how it trains."""


class ResumeError(ValueError):
    """The run cannot be resumed as asked; nothing was changed."""


def recipe_changes(stored: dict[str, Any], recipe: dict[str, Any], prefix: str = "") -> list[str]:
    """``key: stored -> new`` for every setting (dotted, nested) in which ``recipe`` differs
    from the ``stored`` one, leaving out ``RESUMABLE_KEYS`` and keys only one of them has (a
    setting of another version)."""
    changes = []
    for key in sorted(stored.keys() & recipe.keys()):
        old, new = stored[key], recipe[key]
        if (not prefix and key in RESUMABLE_KEYS) or old == new:
            continue
        if isinstance(old, dict) and isinstance(new, dict):
            changes += recipe_changes(old, new, f"{prefix}{key}.")
        else:
            changes.append(f"{prefix}{key}: {old!r} -> {new!r}")
    return changes


def check_resumable(paths: RunPaths, cfg: TrainConfig) -> None:
    """Refuse, before any work, to resume the run in ``paths`` with ``cfg`` when a file is
    missing (FileNotFoundError), ``last.pt`` holds another model (CheckpointError) or the
    recipe changes how the run trains (ResumeError: a resumed run goes on with its own)."""
    if not (paths.last.is_file() and paths.state.is_file()):
        raise FileNotFoundError(f"cannot resume: {paths.last} or {paths.state} is missing")
    _, _, meta = load_checkpoint(paths.last, expected=cfg.model)
    stored = meta["extra"].get("train_config")
    changes = recipe_changes(json.loads(stored), to_dict(cfg)) if stored else []
    if changes:
        raise ResumeError(
            f"cannot resume {paths.out} with another recipe ({'; '.join(changes)}): a resumed "
            f"run trains on as it began; only {', '.join(sorted(RESUMABLE_KEYS))} may change. "
            "Start a new run in another output_dir to train differently"
        )


@dataclasses.dataclass(frozen=True)
class RunPaths:
    """The files of one run in its output folder."""

    out: pathlib.Path

    @property
    def last(self) -> pathlib.Path:
        return self.out / "last.pt"

    @property
    def best(self) -> pathlib.Path:
        return self.out / "best.pt"

    @property
    def state(self) -> pathlib.Path:
        return self.out / "last.state.pt"

    def epoch(self, epoch: int) -> pathlib.Path:
        return self.out / f"epoch-{epoch:03d}.pt"


@dataclasses.dataclass
class TrainState:
    """The model, loss, optimiser and schedule of a run, and its counters."""

    model: Relformer
    loss_fn: nn.Module
    params: list[nn.Parameter]
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.StepLR
    epoch: int = 0  # epochs done
    step: int = 0  # optimiser steps done
    best: float = math.inf  # best validation score so far (lower is better)
    history: list[dict[str, Any]] = dataclasses.field(default_factory=list)

    @classmethod
    def new(cls, model: Relformer, loss_fn: nn.Module, o: OptimConfig) -> TrainState:
        """A fresh state: the paper's Adam over the trainable weights, a step schedule."""
        params = [p for p in model.parameters() if p.requires_grad]
        params += [p for p in loss_fn.parameters() if p.requires_grad]
        opt = torch.optim.Adam(
            params, lr=o.lr, betas=o.betas, eps=o.eps, weight_decay=o.weight_decay
        )
        sched = torch.optim.lr_scheduler.StepLR(opt, step_size=o.step_epochs, gamma=o.gamma)
        return cls(model, loss_fn, params, opt, sched)

    def save(self, path: pathlib.Path, fingerprint: str) -> None:
        """Everything ``restore`` needs, with the weights of ``fingerprint``'s checkpoint."""
        state = {
            "epoch": self.epoch,
            "step": self.step,
            "best": self.best,
            "fingerprint": fingerprint,
            "model": self.model.state_dict(),
            "optimizer": self.opt.state_dict(),
            "scheduler": self.sched.state_dict(),
            "loss": self.loss_fn.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "history": json.dumps(self.history),
        }
        atomic_torch_save(state, path)

    def restore(self, paths: RunPaths) -> None:
        """Continue the run saved in ``paths`` (its state and ``last.pt``)."""
        if not (paths.last.is_file() and paths.state.is_file()):
            raise FileNotFoundError(f"cannot resume: {paths.last} or {paths.state} is missing")
        state = torch.load(paths.state, map_location="cpu", weights_only=True)
        if "model" not in state:
            raise ResumeError(
                f"cannot resume: {paths.state} holds no weights of its own (written by an older "
                "version); start the run afresh or fine-tune from last.pt with init_checkpoint"
            )
        load_checkpoint(paths.last, expected=self.model.cfg)  # the same model config
        self.model.load_state_dict(state["model"])
        self.opt.load_state_dict(state["optimizer"])
        self.sched.load_state_dict(state["scheduler"])
        self.loss_fn.load_state_dict(state["loss"])
        torch.set_rng_state(state["torch_rng"])
        self.epoch, self.step = int(state["epoch"]), int(state["step"])
        self.best, self.history = float(state["best"]), json.loads(state["history"])
        logger.info("resumed from %s at epoch %d, step %d", paths.last, self.epoch, self.step)


def finished_run(
    paths: RunPaths, model_cfg: ModelConfig, epochs: int, max_steps: int = 0
) -> tuple[int, list[dict[str, Any]]] | None:
    """(steps, history) of the run saved in ``paths`` when it has trained ``epochs`` epochs or
    reached ``max_steps`` (0: no limit; its state checked to belong to its ``last.pt``); None
    when it has not, or there is none."""
    if not (paths.last.is_file() and paths.state.is_file()):
        return None  # restore reports what is missing
    state = torch.load(paths.state, map_location="cpu", weights_only=True)
    at_limit = max_steps > 0 and int(state["step"]) >= max_steps
    if int(state["epoch"]) < epochs and not at_limit:
        return None
    _, _, meta = load_checkpoint(paths.last, expected=model_cfg)
    if meta["fingerprint"] != state["fingerprint"]:
        raise ResumeError(
            f"cannot resume: {paths.state} belongs to another checkpoint than {paths.last}"
        )
    return int(state["step"]), json.loads(state["history"])
