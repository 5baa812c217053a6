"""The optimised update keeps float32 numerics, and bf16 autocast tracks float32."""

import copy
import math

import numpy as np
import pytest
import torch
from torch import nn

from ftlkit.config import make_config
from ftlkit.model import fast, reference
from ftlkit.model.dreamer import METRICS, Dreamer
from ftlkit.model.fast import SplitBiasConvTranspose2d, SubPixelConvTranspose2d, WindowConv


def build(precision="float32", seed=0, fast=True):
    torch.manual_seed(seed)
    cfg = make_config(
        "smoke",
        {"tasks": ["hopper"], "threads": 1, "precision": precision, "batch_size": 3, "batch_length": 6, "horizon": 5},
    )
    return Dreamer(cfg, (64, 64, 3), 3, fast=fast)


def arrays(agent, seed=0):
    rng = np.random.default_rng(seed)
    B, T = agent.cfg.batch_size, agent.cfg.batch_length
    obs = rng.integers(80, 120, (B, T, 64, 64, 3), dtype=np.uint8)
    obs[:, :, 10:30] = 220
    mask = np.ones((B, T), np.float32)
    mask[1, 4:] = 0.0
    return {
        "obs": obs,
        "action": rng.uniform(-1, 1, (B, T, 3)).astype(np.float32),
        "reward": rng.standard_normal((B, T)).astype(np.float32),
        "mask": mask,
    }


@pytest.fixture
def no_noise(monkeypatch):
    """Zero sampling noise, so that the two implementations see the same latent samples."""
    monkeypatch.setattr(torch, "randn_like", torch.zeros_like)
    monkeypatch.setattr(torch, "randn", torch.zeros)
    monkeypatch.setattr(
        torch.distributions.normal,
        "_standard_normal",
        lambda shape, dtype, device: torch.zeros(shape, dtype=dtype, device=device),
    )
    yield
    # The update may have made dynamo map torch's functions while torch.randn was patched: a
    # later torch.compile would then take the real torch.randn for an untraceable builtin.
    torch._dynamo.trace_rules.clear_lru_cache()


@pytest.mark.parametrize("speed", [True, False], ids=["fast", "plain"])
def test_the_update_equals_the_reference_in_float32(no_noise, speed):
    """Dreamer.update, on the fast drop-ins (training's) and on the plain networks, against reference.update on the
    plain networks. Among the differences: the update imagines from all B x T states, the padding weighed zero (a
    window of the batch is padded); the reference selects the real states first."""
    agent, plain = build(fast=speed), build(fast=False)
    assert isinstance(agent.rssm, fast.FusedRSSM) == speed and not isinstance(plain.rssm, fast.FusedRSSM)
    assert isinstance(agent.actor, fast.FastActor) == speed
    data = arrays(agent)
    for _ in range(3):
        got = dict(zip(METRICS, agent.update(agent.to_batch(data)).tolist()))
        want = reference.update(plain, plain.to_batch(data))
        for key, value in want.items():
            assert got[key] == pytest.approx(value, rel=1e-4, abs=1e-4), key
    for (name, a), b in zip(agent.state_dict().items(), plain.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5, msg=name)


def test_bf16_losses_track_float32_on_a_fixed_batch():
    fp32, bf16 = build("float32"), build("bfloat16")
    data = arrays(fp32)
    a = [dict(zip(METRICS, fp32.update(fp32.to_batch(data)).tolist())) for _ in range(25)]
    b = [dict(zip(METRICS, bf16.update(bf16.to_batch(data)).tolist())) for _ in range(25)]
    floor = 64 * 64 * 3 * 0.5 * np.log(2 * np.pi)
    for x, y in zip(a, b):  # the trajectories drift apart on the fixed batch: about 2% above the floor at most
        assert abs(x["model_loss"] - y["model_loss"]) < 0.03 * (x["model_loss"] - floor) + 1.0
    assert b[-1]["model_loss"] < b[0]["model_loss"]  # bf16 learns as float32 does


@pytest.mark.slow
def test_bf16_training_run_tracks_float32(tmp_path):
    """A short run (collect, train, evaluate) in both precisions from the same seed: the
    world model's loss follows the float32 run's, and both learn."""
    import pandas as pd

    from ftlkit.training.experiment import train_run

    logs = {}
    for precision in ("float32", "bfloat16"):
        run = train_run(
            tmp_path / precision,
            "smoke",
            ["hopper"],
            seed=0,
            progress=False,
            overrides={"parallel": False, "threads": 1, "precision": precision, "steps": 2000},
        )
        logs[precision] = pd.read_csv(run.train_file)
    fp32, bf16 = logs["float32"], logs["bfloat16"]
    n = min(len(fp32), len(bf16))
    assert n >= 15
    floor = 64 * 64 * 3 * 0.5 * np.log(2 * np.pi)  # the image loss of a perfect decoder
    a, b = fp32.model_loss.to_numpy()[:n], bf16.model_loss.to_numpy()[:n]
    assert np.all(np.abs(a - b) < 0.05 * (a - floor))
    assert a[0] - a[-1] > 300 and b[0] - b[-1] > 300
    assert abs((a[0] - a[-1]) - (b[0] - b[-1])) < 0.1 * (a[0] - a[-1])


