"""Files the trainer writes: resumable checkpoints and self-describing weights files.

A weights file (`best.pt`, `weights.pt`, a converted reference checkpoint) holds everything an
export needs: the architecture config, the state dict, the pre-processing mode, the trained image
size and the provenance. A checkpoint (`last.pt`) adds optimiser, progress and RNG states.
Both are written to a temporary file and renamed, so a killed run never leaves a torn file.
"""

from __future__ import annotations

import os
import pickle
import tempfile
from pathlib import Path

import torch

from .config import DEFAULT_BASELINE_M, ModelConfig
from .model import SD360Net
from .preprocess import check_mode

WEIGHTS_FORMAT = "sd360-weights-v1"


def atomic_save(obj, path: str | Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def weights_record(model: SD360Net, preprocess: str, trained_hw: tuple[int, int],
                   baseline: float = DEFAULT_BASELINE_M, provenance: dict | None = None) -> dict:
    return {
        "format": WEIGHTS_FORMAT,
        "config": model.cfg.to_dict(),
        "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "preprocess": check_mode(preprocess),
        "trained_hw": [int(trained_hw[0]), int(trained_hw[1])],
        "baseline": float(baseline),
        "provenance": provenance or {},
    }


def read_weights_record(path: str | Path, map_location: str = "cpu") -> dict:
    """The weights record of a weights file, or of a training checkpoint (its `weights`)."""
    try:
        record = torch.load(path, map_location=map_location, weights_only=False)
    except (pickle.UnpicklingError, EOFError, RuntimeError) as e:  # not a torch file, or a torn one
        raise ValueError(f"{path} is not an sd360 weights file or checkpoint: {e}") from e
    if isinstance(record, dict) and "weights" in record:  # a training checkpoint
        record = record["weights"]
    if not isinstance(record, dict) or record.get("format") != WEIGHTS_FORMAT:
        raise ValueError(f"{path} is not an sd360 weights file or checkpoint (for a reference "
                         "checkpoint.tar use `python -m sd360_torch convert`)")
    return record


def load_weights(path: str | Path, map_location: str = "cpu") -> tuple[SD360Net, dict]:
    """Model (eval mode) and the record's other fields from a weights file or a checkpoint."""
    record = read_weights_record(path, map_location)
    model = SD360Net(ModelConfig.from_dict(record["config"]))
    model.load_state_dict(record["model"])
    model.eval()
    return model, {k: v for k, v in record.items() if k != "model"}
