"""The learning check of the code as it is: `python -m ftlkit evidence` trains from-scratch
baselines of the pixel pendulum swing-up and of halfcheetah with the `cpu` profile, evaluates
each final policy against a uniform random policy on the same reset seeds, and publishes the
runs' light files, their final evaluations and the verdict into results/evidence/.

A run has learned when its final policy's mean return closes at least MARGIN of the gap between
the random policy's mean return and the paper's baseline at the end of its 1e6 steps (Table 2's
final returns, paper_results.csv): on the pendulum the hanging plateau (about -835, random about
-900) has not learned, a swing-up has.

    python -m ftlkit evidence run [--seeds 0] [--workers 2]     # resumable; publishes each run
    python -m ftlkit evidence summary                           # results/evidence/verdict.csv, training.png
"""

from __future__ import annotations

import sys
from pathlib import Path

from ftlkit.errors import ConfigError
from ftlkit.investigations.jobs import Job, run_jobs, status_line, train_command
from ftlkit.paths import project_path
from ftlkit.training.run_files import EVAL_FILE, FINAL_EVAL_FILE, SESSIONS_FILE, TRAIN_FILE, RunStatus

TASKS = ("invertedpendulum", "halfcheetah")
PROFILE = "cpu"
EPISODES = 10  # final episodes of each policy
MARGIN = 0.25  # the share of the gap from random to the paper's final baseline return that counts as learning
OUT, RESULTS = Path("outputs/evidence"), Path("results/evidence")
VERDICT_FILE = "verdict.csv"
TRAINING_FIGURE = "training.png"  # each run's returns, actions and policy statistics against steps
TRAINING_DPI = 60


def run_name(task: str, seed: int) -> str:
    return f"{task}_s{seed}"


def jobs(seeds: list[int], steps: int | None = None) -> list[Job]:
    """Per task and seed: train the baseline (one thread), then its final evaluation (final.csv)."""
    sets = {} if steps is None else {"steps": steps}
    final = (sys.executable, "-m", "ftlkit.investigations.evidence", "final")
    return [
        Job(run_name(task, seed), (train_command(PROFILE, task, seed, sets), final)) for seed in seeds for task in TASKS
    ]


def write_final(run_dir: str | Path) -> Path:
    """The run's final policy against a random policy, EPISODES each, into its final.csv."""
    import pandas as pd

    from ftlkit.training.experiment import evaluate_run

    path = Path(run_dir) / FINAL_EVAL_FILE
    pd.DataFrame(evaluate_run(run_dir, EPISODES)).to_csv(path, index=False)
    return path


def paper_final_baseline(task: str) -> float:
    """The paper's baseline final return of a task (Table 2, final_omega0.2)."""
    from ftlkit.analysis.comparison import paper_reference

    table = paper_reference("final_omega0.2")
    return float(table.loc[(table.target == task) & (table.sources == "baseline"), "mean"].iloc[0])


def published_threshold(task: str, results: str | Path = RESULTS) -> float:
    """The threshold of a task in the published learning check: the mean of its runs' (verdict's), which,
    the threshold being linear in the random policy's mean, is the threshold of their random policies' mean."""
    table = verdict(results)
    rows = table[table.task == task]
    if rows.empty:
        raise ConfigError(
            f"results: the learning check in {project_path(results)} has no run of {task!r}; "
            f"run `python -m ftlkit evidence run` first"
        )
    return float(rows.threshold.mean())


def published_runs(folder: Path) -> list[Path]:
    """The run folders below folder that hold a final evaluation, by name."""
    return sorted(p for p in folder.iterdir() if (p / FINAL_EVAL_FILE).exists()) if folder.is_dir() else []


