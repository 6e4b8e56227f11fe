"""Full-image evaluation with the paper's metrics, as the trainer's validation and `eval` run it."""

from __future__ import annotations

import contextlib
import warnings

import torch
from tqdm import tqdm

from .config import DEFAULT_BASELINE_M, MAX_DISP
from .metrics import MetricAverager, image_metrics
from .model import SD360Net
from .preprocess import crop_wrap, wrap_pad


def native_bf16(device: torch.device) -> bool:
    """Whether bfloat16 runs on units of its own here (CUDA; a CPU with AVX512-BF16 or AMX). Elsewhere
    PyTorch emulates it: a 3x3x3 convolution's forward and backward took 70x fp32's time on an
    AVX2-only EPYC (2026-12-22), so `--bf16` there turns hours into days."""
    if device.type != "cpu":
        return True
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a private probe; if it is gone, do not cry wolf
        return True


def warn_if_emulated_bf16(device: torch.device, bf16: bool) -> None:
    """Warns when `--bf16` was asked for where it is emulated."""
    if not bf16 or native_bf16(device):
        return
    warnings.warn(f"--bf16: this CPU has no bfloat16 units (PyTorch's CPU capability: "
                  f"{torch.backends.cpu.get_cpu_capability()}); PyTorch emulates them, which is "
                  f"tens of times slower than fp32 here. Leave --bf16 off on this machine.",
                  stacklevel=2)


def autocast_context(device: torch.device, bf16: bool):
    if not bf16:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)


@torch.no_grad()
def predict(model: SD360Net, top: torch.Tensor, bottom: torch.Tensor, polar: torch.Tensor,
            pad: int = 0, bf16: bool = False) -> torch.Tensor:
    """Disparity [N, H, W] of a full panorama, run with `pad` columns of circular padding."""
    w = top.shape[-1] + 2 * pad
    if w % 16:
        raise ValueError(f"width {top.shape[-1]} + 2*{pad} wrap padding is not a multiple of 16")
    was_training = model.training
    model.eval()
    try:
        with autocast_context(top.device, bf16):
            disp = model(wrap_pad(top, pad), wrap_pad(bottom, pad), wrap_pad(polar, pad))
    finally:
        model.train(was_training)
    return crop_wrap(disp.float(), pad)


def evaluate(model: SD360Net, dataset, device: torch.device, pad: int = 0, bf16: bool = False,
             baseline: float = DEFAULT_BASELINE_M, limit: int | None = None,
             progress: bool = True) -> dict[str, float]:
    """Mean per-image metrics over (up to `limit` samples of) a dataset of full images."""
    averager = MetricAverager()
    n = len(dataset) if limit is None else min(limit, len(dataset))
    for i in tqdm(range(n), desc="validate", disable=not progress, leave=False):
        s = dataset[i]
        disp = predict(model, s["top"][None].to(device), s["bottom"][None].to(device),
                       s["polar"][None].to(device), pad, bf16)
        averager.add(image_metrics(disp[0].cpu().numpy(), s["disparity"].numpy(), baseline, MAX_DISP,
                                   valid=s["valid"].numpy() if "valid" in s else None))
    return averager.result()


def evaluate_split(model: SD360Net, record: dict, root: str, split: str, device: torch.device,
                   pad: int, bf16: bool = False, baseline: float | None = None,
                   limit: int | None = None, progress: bool = True) -> dict[str, float]:
    """`evaluate` on a split of a dataset folder, read as the weights' record says (its
    pre-processing; its baseline unless one is given): `eval` and scripts/compare_models.py."""
    from .data import StereoPairs

    data = StereoPairs(root, split, record["preprocess"], model.cfg.height, limit=limit)
    return evaluate(model, data, device, pad, bf16, baseline or record["baseline"], progress=progress)
