#!/bin/sh
# more realizations at nominal z = 3.8, W = 64 (issue 11, gaps of item 2); resumes, appends
cd "$(dirname "$0")/../.."  # the repository root; PYTHON: the interpreter with quasistatic installed
PY=${PYTHON:-python}
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
nice -n 5 $PY validation/phase_boundary.py --z-convention diluted --kappa 0 --gamma-max 1.0 \
    --workers 1 --out validation/out_lit --resume --W 64 --z 3.8 --seeds 6
