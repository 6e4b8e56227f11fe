import pytest
import torch

from sd360_torch.checkpoint import atomic_save, load_weights, weights_record
from sd360_torch.fixtures import tiny_model
from sd360_torch.interpolate import InterpolateError, interpolate_files
from sd360_torch.train import Trainer, TrainConfig


@pytest.fixture
def data(dataset_factory):
    return dataset_factory({"train": 2, "val": 1})


def fine_tune(data, tmp_path, init, **kw):
    cfg = TrainConfig(data=str(data), out=str(tmp_path / "run"), width_div=4, max_blocks=1, batch_size=1,
                      crop_width=32, workers=0, epochs=1, lcv_freeze_epochs=0, val_split=None,
                      progress=False, init_weights=str(init), max_steps=2, **kw)
    Trainer(cfg).fit()
    return tmp_path / "run" / "last.pt"


def start_weights(tmp_path, seed=0):
    m = tiny_model(seed)
    path = tmp_path / f"start{seed}.pt"
    atomic_save(weights_record(m, "ours", (64, 128)), path)
    return path


def test_the_ends_and_the_middle(data, tmp_path):
    base = start_weights(tmp_path)
    tuned = fine_tune(data, tmp_path, base, freeze_bn=True)
    b, _ = load_weights(base)
    t, _ = load_weights(tuned)
    for alpha in (0.0, 0.5, 1.0):
        out = tmp_path / f"w{alpha}.pt"
        interpolate_files(base, tuned, alpha, out)
        w, record = load_weights(out)
        assert record["provenance"]["interpolated"]["alpha"] == alpha
        for (k, x), y, z in zip(w.state_dict().items(), b.state_dict().values(), t.state_dict().values()):
            if x.dtype.is_floating_point:
                torch.testing.assert_close(x, (1 - alpha) * y + alpha * z, rtol=0, atol=1e-6, msg=k)
    moved = [k for k, v in b.state_dict().items() if v.dtype.is_floating_point
             and not torch.equal(v, t.state_dict()[k])]
    assert moved  # the fine-tune changed something, so the middle is a third network


def test_only_a_fine_tune_and_its_own_start(data, tmp_path):
    base = start_weights(tmp_path)
    tuned = fine_tune(data, tmp_path, base)
    other = start_weights(tmp_path, seed=1)
    with pytest.raises(InterpolateError, match="not the file the tuned weights started from"):
        interpolate_files(other, tuned, 0.5, tmp_path / "x.pt")
    with pytest.raises(InterpolateError, match="do not record"):
        interpolate_files(base, other, 0.5, tmp_path / "x.pt")
    with pytest.raises(InterpolateError, match="alpha"):
        interpolate_files(base, tuned, 1.5, tmp_path / "x.pt")
    assert not (tmp_path / "x.pt").exists()


def test_a_file_that_is_not_weights_is_an_error_naming_it(tmp_path):
    junk = tmp_path / "notes.pt"
    junk.write_text("# not a weights file\n")
    base = start_weights(tmp_path)
    with pytest.raises(ValueError, match="notes.pt is not an sd360 weights file"):
        interpolate_files(base, junk, 0.5, tmp_path / "x.pt")
    assert not (tmp_path / "x.pt").exists()
