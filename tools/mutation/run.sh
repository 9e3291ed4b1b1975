#!/bin/bash
# cosmic-ray on python/rcmdp/algorithms/, sampled (docs/RELIABILITY.md, "Python: a sample of
# algorithms/"). cosmic-ray mutates files in place: it runs in a copy of the tree, importing the
# copy's python/ (PYTHONPATH) with the built extension copied in. One worker, nice 19, bounded.
#   bash tools/mutation/run.sh before   # copy HEAD to $WORK/tree, init, sample, exec
#   bash tools/mutation/run.sh after    # copy HEAD to $WORK/after, re-run the survivors
set -e
MODE=${1:?before or after}
REPO=$(git rev-parse --show-toplevel)
WORK=${WORK:-/tmp/crib}
TOOLS=$REPO/tools/mutation
FILES=${FILES:-"lrcpg:250 __init__:300 _common:600 rcac:650 rcpg:750 epirc:750"}
N="lrcpg:25 __init__:30 _common:40 rcac:40 rcpg:40 epirc:40"
export PYTHONDONTWRITEBYTECODE=1  # a mutant of the same size and mtime must not reuse a .pyc
copy_tree() {
  rm -rf "$1" && mkdir -p "$1"
  (cd "$REPO" && git ls-files | tar -cf - -T - | tar -xf - -C "$1")
  cp "$REPO/python/rcmdp/_core.abi3.so" "$1/python/rcmdp/"
}
if [ "$MODE" = before ]; then
  rm -rf "$WORK/orig" && mkdir -p "$WORK/orig" && (cd "$REPO" && git archive HEAD python | tar -x -C "$WORK/orig")
  copy_tree "$WORK/tree" && cd "$WORK/tree" && python "$TOOLS/mkcfg.py"
  export PYTHONPATH=$WORK/tree/python
  python -c "import rcmdp; assert rcmdp.__file__.startswith('$WORK/tree/')"
  for spec in $N; do f=${spec%%:*}; n=${spec##*:}
    cosmic-ray init cr_$f.toml cr_$f.sqlite
    python "$TOOLS/sample.py" cr_$f.sqlite python/rcmdp/algorithms/$f.py $n
  done
  DB=cr
else
  copy_tree "$WORK/after" && cd "$WORK/after"
  python "$TOOLS/mkcfg.py" tests/test_algorithms_mutants.py tests/test_train.py::test_progress_bar_when_asked
  export PYTHONPATH=$WORK/after/python
  python -c "import rcmdp; assert rcmdp.__file__.startswith('$WORK/after/')"
  for spec in $FILES; do f=${spec%%:*}
    python "$TOOLS/prep_after.py" "$WORK/tree/cr_$f.sqlite" after_$f.sqlite \
      "$WORK/orig/python/rcmdp/algorithms/$f.py" python/rcmdp/algorithms/$f.py
  done
  DB=after
fi
for spec in $FILES; do f=${spec%%:*}; t=${spec##*:}
  nice -n 19 timeout -s INT $t cosmic-ray exec cr_$f.toml ${DB}_$f.sqlite || true
done
ORIG_SRC=$WORK/orig python "$TOOLS/report.py" -v ${DB}_*.sqlite
