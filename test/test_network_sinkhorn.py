"""dipr_ros.network.sinkhorn: marginals with dustbins and masks, masked entries, gradients."""

import pytest
import torch

from dipr_ros.network.sinkhorn import LearnableSinkhorn

pytestmark = pytest.mark.learned


def _masks(c, k, n_valid, device=None):
    m = torch.zeros(c, k, dtype=torch.bool)
    for i, v in enumerate(n_valid):
        m[i, :v] = True
    return m


@pytest.mark.numerics
@pytest.mark.parametrize("iterations", [100])
def test_marginals_with_masks(iterations):
    torch.manual_seed(0)
    c, k, l = 4, 7, 9
    scores = 3.0 * torch.randn(c, k, l)
    rm = _masks(c, k, [7, 5, 3, 1])
    cm = _masks(c, l, [9, 2, 6, 4])
    sk = LearnableSinkhorn(iterations)
    out = sk(scores, rm, cm)
    assert out.shape == (c, k + 1, l + 1)
    p = out.exp()
    # valid real rows (including their dustbin entry) and valid real columns each hold mass 1
    rows = p.sum(2)[:, :k]
    cols = p.sum(1)[:, :l]
    assert torch.allclose(rows[rm], torch.ones(int(rm.sum())), atol=1e-3)
    assert torch.allclose(cols[cm], torch.ones(int(cm.sum())), atol=1e-3)
    # the dustbins absorb the other side's surplus: dustbin row = #valid cols, column = #valid rows
    assert torch.allclose(p[:, k].sum(1), cm.sum(1).float(), atol=1e-2)
    assert torch.allclose(p[:, :, l].sum(1), rm.sum(1).float(), atol=1e-2)
    # padded rows / columns carry nothing
    valid = (
        torch.cat([rm, torch.ones(c, 1, dtype=torch.bool)], 1)[:, :, None]
        & torch.cat([cm, torch.ones(c, 1, dtype=torch.bool)], 1)[:, None, :]
    )
    assert torch.isinf(out[~valid]).all() and (p[~valid] == 0).all()
    assert torch.isfinite(out[valid]).all()


@pytest.mark.numerics
def test_no_masks_equals_all_valid():
    torch.manual_seed(1)
    s = torch.randn(2, 5, 6)
    sk = LearnableSinkhorn(50)
    a = sk(s)
    b = sk(s, torch.ones(2, 5, dtype=torch.bool), torch.ones(2, 6, dtype=torch.bool))
    assert torch.equal(a, b)  # no masks are all-true masks: the same computation


@pytest.mark.numerics
def test_strong_matches_win_and_alpha_learns():
    k = 6
    scores = torch.full((1, k, k), -5.0)
    scores[0, torch.arange(k), torch.arange(k)] = 8.0
    sk = LearnableSinkhorn(100)
    out = sk(scores)
    p = out.exp()[0]
    assert (p[:k, :k].argmax(1) == torch.arange(k)).all()
    assert (p[torch.arange(k), torch.arange(k)] > 0.9).all()
    (-out[0, :k, k].sum()).backward()  # push everything into the dustbin
    assert sk.alpha.grad is not None and sk.alpha.grad.item() < 0  # alpha should grow


def test_empty_patch_is_finite():
    s = torch.randn(2, 4, 4)
    rm = torch.tensor([[True] * 4, [False] * 4])
    cm = torch.tensor([[True] * 4, [True, False, False, False]])
    out = LearnableSinkhorn(20)(s, rm, cm)
    assert not torch.isnan(out).any()


@pytest.mark.numerics
@pytest.mark.parametrize("scale", [1.0, 5.0, 100.0])
def test_inference_exp_domain_matches_log_domain(scale):
    """Without gradients the iterations run in the exp domain (log domain when the spread of the
    scores is too large for float32 exp): the same log-assignment either way."""
    torch.manual_seed(2)
    c, k, l = 5, 8, 6
    scores = scale * torch.randn(c, k, l)
    rm, cm = _masks(c, k, [8, 6, 4, 2, 0]), _masks(c, l, [6, 6, 3, 1, 2])
    sk = LearnableSinkhorn(50)
    with torch.no_grad():
        fast = sk(scores, rm, cm)
    slow = sk(scores, rm, cm).detach()  # gradients enabled: log domain
    finite = torch.isfinite(slow)
    assert torch.equal(finite, torch.isfinite(fast))
    assert torch.allclose(fast[finite], slow[finite], atol=1e-3)  # log-probabilities: 0.1 %
    uses_exp = sk._exp_domain(*_prepared(sk, scores, rm, cm)) is not None
    assert uses_exp == (scale < 10.0)


def _prepared(sk, scores, rm, cm):
    """The augmented scores, validity and marginals LearnableSinkhorn.forward iterates on."""
    c, k, l = scores.shape
    one = torch.ones(c, 1, dtype=torch.bool)
    rows, cols = torch.cat([rm, one], 1), torch.cat([cm, one], 1)
    valid = rows[:, :, None] & cols[:, None, :]
    a = sk.alpha.detach()
    z = torch.cat([scores, a.expand(c, k, 1)], 2)
    z = torch.cat([z, a.expand(c, 1, l + 1)], 1).masked_fill(~valid, -1e12)
    nr, nc = rm.sum(1).float(), cm.sum(1).float()
    norm = -torch.log((nr + nc).clamp(min=1.0))
    log_mu = torch.cat([norm[:, None].expand(c, k), (torch.log(nc.clamp(min=1e-12)) + norm)[:, None]], 1)
    log_nu = torch.cat([norm[:, None].expand(c, l), (torch.log(nr.clamp(min=1e-12)) + norm)[:, None]], 1)
    return z, valid, log_mu.masked_fill(~rows, -1e12), log_nu.masked_fill(~cols, -1e12)
