"""Import checkpoints of the public reference implementation (360SD-Net, PyTorch 0.4).

A reference `checkpoint.tar` is `torch.save({'epoch', 'state_dict', 'train_loss'})` of a
`DataParallel`-wrapped model: keys start with `module.`, and BatchNorm layers have no
`num_batches_tracked` (PyTorch 0.4 did not have it). Its modules map onto ours as follows
(`{i}` an index, `{cb}` is `0` -> conv/deconv and `1` -> bn):

| reference                                             | ours                                           |
|-------------------------------------------------------|------------------------------------------------|
| feature_extraction.firstconv.{0,2,4}.{cb}             | feature.colour.stem.{0,1,2}.{conv,bn}          |
| feature_extraction.layer{L}.{b}.conv1.0.{cb}          | feature.colour.layer{L}.{b}.conv1.{conv,bn}    |
| feature_extraction.layer{L}.{b}.conv2.{cb}            | feature.colour.layer{L}.{b}.conv2.{conv,bn}    |
| feature_extraction.layer{L}.{b}.downsample.{cb}       | feature.colour.layer{L}.{b}.shortcut.{conv,bn} |
| feature_extraction.firstcoord.{0,2,4}.{cb}            | feature.polar.{0,1,2}.{conv,bn}                |
| feature_extraction.aspp{1..5}.0.{cb}                  | feature.aspp.branches.{0..4}.{conv,bn}         |
| feature_extraction.newlastconv.0.{cb}                 | feature.fusion.{conv,bn}                       |
| feature_extraction.newlastconv.2                      | feature.project                                |
| dres0.{0,2}.{cb}, dres1.{0,2}.{cb}                    | aggregation.dres{0,1}.{0,1}.{conv,bn}          |
| dres{2,3,4}.conv1.0 / conv2 / conv3.0 / conv4.0       | aggregation.hourglass{1,2,3}.down1/mid1/down2/mid2 |
| dres{2,3,4}.conv5 / conv6                             | aggregation.hourglass{1,2,3}.up1 / up2 (deconv, bn) |
| classif{1,2,3}.0.{cb}                                 | aggregation.head{1,2,3}.conv.{conv,bn}         |
| classif{1,2,3}.2                                      | aggregation.head{1,2,3}.out                    |
| forF.forfilter1                                       | lcv                                            |

Reference weights expect the reference pre-processing (SPEC section 4): "reference" for its MP3D
and SF3D checkpoints, "reference_gray" for the real-world one.
"""

from __future__ import annotations

import re
from pathlib import Path

import torch

from .checkpoint import atomic_save, weights_record
from .config import ModelConfig
from .model import SD360Net

_CB = {"0": "conv", "1": "bn"}
_DB = {"0": "deconv", "1": "bn"}
_HG_PARTS = {"conv1.0": "down1", "conv2": "mid1", "conv3.0": "down2", "conv4.0": "mid2"}

# (pattern on the reference key without `module.`, function of the match -> our key prefix).
# Each pattern captures the leaf (weight, bias, running_mean, ...) as `leaf`.
_RULE_TABLE = [
    (r"feature_extraction\.firstconv\.([024])\.([01])\.(?P<leaf>\w+)",
     lambda m: f"feature.colour.stem.{int(m[1]) // 2}.{_CB[m[2]]}"),
    (r"feature_extraction\.layer([1-4])\.(\d+)\.conv1\.0\.([01])\.(?P<leaf>\w+)",
     lambda m: f"feature.colour.layer{m[1]}.{m[2]}.conv1.{_CB[m[3]]}"),
    (r"feature_extraction\.layer([1-4])\.(\d+)\.conv2\.([01])\.(?P<leaf>\w+)",
     lambda m: f"feature.colour.layer{m[1]}.{m[2]}.conv2.{_CB[m[3]]}"),
    (r"feature_extraction\.layer([1-4])\.(\d+)\.downsample\.([01])\.(?P<leaf>\w+)",
     lambda m: f"feature.colour.layer{m[1]}.{m[2]}.shortcut.{_CB[m[3]]}"),
    (r"feature_extraction\.firstcoord\.([024])\.([01])\.(?P<leaf>\w+)",
     lambda m: f"feature.polar.{int(m[1]) // 2}.{_CB[m[2]]}"),
    (r"feature_extraction\.aspp([1-5])\.0\.([01])\.(?P<leaf>\w+)",
     lambda m: f"feature.aspp.branches.{int(m[1]) - 1}.{_CB[m[2]]}"),
    (r"feature_extraction\.newlastconv\.0\.([01])\.(?P<leaf>\w+)",
     lambda m: f"feature.fusion.{_CB[m[1]]}"),
    (r"feature_extraction\.newlastconv\.2\.(?P<leaf>weight)", lambda m: "feature.project"),
    (r"dres([01])\.([02])\.([01])\.(?P<leaf>\w+)",
     lambda m: f"aggregation.dres{m[1]}.{int(m[2]) // 2}.{_CB[m[3]]}"),
    (r"dres([234])\.(conv1\.0|conv2|conv3\.0|conv4\.0)\.([01])\.(?P<leaf>\w+)",
     lambda m: f"aggregation.hourglass{int(m[1]) - 1}.{_HG_PARTS[m[2]]}.{_CB[m[3]]}"),
    (r"dres([234])\.conv([56])\.([01])\.(?P<leaf>\w+)",
     lambda m: f"aggregation.hourglass{int(m[1]) - 1}.up{int(m[2]) - 4}.{_DB[m[3]]}"),
    (r"classif([123])\.0\.([01])\.(?P<leaf>\w+)",
     lambda m: f"aggregation.head{m[1]}.conv.{_CB[m[2]]}"),
    (r"classif([123])\.2\.(?P<leaf>weight)", lambda m: f"aggregation.head{m[1]}.out"),
    (r"forF\.forfilter1\.(?P<leaf>weight)", lambda m: "lcv"),
]
_RULES = [(re.compile(p), f) for p, f in _RULE_TABLE]


