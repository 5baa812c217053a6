"""Dreamer v1's losses as small pure functions (Hafner et al. 2020, section 3-4 and appendix).

Masks mark real time steps: windows cut from episodes shorter than the training window are
padded, and padded steps weigh zero.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

_LOG_2PI = math.log(2 * math.pi)


def masked_mean(x: Tensor, mask: Tensor) -> Tensor:
    """Mean of x over the steps where mask is 1."""
    return (x * mask).sum() / mask.sum().clamp(min=1.0)


def unit_normal_log_prob(x: Tensor, mean: Tensor, event_dims: int) -> Tensor:
    """log N(x; mean, 1) = -(x - mean)^2 / 2 - ln(2 pi) / 2, summed over the last `event_dims` dims.

    The squared error is one fused operator (forward and backward), in float32."""
    squared = F.mse_loss(mean.float(), x.float(), reduction="none")
    if not event_dims:
        return -0.5 * squared - 0.5 * _LOG_2PI
    dims = tuple(range(-event_dims, 0))
    return -0.5 * squared.sum(dims) - 0.5 * _LOG_2PI * math.prod(x.shape[-event_dims:])


def image_log_likelihood(pred: Tensor, target: Tensor, mask: Tensor, event_dims: int = 3) -> Tensor:
    """Reconstruction term E[ln p(o_t | s_t)], image likelihood Normal(mean, 1)."""
    return masked_mean(unit_normal_log_prob(target, pred, event_dims), mask)


def reward_log_likelihood(pred: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Reward term E[ln p(r_t | s_t)], Normal(mean, 1)."""
    return masked_mean(unit_normal_log_prob(target, pred, 0), mask)


def gaussian_kl(mean_q: Tensor, std_q: Tensor, mean_p: Tensor, std_p: Tensor) -> Tensor:
    """KL(N(mean_q, std_q) || N(mean_p, std_p)) of diagonal Gaussians in closed form, in float32,
    summed over the last dim -> [...]: log(s_p / s_q) + (s_q^2 + (m_q - m_p)^2) / (2 s_p^2) - 1/2."""
    mean_q, std_q, mean_p, std_p = mean_q.float(), std_q.float(), mean_p.float(), std_p.float()
    ratio = (std_q / std_p) ** 2
    kl = 0.5 * (ratio + ((mean_q - mean_p) / std_p) ** 2 - 1.0 - torch.log(ratio))
    return kl.sum(-1)


def kl_free_nats(kl: Tensor, mask: Tensor, free_nats: float) -> tuple[Tensor, Tensor]:
    """KL term max(E[KL(q(s_t | s_{t-1}, a_{t-1}, o_t) || p(s_t | s_{t-1}, a_{t-1}))], free nats).

    Returns (the clamped loss term, the unclamped mean KL). As in Dreamer v1 the clamp applies
    to the batch mean, so below free_nats the KL gives no gradient.
    """
    mean_kl = masked_mean(kl, mask)
    return torch.clamp(mean_kl, min=free_nats), mean_kl


def world_model_loss(image_ll: Tensor, reward_ll: Tensor, kl_term: Tensor, kl_scale: float) -> Tensor:
    """Negative ELBO: kl_scale * KL - ln p(o | s) - ln p(r | s)."""
    return kl_scale * kl_term - image_ll - reward_ll


def lambda_return(reward: Tensor, value: Tensor, bootstrap: Tensor, discount: float, lambda_: float) -> Tensor:
    """V_lambda (Dreamer eq. 6): V_t = r_t + gamma ((1 - lambda) v_{t+1} + lambda V_{t+1}), V_H = v_H,
    unrolled: V_t = sum_{k >= t} (gamma lambda)^{k - t} (r_k + gamma (1 - lambda) v_{k+1}) + (gamma lambda)^{H - t} v_H.

    reward, value: [H, N] for imagined steps t = 0..H-1; bootstrap: [N] = v(s_H). Returns [H, N].
    """
    horizon = reward.shape[0]
    next_value = torch.cat([value[1:], bootstrap[None]], 0)  # [H, N]
    terms = torch.cat([reward + discount * (1 - lambda_) * next_value, bootstrap[None]], 0)  # [H + 1, N]
    k = torch.arange(horizon + 1, dtype=torch.float32, device=reward.device)
    t = k[:horizon, None]
    decay = torch.where(k >= t, (discount * lambda_) ** (k - t), 0.0)  # [H, H + 1]: (gamma lambda)^{k - t}, k >= t
    return (decay[:, :, None] * terms).sum(1)  # [H, N]: a sum, not a matmul (TF32 on CUDA would round it)


def discount_weights(horizon: int, start_mask: Tensor, discount: float) -> Tensor:
    """gamma^t of each imagined step t = 0..H-1 from each start state, zero for the starts
    that are padding: start_mask [N] -> [H, N] (no gradient)."""
    powers = discount ** torch.arange(horizon, dtype=torch.float32, device=start_mask.device)
    return powers[:, None] * start_mask[None]


def imagined_mean(x: Tensor, weights: Tensor) -> Tensor:
    """Mean over t and the real start states of weights * x, x [H, N]: weights[0] is the start mask (gamma^0 = 1)."""
    return (weights * x).sum() / (weights.shape[0] * weights[0].sum().clamp(min=1.0))


def actor_loss(returns: Tensor, weights: Tensor) -> Tensor:
    """Action model loss (Dreamer eq. 7): -mean_t,n(gamma^t V_lambda(s_t)), gradients through the dynamics."""
    return -imagined_mean(returns, weights)


def value_loss(value_pred: Tensor, target: Tensor, weights: Tensor) -> Tensor:
    """Value model loss (Dreamer eq. 8): -E[ln N(V_lambda; v(s_t), 1)], regressing v to V_lambda."""
    return -imagined_mean(unit_normal_log_prob(target.detach(), value_pred, 0), weights)
