"""DistributedDataParallel under torchrun, on the CPU with the gloo backend (two ranks)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1]


def test_torchrun_two_ranks(dataset_factory, tmp_path):
    data = dataset_factory({"train": 4, "val": 1})
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(PKG), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
           "-m", "sd360_torch", "--threads", "1", "train", "--data", str(data), "--out", str(run),
           "--width-div", "8", "--max-blocks", "1", "--batch-size", "1", "--crop-width", "32",
           "--workers", "0", "--max-steps", "3", "--no-progress", "--val-wrap-pad", "16"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    events = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert events[0]["event"] == "start" and events[0]["world"] == 2
    stop = events[-1]
    assert stop["event"] == "stop" and stop["global_step"] == 3
    assert stop["samples_seen"] == 6  # two ranks, batch 1 each
    # 4 samples over 2 ranks = 2 steps per epoch: epoch 0 ended and was validated by rank 0 only.
    assert [e["epoch"] for e in events if e["event"] == "val"] == [1]
    summaries = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    assert len(summaries) == 1
