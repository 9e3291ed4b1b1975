#!/bin/bash
# re-run the after-run's survivors once more in a fresh copy of HEAD (tests added since)

set -e
REPO=$(git rev-parse --show-toplevel); WORK=${WORK:-/tmp/crib}; TOOLS=$REPO/tools/mutation
export PYTHONDONTWRITEBYTECODE=1
rm -rf $WORK/final && mkdir -p $WORK/final
(cd $REPO && git ls-files | tar -cf - -T - | tar -xf - -C $WORK/final)
cp $REPO/python/rcmdp/_core.abi3.so $WORK/final/python/rcmdp/
cd $WORK/final
python $TOOLS/mkcfg.py tests/test_algorithms_mutants.py tests/test_train.py::test_progress_bar_when_asked
export PYTHONPATH=$WORK/final/python
python -c "import rcmdp; assert rcmdp.__file__.startswith('$WORK/final/')"
for f in lrcpg __init__ _common rcac rcpg epirc; do
  python $TOOLS/prep_after.py $WORK/after/after_$f.sqlite final_$f.sqlite python/rcmdp/algorithms/$f.py python/rcmdp/algorithms/$f.py
  nice -n 19 timeout -s INT 300 cosmic-ray exec cr_$f.toml final_$f.sqlite || true
done
ORIG_SRC=$WORK/orig python $TOOLS/report.py -v final_*.sqlite