def test_gru_cell_and_its_fused_step_equal_torch_gru_cell():
    from ftlkit.model.rssm import GRUCell

    torch.manual_seed(0)
    ours, ref = GRUCell(7, 5), torch.nn.GRUCell(7, 5)
    ours.load_state_dict(ref.state_dict())
    x, h = torch.randn(4, 7), torch.randn(4, 5)
    torch.testing.assert_close(ours(x, h), ref(x, h))
    gates = fast.gru_hidden_gates(h, ref.weight_hh.t(), ref.bias_hh)
    torch.testing.assert_close(fast.gru_step(x, h, ref.weight_ih.t(), ref.bias_ih, *gates), ref(x, h))


def test_fast_layers_keep_the_plain_parameters_and_the_gradients_layout(no_noise):
    """accelerate changes no parameter name or value, and every gradient comes back laid out like
    its parameter (fused Adam reads it so), in float32 and in bf16."""
    for precision in ("float32", "bfloat16"):
        agent, plain = build(precision), build(precision, fast=False)
        assert list(agent.state_dict()) == list(plain.state_dict())
        for a, b in zip(agent.state_dict().values(), plain.state_dict().values()):
            assert torch.equal(a, b) and a.stride() == b.stride()
        agent.update(agent.to_batch(arrays(agent)))
        for name, p in agent.named_parameters():
            assert p.grad.stride() == p.stride(), name


def test_swap_takes_only_a_drop_in_that_fits():
    with pytest.raises(ValueError, match="kernel_size 5 must be a multiple of stride 2"):
        fast.swap(nn.ConvTranspose2d(6, 3, 5, 2), SubPixelConvTranspose2d)
    with pytest.raises(TypeError, match="WindowConv is no drop-in for ConvTranspose2d"):
        fast.swap(nn.ConvTranspose2d(6, 3, 4, 2), WindowConv)


def test_fused_observe_equals_the_plain_loop_with_the_same_noise(monkeypatch):
    """FusedRSSM.observe's restructuring (per-step weight views, one float32 matmul of h_t, noise
    drawn once per sequence) against RSSM.observe, obs_step T times, values and gradients in float32."""
    from ftlkit.model.rssm import RSSM

    torch.manual_seed(0)
    plain, B, T, S = RSSM(3, 12, deter=8, stoch=4, hidden=6), 2, 5, 4
    rssm = copy.deepcopy(plain)
    fast.swap(rssm, fast.FusedRSSM)
    embed, action, noise = torch.randn(B, T, 12), torch.randn(B, T, 3), torch.randn(T, B, S)
    params = list(rssm.parameters())

    def loss(post, prior):
        return sum(
            (x * torch.linspace(-1, 1, x.numel()).reshape(x.shape)).sum()
            for x in (post.deter, post.stoch, post.mean, post.std, prior.mean, prior.std)
        )

    monkeypatch.setattr(torch, "randn", lambda *shape, **kwargs: noise.clone())
    monkeypatch.setattr(torch, "randn_like", torch.zeros_like)  # the prior's sample, unused
    post, prior = rssm.observe(embed, action, rssm.initial(B))
    got = [post, prior, torch.autograd.grad(loss(post, prior), params)]

    draws = iter([n for t in range(T) for n in (noise[t], torch.zeros(B, S))])  # posterior, then prior, per step
    monkeypatch.setattr(torch, "randn_like", lambda x: next(draws))
    post, prior = plain.observe(embed, action, plain.initial(B))
    want = [post, prior, torch.autograd.grad(loss(post, prior), list(plain.parameters()))]
    for field in ("deter", "stoch", "mean", "std"):
        for a, b in zip(got[:2], want[:2]):
            torch.testing.assert_close(getattr(a, field), getattr(b, field), rtol=1e-6, atol=1e-6)
    for name, a, b in zip([n for n, _ in rssm.named_parameters()], got[2], want[2]):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-6, msg=name)


def test_the_imagined_policy_samples_the_actors_distribution():
    """networks.ImaginedPolicy's action at its noise is dist(feat).rsample(), for the plain actor and for the fast
    one (its network an UnrolledMLP: per-step weight views); it keeps the start's mean, std and action."""
    from ftlkit.model.networks import Actor, ImaginedPolicy

    torch.manual_seed(0)
    actor, feat = Actor(10, 3, layers=2, units=8), torch.randn(4, 10)
    torch.manual_seed(1)
    want = actor.dist(feat).rsample()
    torch.manual_seed(1)
    eps = torch.distributions.normal._standard_normal((4, 3), torch.float32, torch.device("cpu"))
    for tolerance, kind in ((0, Actor), (1e-6, fast.FastActor)):
        sampler = copy.deepcopy(actor)
        fast.swap(sampler, kind)
        policy = ImaginedPolicy(sampler, 4, 2, torch.device("cpu"))
        assert policy.noise.shape == (2, 4, 3)
        policy.noise = eps.expand(2, 4, 3)
        got = policy(feat, 0)
        torch.testing.assert_close(got, want, rtol=tolerance, atol=tolerance)
        torch.testing.assert_close(policy.start[2], got, rtol=0, atol=0)
        torch.testing.assert_close(policy(feat, 1), want, rtol=tolerance, atol=tolerance)  # step 1's weight views


