"""Initial weights. `keras` (the default) gives every layer the initialiser that Dreamer v1's
Keras layers have: glorot-uniform kernels and zero biases for Dense, Conv2D and
Conv2DTranspose; for tfkl.GRUCell a glorot-uniform input kernel, an orthogonal recurrent kernel
and zero biases. `torch` keeps torch's own defaults (U(+-1/sqrt(fan_in)) weights and biases).

Fractional transfer adds omega * W_S to the target's random W_T, so this scale sets what omega
means: Keras draws a 400 -> 1 output layer from U(+-0.122) with bias 0, torch from U(+-0.05).

Glorot-uniform: U(+-sqrt(6 / (fan_in + fan_out))), with the fans of the Keras kernel (for a
conv, channels times the kernel's area). Where ftlkit splits one Keras layer in two (the RSSM's
first imagination layer, Dense(concat(z, a)), is `stoch_in` and `action_in`), both parts draw
from the limit of the whole layer.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from ftlkit.model.rssm import RSSM

_LAYERS = (nn.Linear, nn.Conv2d, nn.ConvTranspose2d)


def glorot_limit(fan_in: int, fan_out: int) -> float:
    return math.sqrt(6.0 / (fan_in + fan_out))


@torch.no_grad()
def keras_init_(model: nn.Module) -> None:
    """Dreamer v1's Keras initialisers, in place, for every layer of model."""
    for module in model.modules():
        if isinstance(module, nn.GRUCell):
            nn.init.xavier_uniform_(module.weight_ih)  # [3D, I]: fans I and 3D, as Keras' [I, 3D] kernel
            nn.init.orthogonal_(module.weight_hh)  # [3D, D]: the transpose of Keras' orthogonal [D, 3D]
            nn.init.zeros_(module.bias_ih)
            nn.init.zeros_(module.bias_hh)
        elif isinstance(module, _LAYERS):
            nn.init.xavier_uniform_(module.weight)
            if module.bias is not None:
                nn.init.zeros_(module.bias)
    for rssm in (m for m in model.modules() if isinstance(m, RSSM)):
        _split_dense_(rssm.stoch_in.weight, rssm.action_in.weight)


def _split_dense_(*weights: Tensor) -> None:
    """Glorot-uniform for the parts [out, in_k] of one Dense layer over concat(inputs)."""
    fan_in = sum(w.shape[1] for w in weights)
    limit = glorot_limit(fan_in, weights[0].shape[0])
    for w in weights:
        w.uniform_(-limit, limit)


def initialise_(model: nn.Module, init: str) -> None:
    """Apply the config's `init` (keras | torch) to a freshly built model."""
    if init == "keras":
        keras_init_(model)
    elif init != "torch":
        raise ValueError(f"init: {init!r}; allowed: keras, torch")
