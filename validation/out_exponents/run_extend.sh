#!/bin/sh
# kappa = 0 strains up to gamma_c + 1 for the realizations of run.sh (section 1c)
cd "$(dirname "$0")/../.."  # the repository root; PYTHON: the interpreter with quasistatic installed
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
nice -n 5 ${PYTHON:-python} validation/critical_exponents.py --out validation/out_exponents \
    --extend 1.0 --extend-points 4
