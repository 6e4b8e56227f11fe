"""Is the self-supervised signal right on a labelled split? For every 20th pair from the 10th:
the adaptation loss's photometric error (SSIM + L1, over valid ground truth) at the true
disparity, at the model's prediction and at zero, and SPEC section 5's grey-L1 ratio at the truth
and at the prediction. The truth should score lowest if the loss can teach anything.
   PYTHONPATH=python-export .venv/bin/python scripts/adapt_signal_check.py data/shift256/train \\
       [models/sd360-default.onnx]"""

import sys
from pathlib import Path

import numpy as np
import torch

from sd360_torch import selfsup
from sd360_torch.adapt import load_pair, to_unit
from sd360_torch.config import MAX_DISP
from sd360_torch.import_onnx import import_onnx
from sd360_torch.loss import valid_mask
from sd360_torch.preprocess import crop_wrap, normalize_colour, polar_map, wrap_pad

PAD = 16


def main() -> None:
    root = Path(sys.argv[1])
    imported = import_onnx(sys.argv[2] if len(sys.argv) > 2 else "models/sd360-default.onnx")
    model, mode = imported.model.eval(), imported.preprocess
    names = sorted(p.stem for p in (root / "image_up").glob("*.png"))[9::20]
    sums = np.zeros(3)
    for n in names:
        gt = torch.from_numpy(np.load(root / "disp_up" / f"{n}.npy").astype(np.float32))[None]
        h, w = gt.shape[-2:]
        pair = load_pair(root / "image_up" / f"{n}.png", root / "image_down" / f"{n}.png", h)
        t, b = (to_unit(x, "cpu")[None] for x in pair)
        with torch.no_grad():
            polar = torch.from_numpy(polar_map(h, w + 2 * PAD))[None]
            pred = crop_wrap(model(wrap_pad(normalize_colour(t, mode), PAD), wrap_pad(normalize_colour(b, mode), PAD), polar), PAD)
        valid = valid_mask(gt)
        truth = gt.clamp(0, MAX_DISP)

        def pe(d):
            warped, _ = selfsup.warp_bottom_to_top(b, d)
            return float(selfsup.photometric_error(warped, t)[valid].mean())

        row = (pe(truth), pe(pred), pe(torch.zeros_like(pred)))
        sums += row
        ratio = [float(selfsup.photometric_ratio(t, b, d)) for d in (truth, pred)]
        print(f"{n}: error at truth {row[0]:.4f}, prediction {row[1]:.4f}, zero {row[2]:.4f}; "
              f"|prediction - truth| {float((pred - gt).abs()[valid].mean()):.3f}°; "
              f"ratio at truth {ratio[0]:.3f}, prediction {ratio[1]:.3f}")
    m = sums / max(len(names), 1)
    print(f"mean of {len(names)}: truth {m[0]:.3f}, prediction {m[1]:.3f}, zero {m[2]:.3f}")


if __name__ == "__main__":
    torch.set_num_threads(1)
    main()
