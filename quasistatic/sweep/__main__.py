"""``python -m quasistatic.sweep SWEEP.toml --out DIR`` (the same as ``quasistatic sweep``)."""
import sys

from .cli import main

sys.exit(main())
