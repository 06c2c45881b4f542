"""The Relformer relative pose regressor: backbone, aggregation, heads, loss, checkpoints."""

from relformer_ros.model.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from relformer_ros.model.config import (
    BackboneConfig,
    BranchConfig,
    ModelConfig,
    TransformerConfig,
    preset,
)
from relformer_ros.model.losses import LossConfig, PoseLoss, build_loss
from relformer_ros.model.relformer import Features, ProjectedReference, Relformer, build_model

__all__ = [
    "BackboneConfig",
    "BranchConfig",
    "CheckpointError",
    "Features",
    "LossConfig",
    "ModelConfig",
    "PoseLoss",
    "ProjectedReference",
    "Relformer",
    "TransformerConfig",
    "build_loss",
    "build_model",
    "load_checkpoint",
    "preset",
    "save_checkpoint",
]
