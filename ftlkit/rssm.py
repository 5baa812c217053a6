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
        return self.step(x, h.float(), self.weight_ih.t(), self.bias_ih,
                         *self.hidden_gates(h, self.weight_hh.t(), self.bias_hh))

    @staticmethod
    def hidden_gates(h: Tensor, w_hh: Tensor, b_hh: Tensor) -> tuple[Tensor, Tensor]:
        """The cell's matmul of h in float32, W_hh h + b_hh (w_hh [D, 3D] transposed), split: [B, 2D], [B, D]."""
        with torch.autocast(h.device.type, enabled=False):
            d = h.shape[-1]
            return torch.addmm(b_hh, h.float(), w_hh).split([2 * d, d], -1)

    @staticmethod
    def step(x: Tensor, h: Tensor, w_ih: Tensor, b_ih: Tensor, rz_h: Tensor, n_h: Tensor) -> Tensor:
        """The cell given its hidden_gates (rz_h, n_h) and h in float32: w_ih [in, 3D] transposed for
        addmm, b_ih [3D] or [B, 3D]."""
        with torch.autocast(x.device.type, enabled=False):
            x = x.float()
            d = h.shape[-1]
            rz_x, n_x = torch.addmm(b_ih, x, w_ih).split([2 * d, d], -1)           # [B, 2D], [B, D]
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
        return StepWeights(autocast_dtype(self.stoch_in.weight.t()), autocast_dtype(self.post_out.weight.t()),
                           autocast_dtype(self.post_out.bias),
                           gru.weight_ih.t(), gru.bias_ih, gru.weight_hh.t(), gru.bias_hh)

    def _action_proj(self, action: Tensor) -> Tensor:
        """W_a a_{t-1} + b_z: the action's share of the GRU input, with stoch_in's bias."""
        return F.linear(action, self.action_in.weight, self.stoch_in.bias)

    def _embed_proj(self, embed: Tensor) -> Tensor:
        """W_e e_t + b: the embedding's share of post_hidden(cat(h_t, e_t)) = W_h h_t + W_e e_t + b."""
        return F.linear(embed, self.post_hidden.weight[:, self.deter_size:], self.post_hidden.bias)

    def _hidden_gates(self, deter: Tensor, w: StepWeights) -> tuple[Tensor, Tensor]:
        """W_hh h_{t-1} + b_hh, the GRU's matmul of h_{t-1}: [B, 2D], [B, D]."""
        return GRUCell.hidden_gates(deter, w.gru_hh, w.gru_hh_bias)

    def _recurrent(self, state: State, action_proj: Tensor, gates: tuple[Tensor, Tensor], w: StepWeights) -> Tensor:
        """h_t = GRU(h_{t-1}, ELU(W_z z_{t-1} + W_a a_{t-1} + b_z)), given action_proj = _action_proj(a_{t-1})
        and gates = _hidden_gates(h_{t-1})."""
        x = F.elu(torch.addmm(action_proj, state.stoch, w.stoch), inplace=True)  # [B, hidden] (in place: MLP)
        return GRUCell.step(x, state.deter, w.gru_ih, w.gru_ih_bias, *gates)  # [B, D]

    def _gaussian(self, x: Tensor, noise: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
        """(z = mean + std * noise, mean, std), noise standard normal (drawn here if None)."""
        mean, std = x.chunk(2, -1)                                       # [..., S] each
        std = F.softplus(std) + self.min_std
        return mean + std * (torch.randn_like(std) if noise is None else noise), mean, std

    def _noise(self, *shape: int, device: torch.device) -> Tensor:
        """Standard normal noise for the stochastic states of a whole loop (float32, as the loops run)."""
        return torch.randn(*shape, self.stoch_size, device=device)

    def _prior(self, deter: Tensor, noise: Tensor | None = None) -> State:
        """p(z_t | h_t)."""
        stoch, mean, std = self._gaussian(self.prior_out(F.elu(self.prior_hidden(deter))), noise)
        return State(deter, stoch, mean, std)

    def _posterior(self, deter: Tensor, hidden: Tensor, w: StepWeights, noise: Tensor | None = None) -> State:
        """q(z_t | h_t, e_t), given hidden = W_h h_t + W_e e_t + b, post_hidden(cat(h_t, e_t)) before its ELU."""
        stoch, mean, std = self._gaussian(torch.addmm(w.post_bias, F.elu(hidden), w.post_out), noise)  # [B, S] each
        return State(deter, stoch, mean, std)

    def _img_step(self, state: State, action: Tensor, w: StepWeights, noise: Tensor | None = None) -> State:
        gates = self._hidden_gates(state.deter, w)
        return self._prior(self._recurrent(state, self._action_proj(action), gates, w), noise)

    # -- the step functions ----------------------------------------------------------------
    def img_step(self, state: State, action: Tensor) -> State:
        """One step of imagination: (s_{t-1}, a_{t-1}) -> prior s_t."""
        return self._img_step(state, action, self._step_weights())

    def post_step(self, state: State, action: Tensor, embed: Tensor) -> State:
        """One filtering step without the prior (the policy's): (s_{t-1}, a_{t-1}, e_t) -> posterior s_t."""
        w = self._step_weights()
        deter = self._recurrent(state, self._action_proj(action), self._hidden_gates(state.deter, w), w)
        w_h = autocast_dtype(self.post_hidden.weight[:, :self.deter_size].t())  # W_h^T [D, hidden]
        return self._posterior(deter, torch.addmm(self._embed_proj(embed), deter, w_h), w)

    def obs_step(self, state: State, action: Tensor, embed: Tensor) -> tuple[State, State]:
        """One filtering step: (s_{t-1}, a_{t-1}, e_t) -> (posterior s_t, prior s_t)."""
        post = self.post_step(state, action, embed)
        return post, self._prior(post.deter)

    # -- sequences -------------------------------------------------------------------------
    def observe(self, embed: Tensor, action: Tensor, state: State) -> tuple[State, State]:
        """Filter a batch of sequences: embed [B, T, E], action [B, T, A] (a_{t-1}) -> posts, priors [B, T, ...].

        Only the GRU and the posterior are inside the time loop: the action's and the embedding's
        projections run once over all time steps before it, the prior head once after it (the
        same distributions as calling obs_step T times). In the loop the two matmuls that read
        h_t, the posterior's (W_h h_t) and the next step's GRU (W_hh h_t), are one.
        """
        (B, T), hidden, d = embed.shape[:2], self.post_hidden.out_features, self.deter_size
        action_proj = self._action_proj(action).float()                  # [B, T, hidden]
        # h_t's matmul: weights [W_h^T | W_hh^T] [D, hidden + 3D], bias [W_e e_t + b | b_hh] [B, T, hidden + 3D]
        deter_w = torch.cat([self.post_hidden.weight[:, :d].t(), self.gru.weight_hh.t()], 1)
        bias = torch.cat([self._embed_proj(embed).float(), self.gru.bias_hh.expand(B, T, -1)], -1)
        with float32_loop(embed.device):
            w, noise = self._step_weights(), self._noise(T, B, device=embed.device)  # noise [T, B, S]
            gates, posts = self._hidden_gates(state.deter, w), []
            inputs = zip(action_proj.unbind(1), bias.unbind(1), noise.unbind(0), w.per_step(B, T),
                         per_step([deter_w], B, T))
            for action_t, bias_t, noise_t, w_t, (deter_w_t,) in inputs:  # unbind: one backward op
                deter = self._recurrent(state, action_t, gates, w_t)     # [B, D]
                x, *gates = torch.addmm(bias_t, deter, deter_w_t).split([hidden, 2 * d, d], -1)  # [B, hidden], gates
                state = self._posterior(deter, x, w_t, noise_t)
                posts.append(state)
        post = State.stack(posts, 1)                                      # [B, T, ...]
        return post, self._prior(post.deter)

    def imagine(self, start: State, policy, horizon: int) -> State:
        """Roll out `horizon` prior steps from start [N, ...] (float32, as observe's posteriors) with actions
        a_t = policy(feat, t) -> [H, N, ...] (the policy sets its own precision)."""
        states, state, n = [], start, start.deter.shape[0]
        with float32_loop(start.deter.device):
            noise = self._noise(horizon, n, device=start.deter.device)   # [H, N, S]
            for t, (w, noise_t) in enumerate(zip(self._step_weights().per_step(n, horizon), noise.unbind(0))):
                state = self._img_step(state, policy(state.feat.detach(), t), w, noise_t)
                states.append(state)
        return State.stack(states, 0)


def float32_loop(device: torch.device):
    """The context of observe's and imagine's time loops: autocast off. Their matmuls have 16 to
    512 rows, too few for bf16 to gain, while each step's casts would cost more; and the state
    that carries a sequence keeps float32 precision (docs/performance.md)."""
    return torch.autocast(device.type, enabled=False)
