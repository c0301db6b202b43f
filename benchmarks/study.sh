#!/usr/bin/env bash
# The COSTAR vs MCRPO vs MCUP study (issue 11): 1,000,000 env steps per run by default, 3 seeds,
# PointGoal and SwimmerVelocity; resumable, results regenerated from the runs on disk.
#   bash benchmarks/study.sh [--quick] [--steps N] [--seeds ...] [--envs ...] [--report-only]
# See benchmarks/study.py --help for every flag and what goes where.
set -euo pipefail
exec python "$(dirname "$0")/study.py" "$@"
