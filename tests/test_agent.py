import numpy as np
import torch

from ftlkit.config import make_config
from ftlkit.model.dreamer import METRICS, Dreamer

SMOKE = {"tasks": ["hopper"], "threads": 1}


def update(agent, batch) -> dict[str, float]:
    return dict(zip(METRICS, agent.update(batch).tolist()))


def fixed_batch(agent, B=4, T=8, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.integers(90, 110, (B, T, 64, 64, 3), dtype=np.uint8)
    obs[:, :, 20:40] = 230  # structure the decoder can learn
    arrays = {
        "obs": obs,
        "action": rng.uniform(-1, 1, (B, T, agent.action_size)).astype(np.float32),
        "reward": rng.standard_normal((B, T)).astype(np.float32),
        "mask": np.ones((B, T), np.float32),
    }
    arrays["mask"][0, 5:] = 0.0
    return agent.to_batch(arrays)


def test_named_modules_and_action_weights():
    torch.manual_seed(0)
    agent = Dreamer(make_config("smoke", SMOKE), (64, 64, 3), 3)
    names = {n.split(".")[0] for n, _ in agent.named_parameters()}
    assert names == {"encoder", "decoder", "rssm", "reward", "value", "actor"}
    sd = agent.state_dict()
    assert sd["rssm.action_in.weight"].shape == (16, 3) and "rssm.action_in.bias" not in sd
    assert sd["actor.out.weight"].shape == (6, 16)  # mean and std per action dim
    assert sd["reward.out.weight"].shape == (1, 16) and sd["value.out.weight"].shape == (1, 16)


def test_world_model_loss_falls_on_a_fixed_batch():
    torch.manual_seed(0)
    agent = Dreamer(make_config("smoke", SMOKE), (64, 64, 3), 3)
    batch = fixed_batch(agent)
    floor = 64 * 64 * 3 * 0.5 * np.log(2 * np.pi)  # the image likelihood's constant: no model gets below it
    excess = [update(agent, batch)["model_loss"] - floor for _ in range(60)]
    assert np.mean(excess[-5:]) < 0.8 * np.mean(excess[:5])


def test_update_is_deterministic_for_a_seed():
    def run():
        torch.manual_seed(0)
        agent = Dreamer(make_config("smoke", SMOKE), (64, 64, 3), 3)
        batch = fixed_batch(agent)
        return [update(agent, batch) for _ in range(3)]

    assert run() == run()


def test_policy_explore_and_mode():
    torch.manual_seed(0)
    agent = Dreamer(make_config("smoke", SMOKE), (64, 64, 3), 3)
    obs = np.zeros((2, 64, 64, 3), np.uint8)
    acts = []
    for explore in (False, False, True):
        torch.manual_seed(1)  # the latent state is a posterior sample, as in Dreamer
        policy = agent.policy(explore=explore, seed=1)
        policy.reset(2)
        acts.append(policy.act(obs, np.ones(2, bool)))
    assert acts[0].shape == (2, 3) and acts[0].dtype == np.float32
    np.testing.assert_array_equal(acts[0], acts[1])  # the mode is deterministic
    assert np.abs(acts[2]).max() <= 1.0 and not np.allclose(acts[2], acts[0])


def test_state_observations_use_mlp_encoder():
    torch.manual_seed(0)
    cfg = make_config("smoke", {**SMOKE, "obs": "state"})
    agent = Dreamer(cfg, (15,), 3)
    rng = np.random.default_rng(0)
    batch = agent.to_batch(
        {
            "obs": rng.standard_normal((3, 6, 15)).astype(np.float32),
            "action": np.zeros((3, 6, 3), np.float32),
            "reward": np.zeros((3, 6), np.float32),
            "mask": np.ones((3, 6), np.float32),
        }
    )
    losses = [update(agent, batch)["model_loss"] for _ in range(40)]
    assert np.mean(losses[-5:]) < np.mean(losses[:5])  # the means: single losses are noisy samples
