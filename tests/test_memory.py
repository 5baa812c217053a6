"""The memory estimate's parameter count, from the config sizes alone, against the real model."""
import pytest

from ftlkit import agent, memory, networks
from ftlkit.config import make_config
from ftlkit.factory import build_agent


@pytest.mark.parametrize("profile", ["smoke", "cpu", "paper"])
@pytest.mark.parametrize("obs", ["pixels", "state"])
def test_the_parameter_count_is_the_models(profile, obs):
    cfg = make_config(profile, {"obs": obs, "tasks": ["halfcheetah", "invertedpendulum"], "device": "cpu"})
    assert memory.parameters(cfg) == sum(p.numel() for p in build_agent(cfg).parameters())


def test_the_counted_layers_are_the_agents():
    assert (memory.REWARD_LAYERS, memory.VALUE_LAYERS, memory.ACTOR_LAYERS) == (
        agent.REWARD_LAYERS, agent.VALUE_LAYERS, agent.ACTOR_LAYERS)
    assert networks.StateEncoder(3, 8).embed_size == memory.STATE_EMBED_SIZE
