#!/usr/bin/env bash
# The peer's environment for the parity study (issue 42, results/parity/): sheeprl's Dreamer v1 in a
# Python 3.11 venv of its own, .venv-peer, so that ftlkit's pinned environment.txt does not change.
# The task's packages (torch, numpy, gymnasium, pybullet, pybullet-envs-gymnasium, PyYAML, tqdm) come at
# environment.txt's pins, so the peer steps the very environment ftlkit trains on, and ftlkit's ids are
# importable there through a .pth file that names this checkout (ftlkit is not installed, so none of its
# other dependencies are). Skipped when .venv-peer exists (delete it to reinstall). Then it checks that
# `import ftlkit.envs; gymnasium.make("ftlkit/HalfCheetah-v0")` works there and writes the versions
# (results/parity/versions.txt) and the full `pip freeze` (results/parity/pip-freeze.txt).
#
#     bash scripts/peer_setup.sh
set -euo pipefail
cd "$(dirname "$0")/.."
SHEEPRL_VERSION=0.8.4
TASK_PACKAGES='^(torch|numpy|gymnasium|pybullet|pybullet-envs-gymnasium|PyYAML|tqdm)=='
if [ ! -x .venv-peer/bin/python ]; then
    python3.11 -m venv .venv-peer
    .venv-peer/bin/pip install -q --upgrade pip
    # shellcheck disable=SC2046  # one argument per pinned requirement
    .venv-peer/bin/pip install -q "sheeprl==$SHEEPRL_VERSION" $(grep -E "$TASK_PACKAGES" environment.txt)
    site=$(.venv-peer/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
    echo "$PWD" > "$site/ftlkit-checkout.pth"
fi
.venv-peer/bin/python - <<'PY'
import gymnasium, ftlkit.envs
obs, _ = gymnasium.make("ftlkit/HalfCheetah-v0").reset(seed=0)
assert obs.shape == (64, 64, 3), obs.shape
PY
mkdir -p results/parity
.venv-peer/bin/python - > results/parity/versions.txt <<'PY'
import platform, sys
from importlib.metadata import version
print(f"python {platform.python_version()}")
for name in ("sheeprl", "lightning", "hydra-core", "torch", "gymnasium", "numpy", "pybullet", "pybullet-envs-gymnasium"):
    print(f"{name} {version(name)}")
PY
.venv-peer/bin/pip freeze --all > results/parity/pip-freeze.txt
echo "peer environment: .venv-peer ($(head -2 results/parity/versions.txt | tail -1))"
