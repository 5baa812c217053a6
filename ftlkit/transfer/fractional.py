"""Fractional transfer (docs/study.md section 4): a plan of ftlkit.transfer.plans applied to a freshly
initialised target agent (apply_plan, where W_T = W_T + omega * W_S), and the audit of every tensor.

Every tensor of the target must match exactly one rule. Only weights cross: optimiser state,
step counters, replay data and RNG states of the source never reach the target. The run folder's
side of a transfer (the source run checked and read, the audit written) is ftlkit.training's.
"""

from __future__ import annotations

from dataclasses import dataclass
from fnmatch import fnmatchcase
from typing import Protocol

import torch
from torch import Tensor

from ftlkit.errors import ConfigError
from ftlkit.transfer.plans import PLANS, Rule


class PlanSettings(Protocol):
    """What apply_plan reads of a run's config (ftlkit.config.Config): the plan and its omegas."""

    plan: str | None
    omega: float | None
    omega_dynamics: float | None


def match_rules(names: list[str], rules: list[Rule]) -> dict[str, Rule]:
    """The one rule of each parameter name; unmatched or doubly matched names are an error."""
    out, unmatched, double = {}, [], []
    for name in names:
        hits = [r for r in rules if fnmatchcase(name, r.pattern)]
        if not hits:
            unmatched.append(name)
        elif len(hits) > 1:
            double.append(f"{name} ({', '.join(r.pattern for r in hits)})")
        else:
            out[name] = hits[0]
    if unmatched or double:
        raise ConfigError(
            "plan: every parameter must match exactly one rule; "
            f"unmatched: {unmatched or 'none'}; matched twice: {double or 'none'}"
        )
    return out


@dataclass
class Audit:
    """What a transfer did: the target's own initialisation, its weights after the plan, one row per tensor
    (TRANSFER_COLUMNS)."""

    init: dict[str, Tensor]
    transferred: dict[str, Tensor]
    rows: list[dict]


def apply_plan(agent: torch.nn.Module, cfg: PlanSettings, source: dict[str, Tensor]) -> Audit:
    """cfg.plan applied to the freshly initialised agent from the source's weights, in place, tensor by
    tensor: W_T = W_S (full), W_T = W_T + omega * W_S (fractional, omega the rule's cfg.omega or
    cfg.omega_dynamics) or W_T kept (init). A plan that does not fit raises before any tensor changes."""
    if cfg.plan not in PLANS:
        raise ConfigError(f"plan: {cfg.plan!r} is not allowed; allowed: {', '.join(PLANS)}")
    init = _weights(agent)
    matched = match_rules(list(init), PLANS[cfg.plan])
    missing = [n for n, r in matched.items() if r.treatment != "init" and n not in source]
    mismatched = [
        f"{n}: source {tuple(source[n].shape)}, target {tuple(init[n].shape)}"
        for n, r in matched.items()
        if r.treatment in ("full", "fractional") and n in source and source[n].shape != init[n].shape
    ]
    if missing or mismatched:
        raise ConfigError(
            "source: the source agent does not fit the target; "
            f"missing tensors: {missing or 'none'}; shape mismatches: {mismatched or 'none'}"
        )
    new, rows = {}, []
    for name, w_t in init.items():
        norms: dict[str, float | str] = {"target_norm": "", "omega_source_norm": ""}
        rule, omega = matched[name], None
        treatment = rule.treatment
        if treatment == "compatible":
            treatment = "full" if source[name].shape == w_t.shape else "init"
        if treatment == "full":
            new[name] = source[name].clone()
        elif treatment == "fractional":
            omega = getattr(cfg, rule.omega_key)
            omega_w_s = omega * source[name].to(w_t)  # on the target's device and dtype
            new[name] = w_t + omega_w_s
            norms = {"target_norm": _norm(w_t), "omega_source_norm": _norm(omega_w_s)}
        else:
            new[name] = w_t.clone()
        rows.append(
            {
                "name": name,
                "shape": "x".join(map(str, w_t.shape)),
                "treatment": treatment,
                "omega": "" if omega is None else omega,
                **norms,
            }
        )
    agent.load_state_dict(new)
    return Audit(init, _weights(agent), rows)


def _weights(agent: torch.nn.Module) -> dict[str, Tensor]:
    """A copy of the agent's state_dict, detached from it."""
    return {k: v.detach().clone() for k, v in agent.state_dict().items()}


def _norm(x: Tensor) -> float:
    """Frobenius norm, rounded for the audit table."""
    return round(float(x.float().norm()), 6)
