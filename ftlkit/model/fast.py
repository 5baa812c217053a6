"""The speed path behind the plain model: drop-in layers, the RSSM's fused time loops, the actor unrolled.

Each drop-in is a subclass of the plain layer that adds no state, so that `swap` changes only its
forward: the parameters, their names (state_dicts, checkpoints, the transfer plan) and the outputs
stay those of ftlkit.model.networks and ftlkit.model.rssm. `accelerate(agent)` swaps them all into an agent
where it is built (ftlkit.model.dreamer.Dreamer, fast=True); docs/performance.md measures each.
ftlkit.model.reference is the straightforward update that the tests compare this path against.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ftlkit.model.networks import MLP, Actor, ConvEncoder
from ftlkit.model.rssm import RSSM, State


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


# -- the encoder -------------------------------------------------------------------------------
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
        rows = x.permute(0, 2, 3, 1)  # [N, H, W, C_in]
        windows = torch.stack(
            [rows[:, s * i : s * i + k, s * j : s * j + k] for i in range(size) for j in range(size)], 1
        )  # [N, size^2, k, k, C_in]
        weight = self.weight.permute(0, 2, 3, 1).reshape(self.out_channels, -1)  # [C_out, k k C_in]
        y = F.linear(windows.reshape(n, size * size, -1), weight, self.bias)  # [N, size^2, C_out]
        return y.reshape(n, size, size, -1).permute(0, 3, 1, 2)  # [N, C_out, size, size], channels last


# -- the decoder -------------------------------------------------------------------------------
class PointDeconv(nn.ConvTranspose2d):
    """A stride-2 transposed conv applied to a 1x1 input (the decoder's first), computed as the one
    matmul it is. Same parameters and output as nn.ConvTranspose2d (CPU backends run this case very slowly)."""

    def forward(self, x: Tensor) -> Tensor:  # type: ignore[override]  # no output_size: the decoder's shapes are fixed
        n, k, bias = x.shape[0], self.kernel_size[0], cast(Tensor, self.bias)  # the decoder's convs have biases
        y = x.reshape(n, -1) @ self.weight.reshape(self.in_channels, -1)  # [N, C_out * k * k]
        y = y.reshape(n, self.out_channels, k, k) + bias[None, :, None, None].to(y.dtype)
        return y.contiguous(memory_format=torch.channels_last)  # [N, C_out, k, k]


class _TransposedConvFunction(torch.autograd.Function):
    """conv_transpose2d whose backward asks the convolution for the input's and the weight's
    gradients only and sums the output's gradient for the bias."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor, conv: nn.ConvTranspose2d) -> Tensor:
        ctx.save_for_backward(x, weight)
        ctx.conv = conv
        return F.conv_transpose2d(
            x,
            weight,
            bias,
            conv.stride,
            cast(tuple[int, ...], conv.padding),
            conv.output_padding,
            conv.groups,
            conv.dilation,
        )

    @staticmethod
    def backward(ctx, grad: Tensor):
        (x, weight), c = ctx.saved_tensors, ctx.conv
        grad_x, grad_w, _ = torch.ops.aten.convolution_backward(
            grad,
            x,
            weight,
            None,
            c.stride,
            c.padding,
            c.dilation,
            True,
            c.output_padding,
            c.groups,
            [ctx.needs_input_grad[0], ctx.needs_input_grad[1], False],
        )
        return grad_x, grad_w, grad.sum((0, 2, 3)), None


class SplitBiasConvTranspose2d(nn.ConvTranspose2d):
    """nn.ConvTranspose2d, with the bias's gradient summed apart from the convolution's backward:
    oneDNN's backward of a strided transposed conv that also returns the bias's gradient takes
    up to twice as long (docs/performance.md)."""

    function = _TransposedConvFunction

    def forward(self, x: Tensor) -> Tensor:  # type: ignore[override]  # no output_size: the decoder's shapes are fixed
        bias = cast(Tensor, self.bias)  # the decoder's convs have biases
        return self.function.apply(autocast_dtype(x), autocast_dtype(self.weight), autocast_dtype(bias), self)


class _SubPixelFunction(_TransposedConvFunction):
    """_TransposedConvFunction whose forward is the sub-pixel form: one stride-1 conv per row phase."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor, conv: nn.ConvTranspose2d) -> Tensor:
        ctx.save_for_backward(x, weight)
        ctx.conv = conv
        (n, c_in, h, _), c_out, s = x.shape, conv.out_channels, conv.stride[0]
        m = conv.kernel_size[0] // s
        size = h + m - 1  # each phase's rows and columns
        # Output pixel (s i + a, s j + b) takes kernel taps (s q + a, s r + b) at input (i - q, j - r):
        # for row phase a, a conv of kernel m (flipped taps) whose channels are (b, c_out).
        phases = weight.reshape(c_in, c_out, m, s, m, s).flip(2, 4).permute(3, 5, 1, 0, 2, 4)
        phases = phases.reshape(s, s * c_out, c_in, m, m)  # [a, (b, c_out), C_in, m, m]
        out = torch.empty(
            n, c_out, s * size, s * size, dtype=x.dtype, device=x.device, memory_format=torch.channels_last
        )
        rows = out.view(n, c_out, size, s, s * size)  # row s i + a at [:, :, i, a]
        for a in range(s):
            y = F.conv2d(x, phases[a].contiguous(memory_format=torch.channels_last), bias.repeat(s), padding=m - 1)
            rows[:, :, :, a] = y.unflatten(1, (s, c_out)).permute(0, 2, 3, 4, 1).reshape(n, c_out, size, s * size)
        return out  # [N, C_out, s (h - 1) + k, ...]


class SubPixelConvTranspose2d(SplitBiasConvTranspose2d):
    """SplitBiasConvTranspose2d for a kernel m x stride and no padding (the decoder's last, to 3
    channels), computed forward as one stride-1 conv of kernel m per row phase (exact; the backward
    is the transposed conv's). oneDNN's float32 forward of this shape runs at about 40 GFLOP/s; this
    form takes 0.6x its time, in float32 and in bf16 (docs/performance.md)."""

    function = _SubPixelFunction

    @staticmethod
    def check(conv: nn.ConvTranspose2d) -> None:
        if conv.kernel_size[0] % conv.stride[0]:
            raise ValueError(f"kernel_size {conv.kernel_size[0]} must be a multiple of stride {conv.stride[0]}")


# -- the MLP heads in a loop -------------------------------------------------------------------
class UnrolledMLP:
    """An MLP's layers for a loop of `steps` over `batch` rows (the actor in imagination): (W^T, b)
    in autocast's dtype, one set of views per step (per_step). `self(x, t)` is mlp(x) at step t."""

    def __init__(self, mlp: MLP, batch: int, steps: int):
        linears = [m for m in mlp.modules() if isinstance(m, nn.Linear)]  # the hidden layers', then out
        self.layers = per_step([autocast_dtype(w) for m in linears for w in (m.weight.t(), m.bias)], batch, steps)

    def __call__(self, x: Tensor, t: int) -> Tensor:
        layers = self.layers[t]
        x = x.to(layers[0].dtype)  # the weights' dtype, with or without autocast
        for i in range(0, len(layers), 2):
            x = torch.addmm(layers[i + 1], x, layers[i])  # [N, units], last [N, out]
            x = F.elu(x, inplace=True) if i + 2 < len(layers) else x  # in place, as MLP's
        return x


class FastActor(Actor):
    """networks.Actor whose network in imagination's loop is an UnrolledMLP (networks.ImaginedPolicy)."""

    def unrolled(self, n: int, steps: int) -> UnrolledMLP:
        return UnrolledMLP(self, n, steps)


# -- the RSSM's time loops ---------------------------------------------------------------------
def gru_hidden_gates(h: Tensor, w_hh: Tensor, b_hh: Tensor) -> tuple[Tensor, Tensor]:
    """The GRU cell's matmul of h in float32, W_hh h + b_hh (w_hh [D, 3D] transposed), split: [B, 2D], [B, D]."""
    with torch.autocast(h.device.type, enabled=False):
        d = h.shape[-1]
        return torch.addmm(b_hh, h.float(), w_hh).split([2 * d, d], -1)


def gru_step(x: Tensor, h: Tensor, w_ih: Tensor, b_ih: Tensor, rz_h: Tensor, n_h: Tensor) -> Tensor:
    """rssm.GRUCell given its gru_hidden_gates (rz_h, n_h) and h in float32: w_ih [in, 3D]
    transposed for addmm, b_ih [3D] or [B, 3D]."""
    with torch.autocast(x.device.type, enabled=False):
        x = x.float()
        d = h.shape[-1]
        rz_x, n_x = torch.addmm(b_ih, x, w_ih).split([2 * d, d], -1)  # [B, 2D], [B, D]
        r, z = torch.sigmoid(rz_x + rz_h).chunk(2, -1)  # [B, D] each
        n = torch.tanh(n_x + r * n_h)
        return torch.lerp(n, h, z)  # (1 - z) n + z h


class StepWeights(NamedTuple):
    """The weights of a step's in-loop matmuls, transposed for addmm; those outside the float32
    GRU cast once to autocast's dtype (autocast caches the casts of whole parameters only: a
    view would be cast every step)."""

    stoch: Tensor  # W_z^T [S, hidden], stoch_in's
    post_out: Tensor  # [hidden, 2S]
    post_bias: Tensor  # [2S], or [B, 2S] per step
    gru_ih: Tensor  # [hidden, 3D]
    gru_ih_bias: Tensor  # [3D], or [B, 3D] per step
    gru_hh: Tensor  # [D, 3D]
    gru_hh_bias: Tensor  # [3D], or [B, 3D] per step

    def per_step(self, batch: int, steps: int) -> list[StepWeights]:
        """One set of views of these weights per step of a loop (per_step)."""
        return [StepWeights(*step) for step in per_step(self, batch, steps)]


def float32_loop(device: torch.device):
    """The context of observe's and imagine's time loops: autocast off. Their matmuls have 16 to
    512 rows, too few for bf16 to gain, while each step's casts would cost more; and the state
    that carries a sequence keeps float32 precision (docs/performance.md)."""
    return torch.autocast(device.type, enabled=False)


class FusedRSSM(RSSM):
    """rssm.RSSM with its step functions split into the matmuls of each input and its time loops
    restructured: the same parameters and distributions, computed with fewer and larger operators."""

    def _step_weights(self) -> StepWeights:
        gru = self.gru
        return StepWeights(
            autocast_dtype(self.stoch_in.weight.t()),
            autocast_dtype(self.post_out.weight.t()),
            autocast_dtype(self.post_out.bias),
            gru.weight_ih.t(),
            gru.bias_ih,
            gru.weight_hh.t(),
            gru.bias_hh,
        )

    def _action_proj(self, action: Tensor) -> Tensor:
        """W_a a_{t-1} + b_z: the action's share of the GRU input, with stoch_in's bias."""
        return F.linear(action, self.action_in.weight, self.stoch_in.bias)

    def _embed_proj(self, embed: Tensor) -> Tensor:
        """W_e e_t + b: the embedding's share of post_hidden(cat(h_t, e_t)) = W_h h_t + W_e e_t + b."""
        return F.linear(embed, self.post_hidden.weight[:, self.deter_size :], self.post_hidden.bias)

    def _hidden_gates(self, deter: Tensor, w: StepWeights) -> tuple[Tensor, Tensor]:
        """W_hh h_{t-1} + b_hh, the GRU's matmul of h_{t-1}: [B, 2D], [B, D]."""
        return gru_hidden_gates(deter, w.gru_hh, w.gru_hh_bias)

    def _recurrent(self, state: State, action_proj: Tensor, gates: tuple[Tensor, Tensor], w: StepWeights) -> Tensor:
        """recurrent(), given action_proj = _action_proj(a_{t-1}) and gates = _hidden_gates(h_{t-1})."""
        x = F.elu(torch.addmm(action_proj, state.stoch, w.stoch), inplace=True)  # [B, hidden] (in place: MLP)
        return gru_step(x, state.deter, w.gru_ih, w.gru_ih_bias, *gates)  # [B, D]

    def _posterior(self, deter: Tensor, hidden: Tensor, w: StepWeights, noise: Tensor | None = None) -> State:
        """posterior(), given hidden = W_h h_t + W_e e_t + b, post_hidden(cat(h_t, e_t)) before its ELU."""
        return self.gaussian(deter, torch.addmm(w.post_bias, F.elu(hidden), w.post_out), noise)  # [B, S] each

    def _img_step(self, state: State, action: Tensor, w: StepWeights, noise: Tensor | None = None) -> State:
        gates = self._hidden_gates(state.deter, w)
        return self.prior(self._recurrent(state, self._action_proj(action), gates, w), noise)

    def _noise(self, *shape: int, device: torch.device) -> Tensor:
        """Standard normal noise for the stochastic states of a whole loop (float32, as the loops run)."""
        return torch.randn(*shape, self.stoch_size, device=device)

    def img_step(self, state: State, action: Tensor) -> State:
        return self._img_step(state, action, self._step_weights())

    def post_step(self, state: State, action: Tensor, embed: Tensor) -> State:
        w = self._step_weights()
        deter = self._recurrent(state, self._action_proj(action), self._hidden_gates(state.deter, w), w)
        w_h = autocast_dtype(self.post_hidden.weight[:, : self.deter_size].t())  # W_h^T [D, hidden]
        return self._posterior(deter, torch.addmm(self._embed_proj(embed), deter, w_h), w)

    def observe(self, embed: Tensor, action: Tensor, state: State) -> tuple[State, State]:
        """rssm.RSSM.observe. Only the GRU and the posterior are inside the time loop: the action's and
        the embedding's projections run once over all time steps before it, the prior head once after
        it. In the loop the two matmuls that read h_t, the posterior's (W_h h_t) and the next step's
        GRU (W_hh h_t), are one."""
        (B, T), hidden, d = embed.shape[:2], self.post_hidden.out_features, self.deter_size
        action_proj = self._action_proj(action).float()  # [B, T, hidden]
        # h_t's matmul: weights [W_h^T | W_hh^T] [D, hidden + 3D], bias [W_e e_t + b | b_hh] [B, T, hidden + 3D]
        deter_w = torch.cat([self.post_hidden.weight[:, :d].t(), self.gru.weight_hh.t()], 1)
        bias = torch.cat([self._embed_proj(embed).float(), self.gru.bias_hh.expand(B, T, -1)], -1)
        with float32_loop(embed.device):
            w, noise = self._step_weights(), self._noise(T, B, device=embed.device)  # noise [T, B, S]
            gates, posts = self._hidden_gates(state.deter, w), []
            inputs = zip(
                action_proj.unbind(1), bias.unbind(1), noise.unbind(0), w.per_step(B, T), per_step([deter_w], B, T)
            )
            for action_t, bias_t, noise_t, w_t, (deter_w_t,) in inputs:  # unbind: one backward op
                deter = self._recurrent(state, action_t, gates, w_t)  # [B, D]
                x, *gates = torch.addmm(bias_t, deter, deter_w_t).split([hidden, 2 * d, d], -1)  # [B, hidden], gates
                state = self._posterior(deter, x, w_t, noise_t)
                posts.append(state)
        post = State.stack(posts, 1)  # [B, T, ...]
        return post, self.prior(post.deter)

    def imagine(self, start: State, policy, horizon: int) -> State:
        """rssm.RSSM.imagine in float32, as observe's posteriors (the policy sets its own precision)."""
        states, state, n = [], start, start.deter.shape[0]
        with float32_loop(start.deter.device):
            noise = self._noise(horizon, n, device=start.deter.device)  # [H, N, S]
            for t, (w, noise_t) in enumerate(zip(self._step_weights().per_step(n, horizon), noise.unbind(0))):
                state = self._img_step(state, policy(state.feat.detach(), t), w, noise_t)
                states.append(state)
        return State.stack(states, 0)


def laid_out_like(params: Sequence[Tensor], grads: Sequence[Tensor]) -> list[Tensor]:
    """grads, each laid out like its parameter: fused Adam reads a gradient so, and autograd.grad
    returns one computed through a view here (the per-step weights' transposes, PointDeconv's
    reshape of a channels_last weight) laid out otherwise."""
    return [g if g.stride() == p.stride() else torch.empty_like(p).copy_(g) for p, g in zip(params, grads)]


# -- swapping them in --------------------------------------------------------------------------
def swap(module: nn.Module, fast: type[nn.Module]) -> None:
    """Give module the forward of its drop-in `fast`, a subclass of its class that adds no state:
    the same parameters (names, tensors, values) and the same outputs."""
    if not issubclass(fast, type(module)):
        raise TypeError(f"{fast.__name__} is no drop-in for {type(module).__name__}")
    if hasattr(fast, "check"):
        fast.check(module)
    module.__class__ = fast


def accelerate(agent: nn.Module) -> None:
    """Swap the drop-ins into agent's networks in place (Dreamer's encoder, decoder, rssm and actor)."""
    if isinstance(agent.get_submodule("encoder"), ConvEncoder):
        swap(agent.get_submodule("encoder.convs.6"), WindowConv)  # 6x6 -> 2x2
        swap(agent.get_submodule("decoder.deconvs.0"), PointDeconv)  # 1x1 -> 5x5
        swap(agent.get_submodule("decoder.deconvs.2"), SplitBiasConvTranspose2d)  # 5x5 -> 13x13
        swap(agent.get_submodule("decoder.deconvs.4"), SplitBiasConvTranspose2d)  # 13x13 -> 30x30
        swap(agent.get_submodule("decoder.deconvs.6"), SubPixelConvTranspose2d)  # 30x30 -> 64x64
    swap(agent.get_submodule("rssm"), FusedRSSM)
    swap(agent.get_submodule("actor"), FastActor)
