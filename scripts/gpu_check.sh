#!/usr/bin/env bash
# The prepared GPU check (scripts/gpu_check.py): one command, under 8 minutes, writing a JSON
# summary and logs into OUT.
#
# Here, once: copies the real data (38 MB), the generated train sub-instructions (7 MB) and the
# wheels of hydra-core, omegaconf and antlr4 into ignored folders of the checkout:
#   python scripts/gpu_check.py prepare
# On the GPU machine (the device tool), with exactly this carry:
#   carry: ["data/connectivity", "data/R2R", "data/FGR2R", "data/objects", "data/generated", "build/gpu_wheels"]
#   command: bash scripts/gpu_check.sh "$OUT"        (timeout_s 540: the steps stop by 470 s)
# On CPU, every step checked with tiny sizes (a few minutes on 2 cores):
#   bash scripts/gpu_check.sh /tmp/gpu_check --dry-run
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -lt 1 ]; then
    echo "usage: scripts/gpu_check.sh OUT [--dry-run] [--agents A ...]" >&2
    exit 2
fi
exec "${PYTHON:-python}" scripts/gpu_check.py run "$@"
