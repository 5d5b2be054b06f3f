#!/bin/sh
# c = 0 severing at W = 32, gamma = 0.2, kappa = 1e-5, z0 = 3.6: the nonaffinity definitions
# (section 2b), under the package's z count and the literature's
cd "$(dirname "$0")/../.."  # the repository root; PYTHON: the interpreter with quasistatic installed
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
PY="nice -n 5 ${PYTHON:-python}"
$PY validation/nonaffinity_definitions.py --seeds 4 --out validation/out_nonaffinity
$PY validation/nonaffinity_definitions.py --seeds 3 --z-convention diluted --out validation/out_nonaffinity_diluted
