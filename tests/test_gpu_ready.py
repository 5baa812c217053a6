"""GPU readiness, checked on the CPU: no host sync in an update, losses that compile as whole
graphs, a lean policy step, batches prefetched in order, a schedule that keeps the paper's ratio."""

import dataclasses

import numpy as np
import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from ftlkit import cpu
from ftlkit.config import make_config
from ftlkit.investigations import bench, dispatch
from ftlkit.model.dreamer import METRICS, Dreamer
from ftlkit.training.prefetch import Prefetcher
from ftlkit.training.replay import Replay
from ftlkit.training.train import steps_per_round, updates_per_round

SMOKE = {"tasks": ["hopper"], "threads": 1}


def build(precision="float32", **overrides):
    torch.manual_seed(0)
    return Dreamer(make_config("smoke", {**SMOKE, "precision": precision, **overrides}), (64, 64, 3), 3)


def batch_arrays(agent, seed=0):
    rng = np.random.default_rng(seed)
    B, T = agent.cfg.batch_size, agent.cfg.batch_length
    mask = np.ones((B, T), np.float32)
    mask[0, 5:] = 0.0  # a padded window
    return {
        "obs": rng.integers(0, 255, (B, T, 64, 64, 3), dtype=np.uint8),
        "action": rng.uniform(-1, 1, (B, T, 3)).astype(np.float32),
        "reward": rng.standard_normal((B, T)).astype(np.float32),
        "mask": mask,
    }


def test_the_counter_sees_host_syncs():
    x = torch.randn(6, 3)
    mask = x[:, 0] > 0
    with dispatch.DispatchCounter() as counter:
        x[mask]  # a data-dependent shape
        x.sum().item()  # a value read back
        x.tolist()
        bool(x.max() > 0)
    assert len(counter.syncs) == 4, counter.syncs
    assert counter.kernels > 0


@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_an_update_makes_no_host_sync(precision):
    agent = build(precision)
    batch = agent.to_batch(batch_arrays(agent))
    agent.update(batch)  # the optimisers' state is created in the first step
    with dispatch.DispatchCounter() as counter:
        metrics = agent.update(batch)
    assert counter.syncs == []
    assert metrics.shape == (len(METRICS),) and metrics.dtype == torch.float32


@pytest.mark.slow
def test_the_three_losses_compile_as_whole_graphs():
    """fullgraph=True fails on any graph break; the compiled update equals the eager one."""
    eager, compiled = build(), build()
    compiled.compile_losses(backend="eager")
    data = batch_arrays(eager)
    for _ in range(2):
        torch.manual_seed(1)
        want = eager.update(eager.to_batch(data))
        torch.manual_seed(1)
        got = compiled.update(compiled.to_batch(data))
        torch.testing.assert_close(got, want)


class ParameterCasts(TorchDispatchMode):
    """The dtype casts (aten._to_copy) whose input is one of `params`."""

    def __init__(self, params):
        super().__init__()
        self.ptrs, self.casts = {p.data_ptr() for p in params}, 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func is torch.ops.aten._to_copy.default and args[0].data_ptr() in self.ptrs:
            self.casts += 1
        return func(*args, **(kwargs or {}))


def test_bf16_decisions_cast_no_weights_and_read_back_once():
    agent = build("bfloat16")
    policy = agent.policy(explore=True, seed=3)
    policy.reset(2)
    obs = np.zeros((2, 64, 64, 3), np.uint8)
    policy.act(obs, np.ones(2, bool))
    weights = [p for m in (policy.net.encoder, policy.net.rssm, policy.net.actor) for p in m.parameters()]
    with ParameterCasts(weights) as casts, dispatch.DispatchCounter() as counter:
        action = policy.act(obs, np.ones(2, bool))
    assert casts.casts == 0
    assert counter.syncs == ["Tensor.numpy"]  # the one readback
    assert action.shape == (2, 3) and np.abs(action).max() <= 1.0


def test_a_decision_computes_no_prior():
    agent = build()
    calls = []
    agent.rssm.prior_hidden.register_forward_hook(lambda *args: calls.append(1))
    policy = agent.policy(explore=False, seed=0)
    policy.reset(1)
    policy.act(np.zeros((1, 64, 64, 3), np.uint8), np.ones(1, bool))
    assert calls == []


