#!/bin/bash
# old and new quick program, one after the other, each with an empty numba cache (a fresh install compiles the kernel)
# usage: ROOT=<checkout> WORK=<scratch folder> bash quick_time.sh (quick_old.toml: programs/quick.toml at 803de94)
export PYTHONPATH=$ROOT
cd $WORK
for which in new old; do
  prog=$ROOT/programs/quick.toml; [ $which = old ] && prog=$ROOT/analysis/results/quick_time/quick_old.toml
  rm -rf $WORK/qc_$which $WORK/numba_$which
  echo "== $which $(date -u +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
  NUMBA_CACHE_DIR=$WORK/numba_$which /usr/bin/time -f "$which wall %e s user %U s sys %S s" python3 -m lammps_triax run $prog --out $WORK/qc_$which --quiet 2>&1 | grep -vi warn | grep -v "plan = "
  echo "== end $which $(date -u +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
done
