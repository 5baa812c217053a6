"""`Dreamer`: the six named modules, their three Adam optimisers, the policy and one update.

Module names are a contract: encoder, decoder, rssm, reward, value, actor. The transfer plan
(ftlkit.transfer.fractional) addresses parameters by these names.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import torch
from torch import Tensor, nn

from ftlkit import cpu
from ftlkit.config import ACTOR_LAYERS, REWARD_LAYERS, STATE_EMBED_SIZE, VALUE_LAYERS, Config
from ftlkit.errors import ConfigError
from ftlkit.model import losses
from ftlkit.model.fast import accelerate, laid_out_like
from ftlkit.model.initialisation import initialise_
from ftlkit.model.networks import MLP, Actor, ConvDecoder, ConvEncoder, ImaginedPolicy, StateDecoder, StateEncoder
from ftlkit.model.rssm import RSSM, State, kl

# One update's metrics, in the order of its metrics vector. Components before totals: a
# non-finite value is reported by the first term that shows it.
# The policy_ metrics describe the actor at the batch's real states (policy_statistics).
METRICS = (
    "image_ll",
    "reward_ll",
    "kl",
    "model_loss",
    "model_grad_norm",
    "imagined_return",
    "actor_loss",
    "actor_grad_norm",
    "value_loss",
    "value_grad_norm",
    "policy_mean_abs",
    "policy_std",
    "policy_saturated",
)
SATURATED = 0.99  # |a| above this counts as a saturated action (policy_saturated)


@dataclass
class Batch:
    """Training windows on the agent's device."""

    obs: Tensor  # [B, T, 64, 64, 3] uint8, or [B, T, D] float32 for obs: state
    action: Tensor  # [B, T, A]: a_{t-1}, the action that led to obs[t]
    reward: Tensor  # [B, T]: r_t, received on arriving at obs[t]
    mask: Tensor  # [B, T]: 1 for real steps, 0 for padding


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device: 'cuda' was asked for but torch sees no CUDA device; allowed here: auto, cpu")
    return torch.device(name)


def resolve_precision(name: str, device: torch.device) -> torch.dtype:
    if name == "auto":
        if device.type == "cuda":
            return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        return torch.bfloat16 if cpu.has_fast_bf16() else torch.float32
    return {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}[name]


