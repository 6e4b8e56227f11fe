"""Golden fixtures for the Rust backends (tract and WGSL): a tiny model, its inputs and outputs.

Everything is derived from one seed, so `python -m sd360_torch fixtures --out tests/fixtures`
rewrites the same files (up to PyTorch/ONNX version differences in the serialised graph).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from torch import nn

from .config import ModelConfig
from .export import build_metadata, export_onnx, verify_onnx
from .model import SD360Net, count_parameters
from .preprocess import polar_map, preprocess_image

FIXTURE_HW = (64, 128)
FIXTURE_MODE = "ours"


def tiny_config(height: int = FIXTURE_HW[0]) -> ModelConfig:
    """Widths / 4 and one block per residual layer; every structural element is still there."""
    return ModelConfig.scaled(width_div=4, max_blocks=1, height=height)


def synthetic_pair(hw: tuple[int, int], seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(top, bottom) uint8 RGB panoramas and the top view's disparity in degrees.

    A smooth random texture is seen by the top camera; the bottom camera sees each point higher
    up by a disparity that varies smoothly with longitude (2..8 rows), wrapping in longitude.
    """
    h, w = hw
    g = torch.Generator().manual_seed(seed)
    tex = sum(F.interpolate(torch.rand(1, 3, h // s, w // s, generator=g), size=(h + 16, w),
                            mode="bilinear", align_corners=False) / (i + 1)
              for i, s in enumerate((16, 8, 4, 2)))
    tex = (tex - tex.min()) / (tex.max() - tex.min())
    tex = tex[0]  # [3, h + 16, w]; the extra rows are what the bottom camera sees below
    cols = torch.arange(w, dtype=torch.float64)
    shift_rows = 5.0 + 3.0 * torch.sin(2 * torch.pi * cols / w)
    rows = torch.arange(h, dtype=torch.float64)[:, None]
    # bottom[r, c] = top-view texture at row r + shift(c): linear interpolation along the column.
    src = rows + shift_rows[None, :]
    r0 = src.floor().long()
    frac = (src - r0).float()
    cidx = torch.arange(w)[None, :].expand(h, w)
    bottom = tex[:, r0, cidx] * (1 - frac) + tex[:, r0 + 1, cidx] * frac
    top = tex[:, :h, :]
    to_u8 = lambda t: (t.clamp(0, 1) * 255 + 0.5).byte().permute(1, 2, 0).numpy()
    disp_deg = (shift_rows * 180.0 / h).float()[None, :].expand(h, w).numpy().copy()
    return to_u8(top), to_u8(bottom), disp_deg


@torch.no_grad()
def tame_batchnorm(model: SD360Net, batches: list[tuple[torch.Tensor, ...]]) -> None:
    """Replace untrained BN running statistics by the activations' own statistics.

    Fresh weights in eval mode blow activations up (std ~1e5) and saturate the softmax, which
    would make disparity parity meaningless; cumulative statistics (momentum None) from a few
    train-mode passes bring activations to unit scale (SPEC section 6).
    """
    bns = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None
    model.train()
    for top, bottom, polar in batches:
        model.costs(top, bottom, polar)
    for m in bns:
        m.momentum = 0.1
    model.eval()


def tiny_model(seed: int = 0) -> SD360Net:
    """The fixture model of `make_fixtures(seed)`, in eval mode: seeded initialisation, BatchNorm
    statistics tamed on the synthetic pairs seed .. seed + 3.

    With the same torch build this gives the weights exported into `tests/fixtures/tiny.onnx`
    bit for bit (its PyTorch outputs are `disparity.npy` and `cost.npy`), so tests can run the
    same weights through PyTorch and through the Rust backends.
    """
    torch.manual_seed(seed)
    h, w = FIXTURE_HW
    model = SD360Net(tiny_config(h))
    polar = torch.from_numpy(polar_map(h, w))[None]
    calib = []
    for k in range(4):
        t, b, _ = synthetic_pair(FIXTURE_HW, seed + k)
        calib.append((preprocess_image(t, FIXTURE_MODE)[None], preprocess_image(b, FIXTURE_MODE)[None], polar))
    tame_batchnorm(model, calib)
    return model


def make_fixtures(out: str | Path, seed: int = 0) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    h, w = FIXTURE_HW
    model = tiny_model(seed)
    cfg = model.cfg

    top_u8, bottom_u8, gt = synthetic_pair(FIXTURE_HW, seed)
    Image.fromarray(top_u8).save(out / "top.png")
    Image.fromarray(bottom_u8).save(out / "bottom.png")
    top = preprocess_image(top_u8, FIXTURE_MODE)[None]
    bottom = preprocess_image(bottom_u8, FIXTURE_MODE)[None]
    polar = torch.from_numpy(polar_map(h, w))[None]

    with torch.no_grad():
        disparity, cost = model(top, bottom, polar, return_cost=True)
        prob = torch.softmax(F.interpolate(cost, size=(cfg.num_bins, h, w), mode="trilinear",
                                           align_corners=False)[:, 0], dim=1)
        m64 = copy.deepcopy(model).double()
        d64, c64 = m64(top.double(), bottom.double(), polar.double(), return_cost=True)
    fp64 = {"cost_max_abs": float((cost.double() - c64).abs().max()),
            "disparity_max_abs": float((disparity.double() - d64).abs().max())}
    inputs = {"top": top.numpy(), "bottom": bottom.numpy(), "polar": polar.numpy()}
    for name, arr in {**inputs, "cost": cost.numpy(), "disparity": disparity.numpy(),
                      "gt_disparity": gt[None]}.items():
        np.save(out / f"{name}.npy", np.ascontiguousarray(arr, dtype=np.float32))

    provenance = {"dataset": "none: untrained weights (seed %d), BatchNorm statistics tamed on "
                             "4 synthetic pairs" % seed, "epochs_completed": 0, "samples_seen": 0}
    meta = build_metadata(cfg, preprocess=FIXTURE_MODE, trained_hw=FIXTURE_HW, input_hw=FIXTURE_HW,
                          wrap_pad=0, baseline=0.2, provenance=provenance)
    export_onnx(model, out / "tiny.onnx", input_hw=FIXTURE_HW, metadata=meta)
    parity = verify_onnx(out / "tiny.onnx", model, inputs)

    manifest = {
        "seed": seed,
        "config": cfg.to_dict(),
        "parameters": count_parameters(model),
        "preprocess": FIXTURE_MODE,
        "input_hw": list(FIXTURE_HW),
        "shapes": {k: list(np.load(out / f"{k}.npy").shape) for k in
                   ("top", "bottom", "polar", "cost", "disparity", "gt_disparity")},
        "disparity_deg": {"mean": float(disparity.mean()), "std": float(disparity.std()),
                          "min": float(disparity.min()), "max": float(disparity.max())},
        "cost": {"mean": float(cost.mean()), "std": float(cost.std())},
        "softmax_max_prob": {"median": float(prob.max(1).values.median()),
                             "max": float(prob.max())},
        "onnxruntime_vs_pytorch": parity,
        # The same PyTorch graph in float64: how far fp32 itself is from the exact result, i.e.
        # the floor any fp32 backend should be judged against.
        "pytorch_fp32_vs_fp64": fp64,
        "torch": torch.__version__,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    (out / "README.md").write_text(README.format(**_readme_fields(manifest)))
    return manifest


def _readme_fields(m: dict) -> dict:
    fmt = lambda d: ", ".join(f"{k} {v:.2g}" for k, v in d.items())
    return {"seed": m["seed"], "params": m["parameters"], "cfg": json.dumps(m["config"]),
            "h": m["input_hw"][0], "w": m["input_hw"][1], "d": m["disparity_deg"],
            "prob": m["softmax_max_prob"]["median"], "ort": fmt(m["onnxruntime_vs_pytorch"]),
            "fp64": fmt(m["pytorch_fp32_vs_fp64"]), "torch": m["torch"]}


README = """# Golden fixtures for the Rust backends

Written by `python-export/sd360_torch/fixtures.py`; do not edit by hand. Regenerate from the
repository root with

    PYTHONPATH=python-export .venv/bin/python -m sd360_torch fixtures --out tests/fixtures --seed {seed}

(the venv from `python-export/requirements.txt`). Generated with torch {torch}.

## Files

| file | what |
|---|---|
| `tiny.onnx` | a small 360SD-Net variant, opset 17, input {h}x{w}, metadata as every export (`sd360.*`) |
| `top.png`, `bottom.png` | the synthetic {h}x{w} RGB pair the inputs were made from |
| `top.npy`, `bottom.npy` | network inputs [1,3,{h},{w}] float32: the PNGs pre-processed in mode `ours` |
| `polar.npy` | network input [1,1,{h},{w}] float32: latitude in degrees, `90 - (r + 0.5) * 180 / {h}` |
| `cost.npy` | PyTorch `cost` output [1,1,51,{h}/4,{w}/4]: cost3 before upsampling |
| `disparity.npy` | PyTorch `disparity` output [1,{h},{w}] in degrees |
| `gt_disparity.npy` | the disparity the synthetic pair was built with [1,{h},{w}] (the untrained model does not predict it) |
| `manifest.json` | seed, config, shapes, output statistics and the parity figures below |

## Model

`ModelConfig.scaled(width_div=4, max_blocks=1, height={h})` ({params} parameters): every channel
width divided by 4 and one residual block per layer, but every structural element of the paper
model: colour branch with the dilated layer4, polar branch with late fusion, ASPP (dilations 6, 12,
18, 24), the learnable cost volume (51 levels, 7-tap filter, replicate padding, initial taps
`w[2] = {h}/540`, `w[3] = 1 - {h}/540`), three hourglasses, three heads, 204-bin regression.
Config: `{cfg}`.

The weights are untrained (seed {seed}). Untrained BatchNorm statistics saturate the softmax, so
every BatchNorm's running statistics were reset and re-estimated from four synthetic pairs in train
mode (momentum None, no gradient). The disparity is then spread out (mean {d[mean]:.1f}°, std
{d[std]:.1f}°, range {d[min]:.1f}..{d[max]:.1f}°) and the median highest bin probability is
{prob:.3f}: parity is meaningful on `disparity` as well as on `cost`. BatchNorm nodes are left in
the graph (not folded into the convolutions).

## Pre-processing of the inputs

Mode `ours`: `(rgb / 255 - mean) / std` per channel with mean (0.485, 0.456, 0.406) and std
(0.229, 0.224, 0.225), RGB order, NCHW. `polar` is the latitude map above, the same for both
images. No wrap padding: the graph's input width is the image width (`sd360.wrap_pad` = 0).

## Parity

onnxruntime vs PyTorch (fp32): {ort}.
PyTorch fp32 vs the same graph in fp64: {fp64}: an fp32 backend cannot be expected to be
closer than this, so compare `cost` with an absolute tolerance of a few 1e-4 and `disparity` on
its quantiles (the 99.9 % quantile of |difference|) rather than its maximum.
"""
