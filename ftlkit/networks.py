"""Dreamer v1 networks: conv encoder and decoder, MLP heads, the tanh-Normal actor.

Every head is an `MLP` with a `hidden` stack and an `out` layer, so that state_dict names
read `reward.hidden.0.weight`, `reward.out.bias`, ... and the transfer plan can address
"the output layer" by name.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.distributions import Independent, Normal, TanhTransform, TransformedDistribution

from ftlkit.config import STATE_EMBED_SIZE


def autocast_dtype(w: Tensor) -> Tensor:
    """w cast to autocast's dtype where autocast is on. For weights used in a loop, cast once
    before it: autocast caches the casts of whole parameters only, a view would be cast every step."""
    device = w.device.type
    return w.to(torch.get_autocast_dtype(device)) if torch.is_autocast_enabled(device) else w


def per_step(weights: Sequence[Tensor], batch: int, steps: int) -> list[tuple[Tensor, ...]]:
    """One set of views of `weights` per step of a loop, the biases (1-d) expanded over the batch:
    a weight's gradient then comes back from the loop stacked and is summed once (two backward
    operators), instead of one addition per step (and a bias sum per step)."""
    views = [w.expand(steps, *w.shape if w.dim() == 2 else (batch, *w.shape)).unbind(0) for w in weights]
    return list(zip(*views))


class WindowConv(nn.Conv2d):
    """A conv with a few output positions (the encoder's last: 2x2), computed for training as one
    matmul over its input windows. Same parameters and output as nn.Conv2d (padding 0); oneDNN's
    bf16 backward of this shape takes 2.5x as long (docs/performance.md), its forward alone
    (acting, no gradient) is as fast and one operator fewer."""

    def forward(self, x: Tensor) -> Tensor:
        if not torch.is_grad_enabled():
            return super().forward(x)
        n, k, s = x.shape[0], self.kernel_size[0], self.stride[0]
        size = (x.shape[-1] - k) // s + 1
        rows = x.permute(0, 2, 3, 1)                                     # [N, H, W, C_in]
        windows = torch.stack([rows[:, s * i:s * i + k, s * j:s * j + k] for i in range(size) for j in range(size)],
                              1)                                         # [N, size^2, k, k, C_in]
        weight = self.weight.permute(0, 2, 3, 1).reshape(self.out_channels, -1)  # [C_out, k k C_in]
        y = F.linear(windows.reshape(n, size * size, -1), weight, self.bias)      # [N, size^2, C_out]
        return y.reshape(n, size, size, -1).permute(0, 3, 1, 2)          # [N, C_out, size, size], channels last


class ConvEncoder(nn.Module):
    """4 conv layers, kernel 4, stride 2, depth d-2d-4d-8d, ReLU: 64x64x3 image -> 32d embedding."""

    def __init__(self, depth: int = 32):
        super().__init__()
        d = depth
        self.convs = nn.Sequential(
            nn.Conv2d(3, d, 4, 2), nn.ReLU(),           # [N, d, 31, 31]
            nn.Conv2d(d, 2 * d, 4, 2), nn.ReLU(),       # [N, 2d, 14, 14]
            nn.Conv2d(2 * d, 4 * d, 4, 2), nn.ReLU(),   # [N, 4d, 6, 6]
            WindowConv(4 * d, 8 * d, 4, 2), nn.ReLU(),  # [N, 8d, 2, 2]
        )
        self.embed_size = 32 * d

    def forward(self, obs: Tensor) -> Tensor:
        """obs: images [..., 64, 64, 3] in [-0.5, 0.5] (agent.preprocess) -> embedding [..., 32d]."""
        batch = obs.shape[:-3]
        x = obs.reshape(-1, *obs.shape[-3:]).permute(0, 3, 1, 2)   # [N, 3, 64, 64], channels last
        x = self.convs(x)                                            # [N, 8d, 2, 2]
        return x.reshape(*batch, -1)                                 # [..., 32d]


class _TransposedConvFunction(torch.autograd.Function):
    """conv_transpose2d whose backward asks the convolution for the input's and the weight's
    gradients only and sums the output's gradient for the bias."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor, conv: nn.ConvTranspose2d) -> Tensor:
        ctx.save_for_backward(x, weight)
        ctx.conv = conv
        return F.conv_transpose2d(x, weight, bias, conv.stride, conv.padding, conv.output_padding, conv.groups,
                                  conv.dilation)

    @staticmethod
    def backward(ctx, grad: Tensor):
        (x, weight), c = ctx.saved_tensors, ctx.conv
        grad_x, grad_w, _ = torch.ops.aten.convolution_backward(
            grad, x, weight, None, c.stride, c.padding, c.dilation, True, c.output_padding, c.groups,
            [ctx.needs_input_grad[0], ctx.needs_input_grad[1], False])
        return grad_x, grad_w, grad.sum((0, 2, 3)), None


class ConvTranspose2d(nn.ConvTranspose2d):
    """nn.ConvTranspose2d, with the bias's gradient summed apart from the convolution's backward:
    oneDNN's backward of a strided transposed conv that also returns the bias's gradient takes
    up to twice as long (docs/performance.md)."""

    function = _TransposedConvFunction

    def forward(self, x: Tensor) -> Tensor:
        return self.function.apply(autocast_dtype(x), autocast_dtype(self.weight), autocast_dtype(self.bias), self)


class _SubPixelFunction(_TransposedConvFunction):
    """_TransposedConvFunction whose forward is the sub-pixel form: one stride-1 conv per row phase."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor, conv: nn.ConvTranspose2d) -> Tensor:
        ctx.save_for_backward(x, weight)
        ctx.conv = conv
        (n, c_in, h, _), c_out, s = x.shape, conv.out_channels, conv.stride[0]
        m = conv.kernel_size[0] // s
        size = h + m - 1                                                  # each phase's rows and columns
        # Output pixel (s i + a, s j + b) takes kernel taps (s q + a, s r + b) at input (i - q, j - r):
        # for row phase a, a conv of kernel m (flipped taps) whose channels are (b, c_out).
        phases = weight.reshape(c_in, c_out, m, s, m, s).flip(2, 4).permute(3, 5, 1, 0, 2, 4)
        phases = phases.reshape(s, s * c_out, c_in, m, m)                 # [a, (b, c_out), C_in, m, m]
        out = torch.empty(n, c_out, s * size, s * size, dtype=x.dtype, device=x.device,
                          memory_format=torch.channels_last)
        rows = out.view(n, c_out, size, s, s * size)                      # row s i + a at [:, :, i, a]
        for a in range(s):
            y = F.conv2d(x, phases[a].contiguous(memory_format=torch.channels_last), bias.repeat(s), padding=m - 1)
            rows[:, :, :, a] = y.unflatten(1, (s, c_out)).permute(0, 2, 3, 4, 1).reshape(n, c_out, size, s * size)
        return out                                                        # [N, C_out, s (h - 1) + k, ...]


class SubPixelConvTranspose2d(ConvTranspose2d):
    """ConvTranspose2d with kernel m x stride and no padding (the decoder's last, to 3 channels),
    computed forward as one stride-1 conv of kernel m per row phase (exact; the backward is the
    transposed conv's). oneDNN's float32 forward of this shape runs at about 40 GFLOP/s; this
    form takes 0.6x its time, in float32 and in bf16 (docs/performance.md)."""

    function = _SubPixelFunction

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int):
        if kernel_size % stride:
            raise ValueError(f"kernel_size {kernel_size} must be a multiple of stride {stride}")
        super().__init__(in_channels, out_channels, kernel_size, stride)


class PointDeconv(nn.ConvTranspose2d):
    """A stride-2 transposed conv applied to a 1x1 input, computed as the one matmul it is.

    Same parameters and output as nn.ConvTranspose2d (CPU backends run this case very slowly).
    """

    def forward(self, x: Tensor) -> Tensor:
        n, k = x.shape[0], self.kernel_size[0]
        y = x.reshape(n, -1) @ self.weight.reshape(self.in_channels, -1)       # [N, C_out * k * k]
        y = y.reshape(n, self.out_channels, k, k) + self.bias[None, :, None, None].to(y.dtype)
        return y.contiguous(memory_format=torch.channels_last)


class ConvDecoder(nn.Module):
    """Dense to 1x1x32d, 4 transposed convs (kernels 5, 5, 6, 6; stride 2), ReLU but last."""

    def __init__(self, feat_size: int, depth: int = 32):
        super().__init__()
        d = depth
        self.dense = nn.Linear(feat_size, 32 * d)
        self.deconvs = nn.Sequential(
            PointDeconv(32 * d, 4 * d, 5, 2), nn.ReLU(),         # [N, 4d, 5, 5]
            ConvTranspose2d(4 * d, 2 * d, 5, 2), nn.ReLU(),      # [N, 2d, 13, 13]
            ConvTranspose2d(2 * d, d, 6, 2), nn.ReLU(),          # [N, d, 30, 30]
            SubPixelConvTranspose2d(d, 3, 6, 2),                 # [N, 3, 64, 64]
        )

    def forward(self, feat: Tensor) -> Tensor:
        """feat [..., F] -> image mean [..., 3, 64, 64], in the encoder's [-0.5, 0.5] scale."""
        batch = feat.shape[:-1]
        x = self.dense(feat).reshape(-1, self.dense.out_features, 1, 1)  # [N, 32d, 1, 1]
        x = x.contiguous(memory_format=torch.channels_last)
        x = self.deconvs(x)                                               # [N, 3, 64, 64]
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

    def forward(self, x: Tensor, layers: Sequence[Tensor] | None = None) -> Tensor:
        """layers: the layers' weights to use instead, (W^T, b) in turn (as from `loop_weights`), x [N, in]."""
        if layers is None:  # flattened to 2-d: a linear layer's output is then no view, for the in-place ELU
            return self.out(self.hidden(x.reshape(-1, x.shape[-1]))).reshape(*x.shape[:-1], -1)
        x = x.to(layers[0].dtype)                                        # the weights' dtype, with or without autocast
        for i in range(0, len(layers), 2):
            x = torch.addmm(layers[i + 1], x, layers[i])                # [N, units], last [N, out]
            x = F.elu(x, inplace=True) if i + 2 < len(layers) else x
        return x

    def loop_weights(self, batch: int, steps: int) -> list[tuple[Tensor, ...]]:
        """The layers' (W^T, b) in autocast's dtype, as one set of views per step of a loop (per_step)."""
        linears = [*self.hidden[::2], self.out]
        return per_step([autocast_dtype(w) for m in linears for w in (m.weight.t(), m.bias)], batch, steps)


class StateEncoder(MLP):
    """obs: state: the proprioceptive vector -> embedding, an MLP in place of the conv encoder."""

    def __init__(self, state_size: int, units: int, embed_size: int = STATE_EMBED_SIZE):
        super().__init__(state_size, embed_size, layers=2, units=units)
        self.embed_size = embed_size


class StateDecoder(MLP):
    """obs: state: feature -> mean of the proprioceptive vector."""

    def __init__(self, feat_size: int, state_size: int, units: int):
        super().__init__(feat_size, state_size, layers=2, units=units)


class Actor(MLP):
    """Tanh-transformed Normal policy (Dreamer v1): 4 hidden layers, mean_scale, init_std, min_std."""

    def __init__(self, feat_size: int, action_size: int, layers: int, units: int,
                 init_std: float = 5.0, min_std: float = 1e-4, mean_scale: float = 5.0):
        super().__init__(feat_size, 2 * action_size, layers, units)
        self.raw_init_std = math.log(math.exp(init_std) - 1.0)
        self.min_std = min_std
        self.mean_scale = mean_scale

    def normal(self, feat: Tensor, layers: Sequence[Tensor] | None = None) -> tuple[Tensor, Tensor]:
        """The mean and std of the Normal before the tanh, in float32: [..., A] each."""
        mean, std = self(feat, layers).float().chunk(2, dim=-1)     # [..., A] each
        mean = self.mean_scale * torch.tanh(mean / self.mean_scale)
        return mean, F.softplus(std + self.raw_init_std) + self.min_std

    def rsample(self, feat: Tensor, noise: Tensor, layers: Sequence[Tensor] | None = None) -> Tensor:
        """dist(feat).rsample() given its standard normal noise [..., A]."""
        return self.squash(*self.normal(feat, layers), noise)

    @staticmethod
    def squash(mean: Tensor, std: Tensor, noise: Tensor) -> Tensor:
        """The action of the Normal (mean, std) before the tanh at standard normal noise: tanh(mean + std * noise)."""
        return torch.tanh(mean + noise * std)

    def dist(self, feat: Tensor) -> TransformedDistribution:
        # No checks: a NaN must reach the finiteness check in update.
        base = Normal(*self.normal(feat), validate_args=False)
        return Independent(TransformedDistribution(base, TanhTransform(cache_size=1), validate_args=False), 1,
                           validate_args=False)

    def mode(self, feat: Tensor) -> Tensor:
        """The deterministic action for evaluation: tanh of the Normal's mean."""
        mean, _ = self(feat).float().chunk(2, dim=-1)
        return torch.tanh(self.mean_scale * torch.tanh(mean / self.mean_scale))
