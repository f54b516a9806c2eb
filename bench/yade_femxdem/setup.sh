#!/usr/bin/env bash
# Sets YADE's FEMxDEM up from Debian's packages for bench/yade_femxdem (idempotent).
#
#   bash bench/yade_femxdem/setup.sh      # then: source bench/yade_femxdem/work/env.sh
#
# 1. apt-get install yade python3-escript, only if either is missing;
# 2. writes into work/py/ copies of the FEMxDEM modules (msFEM2D, msFEM3D, simDEM,
#    saveGauss), with the one Python-2 leftover of saveGauss.py mended (file( -> open(),
#    and yadeimport.py, a link to the yade executable (simDEM.py imports it);
# 3. writes work/env.sh: PYTHONPATH = escript's folder + work/py, LD_LIBRARY_PATH =
#    escript's lib. YADE is then run as `yade -n -x SCRIPT < /dev/null`.
# Nothing outside work/ is written but the packages; the copies are remade every time.
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
WORK="${YADE_WORK:-$HERE/work}"
if ! dpkg -s yade >/dev/null 2>&1 || ! dpkg -s python3-escript >/dev/null 2>&1; then
    apt-get update
    DEBIAN_FRONTEND=noninteractive apt-get install -y yade python3-escript
fi
YADE="$(readlink -f "$(command -v yade)")"                     # /usr/bin/yade-double
MODS="$(dpkg -L yade python3-yade libyade 2>/dev/null | grep '/yade-double/.*/FEMxDEM/msFEM2D.py$' | head -1)"
MODS="$(dirname "${MODS:?FEMxDEM modules not found in the yade packages}")"
ESCRIPT="$(dpkg -L python3-escript | grep '/esys$' | head -1)"
ESCRIPT="$(dirname "${ESCRIPT:?escript folder not found in python3-escript}")"   # /usr/lib/python3-escript
mkdir -p "$WORK/py"
for m in msFEM2D msFEM3D simDEM saveGauss; do
    sed 's/\bfile(/open(/g' "$MODS/$m.py" > "$WORK/py/$m.py"
done
ln -sfn "$YADE" "$WORK/py/yadeimport.py"
# the examples as shipped, biaxialSmooth.py mended the same way (the reference for run_yade2d.py)
EXAMPLES="$(dpkg -L yade | grep '/examples/FEMxDEM/prepareRVE.py$' | head -1)"
mkdir -p "$WORK/examples"
for f in prepareRVE biaxialSmooth; do
    sed 's/\bfile(/open(/g' "$(dirname "$EXAMPLES")/$f.py" > "$WORK/examples/$f.py"
done
cat > "$WORK/env.sh" <<ENV
export PYTHONPATH="$ESCRIPT:$WORK/py"
export LD_LIBRARY_PATH="$ESCRIPT/lib\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
export OMP_NUM_THREADS=1
ENV
echo "yade $(dpkg -s yade | sed -n 's/^Version: //p'), python3-escript $(dpkg -s python3-escript | sed -n 's/^Version: //p')"
echo "FEMxDEM modules: $MODS -> $WORK/py (saveGauss.py mended: file( -> open(); examples -> $WORK/examples"
echo "source $WORK/env.sh, then: yade -n -x SCRIPT < /dev/null"
