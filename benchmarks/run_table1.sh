#!/usr/bin/env bash
# The paper's Table 1 on this machine: every scene at 16,384 and 65,536 particles, median of 5 repeats of 20 steps.
# Usage: benchmarks/run_table1.sh [DEVICE] [OUT.json]   (DEVICE: auto, cpu, cuda; default auto)
set -euo pipefail
device="${1:-auto}"
out="${2:-benchmarks/table1-${device}.json}"
exec sphcloth bench --device "$device" --particles 16384,65536 --scenes pour,two-sheets,drops,fluid-only \
  --steps 20 --repeats 5 --json "$out"
