"""Dreamer v1 networks: conv encoder and decoder, MLP heads, the tanh-Normal actor.

Every head is an `MLP` with a `hidden` stack and an `out` layer, so that state_dict names
read `reward.hidden.0.weight`, `reward.out.bias`, ... and the transfer plan can address
"the output layer" by name.

These are the plain layers, to read beside the paper. Training swaps in faster drop-ins with
the same parameters (ftlkit.model.fast.accelerate: the encoder's last conv, the decoder's transposed
convs, the RSSM's loops, the actor's network in imagination).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.distributions import Independent, Normal, TanhTransform, TransformedDistribution


class ConvEncoder(nn.Module):
    """4 conv layers, kernel 4, stride 2, depth d-2d-4d-8d, ReLU: 64x64x3 image -> 32d embedding."""

    def __init__(self, depth: int = 32):
        super().__init__()
        d = depth
        self.convs = nn.Sequential(
            nn.Conv2d(3, d, 4, 2),
            nn.ReLU(),  # [N, d, 31, 31]
            nn.Conv2d(d, 2 * d, 4, 2),
            nn.ReLU(),  # [N, 2d, 14, 14]
            nn.Conv2d(2 * d, 4 * d, 4, 2),
            nn.ReLU(),  # [N, 4d, 6, 6]
            nn.Conv2d(4 * d, 8 * d, 4, 2),
            nn.ReLU(),  # [N, 8d, 2, 2]
        )
        self.embed_size = 32 * d

    def forward(self, obs: Tensor) -> Tensor:
        """obs: images [..., 64, 64, 3] in [-0.5, 0.5] (agent.preprocess) -> embedding [..., 32d]."""
        batch = obs.shape[:-3]
        x = obs.reshape(-1, *obs.shape[-3:]).permute(0, 3, 1, 2)  # [N, 3, 64, 64], channels last
        x = self.convs(x)  # [N, 8d, 2, 2]
        return x.reshape(*batch, -1)  # [..., 32d]


class ConvDecoder(nn.Module):
    """Dense to 1x1x32d, 4 transposed convs (kernels 5, 5, 6, 6; stride 2), ReLU but last."""

    def __init__(self, feat_size: int, depth: int = 32):
        super().__init__()
        d = depth
        self.dense = nn.Linear(feat_size, 32 * d)
        self.deconvs = nn.Sequential(
            nn.ConvTranspose2d(32 * d, 4 * d, 5, 2),
            nn.ReLU(),  # [N, 4d, 5, 5]
            nn.ConvTranspose2d(4 * d, 2 * d, 5, 2),
            nn.ReLU(),  # [N, 2d, 13, 13]
            nn.ConvTranspose2d(2 * d, d, 6, 2),
            nn.ReLU(),  # [N, d, 30, 30]
            nn.ConvTranspose2d(d, 3, 6, 2),  # [N, 3, 64, 64]
        )

    def forward(self, feat: Tensor) -> Tensor:
        """feat [..., F] -> image mean [..., 3, 64, 64], in the encoder's [-0.5, 0.5] scale."""
        batch = feat.shape[:-1]
        x = self.dense(feat).reshape(-1, self.dense.out_features, 1, 1)  # [N, 32d, 1, 1]
        x = self.deconvs(x)  # [N, 3, 64, 64]
        return x.reshape(*batch, 3, 64, 64)


class MLP(nn.Module):
    """`layers` hidden Linear+ELU layers of `units`, then the output layer `out`.

    Every ELU after a matmul is applied in place: autograd then keeps its output rather than its
    input, and the backward from the output needs no exponential."""

    def __init__(self, in_size: int, out_size: int, layers: int, units: int):
        super().__init__()
        hidden: list[nn.Module] = []
        for i in range(layers):
            hidden += [nn.Linear(in_size if i == 0 else units, units), nn.ELU(inplace=True)]
        self.hidden = nn.Sequential(*hidden)
        self.out = nn.Linear(units if layers else in_size, out_size)

    def forward(self, x: Tensor) -> Tensor:
        """x [..., in] -> [..., out]; flattened to 2-d: a linear's output is then no view, for the in-place ELU."""
        return self.out(self.hidden(x.reshape(-1, x.shape[-1]))).reshape(*x.shape[:-1], -1)


