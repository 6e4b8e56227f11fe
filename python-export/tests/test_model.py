import torch

from sd360_torch.config import NUM_BINS, NUM_LEVELS, ModelConfig
from sd360_torch.fixtures import tame_batchnorm, tiny_config
from sd360_torch.hourglass import StackedHourglass
from sd360_torch.model import SD360Net, count_parameters
from sd360_torch.preprocess import polar_map


def inputs(n=1, h=64, w=128, seed=0):
    g = torch.Generator().manual_seed(seed)
    polar = torch.from_numpy(polar_map(h, w))[None].expand(n, 1, h, w).contiguous()
    return torch.randn(n, 3, h, w, generator=g), torch.randn(n, 3, h, w, generator=g), polar


def test_paper_parameter_count():
    assert count_parameters(SD360Net(ModelConfig.paper())) == 5_306_215


def test_parameter_count_does_not_depend_on_height():
    assert count_parameters(SD360Net(ModelConfig.paper(256))) == 5_306_215


def test_small_variant_keeps_every_structural_element():
    full = SD360Net(ModelConfig.paper())
    tiny = SD360Net(tiny_config())
    kinds = lambda m: {type(x).__name__ for x in m.modules()}
    assert kinds(tiny) == kinds(full)
    assert len(tiny.feature.aspp.branches) == 5
    assert tiny.lcv.num_levels == NUM_LEVELS
    assert count_parameters(tiny) < count_parameters(full) / 10


def test_train_mode_returns_three_predictions_and_eval_one():
    model = SD360Net(tiny_config())
    top, bottom, polar = inputs(2)
    model.train()
    preds = model(top, bottom, polar)
    assert len(preds) == 3 and all(p.shape == (2, 64, 128) for p in preds)
    model.eval()
    with torch.no_grad():
        disp, cost = model(top, bottom, polar, return_cost=True)
        assert model(top, bottom, polar).shape == (2, 64, 128)
    assert disp.shape == (2, 64, 128)
    assert cost.shape == (2, 1, NUM_LEVELS, 16, 32)
    assert float(disp.min()) >= 0 and float(disp.max()) <= (NUM_BINS - 1) / 3


def test_hourglass_shapes():
    agg = StackedHourglass(16, 8)
    shapes = {}
    for name in ("down1", "down2", "up1", "up2"):
        getattr(agg.hourglass1, name).register_forward_hook(
            lambda m, i, o, name=name: shapes.__setitem__(name, tuple(o.shape)))
    with torch.no_grad():
        costs = agg(torch.randn(1, 16, NUM_LEVELS, 8, 16))
    assert shapes["down1"] == (1, 16, 26, 4, 8)
    assert shapes["down2"] == (1, 16, 13, 2, 4)
    assert shapes["up1"] == (1, 16, 26, 4, 8)
    assert shapes["up2"] == (1, 8, 51, 8, 16)
    assert all(c.shape == (1, 1, 51, 8, 16) for c in costs)


def test_eval_output_does_not_depend_on_the_batch():
    model = SD360Net(tiny_config())
    top, bottom, polar = inputs(3)
    tame_batchnorm(model, [(top, bottom, polar)])
    with torch.no_grad():
        d_all, c_all = model(top, bottom, polar, return_cost=True)
        for i in range(3):
            d, c = model(top[i:i + 1], bottom[i:i + 1], polar[i:i + 1], return_cost=True)
            assert torch.allclose(c[0], c_all[i], atol=1e-4, rtol=1e-4)
            assert torch.allclose(d[0], d_all[i], atol=1e-3)
    assert not torch.allclose(d_all[0], d_all[1])


def test_regression_stays_fp32_under_bf16_autocast():
    model = SD360Net(tiny_config()).eval()
    top, bottom, polar = inputs(1)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        disp, cost = model(top, bottom, polar, return_cost=True)
    assert cost.dtype == torch.bfloat16
    assert disp.dtype == torch.float32


def test_model_without_the_polar_branch_ignores_the_polar_input():
    import dataclasses

    with_polar = SD360Net(tiny_config())
    model = SD360Net(dataclasses.replace(tiny_config(), polar=0)).eval()
    assert model.feature.polar is None
    assert not any(k.startswith("feature.polar.") for k in model.state_dict())
    # Only the polar branch and ASPP's input channels differ.
    aspp_in = lambda m: m.feature.aspp.branches[0].conv.in_channels
    assert aspp_in(with_polar) - aspp_in(model) == tiny_config().polar
    top, bottom, polar = inputs()
    with torch.no_grad():
        a = model(top, bottom, polar)
        b = model(top, bottom, torch.zeros_like(polar))
    assert torch.equal(a, b)