def verdict(results: str | Path = RESULTS):
    """One row per published run: its final and the random policy's mean and std, the threshold,
    whether it learned, its code commit, CPU and precision."""
    import pandas as pd

    folder = project_path(results)
    rows = []
    for run in published_runs(folder):
        final = pd.read_csv(run / FINAL_EVAL_FILE)
        session = pd.read_csv(run / SESSIONS_FILE).iloc[-1]
        task = final.task.iloc[0]
        stats = final.groupby("policy")["return"].agg(["mean", "std"])
        random, dreamer = stats.loc["random"], stats.loc["dreamer"]
        paper = paper_final_baseline(task)
        threshold = random["mean"] + MARGIN * (paper - random["mean"])
        rows.append(
            {
                "run": run.name,
                "task": task,
                "final_mean": dreamer["mean"],
                "final_std": dreamer["std"],
                "random_mean": random["mean"],
                "random_std": random["std"],
                "paper_final": paper,
                "threshold": threshold,
                "learned": bool(dreamer["mean"] >= threshold),
                "code": session.code,
                "cpu": session.cpu,
                "precision": session.precision,
            }
        )
    if not rows:
        raise ConfigError(
            f"results: no run with a {FINAL_EVAL_FILE} in {folder}; run `python -m ftlkit evidence run` first"
        )
    return pd.DataFrame(rows)


def training_figure(results: str | Path = RESULTS):
    """TRAINING_FIGURE's figure: per published run in results (a column), the collected episodes' and the
    evaluations' returns, the collected episodes' mean action, and the actor's policy_std and
    actor_grad_norm (train.csv), so that a collapse onto one end and an escape show."""
    import matplotlib.pyplot as plt
    import pandas as pd

    runs = published_runs(project_path(results))
    fig, axes = plt.subplots(3, len(runs), figsize=(6.5 * len(runs), 9), squeeze=False)
    for column, run in zip(axes.T, runs):
        train, evals = pd.read_csv(run / TRAIN_FILE), pd.read_csv(run / EVAL_FILE)
        column[0].plot(train["step"], train["episode_return"], label="collected episode")
        column[0].plot(evals["step"], evals["return"], "o-", label="evaluation")
        column[0].set_title(run.name)
        column[0].set_ylabel("return")
        column[0].legend(fontsize="small")
        column[1].plot(train["step"], train["episode_action"])
        column[1].set_ylabel("collected episode's mean action")
        column[2].semilogy(train["step"], train["policy_std"], label="policy_std")
        column[2].semilogy(train["step"], train["actor_grad_norm"], label="actor_grad_norm")
        column[2].legend(fontsize="small")
        column[2].set_xlabel("environment steps")
    fig.tight_layout()
    return fig


def write_summary(results: str | Path = RESULTS, folder: str | Path | None = None):
    """The summary of the learning check published in results: VERDICT_FILE and TRAINING_FIGURE (at
    TRAINING_DPI), written to folder (default: results); the verdict."""
    import matplotlib.pyplot as plt

    folder = project_path(results if folder is None else folder)
    table = verdict(results)
    table.to_csv(folder / VERDICT_FILE, index=False)
    fig = training_figure(results)
    fig.savefig(folder / TRAINING_FIGURE, dpi=TRAINING_DPI)
    plt.close(fig)
    return table


def add_arguments(p) -> None:
    """The options of `python -m ftlkit evidence`."""
    p.add_argument(
        "action",
        choices=("run", "summary"),
        help="run: train, evaluate and publish the baselines; summary: the verdict (verdict.csv) and training.png",
    )
    p.add_argument("--seeds", default="0", help="comma-separated seeds (run)")
    p.add_argument("--workers", type=int, default=2, help="runs at a time, one thread each (run)")
    p.add_argument("--out", default=str(OUT), help="where the runs train")
    p.add_argument("--results", default=str(RESULTS), help="where they are published")


def command(args) -> int:
    """`python -m ftlkit evidence run|summary`."""
    if args.action == "run":
        try:
            seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
        except ValueError:
            raise ConfigError(f"seeds: expected comma-separated integers; got {args.seeds!r}") from None
        if not seeds:
            raise ConfigError(f"seeds: expected comma-separated integers; got {args.seeds!r}")
        status = run_jobs(jobs(seeds), project_path(args.out), project_path(args.results), args.workers)
        print(status_line("evidence", status))
        if RunStatus.FAILED in status.values():
            return 1
    table = write_summary(args.results)
    print(table.drop(columns=["cpu"]).round(1).to_string(index=False))
    return 0


if __name__ == "__main__":  # python -m ftlkit.investigations.evidence final RUN: a job's second command
    if sys.argv[1:2] != ["final"] or len(sys.argv) != 3:
        sys.exit("usage: python -m ftlkit.investigations.evidence final RUN_FOLDER")
    write_final(sys.argv[2])
