"""A run's TensorBoard events (DIR/tensorboard/, `tensorboard --logdir outputs/`), written beside
train.csv and eval.csv from the same numbers: nothing here feeds back into training.

    losses/<name>     the world model's, actor's and value's losses and log-likelihoods (train.csv)
    gradients/<name>  their gradient norms
    policy/<name>     the policy statistics at the batch's real states, and the imagined return
    collect/<name>    the episodes collected after a round: mean return, mean action
    time/<name>       seconds per update, seconds since the process began the run
    eval/<task>       the mean evaluation return of each task (the policy's mode)
    run (text)        kind, tasks, seed and budget; a transfer's plan, omega and source tasks

The x axis is the environment step. A resumed run purges the events after its checkpoint's step,
as it truncates train.csv and eval.csv there.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

TAGS = {
    "image_ll": "losses",
    "reward_ll": "losses",
    "kl": "losses",
    "model_loss": "losses",
    "actor_loss": "losses",
    "value_loss": "losses",
    "model_grad_norm": "gradients",
    "actor_grad_norm": "gradients",
    "value_grad_norm": "gradients",
    "imagined_return": "policy",
    "policy_mean_abs": "policy",
    "policy_std": "policy",
    "policy_saturated": "policy",
    "episode_return": "collect",
    "episode_action": "collect",
    "update_s": "time",
    "wall_s": "time",
}


def run_text(params: dict[str, Any]) -> str:
    """The run's description (Markdown) from its params.yaml mapping: what TensorBoard's text tab shows."""
    lines = [
        f"{params['kind']} run on {', '.join(params['tasks'])}, seed {params['seed']}, "
        f"{params['steps']:,} environment steps, profile {params.get('profile')}"
    ]
    if params["kind"] == "transfer":
        lines.append(
            f"transfer: plan {params['plan']}, omega {params['omega']}, from a {params['source_kind']} "
            f"run on {', '.join(params['source_tasks'] or [])}"
        )
    return "\n\n".join(lines)


class Board:
    """The events of one process's share of a run, a context manager: round() and evaluation() write them."""

    def __init__(self, folder: Path, step: int, params: dict[str, Any]):
        from torch.utils.tensorboard import SummaryWriter  # tensorboard: imported where a run trains

        self.writer = SummaryWriter(str(folder), purge_step=step)
        self.writer.add_text("run", run_text(params), step)

    def round(self, row: dict[str, float]) -> None:
        """One train.csv row (its step, metrics, timings, collected episodes)."""
        for name, value in row.items():
            if name in TAGS:
                self.writer.add_scalar(f"{TAGS[name]}/{name}", value, row["step"])

    def evaluation(self, step: int, returns: dict[str, float]) -> None:
        for task, value in returns.items():
            self.writer.add_scalar(f"eval/{task}", value, step)
        self.writer.flush()

    def __enter__(self) -> Board:
        return self

    def __exit__(self, *exc) -> None:
        self.writer.close()
