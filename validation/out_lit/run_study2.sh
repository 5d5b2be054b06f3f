#!/bin/sh
# the rest of the W = 64 curve (after run_study.sh was stopped for the maxiter check)
cd "$(dirname "$0")/../.."  # the repository root; PYTHON: the interpreter with quasistatic installed
PY=${PYTHON:-python}
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
$PY validation/phase_boundary.py --z-convention diluted --kappa 0 --gamma-max 1.0 \
    --workers 1 --out validation/out_lit --resume --W 64 --z 3.0 3.2 3.3 3.4 3.6 --seeds 16
