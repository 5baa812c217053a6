"""The recurrent state-space model of Dreamer v1 (PlaNet): a GRU path and a Gaussian stochastic state.

The first imagination layer is split in two so that the weights that take the action as
input live in their own parameter `rssm.action_in.weight` (no bias): the transfer plan
keeps them at the target's initialisation while `rssm.stoch_in` (weight and bias) is copied,
exactly the authors' treatment of concat(stochastic state, action).

This is the plain model, to read beside the paper: `observe` is a loop over `obs_step`,
`imagine` one over `img_step`. Training runs ftlkit.model.fast.FusedRSSM, the same parameters and
distributions with the time loops restructured for speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ftlkit.model.losses import gaussian_kl


class GRUCell(nn.GRUCell):
    """nn.GRUCell, always in float32 (as torch's own cell runs under autocast): the deterministic
    state h_t carries information over the whole sequence, and bf16 gates would round it at every step."""

    def forward(self, x: Tensor, h: Tensor) -> Tensor:  # type: ignore[override]  # h required: the RSSM carries it
        with torch.autocast(x.device.type, enabled=False):
            return super().forward(x.float(), h.float())  # [B, D]


@dataclass
class State:
    """A model state, batched over any leading dimensions."""

    deter: Tensor  # [..., D] GRU state h_t
    stoch: Tensor  # [..., S] sample z_t
    mean: Tensor  # [..., S]
    std: Tensor  # [..., S]

    @property
    def feat(self) -> Tensor:
        """cat(z_t, h_t) -> [..., S + D], in z_t's dtype: under autocast the bf16 linears that
        take it would cast h_t anyway (one cast here, not a float32 promotion and a cast there)."""
        return torch.cat([self.stoch, self.deter.to(self.stoch.dtype)], -1)

    # The fields are spelled out (no dataclasses.fields): torch.compile traces these as plain code.
    def map(self, fn) -> State:
        return State(fn(self.deter), fn(self.stoch), fn(self.mean), fn(self.std))

    def detach(self) -> State:
        return self.map(Tensor.detach)

    @staticmethod
    def stack(states: list[State], dim: int) -> State:
        return State(
            torch.stack([s.deter for s in states], dim),
            torch.stack([s.stoch for s in states], dim),
            torch.stack([s.mean for s in states], dim),
            torch.stack([s.std for s in states], dim),
        )


def kl(post: State, prior: State) -> Tensor:
    """KL(q(z_t | h_t, o_t) || p(z_t | h_t)), summed over stochastic dims -> [...]."""
    return gaussian_kl(post.mean, post.std, prior.mean, prior.std)


class RSSM(nn.Module):
    def __init__(
        self,
        action_size: int,
        embed_size: int,
        deter: int = 200,
        stoch: int = 30,
        hidden: int = 200,
        min_std: float = 0.1,
    ):
        super().__init__()
        self.deter_size, self.stoch_size, self.min_std = deter, stoch, min_std
        self.stoch_in = nn.Linear(stoch, hidden)
        self.action_in = nn.Linear(action_size, hidden, bias=False)
        self.gru = GRUCell(hidden, deter)
        self.prior_hidden = nn.Linear(deter, hidden)
        self.prior_out = nn.Linear(hidden, 2 * stoch)
        self.post_hidden = nn.Linear(deter + embed_size, hidden)
        self.post_out = nn.Linear(hidden, 2 * stoch)

    def initial(self, batch: int, device: torch.device | str = "cpu") -> State:
        zeros = lambda n: torch.zeros(batch, n, device=device)  # noqa: E731
        return State(zeros(self.deter_size), zeros(self.stoch_size), zeros(self.stoch_size), zeros(self.stoch_size))

    # -- the pieces of a step ----------------------------------------------------------------
    def recurrent(self, state: State, action: Tensor) -> Tensor:
        """h_t = GRU(h_{t-1}, ELU(W_z z_{t-1} + W_a a_{t-1} + b_z)): the deterministic path."""
        x = F.elu(self.stoch_in(state.stoch) + self.action_in(action))  # [B, hidden]
        return self.gru(x, state.deter)  # [B, D]

    def prior(self, deter: Tensor, noise: Tensor | None = None) -> State:
        """p(z_t | h_t)."""
        return self.gaussian(deter, self.prior_out(F.elu(self.prior_hidden(deter))), noise)  # [B, S] each

    def posterior(self, deter: Tensor, embed: Tensor, noise: Tensor | None = None) -> State:
        """q(z_t | h_t, e_t)."""
        x = F.elu(self.post_hidden(torch.cat([deter, embed], -1)))  # [B, hidden]
        return self.gaussian(deter, self.post_out(x), noise)  # [B, S] each

    def gaussian(self, deter: Tensor, x: Tensor, noise: Tensor | None = None) -> State:
        """The state (h_t, z_t = mean + std * noise) of the head's output x [..., 2S]; noise standard
        normal [..., S] (drawn here if None)."""
        mean, std = x.chunk(2, -1)  # [..., S] each
        std = F.softplus(std) + self.min_std
        return State(deter, mean + std * (torch.randn_like(std) if noise is None else noise), mean, std)

    # -- the step functions ----------------------------------------------------------------
    def img_step(self, state: State, action: Tensor) -> State:
        """One step of imagination: (s_{t-1}, a_{t-1}) -> prior s_t."""
        return self.prior(self.recurrent(state, action))

    def post_step(self, state: State, action: Tensor, embed: Tensor) -> State:
        """One filtering step without the prior (the policy's): (s_{t-1}, a_{t-1}, e_t) -> posterior s_t."""
        return self.posterior(self.recurrent(state, action), embed)

    def obs_step(self, state: State, action: Tensor, embed: Tensor) -> tuple[State, State]:
        """One filtering step: (s_{t-1}, a_{t-1}, e_t) -> (posterior s_t, prior s_t)."""
        deter = self.recurrent(state, action)  # [B, D]
        return self.posterior(deter, embed), self.prior(deter)

    # -- sequences -------------------------------------------------------------------------
    def observe(self, embed: Tensor, action: Tensor, state: State) -> tuple[State, State]:
        """Filter a batch of sequences: embed [B, T, E], action [B, T, A] (a_{t-1}) -> posts, priors [B, T, ...]."""
        posts, priors = [], []
        for t in range(embed.shape[1]):
            state, prior = self.obs_step(state, action[:, t], embed[:, t])  # [B, ...] each
            posts.append(state)
            priors.append(prior)
        return State.stack(posts, 1), State.stack(priors, 1)

    def imagine(self, start: State, policy, horizon: int) -> State:
        """Roll out `horizon` prior steps from start [N, ...] with actions a_t = policy(feat, t) -> [H, N, ...]."""
        states, state = [], start
        for t in range(horizon):
            state = self.img_step(state, policy(state.feat.detach(), t))  # [N, ...]
            states.append(state)
        return State.stack(states, 0)
