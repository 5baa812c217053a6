"""The memory estimate's parameter count, from the config sizes alone, against the real model."""

import pytest

from ftlkit.config import make_config
from ftlkit.training import memory
from ftlkit.training.factory import build_agent


@pytest.mark.parametrize("profile", ["smoke", "cpu", "paper"])
@pytest.mark.parametrize("obs", ["pixels", "state"])
def test_the_parameter_count_is_the_models(profile, obs):
    cfg = make_config(profile, {"obs": obs, "tasks": ["halfcheetah", "invertedpendulum"], "device": "cpu"})
    assert memory.parameters(cfg) == sum(p.numel() for p in build_agent(cfg).parameters())
