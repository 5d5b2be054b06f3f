#!/bin/sh
# the literature-convention phase-boundary study of issue 11, one process at a time, in the
# order of importance (the headline z = 3.3 first, the costly near-isostatic z = 3.8 last)
cd "$(dirname "$0")/../.."  # the repository root; PYTHON: the interpreter with quasistatic installed
PY=${PYTHON:-python}
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
O=validation/out_lit
run() { $PY validation/phase_boundary.py --z-convention diluted --kappa 0 --gamma-max 1.0 \
        --workers 1 --out $O --resume "$@"; }
run --W 64 --z 3.3 --seeds 16
run --W 128 --z 3.3 --seeds 8
run --W 64 --z 3.0 3.2 3.3 3.4 3.6 --seeds 16
run --W 64 --z 3.0 3.2 3.3 3.4 3.6 3.8 --seeds 16
echo STUDY DONE