class ConversionError(ValueError):
    pass


def reference_to_ours(key: str) -> str | None:
    key = key.removeprefix("module.")
    for pattern, target in _RULES:
        m = pattern.fullmatch(key)
        if m:
            return f"{target(m)}.{m['leaf']}"
    return None


def convert_state_dict(reference: dict, cfg: ModelConfig | None = None) -> SD360Net:
    """Our model (eval mode) carrying the reference weights, or ConversionError listing misfits."""
    model = SD360Net(cfg or ModelConfig.paper())
    ours = model.state_dict()
    mapped, unknown, mismatched, seen = {}, [], [], {}
    for key, value in reference.items():
        target = reference_to_ours(key)
        if target is None or target not in ours:
            unknown.append(key if target is None else f"{key} (-> {target}, which our model lacks)")
            continue
        if target in seen:
            unknown.append(f"{key} (-> {target}, already given by {seen[target]})")
            continue
        seen[target] = key
        if tuple(value.shape) != tuple(ours[target].shape):
            mismatched.append(f"{key}: {tuple(value.shape)}, ours {target}: {tuple(ours[target].shape)}")
            continue
        mapped[target] = value
    # PyTorch 0.4 had no num_batches_tracked; it only matters for BN momentum=None, unused here.
    missing = [k for k in ours if k not in mapped and not k.endswith("num_batches_tracked")]
    if unknown or mismatched or missing:
        parts = [f"reference state dict does not fit the 360SD-Net paper model "
                 f"({len(mapped)} of {len(ours)} tensors matched)"]
        for title, items in (("keys with no place in our model", unknown),
                             ("shape mismatches", mismatched),
                             ("our tensors the checkpoint does not provide", missing)):
            if items:
                shown = items[:20] + ([f"... and {len(items) - 20} more"] if len(items) > 20 else [])
                parts.append(f"{title} ({len(items)}):\n    " + "\n    ".join(shown))
        raise ConversionError("\n  ".join(parts))
    model.load_state_dict({**ours, **{k: v.to(ours[k].dtype) for k, v in mapped.items()}})
    return model.eval()


def load_reference_checkpoint(path: str | Path) -> tuple[dict, dict]:
    """(state_dict, the checkpoint's other entries) of a reference `checkpoint.tar`."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    if isinstance(ck, dict) and "state_dict" in ck:
        return ck["state_dict"], {k: v for k, v in ck.items() if k != "state_dict"}
    if isinstance(ck, dict) and all(isinstance(v, torch.Tensor) for v in ck.values()):
        return ck, {}
    raise ConversionError(f"{path}: expected torch.save({{'state_dict': ...}}) or a bare state dict")


def convert_checkpoint(path: str | Path, weights_out: str | Path, preprocess: str = "reference",
                       dataset: str | None = None, trained_hw: tuple[int, int] = (512, 1024)) -> SD360Net:
    """Reference checkpoint -> our weights file (then export it with `export_weights`)."""
    state, extra = load_reference_checkpoint(path)
    model = convert_state_dict(state, ModelConfig.paper(trained_hw[0]))
    provenance = {
        "source": "360SD-Net reference implementation checkpoint",
        "file": Path(path).name,
        "dataset": dataset,
        "epochs_completed": extra.get("epoch"),
        "train_loss": float(extra["train_loss"]) if "train_loss" in extra else None,
    }
    atomic_save(weights_record(model, preprocess, trained_hw, provenance=provenance), weights_out)
    return model
