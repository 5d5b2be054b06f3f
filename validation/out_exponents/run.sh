#!/bin/sh
# the W = 64, z = 3.3 (diluted) exponent study of docs/validation.md section 7
cd "$(dirname "$0")/../.."  # the repository root; PYTHON: the interpreter with quasistatic installed
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
nice -n 5 ${PYTHON:-python} validation/critical_exponents.py --seeds 10 --resume \
    --out validation/out_exponents
