import pandas as pd
import pytest
import torch
import yaml

from ftlkit.config import make_config
from ftlkit.model.dreamer import Dreamer
from ftlkit.model.initialisation import glorot_limit
from ftlkit.training.experiment import transfer_run
from ftlkit.transfer.fractional import PLANS, Rule, apply_plan, match_rules

from conftest import FAST

SMALL = {"threads": 1}


def small_agent(seed, action_size, **overrides):
    torch.manual_seed(seed)
    cfg = make_config("smoke", {**SMALL, "tasks": ["hopper"], **overrides})
    return Dreamer(cfg, (64, 64, 3), action_size)


def target_cfg(omega=0.3, plan="paper", **extra):
    return make_config("smoke", {**SMALL, "tasks": ["walker2d"], "source": "/s", "plan": plan, "omega": omega, **extra})


EXPECTED_PAPER = {  # docs/study.md section 4, by module part
    "encoder": "full",
    "decoder": "full",
    "rssm.action_in": "init",
    "rssm": "full",
    "reward.hidden": "full",
    "reward.out": "fractional",
    "value.hidden": "full",
    "value.out": "fractional",
    "actor.hidden": "full",
    "actor.out": "init",
}


def expected_treatment(name):
    for prefix in sorted(EXPECTED_PAPER, key=len, reverse=True):
        if name.startswith(prefix + "."):
            return EXPECTED_PAPER[prefix]
    raise AssertionError(name)


def test_paper_plan_tensor_by_tensor_with_other_action_size():
    source = small_agent(1, action_size=6)
    target = small_agent(2, action_size=3)
    w_s, w_t = source.state_dict(), {k: v.clone() for k, v in target.state_dict().items()}
    audit = apply_plan(target, target_cfg(0.3), w_s)
    rows, after = audit.rows, target.state_dict()
    assert len(rows) == len(after)
    assert all(torch.equal(audit.init[k], w_t[k]) and torch.equal(audit.transferred[k], after[k]) for k in after)
    for row in rows:
        name = row["name"]
        assert row["treatment"] == expected_treatment(name), name
        if row["treatment"] == "full":
            assert torch.equal(after[name], w_s[name]), name
        elif row["treatment"] == "fractional":
            assert torch.equal(after[name], w_t[name] + 0.3 * w_s[name]) and row["omega"] == 0.3, name
        else:
            assert torch.equal(after[name], w_t[name]), name
    fractional = {r["name"] for r in rows if r["treatment"] == "fractional"}
    assert fractional == {"reward.out.weight", "reward.out.bias", "value.out.weight", "value.out.bias"}


def test_omega_zero_keeps_target_init():
    source, target = small_agent(1, 3), small_agent(2, 3)
    w_t = {k: v.clone() for k, v in target.state_dict().items()}
    apply_plan(target, target_cfg(0.0), source.state_dict())
    for name in ("reward.out.weight", "value.out.bias"):
        assert torch.equal(target.state_dict()[name], w_t[name])


def test_dynamics_full_and_scratch_plans():
    source, target = small_agent(1, 6), small_agent(2, 3)
    w_s, w_t = source.state_dict(), {k: v.clone() for k, v in target.state_dict().items()}
    apply_plan(target, target_cfg(0.2, "dynamics", omega_dynamics=0.5), w_s)
    sd = target.state_dict()
    assert torch.equal(sd["rssm.gru.weight_hh"], w_t["rssm.gru.weight_hh"] + 0.5 * w_s["rssm.gru.weight_hh"])
    assert torch.equal(sd["rssm.action_in.weight"], w_t["rssm.action_in.weight"])

    target = small_agent(2, 3)
    rows = apply_plan(target, target_cfg(None, "full"), w_s).rows
    by_name = {r["name"]: r["treatment"] for r in rows}
    assert by_name["actor.out.weight"] == "init" and by_name["rssm.action_in.weight"] == "init"  # shapes differ
    assert by_name["reward.out.weight"] == "full"
    assert torch.equal(target.state_dict()["value.out.weight"], w_s["value.out.weight"])

    same = small_agent(3, 6)
    rows = apply_plan(same, target_cfg(None, "full"), w_s).rows
    assert all(r["treatment"] == "full" for r in rows)

    target = small_agent(2, 3)
    apply_plan(target, target_cfg(None, "scratch"), w_s)
    assert all(torch.equal(v, w_t[k]) for k, v in target.state_dict().items())


