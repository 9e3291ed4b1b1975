#!/bin/bash
. /work/venvs/ib/bin/activate
cd /tmp/crib/tree
export PYTHONPATH=/tmp/crib/tree/python PYTHONDONTWRITEBYTECODE=1
for spec in lrcpg:250 __init__:300 _common:600 rcac:650 rcpg:750 epirc:750; do
  f=${spec%%:*}; t=${spec##*:}
  echo "$(date +%T) start $f"
  nice -n 19 timeout -s INT $t cosmic-ray exec cr_$f.toml cr_$f.sqlite > /tmp/crib/log_$f.txt 2>&1
  echo "$(date +%T) end $f rc=$?"
done
