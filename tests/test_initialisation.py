"""init: keras gives every layer Dreamer v1's Keras initialiser; init: torch keeps torch's."""

import math

import pytest
import torch
from torch import nn

from ftlkit.config import make_config
from ftlkit.model.initialisation import glorot_limit
from ftlkit.training.factory import build_agent

SIZES = {"deter_size": 64, "stoch_size": 16, "hidden_size": 48, "units": 80, "cnn_depth": 8}


def agent(init: str, tasks=("invertedpendulum",)):
    torch.manual_seed(0)
    return build_agent(make_config("smoke", {**SIZES, "init": init, "tasks": list(tasks), "device": "cpu"}))


def keras_fans(module: nn.Module) -> tuple[int, int]:
    """Keras' fans of the layer's kernel: Dense [in, out]; Conv2D [k, k, in, out]; Conv2DTranspose [k, k, out, in]."""
    if isinstance(module, nn.Linear):
        return module.in_features, module.out_features
    area = module.kernel_size[0] * module.kernel_size[1]
    if isinstance(module, nn.ConvTranspose2d):
        return module.out_channels * area, module.in_channels * area
    return module.in_channels * area, module.out_channels * area


def assert_uniform(weight: torch.Tensor, limit: float, name: str) -> None:
    """Within +-limit, reaching near it, with the variance of U(-limit, limit)."""
    w = weight.detach().flatten().double()
    assert w.abs().max() <= limit + 1e-7, name
    assert w.abs().max() > 0.9 * limit, name
    if w.numel() >= 2000:
        assert w.var().item() == pytest.approx(limit**2 / 3, rel=0.1), name


def test_keras_init_gives_glorot_uniform_kernels_and_zero_biases():
    model = agent("keras")
    rssm = model.rssm
    split = {rssm.stoch_in, rssm.action_in}
    layers = [(n, m) for n, m in model.named_modules() if isinstance(m, (nn.Linear, nn.Conv2d, nn.ConvTranspose2d))]
    assert len(layers) > 20
    for name, module in layers:
        if module in split:
            continue
        assert_uniform(module.weight, glorot_limit(*keras_fans(module)), name)
        assert module.bias is None or not module.bias.any(), name
    # the first imagination layer, Dense(concat(z, a)) in Dreamer, split in two: the whole layer's limit
    limit = glorot_limit(SIZES["stoch_size"] + 1, SIZES["hidden_size"])
    assert_uniform(torch.cat([rssm.stoch_in.weight, rssm.action_in.weight], 1), limit, "rssm stoch_in + action_in")
    assert not rssm.stoch_in.bias.any()


def test_keras_init_of_the_gru_cell():
    gru = agent("keras").rssm.gru
    hidden, deter = SIZES["hidden_size"], SIZES["deter_size"]
    assert_uniform(gru.weight_ih, glorot_limit(hidden, 3 * deter), "gru.weight_ih")
    # Keras' orthogonal recurrent kernel [D, 3D] has orthonormal rows: torch's [3D, D] orthonormal columns
    w = gru.weight_hh.detach().double()
    torch.testing.assert_close(w.T @ w, torch.eye(deter, dtype=torch.float64), atol=1e-5, rtol=0)
    assert not gru.bias_ih.any() and not gru.bias_hh.any()


def test_the_output_layers_are_scaled_as_in_the_paper():
    model = agent("keras")
    limit = math.sqrt(6 / (SIZES["units"] + 1))
    assert model.reward.out.weight.abs().max() <= limit and not model.reward.out.bias.any()
    assert model.value.out.weight.abs().max() <= limit and not model.value.out.bias.any()


def test_torch_init_keeps_torch_defaults():
    model = agent("torch")
    out = model.reward.out
    bound = 1 / math.sqrt(out.in_features)  # nn.Linear: U(+-1/sqrt(fan_in)) for weight and bias
    assert out.bias.abs().max() > 0 and out.weight.abs().max() <= bound
    assert model.rssm.gru.bias_hh.any()


def test_init_is_validated():
    with pytest.raises(ValueError, match="init: 'glorot' is not allowed; allowed: keras, torch"):
        make_config("smoke", {"init": "glorot"})
    with pytest.raises(ValueError, match="replay_sampling: 'uniform' is not allowed; allowed: episode, task, step"):
        make_config("smoke", {"replay_sampling": "uniform"})