def test_the_policy_copy_is_refreshed_with_the_trained_weights():
    agent = build("bfloat16")
    before = agent.policy(explore=False, seed=0).net
    agent.update(agent.to_batch(batch_arrays(agent)))
    after = agent.policy(explore=False, seed=0).net
    assert after is before  # one copy, refreshed in place
    trained = dict(agent.actor.named_parameters())
    for name, p in after.actor.named_parameters():
        assert p.dtype == torch.bfloat16
        torch.testing.assert_close(p, trained[name].to(torch.bfloat16), rtol=0, atol=0)
    assert all(p.dtype == torch.float32 for p in after.rssm.gru.parameters())
    assert "_policy_modules" not in "".join(agent.state_dict())  # not in the checkpoint


def test_exploration_is_reproducible_from_the_seed():
    agent = build()
    obs = np.zeros((2, 64, 64, 3), np.uint8)

    def actions(seed):
        torch.manual_seed(0)
        policy = agent.policy(explore=True, seed=seed)
        policy.reset(2)
        return np.stack([policy.act(obs, np.ones(2, bool)) for _ in range(3)])

    np.testing.assert_array_equal(actions(5), actions(5))
    assert not np.allclose(actions(5), actions(6))  # the noise follows its seed


def test_prefetched_batches_are_those_of_sampling_in_turn(tmp_path):
    cfg = make_config("smoke", SMOKE)
    replay = Replay(tmp_path)
    for episode in bench.random_episodes(cfg, 3):
        replay.add(episode)
    rng_a, rng_b = np.random.default_rng(7), np.random.default_rng(7)
    want = [replay.sample(4, 8, rng_a) for _ in range(5)]
    got = list(Prefetcher(lambda: replay.sample(4, 8, rng_b), 5, torch.device("cpu")))
    for w, g in zip(want, got, strict=True):
        for key in w:
            np.testing.assert_array_equal(w[key], g[key])
    assert rng_a.bit_generator.state == rng_b.bit_generator.state  # resume sees the same generator


def test_a_failing_batch_is_raised_in_the_training_thread():
    def broken():
        raise RuntimeError("replay: no episodes to sample from")

    with pytest.raises(RuntimeError, match="no episodes"):
        list(Prefetcher(broken, 3, torch.device("cpu")))


def test_several_envs_per_task_keep_the_updates_per_environment_step():
    one = make_config("paper", {"tasks": ["halfcheetah"]})
    two = dataclasses.replace(one, envs_per_task=2)
    ratio = lambda c: updates_per_round(c) / steps_per_round(c)  # noqa: E731
    assert ratio(two) == ratio(one) == one.train_steps / one.train_every


def test_projection_follows_the_schedule_of_single_and_multi_task_runs():
    """1e6 steps of halfcheetah (1000-step episodes): 5000 prefill steps, then rounds of 1000
    steps and 100 updates; two tasks: one 1000-step episode of each per round of 100 updates."""
    single = make_config("paper", {"tasks": ["halfcheetah"]})
    hours = bench.projected_hours
    updates = (1_000_000 - 5000) / 1000 * 100
    assert hours(single, 1.0, 1e12, 0.0) == pytest.approx(updates / 3600)
    multi = dataclasses.replace(single, tasks=["halfcheetah", "walker2d"])
    assert hours(multi, 1.0, 1e12, 0.0) == pytest.approx((1_000_000 - 2000) / 2000 * 100 / 3600)
    # Collection: every environment step of the run and of its evaluations (100 of 1000 steps).
    decisions = (1_000_000 + 100 * 1000) / 2
    assert hours(single, 0.0, 1000.0, 0.0) == pytest.approx(decisions / 1000 / 3600)
    # Two copies per task: the same updates, the evaluation's episodes run side by side.
    two = dataclasses.replace(single, envs_per_task=2)
    assert hours(two, 1.0, 1e12, 0.0) == pytest.approx((1_000_000 - 6000) / 2000 * 200 / 3600)


def test_a_gpu_run_takes_few_cpu_threads():
    threads, precision = torch.get_num_threads(), torch.get_float32_matmul_precision()
    benchmark = torch.backends.cudnn.benchmark
    try:
        settings = cpu.configure(0, keep_memory=False, device=torch.device("cuda"))
        assert settings["threads"] == cpu.GPU_RUN_THREADS
        assert torch.backends.cudnn.benchmark and torch.get_float32_matmul_precision() == "high"
    finally:
        torch.set_num_threads(threads)
        torch.set_float32_matmul_precision(precision)
        torch.backends.cudnn.benchmark = benchmark