class StateEncoder(MLP):
    """obs: state: the proprioceptive vector -> embedding, an MLP in place of the conv encoder."""

    def __init__(self, state_size: int, units: int, embed_size: int):
        super().__init__(state_size, embed_size, layers=2, units=units)
        self.embed_size = embed_size


class StateDecoder(MLP):
    """obs: state: feature -> mean of the proprioceptive vector."""

    def __init__(self, feat_size: int, state_size: int, units: int):
        super().__init__(feat_size, state_size, layers=2, units=units)


class Actor(MLP):
    """Tanh-transformed Normal policy (Dreamer v1): 4 hidden layers, mean_scale, init_std, min_std."""

    def __init__(
        self,
        feat_size: int,
        action_size: int,
        layers: int,
        units: int,
        init_std: float = 5.0,
        min_std: float = 1e-4,
        mean_scale: float = 5.0,
    ):
        super().__init__(feat_size, 2 * action_size, layers, units)
        self.action_size = action_size
        self.raw_init_std = math.log(math.exp(init_std) - 1.0)
        self.min_std = min_std
        self.mean_scale = mean_scale

    def normal(self, feat: Tensor) -> tuple[Tensor, Tensor]:
        """The mean and std of the Normal before the tanh, in float32: [..., A] each."""
        return self.gaussian(self(feat))

    def gaussian(self, out: Tensor) -> tuple[Tensor, Tensor]:
        """normal() from the network's output out [..., 2A]."""
        mean, std = out.float().chunk(2, dim=-1)  # [..., A] each
        mean = self.mean_scale * torch.tanh(mean / self.mean_scale)
        return mean, F.softplus(std + self.raw_init_std) + self.min_std

    def unrolled(self, n: int, steps: int) -> Callable[[Tensor, int], Tensor]:
        """The network in a loop of `steps` over n rows, as net(x, t): here self(x) at every step
        (ftlkit.model.fast.FastActor unrolls it)."""
        return lambda x, t: self(x)

    @staticmethod
    def squash(mean: Tensor, std: Tensor, noise: Tensor) -> Tensor:
        """The action of the Normal (mean, std) before the tanh at standard normal noise: tanh(mean + std * noise)."""
        return torch.tanh(mean + noise * std)

    def dist(self, feat: Tensor) -> Independent:
        # No checks: a NaN must reach the finiteness check in update.
        base = Normal(*self.normal(feat), validate_args=False)
        return Independent(
            TransformedDistribution(base, TanhTransform(cache_size=1), validate_args=False), 1, validate_args=False
        )

    def mode(self, feat: Tensor) -> Tensor:
        """The deterministic action for evaluation: tanh of the Normal's mean."""
        mean, _ = self.normal(feat)  # [..., A]
        return torch.tanh(mean)


class ImaginedPolicy:
    """The actor in an imagined rollout of `horizon` steps from n states, a_t = tanh(mean_t + std_t eps_t)
    (reparameterised: dist(feat).rsample()), its standard normal noise eps [H, N, A] drawn at the start;
    `start` keeps (mean, std, a_0) at the start states, the batch's posteriors."""

    def __init__(self, actor: Actor, n: int, horizon: int, device: torch.device):
        self.actor, self.net = actor, actor.unrolled(n, horizon)
        self.noise = torch.randn(horizon, n, actor.action_size, device=device)  # [H, N, A]
        self.start: tuple[Tensor, Tensor, Tensor] | None = None

    def __call__(self, feat: Tensor, t: int) -> Tensor:
        mean, std = self.actor.gaussian(self.net(feat, t))  # [N, A] each, before the tanh
        action = self.actor.squash(mean, std, self.noise[t])  # [N, A]
        if t == 0:
            self.start = (mean, std, action)
        return action

    def at_start(self) -> tuple[Tensor, Tensor, Tensor]:
        """(mean, std, a_0) at the start states, once the rollout has begun."""
        if self.start is None:
            raise RuntimeError("the imagined rollout has taken no step yet")
        return self.start
