import pytest
import torch
import torch.nn.functional as F

from sd360_torch.regression import DisparityRegression, SoftArgmin, upsample_bins_last


@pytest.mark.parametrize("shape,out", [((2, 1, 51, 16, 32), (204, 64, 128)),
                                       ((1, 1, 5, 3, 7), (20, 12, 9)),  # odd, non-integer scales
                                       ((1, 1, 51, 8, 8), (51, 8, 8))])  # identity
def test_separable_upsampling_equals_trilinear_in_value_and_gradient(shape, out):
    g = torch.Generator().manual_seed(0)
    cost = (torch.randn(shape, generator=g, dtype=torch.float64) * 3).requires_grad_()
    up_grad = torch.randn((shape[0], *out), generator=g, dtype=torch.float64)
    ref = F.interpolate(cost, size=out, mode="trilinear", align_corners=False)[:, 0]
    (ref_grad,) = torch.autograd.grad((ref * up_grad).sum(), cost)
    got = upsample_bins_last(cost, *out).permute(0, 3, 1, 2)
    (got_grad,) = torch.autograd.grad((got * up_grad).sum(), cost)
    assert got.shape == ref.shape
    torch.testing.assert_close(got, ref, rtol=0, atol=1e-12)
    torch.testing.assert_close(got_grad, ref_grad, rtol=0, atol=1e-11)


def test_soft_argmin_gradient():
    g = torch.Generator().manual_seed(2)
    x = (torch.randn(3, 4, 9, generator=g, dtype=torch.float64) * 2).requires_grad_()
    values = torch.arange(9, dtype=torch.float64) / 3
    assert torch.autograd.gradcheck(lambda t: SoftArgmin.apply(t, values), (x,))
    torch.testing.assert_close(SoftArgmin.apply(x, values), (torch.softmax(x, -1) * values).sum(-1))


def test_training_and_eval_regression_agree_in_value_and_gradient():
    reg = DisparityRegression()
    base = torch.randn(2, 1, 51, 16, 32, generator=torch.Generator().manual_seed(1)) * 4
    grad = torch.randn(2, 64, 128, generator=torch.Generator().manual_seed(3))
    results = []
    for mode in (reg.train, reg.eval):
        cost = base.clone().requires_grad_()
        disp = mode()(cost, 64, 128)
        (disp * grad).sum().backward()
        results.append((disp.detach(), cost.grad))
    (fast, fast_grad), (exact, exact_grad) = results
    assert float((fast - exact).abs().max()) < 1e-4  # degrees; float32 rounding of the sums
    assert float((fast_grad - exact_grad).abs().max()) < 1e-5 * float(exact_grad.abs().max())
    assert float(exact.std()) > 1.0  # a real spread of disparities, not a constant
