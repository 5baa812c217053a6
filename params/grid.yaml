# Studies as grids, one section per profile: `python -m ftlkit study --profile P` expands
# section P (ftlkit.study.expand) and trains every run with the config of params/P.yaml.
#
#   targets       target task: its source sets (each a list of tasks trained together)
#   omegas        the fractions of the transfer runs (plan 'paper')
#   seeds         the seeds of every baseline run and of the transfers at `omegas`
#   omega_seeds   (optional) further omegas, each with its own seeds, e.g. {0.1: [0, 1, 2]}: an
#                 omega sweep with fewer seeds beside the main omegas
#   source_seed   one source run per source set, as in the paper; or
#   source_seeds  several source runs per source set, one per seed: the transfer of seed k draws
#                 from source_seeds[k mod their number] (two: even seeds from the first, odd from the second)
#   source_gate   (optional) {task, above, last}: a source counts as learned only if its `task`
#                 evaluations at steps >= (1 - last) x source_steps average above `above` (last
#                 default 0.1); the transfers drawing from a source that falls short are blocked
#                 with that message (ftlkit/study/gate.py)
#   source_steps  budget of a source run (environment steps, all its tasks together)
#   target_steps  budget of a transfer and of a from-scratch baseline run
#   baseline      one from-scratch run per target and seed
#   report        parameters of notebooks/04_report.ipynb
#   overrides     (optional) config keys given to every run's notebook, e.g. {envs_per_task: 2}
#   source_overrides (optional) config keys given to the source runs only, over `overrides`
#   results       (optional) the published study in the repository (ftlkit.study.publish): runs complete
#                 there are skipped, runs that complete are published there, the report is made there
#   max_parallel  (optional) runs at a time on this machine (--backend local) unless --max-parallel
#                 says otherwise; default 1
#   resources     (optional) what each run asks of Ray (--backend ray): num_cpus, and num_gpus
#                 (a number, a fraction to share a GPU, or auto: 1 where the cluster has a GPU,
#                 else 0); the report asks for 1 CPU. Default: paper {4, auto}, cpu {2, 0},
#                 smoke {1, 0}
#
# A source set shared by two targets is trained once: sources are identified by their task
# set (order aside), seed and profile. The paper's 18 source sets are 16 source runs:
# {halfcheetah, walker2d} serves hopper and ant, and {hopper, ant, walker2d, invertedpendulum}
# serves halfcheetah and inverteddoublependulum (which lists it in another order).

# The paper (Appendix "Experiment setup details"): 16 sources, 18 baselines, 324 transfers.
paper:
  targets:
    halfcheetah:
      - [hopper, ant]
      - [hopper, ant, walker2d]
      - [hopper, ant, walker2d, invertedpendulum]
    hopper:
      - [halfcheetah, walker2d]
      - [halfcheetah, walker2d, ant]
      - [halfcheetah, walker2d, ant, invertedpendulum]
    walker2d:
      - [halfcheetah, hopper]
      - [halfcheetah, hopper, ant]
      - [halfcheetah, hopper, ant, invertedpendulum]
    invertedpendulum:
      - [halfcheetah, inverteddoublependulum]
      - [halfcheetah, inverteddoublependulum, hopper]
      - [halfcheetah, inverteddoublependulum, hopper, ant]
    inverteddoublependulum:
      - [hopper, invertedpendulum]
      - [hopper, invertedpendulum, walker2d]
      - [hopper, invertedpendulum, walker2d, ant]
    ant:
      - [halfcheetah, walker2d]
      - [halfcheetah, walker2d, hopper]
      - [halfcheetah, walker2d, hopper, invertedpendulum]
  omegas: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
  seeds: [0, 1, 2]
  source_seed: 0
  source_steps: 2000000
  target_steps: 1000000
  baseline: true
  report: {omega: 0.2, final_window: 100000}
  resources: {num_cpus: 4, num_gpus: auto}

# The first real study (results/cpu/), on 2 CPU cores: the paper's 2-task source set of one
# target, omega 0.2 against 0.0 and the baseline, 5 seeds (1 source, 5 baselines, 10 transfers).
cpu:
  targets:
    invertedpendulum:
      - [halfcheetah, inverteddoublependulum]
  omegas: [0.2, 0.0]
  seeds: [0, 1, 2, 3, 4]
  source_seed: 0
  source_steps: 100000
  target_steps: 50000
  baseline: true
  report: {omega: 0.2, final_window: 10000}
  # Two 1-thread runs at a time do 1.3x the updates per hour of one 2-thread run (docs/performance.md).
  overrides: {threads: 1}
  max_parallel: 2
  resources: {num_cpus: 1, num_gpus: 0}
  results: results/cpu

# The paper's headline target at cpu scale (issue 27): halfcheetah from its 2-task source,
# stage 1 omega 0.2 against 0.0 and the baseline with 5 seeds, stage 2 the paper's omega sweep
# 0.1, 0.3, 0.5 with 3 seeds (1 source, 5 baselines, 19 transfers). Its profile is cpu's with 3
# episodes per evaluation (params/cpu-halfcheetah.yaml).
cpu-halfcheetah:
  targets:
    halfcheetah:
      - [hopper, ant]
  omegas: [0.2, 0.0]
  seeds: [0, 1, 2, 3, 4]
  omega_seeds: {0.1: [0, 1, 2], 0.3: [0, 1, 2], 0.5: [0, 1, 2]}
  source_seed: 0
  source_steps: 100000
  target_steps: 50000
  baseline: true
  report: {omega: 0.2, final_window: 10000}
  overrides: {threads: 1}
  max_parallel: 2
  resources: {num_cpus: 1, num_gpus: 0}
  results: results/cpu-halfcheetah

# The paper's largest effect at cpu scale (issue 41): walker2d from {halfcheetah, hopper}, two
# independent sources (seeds 0 and 1: even target seeds draw from source 0, odd from source 1),
# omega 0.2 and 0.0 against the baseline with 8 paired seeds (2 sources, 8 baselines, 16
# transfers). The sources run at the targets' replay ratio: 50 updates a round of at least 1,000
# steps (one episode of each task at a time). Its profile is cpu's with 3 episodes per evaluation
# (params/cpu-walker2d.yaml).
cpu-walker2d:
  targets:
    walker2d:
      - [halfcheetah, hopper]
  omegas: [0.2, 0.0]
  seeds: [0, 1, 2, 3, 4, 5, 6, 7]
  source_seeds: [0, 1]
  # learned: its halfcheetah evaluations over its last tenth above the learning check's threshold
  # (results/evidence/verdict.csv: -266.5, random -1110 plus a margin; docs/evidence.md)
  source_gate: {task: halfcheetah, above: -267, last: 0.1}
  source_steps: 100000
  target_steps: 50000
  baseline: true
  report: {omega: 0.2, final_window: 10000}
  overrides: {threads: 1}
  # the sources' data balance (docs/findings.md, stated before they ran): the targets' 50 updates per
  # 1,000 steps held whatever the episodes' lengths, and each task's windows in proportion to its steps
  source_overrides: {round_updates: ratio, replay_sampling: step}
  max_parallel: 2
  resources: {num_cpus: 1, num_gpus: 0}
  results: results/cpu-walker2d

# The whole mechanism in minutes: 1 source, 2 baselines, 4 transfers and the report.
smoke:
  targets:
    walker2d:
      - [halfcheetah, hopper]
  omegas: [0.2, 0.0]
  seeds: [0, 1]
  source_seed: 0
  source_steps: 600
  target_steps: 600
  baseline: true
  report: {omega: 0.2, final_window: 200}
  resources: {num_cpus: 1, num_gpus: 0}