def test_mismatched_sizes_list_each_tensor():
    source = small_agent(1, 3, deter_size=24)
    target = small_agent(2, 3)
    w_t = {k: v.clone() for k, v in target.state_dict().items()}
    with pytest.raises(ValueError, match=r"rssm.gru.weight_hh: source \(72, 24\), target \(48, 16\)"):
        apply_plan(target, target_cfg(), source.state_dict())
    assert all(torch.equal(v, w_t[k]) for k, v in target.state_dict().items())  # refused before any change


def test_unmatched_and_double_matches_raise():
    names = list(small_agent(1, 3).state_dict())
    with pytest.raises(ValueError, match="unmatched: .*actor.out.weight"):
        match_rules(names, [r for r in PLANS["paper"] if r.pattern != "actor.out.*"])
    with pytest.raises(ValueError, match="matched twice: .*encoder"):
        match_rules(names, PLANS["paper"] + [Rule("encoder.convs.*", "init")])
    with pytest.raises(ValueError, match="missing tensors"):
        apply_plan(small_agent(1, 3), target_cfg(0.2), {})


def test_target_optimiser_starts_empty():
    target = small_agent(2, 3)
    apply_plan(target, target_cfg(), small_agent(1, 3).state_dict())
    assert all(not opt.state for opt in (target.model_opt, target.actor_opt, target.value_opt))


def test_smoke_transfer_writes_audit_and_resumes_own_checkpoint(smoke_source, tmp_path):
    out = tmp_path / "target"
    transfer_run(
        out,
        smoke_source,
        "walker2d",
        omega=0.2,
        profile="smoke",
        seed=0,
        overrides={**FAST, "steps": 300},
        progress=False,
    )
    params = yaml.safe_load((out / "params.yaml").read_text())
    assert params["kind"] == "transfer" and params["plan"] == "paper" and params["omega"] == 0.2
    assert params["source_tasks"] == ["hopper", "invertedpendulum"] and params["tasks"] == ["walker2d"]
    assert params["init"] == "keras" and params["replay_sampling"] == "episode"
    audit = pd.read_csv(out / "transfer.csv").set_index("name")
    init = torch.load(out / "init.pt", weights_only=True)
    transferred = torch.load(out / "transferred.pt", weights_only=True)
    source = torch.load(smoke_source / "checkpoint.pt", weights_only=True)
    assert torch.equal(
        transferred["reward.out.weight"], init["reward.out.weight"] + 0.2 * source["agent"]["reward.out.weight"]
    )
    for head in ("reward.out", "value.out"):  # the target's own init: Keras' glorot-uniform and zero bias
        weight = init[f"{head}.weight"]
        assert not init[f"{head}.bias"].any()
        assert weight.abs().max() <= glorot_limit(weight.shape[1], weight.shape[0])
        for tensor in ("weight", "bias"):  # transfer.csv gives the norms of W_T and of omega * W_S
            row = audit.loc[f"{head}.{tensor}"]
            assert row["treatment"] == "fractional"
            assert row["target_norm"] == pytest.approx(float(init[f"{head}.{tensor}"].norm()), abs=1e-5)
            assert row["omega_source_norm"] == pytest.approx(
                0.2 * float(source["agent"][f"{head}.{tensor}"].norm()), abs=1e-5
            )
    assert audit.loc[audit["treatment"] != "fractional", "target_norm"].isna().all()
    evals = pd.read_csv(out / "eval.csv")
    assert evals["step"].iloc[0] == 0  # the transferred agent, before any update
    assert torch.equal(transferred["encoder.convs.0.weight"], source["agent"]["encoder.convs.0.weight"])
    assert set(audit.index) == set(init)
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert (
        ckpt["counters"]["step"] < source["counters"]["step"]
        or ckpt["counters"]["updates"] < source["counters"]["updates"]
    )
    assert not any(n in source["episodes"] for n in ckpt["episodes"] if "walker2d" not in n)
    # Rerunning the complete run changes nothing (the transfer is never reapplied).
    stamp = (out / "transferred.pt").stat().st_mtime_ns
    transfer_run(
        out,
        smoke_source,
        "walker2d",
        omega=0.2,
        profile="smoke",
        seed=0,
        overrides={**FAST, "steps": 300},
        progress=False,
    )
    assert (out / "transferred.pt").stat().st_mtime_ns == stamp


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"omega": 1.5}, "omega"),
        ({"omega": -0.1}, "omega"),
        ({"target": "pong"}, "tasks"),
        ({"plan": "half"}, "plan"),
    ],
)
def test_bad_transfer_input(smoke_source, tmp_path, kwargs, key):
    args = {"target": "walker2d", "omega": 0.2, "plan": "paper", **kwargs}
    with pytest.raises(ValueError, match=key):
        transfer_run(
            tmp_path / "t",
            smoke_source,
            args["target"],
            omega=args["omega"],
            plan=args["plan"],
            profile="smoke",
            overrides=FAST,
            progress=False,
        )
    assert not (tmp_path / "t").exists()


