"""Studies of the code itself (floor 7, docs/architecture.md; docs/evidence.md, docs/performance.md).

evidence    the learning check: baselines against a random policy
plateau     the pendulum plateau factorial
jumpstart   a transfer's step-0 agent beside its fresh one
jobs        a set of command-line runs, a few at a time, each published as it completes
bench       the benchmark; opsprofile: one update part by part and operator by operator
"""
