#!/usr/bin/env bash
# The parity study's three peer runs (issue 42, results/parity/): sheeprl's Dreamer v1 on
# ftlkit/HalfCheetah-v0, seeds 0, 1 and 2 to 5e4 environment steps, one after the other on one
# core (one thread, float32, torch's kernels, oneDNN and MKL limited to AVX2 as the published
# ftlkit baselines trained: `peer.py --isa avx2`), each evaluated on ftlkit's protocol; then
# `peer.py compare` sets them beside ftlkit's 5 published baselines (compare.csv, compare.png).
# About 1.5 run-hours a run. Run again after a stop, it skips the runs evaluated already and
# evaluates a trained one; a run whose training stopped part-way must be removed first (its
# logs in outputs/parity/<run>/, its folder in results/parity/<run>/).
#
#     nice -n 19 taskset -c 1 bash scripts/peer_runs.sh
#
# Environment: PEER_RESULTS (default results/parity), PEER_LOGS (default outputs/parity),
# PEER_BASELINES (default results/cpu-halfcheetah); further arguments go to train and evaluate,
# e.g. a smoke check of the whole pass against ftlkit smoke baselines of the same budget
# (results/parity/README.md):
#
#     PEER_RESULTS=outputs/parity-smoke/peer PEER_LOGS=outputs/parity-smoke/logs \
#         PEER_BASELINES=outputs/parity-smoke/ftlkit bash scripts/peer_runs.sh --params smoke --steps 400
set -euo pipefail
cd "$(dirname "$0")/.."
RESULTS=${PEER_RESULTS:-results/parity}
LOGS=${PEER_LOGS:-outputs/parity}
BASELINES=${PEER_BASELINES:-results/cpu-halfcheetah}
SEEDS=(0 1 2)
for seed in "${SEEDS[@]}"; do
    run=peer_halfcheetah_s$seed  # scripts/peer.py's run_name
    where=(--seed "$seed" --isa avx2 --results "$RESULTS/$run" --logs "$LOGS/$run/sheeprl")
    if [ ! -d "$LOGS/$run/sheeprl" ]; then
        echo "$run: training ($(date -u +%H:%M) UTC)"
        .venv-peer/bin/python scripts/peer.py train "${where[@]}" "$@"
    elif [ ! -f "$RESULTS/$run/eval.csv" ]; then
        echo "$run: trained; evaluating"
        .venv-peer/bin/python scripts/peer.py evaluate "${where[@]}" "$@"
    else
        echo "$run: evaluated already"
    fi
done
.venv/bin/python scripts/peer.py compare --peers "$RESULTS" --seeds "${SEEDS[@]}" --baselines "$BASELINES" \
    --out "$RESULTS"
