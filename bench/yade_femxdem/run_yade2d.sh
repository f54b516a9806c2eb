#!/usr/bin/env bash
# YADE msFEM2D biaxial of bench/yade_femxdem: RVE (prepareRVE.py, 400 discs at 100 kPa)
# then run_yade2d.py in work/yade2d_<name>/ (YB_* settings as in run_yade2d.py).
#   bash bench/yade_femxdem/run_yade2d.sh NAME        e.g. NAME = s100k
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
bash "$HERE/setup.sh" >/dev/null
source "$HERE/work/env.sh"
RUN="$HERE/work/yade2d_${1:?run name}"
mkdir -p "$HERE/work/rve2d" "$RUN"
if [ ! -f "$HERE/work/rve2d/0.yade.gz" ]; then
    (cd "$HERE/work/rve2d" && yade -n -x ../examples/prepareRVE.py < /dev/null > prep.log 2>&1)
fi
cp "$HERE/work/rve2d/0.yade.gz" "$RUN/"
cd "$RUN"
{ echo "start $(date -Is) $(cat /proc/loadavg)"; } > load.txt
( while sleep 30; do echo "$(date -Is) $(cat /proc/loadavg)" >> load.txt; done ) &
LOADPID=$!
yade -n -x "$HERE/run_yade2d.py" < /dev/null > out.txt 2>&1 || true
kill "$LOADPID" 2>/dev/null || true
echo "end $(date -Is) $(cat /proc/loadavg)" >> load.txt
tail -2 out.txt