def test_actor_mode_is_tanh_of_the_policy_normals_mean():
    from ftlkit.model.networks import Actor

    torch.manual_seed(0)
    actor, feat = Actor(10, 3, layers=2, units=8, mean_scale=0.5), torch.randn(4, 10) * 10
    normal = actor.dist(feat).base_dist.base_dist  # Independent(Transformed(Normal))
    torch.testing.assert_close(actor.mode(feat), torch.tanh(normal.loc), rtol=0, atol=0)
    assert actor.mode(feat).abs().max() <= math.tanh(0.5)  # the mean_scale squash bounds the mean


def outputs_and_gradients(layer, x, precision=torch.float32):
    """layer(x) and the gradients of its squared sum for x, weight and bias, in precision (bf16: autocast)."""
    layer.to(memory_format=torch.channels_last)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == torch.bfloat16):
        y = layer(x)
    return y, *torch.autograd.grad(y.float().square().sum(), [x, layer.weight, layer.bias])


# bf16 keeps 8 significant bits: a layer's output and gradients in bf16 are within a few of its
# roundings (2^-8) of the float32 result, relative to the tensor's scale, whatever the fast.
BF16_TOLERANCE = 2**-5


def assert_layer_equals_torch_s(mine, ref, x, precision=torch.float32):
    """mine and ref (ref given mine's parameters) agree in output and in every gradient. float32:
    to 1e-5. bf16: each of the two within bf16's tolerance of the float32 ground truth (ref in
    float32), so that the test checks the layer, not one CPU's bf16 fast."""
    ref.load_state_dict(mine.state_dict())
    got, want = outputs_and_gradients(mine, x, precision), outputs_and_gradients(ref, x, precision)
    for a, b in zip(got, want):
        assert a.dtype == b.dtype
    if precision == torch.float32:
        for a, b in zip(got, want):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
        return
    truth = outputs_and_gradients(copy.deepcopy(ref).float(), x)
    for name, a, b, t in zip(("output", "x grad", "weight grad", "bias grad"), got, want, truth):
        scale = t.abs().max()
        for label, value in (("layer", a), ("torch's layer", b)):
            error = (value.float() - t).abs().max() / scale
            assert error < BF16_TOLERANCE, f"{name} of the {label} in bf16: {error:.4f} of its scale from float32"


@pytest.mark.parametrize("precision", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize(
    "layer, kernel, stride",
    [
        (SplitBiasConvTranspose2d, 6, 2),
        (SubPixelConvTranspose2d, 6, 2),
        (SubPixelConvTranspose2d, 4, 2),
        (SubPixelConvTranspose2d, 6, 3),
    ],
)
def test_transposed_convs_equal_torch_s_with_their_gradients(layer, kernel, stride, precision):
    """fast.SplitBiasConvTranspose2d (the bias's gradient summed apart) and SubPixelConvTranspose2d
    (a conv per row phase) against nn.ConvTranspose2d."""
    torch.manual_seed(0)
    x = torch.randn(4, 6, 7, 7).contiguous(memory_format=torch.channels_last).requires_grad_()
    assert_layer_equals_torch_s(layer(6, 3, kernel, stride), nn.ConvTranspose2d(6, 3, kernel, stride), x, precision)


@pytest.mark.parametrize("size", [6, 7])
def test_window_conv_equals_torch_s_conv_with_its_gradients(size):
    """fast.WindowConv (one matmul over the input windows) against nn.Conv2d, in float32."""
    torch.manual_seed(0)
    mine, ref = WindowConv(5, 8, 4, 2), nn.Conv2d(5, 8, 4, 2)
    x = torch.randn(3, 5, size, size).contiguous(memory_format=torch.channels_last).requires_grad_()
    assert_layer_equals_torch_s(mine, ref, x)
    with torch.no_grad():  # acting: torch's conv itself
        torch.testing.assert_close(mine(x), ref(x), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("precision", [torch.float32, torch.bfloat16])
def test_point_deconv_equals_torch_s_on_a_1x1_input(precision):
    """fast.PointDeconv (one matmul) against nn.ConvTranspose2d."""
    torch.manual_seed(0)
    x = torch.randn(4, 6, 1, 1).contiguous(memory_format=torch.channels_last).requires_grad_()
    mine = fast.PointDeconv(6, 3, 5, 2)
    assert_layer_equals_torch_s(mine, nn.ConvTranspose2d(6, 3, 5, 2), x, precision)
