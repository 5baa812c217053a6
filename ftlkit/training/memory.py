"""The memory a run needs, estimated from its config, and the checks that it fits.

The replay keeps every observation of a run in memory (ftlkit.training.replay): one frame per agent
decision (steps / action_repeat) plus a reset frame per episode (at least steps / time_limit),
each with its action and reward. Beside it the model state: weights, gradients, two Adam
moments, and a checkpoint's serialised copy of weights and moments, held twice while it is
written. Activations of the update are not counted (they depend on the device).
"""

from __future__ import annotations

import psutil

from ftlkit.config import ACTOR_LAYERS, REWARD_LAYERS, STATE_EMBED_SIZE, VALUE_LAYERS, Config, agent_shapes
from ftlkit.errors import ConfigError

FLOAT_BYTES = 4  # float32: actions, rewards, state observations and the model's weights
MODEL_COPIES = 4 + 2 * 3  # weights, gradients, 2 Adam moments; a checkpoint's 3 copies, in a buffer and as bytes


def replay_frames(cfg: Config) -> int:
    """Observations the replay holds at the end of a run: decisions plus one reset frame per episode."""
    return cfg.steps // cfg.action_repeat + cfg.steps // cfg.time_limit


def replay_bytes(cfg: Config) -> int:
    """The replay's memory at the end of a run."""
    obs_shape, action_size = agent_shapes(cfg)
    obs = cfg.image_size**2 * 3 if cfg.obs == "pixels" else obs_shape[0] * FLOAT_BYTES  # uint8 pixels
    return replay_frames(cfg) * (obs + (action_size + 1) * FLOAT_BYTES)


def model_bytes(cfg: Config) -> int:
    """The model state's memory: its parameters times MODEL_COPIES."""
    return parameters(cfg) * FLOAT_BYTES * MODEL_COPIES


def _linear(n_in: int, n_out: int, bias: bool = True) -> int:
    return n_in * n_out + (n_out if bias else 0)


def _conv(c_in: int, c_out: int, kernel: int) -> int:
    return c_in * c_out * kernel**2 + c_out


def _mlp(n_in: int, n_out: int, layers: int, units: int) -> int:
    """networks.MLP: `layers` hidden layers of `units`, then the output layer."""
    sizes = [n_in] + [units] * layers
    return sum(_linear(a, b) for a, b in zip(sizes, sizes[1:])) + _linear(sizes[-1], n_out)


def parameters(cfg: Config) -> int:
    """The number of parameters of a run's Dreamer agent (ftlkit.model.dreamer), counted from its sizes."""
    obs_shape, action_size = agent_shapes(cfg)
    d, deter, stoch, hidden = cfg.cnn_depth, cfg.deter_size, cfg.stoch_size, cfg.hidden_size
    feat = deter + stoch
    if cfg.obs == "pixels":  # networks.ConvEncoder and ConvDecoder
        embed = 32 * d
        encoder = sum(_conv(a, b, 4) for a, b in ((3, d), (d, 2 * d), (2 * d, 4 * d), (4 * d, 8 * d)))
        decoder = _linear(feat, 32 * d) + sum(
            _conv(a, b, k) for a, b, k in ((32 * d, 4 * d, 5), (4 * d, 2 * d, 5), (2 * d, d, 6), (d, 3, 6))
        )
    else:  # networks.StateEncoder and StateDecoder
        embed = STATE_EMBED_SIZE
        encoder = _mlp(obs_shape[0], embed, 2, cfg.units)
        decoder = _mlp(feat, obs_shape[0], 2, cfg.units)
    rssm = (
        _linear(stoch, hidden)
        + _linear(action_size, hidden, bias=False)
        + 3 * deter * (hidden + deter + 2)  # the GRU cell: input and hidden weights, two biases
        + _linear(deter, hidden)
        + _linear(hidden, 2 * stoch)
        + _linear(deter + embed, hidden)
        + _linear(hidden, 2 * stoch)
    )
    heads = (
        _mlp(feat, 1, REWARD_LAYERS, cfg.units)
        + _mlp(feat, 1, VALUE_LAYERS, cfg.units)
        + _mlp(feat, 2 * action_size, ACTOR_LAYERS, cfg.units)
    )
    return encoder + decoder + rssm + heads


def run_bytes(cfg: Config) -> int:
    """The memory a run needs: its replay at the end plus its model state."""
    return replay_bytes(cfg) + model_bytes(cfg)


def size_text(n: float) -> str:
    """Bytes as GiB, or MiB below 1 GiB."""
    return f"{n / 2**30:,.1f} GiB" if n >= 2**30 else f"{n / 2**20:,.1f} MiB"


def available_bytes() -> int:
    """The memory this machine has free for new processes now."""
    return psutil.virtual_memory().available


def check_fits(cfg: Config) -> None:
    """Refuse a run whose memory estimate exceeds the memory available on this machine."""
    need, free = run_bytes(cfg), available_bytes()
    if need > free:
        raise ConfigError(
            f"steps: a run of {cfg.steps:,} environment steps needs about {size_text(need)} of memory "
            f"(replay {size_text(replay_bytes(cfg))} for {replay_frames(cfg):,} frames, model state "
            f"{size_text(model_bytes(cfg))}), more than the {size_text(free)} available on this machine; "
            f"give fewer steps, or run it on a machine with more memory"
        )
