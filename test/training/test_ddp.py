"""Multi-process training through PyTorch's own DDP, launched with torchrun (gloo on CPU)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from relformer_ros.model.checkpoint import load_checkpoint

TORCHRUN = Path(sys.executable).with_name("torchrun")


@pytest.mark.slow
@pytest.mark.skipif(not TORCHRUN.exists(), reason="torchrun not installed")
def test_torchrun_two_processes_split_the_pairs(tiny_scenes_root, tmp_path):
    cfg = {
        "model": {"preset": "tiny", "backbone": {"freeze": True}},
        "train_data": {"root": str(tiny_scenes_root),
                       "mining": {"max_distance": None, "max_angle_deg": None}},
        "val_data": {"root": str(tiny_scenes_root), "split": "all"},
        "val_overlap": [6.0, 60.0],
        "val_pairs": 8,
        "epochs": 1,
        "feature_copies": 1,
        "output_dir": str(tmp_path / "run"),
        "threads": 1,
        "device": "cpu",
    }  # fmt: skip
    path = tmp_path / "ddp.yaml"
    path.write_text(yaml.safe_dump(cfg))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [str(TORCHRUN), "--standalone", "--nproc_per_node", "2",
           "-m", "relformer_ros.tools.train", str(path), "--no-progress"]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    history = json.loads((tmp_path / "run" / "history.json").read_text())
    # 20 train-split queries, one pair each, split over 2 ranks of batch 8: 1 step per rank
    assert history[-1]["step"] == 1
    _, mcfg, meta = load_checkpoint(tmp_path / "run" / "last.pt")
    assert mcfg.preset == "tiny" and meta["fingerprint"]