def test_missing_unfinished_or_incompatible_source(smoke_source, tmp_path):
    with pytest.raises(ValueError, match="source"):
        transfer_run(tmp_path / "t", tmp_path / "nowhere", "walker2d", profile="smoke", progress=False)
    with pytest.raises(ValueError, match="source: the source's model sizes differ.*deter_size"):
        transfer_run(
            tmp_path / "t",
            smoke_source,
            "walker2d",
            profile="smoke",
            overrides={**FAST, "deter_size": 32},
            progress=False,
        )
    unfinished = tmp_path / "unfinished"
    unfinished.mkdir()
    for name in ("params.yaml", "checkpoint.pt"):
        (unfinished / name).write_bytes((smoke_source / name).read_bytes())
    with pytest.raises(ValueError, match="has not finished"):
        transfer_run(tmp_path / "t", unfinished, "walker2d", profile="smoke", overrides=FAST, progress=False)
    assert not (tmp_path / "t").exists()


def test_transfer_without_profile_takes_the_source_profile_and_sizes(smoke_source, tmp_path):
    out = tmp_path / "target"
    transfer_run(out, smoke_source, "hopper", omega=0.1, seed=1, overrides={**FAST, "steps": 200}, progress=False)
    params = yaml.safe_load((out / "params.yaml").read_text())
    assert params["profile"] == "smoke" and params["steps"] == 200 and params["deter_size"] == 16
    assert params["batch_size"] == 4  # the smoke profile's schedule, not the source run's budget


def test_omega_has_one_default_and_goes_only_to_plans_that_take_it(smoke_source, tmp_path, monkeypatch):
    """The command line without --omega, and the notebook, leave omega to transfer_run's default, the
    paper's; a plan without a fractional rule gets none."""
    from ftlkit import paper
    from ftlkit.__main__ import main
    from ftlkit.training import experiment

    trained = []
    monkeypatch.setattr(experiment, "train", lambda cfg, *args: trained.append(cfg))
    common = ["transfer", "--source", str(smoke_source), "--target", "walker2d", "--params", "smoke", "--no-progress"]
    assert main([*common, "--out", str(tmp_path / "a")]) == 0
    assert main([*common, "--plan", "full", "--out", str(tmp_path / "b")]) == 0
    assert (
        main(
            [
                *common,
                "--omega",
                "0.4",
                "--plan",
                "dynamics",
                "--set",
                "omega_dynamics=0.1",
                "--out",
                str(tmp_path / "c"),
            ]
        )
        == 0
    )
    assert [(cfg.plan, cfg.omega) for cfg in trained] == [
        ("paper", paper.HEADLINE_OMEGA),
        ("full", None),
        ("dynamics", 0.4),
    ]
