import json

import pytest
import yaml

from ftlkit.config import make_config, parse_set
from ftlkit.training.run_files import params_config, resolved_params


def test_profiles_load_and_paper_matches_study():
    cfg = make_config("paper", {"tasks": ["hopper"]})
    expected = dict(
        batch_size=50,
        batch_length=50,
        deter_size=200,
        stoch_size=30,
        hidden_size=200,
        units=400,
        cnn_depth=32,
        horizon=15,
        discount=0.99,
        return_lambda=0.95,
        free_nats=3.0,
        kl_scale=1.0,
        model_lr=6e-4,
        value_lr=8e-5,
        actor_lr=8e-5,
        grad_clip=100.0,
        expl_noise=0.3,
        train_every=1000,
        train_steps=100,
        prefill=5000,
        action_repeat=2,
        time_limit=1000,
        eval_every=10_000,
        image_size=64,
        steps=1_000_000,
        init_std=5.0,
        min_std=1e-4,
        mean_scale=5.0,
    )
    for key, value in expected.items():
        assert getattr(cfg, key) == value, key
    for profile in ("cpu", "smoke"):
        assert make_config(profile).profile == profile


@pytest.mark.parametrize("profile", ["paper", "cpu", "smoke"])
def test_every_key_survives_params_yaml_and_the_command_line(profile):
    cfg = make_config(profile)
    assert params_config(yaml.safe_load(yaml.safe_dump(resolved_params(cfg)))) == cfg
    as_set = [f"{key}={json.dumps(value)}" for key, value in cfg.to_dict().items()]  # --set key=value
    assert make_config("smoke", parse_set(as_set)) == cfg


@pytest.mark.parametrize(
    "overrides, key",
    [
        ({"batch_sise": 3}, "batch_sise"),
        ({"tasks": ["hoppr"]}, "tasks"),
        ({"obs": "rgb"}, "obs"),
        ({"steps": 0}, "steps"),
        ({"steps": -5}, "steps"),
        ({"steps": "many"}, "steps"),
        ({"image_size": 32}, "image_size"),
        ({"precision": "fp8"}, "precision"),
        ({"discount": 1.5}, "discount"),
    ],
)
def test_bad_values_name_the_key(overrides, key):
    with pytest.raises(ValueError, match=key):
        make_config("smoke", overrides)


def test_unknown_key_suggests_close_match():
    with pytest.raises(ValueError, match="Did you mean: batch_size"):
        make_config("smoke", {"batch_sise": 3})


def test_set_parsing_and_coercion():
    values = parse_set(["batch_size=16", "model_lr=1e-4", "tasks=hopper,ant", "parallel=false"])
    cfg = make_config("smoke", values)
    assert cfg.batch_size == 16 and cfg.model_lr == 1e-4 and cfg.tasks == ["hopper", "ant"] and cfg.parallel is False
    assert make_config("smoke", {"steps": 1e3}).steps == 1000
    with pytest.raises(ValueError, match="--set"):
        parse_set(["batch_size"])


def test_unknown_profile_lists_allowed():
    with pytest.raises(ValueError, match="profile: unknown profile 'nope'.*smoke"):
        make_config("nope")


def test_transfer_keys_validated():
    base = {"tasks": ["walker2d"], "source": "/x", "plan": "paper"}
    with pytest.raises(ValueError, match="omega"):
        make_config("smoke", {**base, "omega": 1.5})
    with pytest.raises(ValueError, match="omega"):
        make_config("smoke", {**base, "omega": "abc"})
    with pytest.raises(ValueError, match="plan"):
        make_config("smoke", {**base, "plan": "magic", "omega": 0.2})
    with pytest.raises(ValueError, match="omega_dynamics"):
        make_config("smoke", {**base, "plan": "dynamics", "omega": 0.2})
    with pytest.raises(ValueError, match="omega"):
        make_config("smoke", {"omega": 0.2})  # not a transfer run
    assert make_config("smoke", {**base, "omega": 0.0}).kind == "transfer"


def test_horizon_and_plan_omega_checks():
    with pytest.raises(ValueError, match="horizon: must be at least 2"):
        make_config("smoke", {"horizon": 1})
    with pytest.raises(ValueError, match="omega: plan 'full' takes no omega"):
        make_config("smoke", {"tasks": ["walker2d"], "source": "/s", "plan": "full", "omega": 0.2})
