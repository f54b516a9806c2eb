#!/usr/bin/env bash
# fe2dem's side of bench/yade_femxdem: CASE on 2 MPI ranks (as YADE's 2 processes), REV
# calls timed (run_fe2dem.py), stopped by SIGTERM after LIMIT seconds (a clean stop with
# its checkpoint: `fe2dem run --resume` continues it), the load average every 30 s.
#   bash bench/yade_femxdem/run_fe2dem.sh CASE NAME [LIMIT]   -> work/fe2dem_NAME/
set -uo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
OUT="$HERE/work/fe2dem_${2:?run name}"
mkdir -p "$HERE/work"
echo "start $(date -Is) $(cat /proc/loadavg)" > "$OUT.load.txt"
( while sleep 30; do echo "$(date -Is) $(cat /proc/loadavg)" >> "$OUT.load.txt"; done ) &
LOADPID=$!
cd "$ROOT"
# .venv/bin/mpiexec (MPICH, the venv's): the yade packages bring OpenMPI's /usr/bin/mpiexec
timeout -s TERM "${3:-1500}" .venv/bin/mpiexec -n 2 .venv/bin/python -m bench.yade_femxdem.run_fe2dem "$1" "$OUT"
echo "exit $?" >> "$OUT.load.txt"
kill "$LOADPID" 2>/dev/null
echo "end $(date -Is) $(cat /proc/loadavg)" >> "$OUT.load.txt"
