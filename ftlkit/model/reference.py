"""The straightforward Dreamer v1 update, to read beside the paper and to check the fast one against.

`update` runs on an agent with the plain networks (agent.Dreamer(..., fast=False)): the RSSM filters
with obs_step at every time step (rssm.RSSM.observe), imagines with img_step from the real posterior
states only, and the losses are written with torch distributions and a Python lambda-return. The
training update (agent.Dreamer.update) computes the same values in float32 (tests/test_numerics.py).
"""

from __future__ import annotations

import torch
from torch.distributions import Normal, kl_divergence

from ftlkit.model.rssm import State


def update(agent, batch) -> dict[str, float]:
    """One update of agent (plain networks, float32) on batch: the world model, the actor, the value,
    then the three Adam steps. Returns the losses (agent.METRICS' names)."""
    cfg, m = agent.cfg, batch.mask  # m [B, T]
    # World model: the negative ELBO.
    obs = batch.obs.float() / 255.0 - 0.5  # [B, T, 64, 64, 3]
    embed = agent.encoder(obs)  # [B, T, E]
    post, prior = agent.rssm.observe(embed, batch.action, agent.rssm.initial(batch.obs.shape[0]))  # [B, T, ...]
    feat = post.feat  # [B, T, F]
    target = obs.permute(0, 1, 4, 2, 3)  # [B, T, 3, 64, 64]
    image_ll = (Normal(agent.decoder(feat), 1.0).log_prob(target).sum((-3, -2, -1)) * m).sum() / m.sum()
    reward_ll = (Normal(agent.reward(feat).squeeze(-1), 1.0).log_prob(batch.reward) * m).sum() / m.sum()
    kl = kl_divergence(Normal(post.mean, post.std), Normal(prior.mean, prior.std)).sum(-1)  # [B, T]
    kl_value = (kl * m).sum() / m.sum()
    model_loss = cfg.kl_scale * torch.clamp(kl_value, min=cfg.free_nats) - image_ll - reward_ll
    model_params = [p for mod in agent.model_modules for p in mod.parameters()]
    grads = {"model": (model_params, torch.autograd.grad(model_loss, model_params))}

    # Actor: imagine from every real posterior state, maximise the lambda-returns.
    state = State(*(x.detach()[m.bool()] for x in (post.deter, post.stoch, post.mean, post.std)))  # [N, ...]
    imag = []
    for _ in range(cfg.horizon):
        state = agent.rssm.img_step(state, agent.actor.dist(state.feat.detach()).rsample())
        imag.append(state)
    feats = torch.stack([s.feat for s in imag], 0)  # [H, N, F]
    reward = agent.reward(feats).squeeze(-1)  # [H, N]
    value = agent.value(feats).squeeze(-1)  # [H, N]
    H = cfg.horizon - 1
    backwards, nxt = [], value[-1]  # V_lambda from t = H-2 down to 0
    for t in reversed(range(H)):
        nxt = reward[t] + cfg.discount * ((1 - cfg.return_lambda) * value[t + 1] + cfg.return_lambda * nxt)
        backwards.append(nxt)
    returns = torch.stack(backwards[::-1], 0)  # [H-1, N]
    weights = (cfg.discount ** torch.arange(H, dtype=torch.float32))[:, None]  # [H-1, 1]
    actor_loss = -(weights * returns).mean()
    actor_params = list(agent.actor.parameters())
    grads["actor"] = (actor_params, torch.autograd.grad(actor_loss, actor_params))

    # Value: regress v(s_t) onto the lambda-returns.
    value_pred = agent.value(feats.detach()[:-1]).squeeze(-1)  # [H-1, N]
    value_loss = -(weights * Normal(value_pred, 1.0).log_prob(returns.detach())).mean()
    value_params = list(agent.value.parameters())
    grads["value"] = (value_params, torch.autograd.grad(value_loss, value_params))

    # All three losses on the same weights, then the three Adam steps.
    for name, opt in (("model", agent.model_opt), ("actor", agent.actor_opt), ("value", agent.value_opt)):
        params, g = grads[name]
        for p, gp in zip(params, g):
            p.grad = gp
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        opt.step()
    return {
        "image_ll": image_ll.item(),
        "reward_ll": reward_ll.item(),
        "kl": kl_value.item(),
        "model_loss": model_loss.item(),
        "actor_loss": actor_loss.item(),
        "value_loss": value_loss.item(),
    }
