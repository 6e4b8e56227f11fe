import pytest
import torch
import torch.nn.functional as F

from sd360_torch.loss import disparity_loss, valid_mask


def sl1(x):
    x = abs(x)
    return 0.5 * x * x if x < 1 else x - 0.5


def test_only_valid_pixels_count_with_the_paper_weights():
    gt = torch.tensor([[0.0, 10.0, 20.0, 68.0, 70.0, 30.0]])
    valid = [1, 2, 5]
    preds = [gt.clone() for _ in range(3)]
    # Errors at valid pixels; arbitrary garbage where gt is 0 or >= 68.
    errs = [[0.5, -2.0, 3.0], [1.5, 0.2, -0.4], [-0.1, 4.0, 0.0]]
    for p, e in zip(preds, errs):
        for j, v in zip(valid, e):
            p[0, j] += v
        p[0, 0], p[0, 3], p[0, 4] = 1e3, -1e3, 5e2
    expected = sum(w * sum(sl1(v) for v in e) / 3 for w, e in zip((0.5, 0.7, 1.0), errs))
    assert disparity_loss(preds, gt).item() == pytest.approx(expected, rel=1e-6)


def test_weights_apply_per_prediction():
    gt = torch.full((1, 4, 4), 10.0)
    zero, off = gt.clone(), gt + 0.5
    base = F.smooth_l1_loss(off, gt).item()
    assert disparity_loss([off, zero, zero], gt).item() == pytest.approx(0.5 * base)
    assert disparity_loss([zero, off, zero], gt).item() == pytest.approx(0.7 * base)
    assert disparity_loss([zero, zero, off], gt).item() == pytest.approx(1.0 * base)


def test_invalid_pixels_get_no_gradient_and_all_invalid_is_zero():
    gt = torch.tensor([[0.0, 5.0, 80.0]])
    p = torch.tensor([[3.0, 7.0, 1.0]], requires_grad=True)
    disparity_loss([p, p, p], gt).backward()
    assert p.grad[0, 0] == 0 and p.grad[0, 2] == 0 and p.grad[0, 1] != 0
    q = torch.ones(1, 3, requires_grad=True)
    loss = disparity_loss([q, q, q], torch.tensor([[0.0, 68.0, 0.0]]))
    assert loss.item() == 0.0
    loss.backward()
    assert q.grad is not None and float(q.grad.abs().sum()) == 0.0


def test_a_validity_mask_admits_zero_disparity_but_never_68_or_more():
    gt = torch.tensor([[0.0, 10.0, 68.0, 70.0, 30.0, 0.0, -1.0, float("nan")]])
    mask = torch.tensor([[True, True, True, True, False, False, True, True]])
    assert valid_mask(gt).tolist() == [[False, True, False, False, True, False, False, False]]
    assert valid_mask(gt, valid=mask).tolist() == [[True, True, False, False, False, False, False, False]]
    pred = torch.full_like(gt, 2.0)
    # Sky (gt 0, valid) and gt 10 count; the masked-out 30 and the 68+ do not.
    expected = (0.5 + 0.7 + 1.0) * (sl1(2.0) + sl1(-8.0)) / 2
    assert disparity_loss([pred] * 3, gt, valid=mask).item() == pytest.approx(expected)
