import torch

from ftlkit.model import losses


def direct_lambda_return(reward, value, bootstrap, gamma, lam):
    """V_lambda(s_t) = (1 - lambda) sum_{n=1}^{H-t-1} lambda^{n-1} V^n + lambda^{H-t-1} V^{H-t} (Dreamer eq. 6)."""
    H = len(reward)
    values = list(value) + [bootstrap]  # v(s_0) .. v(s_H)

    def v_n(t, n):  # n-step return from t, bootstrapped with v(s_{t+n})
        return sum(gamma**k * reward[t + k] for k in range(n)) + gamma**n * values[t + n]

    out = []
    for t in range(H):
        steps = H - t
        total = sum((1 - lam) * lam ** (n - 1) * v_n(t, n) for n in range(1, steps))
        out.append(total + lam ** (steps - 1) * v_n(t, steps))
    return out


def test_lambda_return_matches_direct_formula():
    reward = [0.5, -1.0, 2.0, 0.25]
    value = [1.0, 0.3, -0.7, 1.5]
    bootstrap, gamma, lam = 0.8, 0.9, 0.7
    got = losses.lambda_return(
        torch.tensor(reward)[:, None], torch.tensor(value)[:, None], torch.tensor([bootstrap]), gamma, lam
    )[:, 0]
    want = torch.tensor(direct_lambda_return(reward, value, bootstrap, gamma, lam))
    torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-6)


def test_lambda_one_is_monte_carlo_and_zero_is_td():
    r, v, b = torch.tensor([[1.0], [2.0]]), torch.tensor([[5.0], [7.0]]), torch.tensor([3.0])
    mc = losses.lambda_return(r, v, b, 0.5, 1.0)[:, 0]
    torch.testing.assert_close(mc, torch.tensor([1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3]))
    td = losses.lambda_return(r, v, b, 0.5, 0.0)[:, 0]
    torch.testing.assert_close(td, torch.tensor([1 + 0.5 * 7, 2 + 0.5 * 3]))


def test_free_nats_clamp():
    mask = torch.ones(2, 3)
    low = torch.full((2, 3), 1.0, requires_grad=True)
    term, mean_kl = losses.kl_free_nats(low, mask, free_nats=3.0)
    assert term.item() == 3.0 and mean_kl.item() == 1.0
    term.backward()
    assert low.grad is None or torch.all(low.grad == 0)  # below free nats: no gradient
    high = torch.full((2, 3), 5.0)
    assert losses.kl_free_nats(high, mask, 3.0)[0].item() == 5.0


def test_masked_mean_ignores_padding():
    x = torch.tensor([[1.0, 2.0, 100.0]])
    mask = torch.tensor([[1.0, 1.0, 0.0]])
    assert losses.masked_mean(x, mask).item() == 1.5


def test_unit_normal_log_prob():
    x = torch.zeros(2, 3)
    lp = losses.unit_normal_log_prob(x, torch.ones(2, 3), event_dims=1)
    expected = 3 * (-0.5 - 0.5 * torch.log(torch.tensor(2 * torch.pi)))
    torch.testing.assert_close(lp, expected.expand(2))


def test_discount_weights_zero_the_padded_starts():
    w = losses.discount_weights(3, torch.tensor([1.0, 0.0]), 0.5)
    torch.testing.assert_close(w, torch.tensor([[1.0, 0.0], [0.5, 0.0], [0.25, 0.0]]))


def test_masked_imagination_losses_equal_the_means_over_real_starts():
    torch.manual_seed(0)
    returns, pred = torch.randn(4, 6), torch.randn(4, 6)
    mask = torch.tensor([1.0, 0.0, 1.0, 1.0, 0.0, 1.0])
    weights = losses.discount_weights(4, mask, 0.9)
    real = mask.bool()
    gamma = weights[:, real]
    torch.testing.assert_close(losses.actor_loss(returns, weights), -(gamma * returns[:, real]).mean())
    want = -(gamma * torch.distributions.Normal(pred[:, real], 1.0).log_prob(returns[:, real])).mean()
    torch.testing.assert_close(losses.value_loss(pred, returns, weights), want)


def test_closed_form_gaussian_kl_equals_torch_distributions():
    torch.manual_seed(0)
    mq, mp = torch.randn(5, 3), torch.randn(5, 3)
    sq, sp = torch.rand(5, 3) + 0.1, torch.rand(5, 3) + 0.1
    want = torch.distributions.kl_divergence(torch.distributions.Normal(mq, sq), torch.distributions.Normal(mp, sp))
    torch.testing.assert_close(losses.gaussian_kl(mq, sq, mp, sp), want.sum(-1))
