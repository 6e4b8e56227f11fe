"""`adapt` end to end on the tiny fixture model and a tiny domain-shifted set with known disparity."""

from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from sd360_torch import adapt
from sd360_torch.adapt import AdaptConfig, Adapter

TINY = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "tiny.onnx"
H, W, ROWS = 64, 128, 4  # the pairs' constant disparity: 4 rows = 11.25°


def write_pairs(root: Path, n: int, seed: int = 0) -> tuple[Path, Path]:
    """Pairs seen by a vertical rig at constant disparity: top row r shows bottom row r - ROWS. Both
    are windows of one tall texture (smooth noise, as a textured wall)."""
    rng = np.random.default_rng(seed)
    up, down = root / "up", root / "down"
    up.mkdir()
    down.mkdir()
    for i in range(n):
        noise = rng.random((H + ROWS + 4, W + 4, 3))
        tall = sum(noise[dy:dy + H + ROWS, dx:dx + W] for dy in range(5) for dx in range(5)) / 25
        tall = ((tall - tall.min()) / (tall.max() - tall.min()) * 255).astype(np.uint8)
        Image.fromarray(tall[:H]).save(up / f"{i:02d}.png")
        Image.fromarray(tall[ROWS:ROWS + H]).save(down / f"{i:02d}.png")
    return up, down


def disparity_error(a: Adapter, model) -> float:
    """Mean |disparity - truth| (degrees) over all pairs, rows 10 % from each pole left out."""
    errs = []
    truth = ROWS * 180.0 / H
    with torch.no_grad():
        for t, b in a.pairs:
            t, b = (adapt.to_unit(x, a.device)[None] for x in (t, b))
            d = a.predict(model, t, b, pad=a.cfg.wrap_pad)
            errs.append(float((d[:, 6:-6] - truth).abs().mean()))
    return float(np.mean(errs))


def config(tmp_path: Path, up: Path, down: Path, **kw) -> AdaptConfig:
    base = dict(top_dir=str(up), bottom_dir=str(down), init=str(TINY), out=str(tmp_path / "run"),
                steps=30, lr=2e-3, batch_size=2, crop_width=0, anchor_weight=0.0, val_every=20,
                checkpoint_every=10, wrap_pad=16, progress=False)
    base.update(kw)
    return AdaptConfig(**base)


def test_adaptation_without_labels_lowers_the_error(tmp_path):
    torch.manual_seed(0)
    up, down = write_pairs(tmp_path, 6)
    a = Adapter(config(tmp_path, up, down))
    before = disparity_error(a, a.teacher)
    summary = a.run()
    after = disparity_error(a, a.model)
    assert after < 0.7 * before, (before, after)
    assert summary["photometric_ratio_after"] < summary["photometric_ratio_before"], summary
    assert summary["held_back"] == ["05"]
    assert (tmp_path / "run" / "weights.pt").exists()


def test_resume_continues_where_it_stopped(tmp_path):
    up, down = write_pairs(tmp_path, 3)
    first = Adapter(config(tmp_path, up, down, steps=4, checkpoint_every=2))
    first.run()
    second = Adapter(config(tmp_path, up, down, steps=7, checkpoint_every=2))
    summary = second.run()
    assert summary["resumed"] and summary["steps"] == 7
    assert [e["step"] for e in second.history] == list(range(1, 8))
    # The same 7 steps in one go end at the same weights: the state (model, optimiser, sampling)
    # is the whole state.
    once = Adapter(config(tmp_path, up, down, steps=7, checkpoint_every=2, out=str(tmp_path / "once")))
    once.run()
    for (k, p), q in zip(second.model.state_dict().items(), once.model.state_dict().values()):
        torch.testing.assert_close(p, q, msg=k)
    # Other settings on the same run directory are refused.
    with pytest.raises(ValueError, match="other settings"):
        Adapter(config(tmp_path, up, down, steps=9, checkpoint_every=2, lr=1e-4)).run()


def test_pairs_are_matched_by_name_and_checked(tmp_path):
    up, down = write_pairs(tmp_path, 2)
    (up / "extra.png").write_bytes((up / "00.png").read_bytes())
    with pytest.raises(ValueError, match="no bottom image for extra"):
        adapt.list_pairs(up, down)
    (up / "extra.png").unlink()
    assert [p[0].name for p in adapt.list_pairs(up, down)] == ["00.png", "01.png"]
    assert adapt.split_pairs(25) == ([i for i in range(25) if i not in (9, 19)], [9, 19])
    assert adapt.split_pairs(3) == ([0, 1], [2])
    Image.new("RGB", (100, 100)).save(up / "00.png")
    with pytest.raises(ValueError, match="not equirectangular"):
        Adapter(config(tmp_path, up, down))
