"""Transfer plans as data (docs/study.md section 4): ordered rules from parameter-name patterns of
the agent's state_dict to a treatment. Light (no torch): config validation reads which plans
exist and which omegas each takes; ftlkit.transfer.fractional applies them.

    full        W_T = W_S
    fractional  W_T = W_T + omega * W_S         (weight and bias)
    init        W_T kept: the target's own random initialisation
    compatible  W_T = W_S where the shapes agree, else W_T kept (the 'full' plan's action layers)
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Rule:
    pattern: str  # fnmatch pattern over state_dict names
    treatment: str  # full | fractional | init | compatible
    omega_key: str = "omega"  # which config key gives the fraction of a fractional rule


_RSSM_FULL = [
    "rssm.stoch_in.*",
    "rssm.gru.*",
    "rssm.prior_hidden.*",
    "rssm.prior_out.*",
    "rssm.post_hidden.*",
    "rssm.post_out.*",
]

# The paper's table (docs/study.md section 4), row by row.
PAPER_PLAN = [
    Rule("encoder.*", "full"),
    Rule("decoder.*", "full"),
    *[Rule(p, "full") for p in _RSSM_FULL],
    Rule("rssm.action_in.*", "init"),  # the weights that take the action as input
    Rule("reward.hidden.*", "full"),
    Rule("reward.out.*", "fractional"),
    Rule("value.hidden.*", "full"),
    Rule("value.out.*", "fractional"),
    Rule("actor.hidden.*", "full"),
    Rule("actor.out.*", "init"),
]

DEFAULT_PLAN = "paper"  # the paper's plan: every transfer's unless it names another

PLANS: dict[str, list[Rule]] = {
    DEFAULT_PLAN: PAPER_PLAN,
    # The paper's future work: the dynamics model fractional too, with its own omega_dynamics.
    "dynamics": [Rule(r.pattern, "fractional", "omega_dynamics") if r.pattern in _RSSM_FULL else r for r in PAPER_PLAN],
    # Copy every tensor whose shape agrees (the action layers differ when action sizes do).
    "full": [
        Rule("rssm.action_in.*", "compatible"),
        Rule("actor.out.*", "compatible"),
        *[Rule(f"{m}.*", "full") for m in ("encoder", "decoder", "reward", "value")],
        *[Rule(p, "full") for p in _RSSM_FULL],
        Rule("actor.hidden.*", "full"),
    ],
    # The from-scratch condition run through the transfer path: nothing crosses.
    "scratch": [Rule("*", "init")],
}


def omega_keys(plan: str) -> tuple[str, ...]:
    """The config keys (omega, omega_dynamics) whose fraction the plan's fractional rules use; none for
    a plan that does not exist (config validation refuses it)."""
    return tuple(sorted({r.omega_key for r in PLANS.get(plan, []) if r.treatment == "fractional"}))