class Dreamer(nn.Module):
    """The agent. The speed path is chosen here, where the model is built: fast=True (training) swaps
    the fast drop-ins of ftlkit.model.fast into the plain networks (accelerate: the same parameters
    and values); fast=False keeps the plain networks, the model of ftlkit.model.reference. The update
    and its three losses are the same code on both."""

    def __init__(self, cfg: Config, obs_shape: tuple[int, ...], action_size: int, fast: bool = True):
        super().__init__()
        self.cfg, self.obs_shape, self.action_size = cfg, tuple(obs_shape), action_size
        feat = cfg.deter_size + cfg.stoch_size
        self.encoder: ConvEncoder | StateEncoder
        self.decoder: ConvDecoder | StateDecoder
        if cfg.obs == "pixels":
            self.encoder = ConvEncoder(cfg.cnn_depth)
            self.decoder = ConvDecoder(feat, cfg.cnn_depth)
        else:
            self.encoder = StateEncoder(obs_shape[0], cfg.units, STATE_EMBED_SIZE)
            self.decoder = StateDecoder(feat, obs_shape[0], cfg.units)
        self.rssm = RSSM(action_size, self.encoder.embed_size, cfg.deter_size, cfg.stoch_size, cfg.hidden_size)
        self.reward = MLP(feat, 1, REWARD_LAYERS, cfg.units)
        self.value = MLP(feat, 1, VALUE_LAYERS, cfg.units)
        self.actor = Actor(feat, action_size, ACTOR_LAYERS, cfg.units, cfg.init_std, cfg.min_std, cfg.mean_scale)
        initialise_(self, cfg.init)
        if fast:
            accelerate(self)

        self.device = resolve_device(cfg.device)
        self.dtype = resolve_precision(cfg.precision, self.device)
        self.to(self.device)
        if cfg.obs == "pixels":
            self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # torch's stubs omit memory_format
        self.model_modules = [self.encoder, self.decoder, self.rssm, self.reward]
        # Fused Adam: one kernel per step, its step counters on the parameters' device (no host sync).
        eps = cfg.adam_eps
        self.model_opt = torch.optim.Adam(_params(self.model_modules), lr=cfg.model_lr, eps=eps, fused=True)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr, eps=eps, fused=True)
        self.value_opt = torch.optim.Adam(self.value.parameters(), lr=cfg.value_lr, eps=eps, fused=True)
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=self.dtype == torch.float16)
        self.loss_fns: dict[str, Callable[..., Any]] = {
            "world_model": self.world_model_loss,
            "imagination": self.imagination_loss,
            "value": self.value_loss,
        }
        if cfg.compile:
            self.compile_losses()
        self._policy_modules: PolicyModules | None = None

    # -- state for checkpoints ------------------------------------------------------------
    def optimizer_state(self) -> dict:
        return {
            "model": self.model_opt.state_dict(),
            "actor": self.actor_opt.state_dict(),
            "value": self.value_opt.state_dict(),
            "scaler": self.scaler.state_dict(),
        }

    def load_optimizer_state(self, state: dict) -> None:
        self.model_opt.load_state_dict(state["model"])
        self.actor_opt.load_state_dict(state["actor"])
        self.value_opt.load_state_dict(state["value"])
        self.scaler.load_state_dict(state["scaler"])

    def autocast(self):
        if self.dtype == torch.float32:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=self.dtype)

    def to_batch(self, arrays: dict[str, np.ndarray]) -> Batch:
        """Replay windows (numpy, [B, T, ...]) -> a Batch on the device, without extra copies on CPU."""
        cuda = self.device.type == "cuda"
        move = lambda a: (torch.from_numpy(a).pin_memory() if cuda else torch.from_numpy(a)).to(  # noqa: E731
            self.device, non_blocking=True
        )
        return Batch(**{k: move(v) for k, v in arrays.items()})

    # -- acting ---------------------------------------------------------------------------
    def policy(self, explore: bool, seed: int) -> AgentPolicy:
        """The collector's policy, acting with the current weights."""
        return AgentPolicy(self, explore, seed)

    def policy_modules(self) -> Dreamer | PolicyModules:
        """encoder, rssm and actor for acting: these modules in float32; else a copy in the
        collection dtype, refreshed from the trained weights (a policy is made each round)."""
        if self.dtype == torch.float32:
            return self
        if self._policy_modules is None:
            self._policy_modules = PolicyModules(self)
        self._policy_modules.refresh(self)
        return self._policy_modules

    # -- learning -------------------------------------------------------------------------
    def compile_losses(self, backend: str = "inductor") -> None:
        """torch.compile the three losses, each one whole graph (RSSM loop and imagination
        included); on CUDA with inductor in mode reduce-overhead (CUDA graphs). The gradients
        (autograd.grad), clipping and Adam steps stay outside the compiled parts."""
        mode = "reduce-overhead" if self.device.type == "cuda" and backend == "inductor" else None
        for name, fn in self.loss_fns.items():
            self.loss_fns[name] = torch.compile(fn, fullgraph=True, backend=backend, mode=mode)

    def update(self, batch: Batch) -> Tensor:
        """One training update: world model, imagination, actor and value.

        Returns the metrics METRICS as one float32 vector on the device: nothing in an update
        waits for the device (the caller reads a round's metrics once, `first_non_finite`)."""
        loss = self.loss_fns
        # 1. World model: encode, observe, decode, predict reward.
        model_loss, post, model_terms = loss["world_model"](batch)
        model_norm = self._gradients(self.model_opt, model_loss, _params(self.model_modules))

        # 2-3. Imagine ahead from every posterior state with the current actor and world model;
        # the actor maximises the lambda-returns of the real ones through the learned dynamics.
        act_loss, feat, returns, weights, policy_stats = loss["imagination"](post, batch.mask)
        actor_norm = self._gradients(self.actor_opt, act_loss, self.actor.parameters())

        # 4. Value: regress v(s_t) onto the lambda-returns.
        val_loss = loss["value"](feat, returns, weights)
        value_norm = self._gradients(self.value_opt, val_loss, self.value.parameters())

        # 5. All three steps together: every loss above saw the same weights (as in Dreamer v1).
        for opt in (self.model_opt, self.actor_opt, self.value_opt):
            self.scaler.step(opt)
        self.scaler.update()
        imagined_return = losses.imagined_mean(returns, batch.mask.reshape(1, -1).expand_as(returns))
        return torch.cat(
            [
                torch.stack(
                    [
                        *model_terms,
                        model_norm,
                        imagined_return,
                        act_loss.detach(),
                        actor_norm,
                        val_loss.detach(),
                        value_norm,
                    ]
                ).float(),
                policy_stats,
            ]
        )

    def world_model_loss(self, batch: Batch) -> tuple[Tensor, State, tuple[Tensor, ...]]:
        """The negative ELBO on batch; the posterior states [B, T, ...]; (image_ll, reward_ll, kl, loss), detached."""
        cfg = self.cfg
        with self.autocast():
            obs = preprocess(batch.obs)  # [B, T, 64, 64, 3] or [B, T, D]
            embed = self.encoder(obs)  # [B, T, E]
            post, prior = self.rssm.observe(embed, batch.action, self.rssm.initial(batch.obs.shape[0], self.device))
            feat = post.feat  # [B, T, F]
            image_pred = self.decoder(feat)  # [B, T, 3, 64, 64] or [B, T, D]
            reward_pred = self.reward(feat).squeeze(-1)  # [B, T]
        target = obs.movedim(-1, -3) if self.cfg.obs == "pixels" else obs  # [B, T, 3, 64, 64] or [B, T, D]
        image_ll = losses.image_log_likelihood(image_pred, target, batch.mask, event_dims=target.dim() - 2)
        reward_ll = losses.reward_log_likelihood(reward_pred, batch.reward, batch.mask)
        kl_term, kl_value = losses.kl_free_nats(kl(post, prior), batch.mask, cfg.free_nats)
        model_loss = losses.world_model_loss(image_ll, reward_ll, kl_term, cfg.kl_scale)
        return model_loss, post, tuple(x.detach() for x in (image_ll, reward_ll, kl_value, model_loss))

    def imagination_loss(self, post: State, mask: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """The actor's loss (Dreamer eq. 7), imagining H steps ahead with the actor from all B x T
        posterior states, through the learned dynamics (padding weighs zero: fixed shapes, no host
        sync). Also the imagined features [H, N, F], the lambda-returns [H-1, N] and the weights
        [H-1, N] that the value loss takes (all three detached), and the policy's statistics at the
        real states [3] (policy_statistics)."""
        cfg = self.cfg
        start = post.detach().map(lambda x: x.reshape(-1, x.shape[-1]))  # [N = B * T, ...]
        with self.autocast():
            actor = ImaginedPolicy(self.actor, start.deter.shape[0], cfg.horizon, self.device)  # a_t ~ q(a | s_t)
            feat = self.rssm.imagine(start, actor, cfg.horizon).feat  # s_1..s_H: [H, N, F]
            reward = self.reward(feat[:-1]).squeeze(-1).float()  # [H-1, N]: the last is not used
            value = self.value(feat).squeeze(-1).float()  # [H, N]
            stats = policy_statistics(*actor.at_start(), mask.reshape(-1))
        returns = losses.lambda_return(reward, value[:-1], value[-1], cfg.discount, cfg.return_lambda)  # eq. 6
        weights = losses.discount_weights(cfg.horizon - 1, mask.reshape(-1), cfg.discount)  # gamma^t, [H-1, N]
        return losses.actor_loss(returns, weights), feat.detach(), returns.detach(), weights, stats

    def value_loss(self, feat: Tensor, returns: Tensor, weights: Tensor) -> Tensor:
        """The value model's loss on the imagined features feat [H, N, F]."""
        with self.autocast():
            value_pred = self.value(feat[:-1]).squeeze(-1)  # [H-1, N]
        return losses.value_loss(value_pred, returns, weights)

    def first_non_finite(self, history: np.ndarray) -> tuple[int, str, float] | None:
        """(update index, metric, value) of the first non-finite metric in history [U, len(METRICS)]."""
        for i, row in enumerate(history):
            for name, value in zip(METRICS, row):
                # With float16 loss scaling an inf gradient norm is expected: the scaler skips that step.
                if self.scaler.is_enabled() and name.endswith("grad_norm"):
                    continue
                if not np.isfinite(value):
                    return i, name, float(value)
        return None

    def _gradients(self, opt: torch.optim.Optimizer, loss: Tensor, params) -> Tensor:
        """The gradients of opt's parameters, clipped to norm grad_clip. Returns the norm before clipping."""
        params = list(params)
        # autograd.grad computes only these parameters' gradients (the actor's loss also
        # flows through the dynamics, whose weight gradients would be wasted work).
        grads = torch.autograd.grad(self.scaler.scale(loss), params)
        for p, g in zip(params, laid_out_like(params, grads)):
            p.grad = g
        self.scaler.unscale_(opt)
        norm = nn.utils.clip_grad_norm_(params, self.cfg.grad_clip, foreach=True)
        return norm.detach()


def policy_statistics(mean: Tensor, std: Tensor, action: Tensor, mask: Tensor) -> Tensor:
    """The policy at the real states (mask [N]), from its Normal before the tanh (mean, std
    [N, A]) and its sampled actions [N, A]: mean |mean|, mean std and the fraction of saturated
    actions (|a| > SATURATED), over states and action dimensions -> [3], detached. A policy that
    pushes against one end of its range has a large |mean|, a small std and saturated actions."""
    per_state = torch.stack([mean.abs().mean(-1), std.mean(-1), (action.abs() > SATURATED).float().mean(-1)], -1)
    return ((per_state * mask[:, None]).sum(0) / mask.sum().clamp(min=1.0)).detach().float()


def _params(modules: Sequence[nn.Module]) -> list[nn.Parameter]:
    return [p for m in modules for p in m.parameters()]


def preprocess(obs: Tensor) -> Tensor:
    """Dreamer v1's preprocessing, the encoder's input and the decoder's target: uint8 images
    [..., 64, 64, 3] to float32 in [-0.5, 0.5]; state vectors as they are, in float32."""
    if obs.dtype == torch.uint8:
        return obs.float().div_(255.0).sub_(0.5)
    return obs.float()


M = TypeVar("M", bound=nn.Module)


def _frozen_copy(module: M, dtype: torch.dtype) -> M:
    """A copy of module in dtype, without gradients."""
    return copy.deepcopy(module).to(dtype).requires_grad_(False)


class PolicyModules:
    """A copy of encoder, rssm and actor with weights in the collection dtype (the GRU's in
    float32, as it runs): autocast then casts no weight at a decision. Not a submodule, so it
    is in no checkpoint."""

    def __init__(self, agent: Dreamer):
        self.encoder = _frozen_copy(agent.encoder, agent.dtype)
        self.rssm = _frozen_copy(agent.rssm, agent.dtype)
        self.actor = _frozen_copy(agent.actor, agent.dtype)
        self.rssm.gru.float()

    @torch.no_grad()
    def refresh(self, agent: Dreamer) -> None:
        for mine, trained in ((self.encoder, agent.encoder), (self.rssm, agent.rssm), (self.actor, agent.actor)):
            for dst, src in zip(mine.parameters(), trained.parameters()):
                dst.copy_(src)


class AgentPolicy:
    """The collector's policy: filters observations with the RSSM and acts with the actor.

    explore=True samples the actor and adds Gaussian noise expl_noise (clipped to [-1, 1]),
    drawn on the device from a generator seeded with `seed`; explore=False takes the actor's
    mode, without noise (evaluation). A decision uploads the observations and reads back the
    actions, nothing else.
    """

    def __init__(self, agent: Dreamer, explore: bool, seed: int):
        self.agent, self.explore = agent, explore
        self.net = agent.policy_modules()
        self.noise = torch.Generator(agent.device).manual_seed(seed)

    def reset(self, n: int) -> None:
        self.state = self.agent.rssm.initial(n, self.agent.device)
        self.action = torch.zeros(n, self.agent.action_size, device=self.agent.device)

    @torch.no_grad()
    def act(self, obs: np.ndarray, active: np.ndarray) -> np.ndarray:
        agent, net = self.agent, self.net
        frames = torch.as_tensor(obs).to(agent.device, non_blocking=True)  # the upload
        with agent.autocast():
            self.state = net.rssm.post_step(self.state, self.action, net.encoder(preprocess(frames)))
            feat = self.state.feat
            action = net.actor.dist(feat).sample() if self.explore else net.actor.mode(feat)  # [n, A]
        action = action.float()
        if self.explore:
            noise = torch.normal(0.0, agent.cfg.expl_noise, action.shape, generator=self.noise, device=agent.device)
            action = (action + noise).clamp_(-1.0, 1.0)
        self.action = action
        return action.cpu().numpy()  # the readback
