"""The recurrent state-space model of Dreamer v1 (PlaNet): a GRU path and a Gaussian stochastic state.

The first imagination layer is split in two so that the weights that take the action as
input live in their own parameter `rssm.action_in.weight` (no bias): the transfer plan
keeps them at the target's initialisation while `rssm.stoch_in` (weight and bias) is copied,
exactly the authors' treatment of concat(stochastic state, action).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ftlkit.losses import gaussian_kl
from ftlkit.networks import autocast_dtype, per_step


class GRUCell(nn.GRUCell):
    """nn.GRUCell's parameters and equations, always in float32 (as torch's own cell runs under
    autocast): the deterministic state h_t carries information over the whole sequence, and
    bf16 gates would round it at every step."""

    def forward(self, x: Tensor, h: Tensor) -> Tensor:
        return self.step(x, h, self.weight_ih.t(), self.bias_ih, self.weight_hh.t(), self.bias_hh)

    @staticmethod
    def step(x: Tensor, h: Tensor, w_ih: Tensor, b_ih: Tensor, w_hh: Tensor, b_hh: Tensor) -> Tensor:
        """The cell with given weights: w_ih [in, 3D] and w_hh [D, 3D] transposed for addmm, b_* [3D] or [B, 3D]."""
        with torch.autocast(x.device.type, enabled=False):
            x, h = x.float(), h.float()
            d = h.shape[-1]
            rz_x, n_x = torch.addmm(b_ih, x, w_ih).split([2 * d, d], -1)           # [B, 2D], [B, D]
            rz_h, n_h = torch.addmm(b_hh, h, w_hh).split([2 * d, d], -1)
            r, z = torch.sigmoid(rz_x + rz_h).chunk(2, -1)                            # [B, D] each
            n = torch.tanh(n_x + r * n_h)
            return torch.lerp(n, h, z)  # (1 - z) n + z h


@dataclass
class State:
    """A model state, batched over any leading dimensions."""

    deter: Tensor  # [..., D] GRU state h_t
    stoch: Tensor  # [..., S] sample z_t
    mean: Tensor   # [..., S]
    std: Tensor    # [..., S]

    @property
    def feat(self) -> Tensor:
        """cat(z_t, h_t) -> [..., S + D], in z_t's dtype: under autocast the bf16 linears that
        take it would cast h_t anyway (one cast here, not a float32 promotion and a cast there)."""
        return torch.cat([self.stoch, self.deter.to(self.stoch.dtype)], -1)

    # The fields are spelled out (no dataclasses.fields): torch.compile traces these as plain code.
    def map(self, fn) -> "State":
        return State(fn(self.deter), fn(self.stoch), fn(self.mean), fn(self.std))

    def detach(self) -> "State":
        return self.map(Tensor.detach)

    @staticmethod
    def stack(states: list["State"], dim: int) -> "State":
        return State(torch.stack([s.deter for s in states], dim), torch.stack([s.stoch for s in states], dim),
                     torch.stack([s.mean for s in states], dim), torch.stack([s.std for s in states], dim))


def kl(post: State, prior: State) -> Tensor:
    """KL(q(z_t | h_t, o_t) || p(z_t | h_t)), summed over stochastic dims -> [...]."""
    return gaussian_kl(post.mean, post.std, prior.mean, prior.std)


class StepWeights(NamedTuple):
    """The weights of a step's in-loop matmuls, transposed for addmm; those outside the float32
    GRU cast once to autocast's dtype (autocast caches the casts of whole parameters only: a
    view would be cast every step)."""

    stoch: Tensor      # W_z^T [S, hidden], stoch_in's
    deter: Tensor      # W_h^T [D, hidden], post_hidden's share for h_t
    post_out: Tensor   # [hidden, 2S]
    post_bias: Tensor  # [2S], or [B, 2S] per step
    gru_ih: Tensor     # [hidden, 3D]
    gru_ih_bias: Tensor  # [3D], or [B, 3D] per step
    gru_hh: Tensor     # [D, 3D]
    gru_hh_bias: Tensor  # [3D], or [B, 3D] per step

    def per_step(self, batch: int, steps: int) -> list["StepWeights"]:
        """One set of views of these weights per step of a loop (networks.per_step)."""
        return [StepWeights(*step) for step in per_step(self, batch, steps)]


class RSSM(nn.Module):
    def __init__(self, action_size: int, embed_size: int, deter: int = 200, stoch: int = 30,
                 hidden: int = 200, min_std: float = 0.1):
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
    def _step_weights(self) -> StepWeights:
        gru = self.gru
        return StepWeights(autocast_dtype(self.stoch_in.weight.t()),
                           autocast_dtype(self.post_hidden.weight[:, :self.deter_size].t()),
                           autocast_dtype(self.post_out.weight.t()), autocast_dtype(self.post_out.bias),
                           gru.weight_ih.t(), gru.bias_ih, gru.weight_hh.t(), gru.bias_hh)

    def _action_proj(self, action: Tensor) -> Tensor:
        """W_a a_{t-1} + b_z: the action's share of the GRU input, with stoch_in's bias."""
        return F.linear(action, self.action_in.weight, self.stoch_in.bias)

    def _embed_proj(self, embed: Tensor) -> Tensor:
        """W_e e_t + b: the embedding's share of post_hidden(cat(h_t, e_t)) = W_h h_t + W_e e_t + b."""
        return F.linear(embed, self.post_hidden.weight[:, self.deter_size:], self.post_hidden.bias)

    def _recurrent(self, state: State, action_proj: Tensor, w: StepWeights) -> Tensor:
        """h_t = GRU(h_{t-1}, ELU(W_z z_{t-1} + W_a a_{t-1} + b_z)), given action_proj = _action_proj(a_{t-1})."""
        x = F.elu(torch.addmm(action_proj, state.stoch, w.stoch))        # [B, hidden]
        return GRUCell.step(x, state.deter, w.gru_ih, w.gru_ih_bias, w.gru_hh, w.gru_hh_bias)  # [B, D]

    def _gaussian(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        mean, std = x.chunk(2, -1)                                       # [..., S] each
        std = F.softplus(std) + self.min_std
        return mean + std * torch.randn_like(std), mean, std

    def _prior(self, deter: Tensor) -> State:
        """p(z_t | h_t)."""
        stoch, mean, std = self._gaussian(self.prior_out(F.elu(self.prior_hidden(deter))))
        return State(deter, stoch, mean, std)

    def _posterior(self, deter: Tensor, embed_proj: Tensor, w: StepWeights) -> State:
        """q(z_t | h_t, e_t), given embed_proj = _embed_proj(e_t)."""
        x = F.elu(torch.addmm(embed_proj, deter, w.deter))               # [B, hidden]
        stoch, mean, std = self._gaussian(torch.addmm(w.post_bias, x, w.post_out))  # [B, S] each
        return State(deter, stoch, mean, std)

    def _img_step(self, state: State, action: Tensor, w: StepWeights) -> State:
        return self._prior(self._recurrent(state, self._action_proj(action), w))

    # -- the step functions ----------------------------------------------------------------
    def img_step(self, state: State, action: Tensor) -> State:
        """One step of imagination: (s_{t-1}, a_{t-1}) -> prior s_t."""
        return self._img_step(state, action, self._step_weights())

    def post_step(self, state: State, action: Tensor, embed: Tensor) -> State:
        """One filtering step without the prior (the policy's): (s_{t-1}, a_{t-1}, e_t) -> posterior s_t."""
        w = self._step_weights()
        return self._posterior(self._recurrent(state, self._action_proj(action), w), self._embed_proj(embed), w)

    def obs_step(self, state: State, action: Tensor, embed: Tensor) -> tuple[State, State]:
        """One filtering step: (s_{t-1}, a_{t-1}, e_t) -> (posterior s_t, prior s_t)."""
        post = self.post_step(state, action, embed)
        return post, self._prior(post.deter)

    # -- sequences -------------------------------------------------------------------------
    def observe(self, embed: Tensor, action: Tensor, state: State) -> tuple[State, State]:
        """Filter a batch of sequences: embed [B, T, E], action [B, T, A] (a_{t-1}) -> posts, priors [B, T, ...].

        Only the GRU and the posterior are inside the time loop: the action's and the embedding's
        projections run once over all time steps before it, the prior head once after it (the
        same distributions as calling obs_step T times).
        """
        action_proj = self._action_proj(action)                          # [B, T, hidden]
        embed_proj = self._embed_proj(embed)                             # [B, T, hidden]
        steps = self._step_weights().per_step(*embed.shape[:2])
        posts = []
        for action_t, embed_t, w in zip(action_proj.unbind(1), embed_proj.unbind(1), steps):  # unbind: one backward op
            state = self._posterior(self._recurrent(state, action_t, w), embed_t, w)
            posts.append(state)
        post = State.stack(posts, 1)                                      # [B, T, ...]
        return post, self._prior(post.deter)

    def imagine(self, start: State, policy, horizon: int) -> State:
        """Roll out `horizon` prior steps from start [N, ...] with actions a_t = policy(feat, t) -> [H, N, ...]."""
        states, state = [], start
        for t, w in enumerate(self._step_weights().per_step(start.deter.shape[0], horizon)):
            state = self._img_step(state, policy(state.feat.detach(), t), w)
            states.append(state)
        return State.stack(states, 0)
