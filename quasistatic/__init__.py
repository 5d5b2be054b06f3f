"""quasistatic: quasi-static mechanics of 2D fiber networks with stochastic severing."""
from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("quasistatic")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+src"

from .lattice import Box, Lattice, triangular_lattice
from .energy import EnergyModel
from .network import Network, make_network, connectivity
from .pruning import prune

__all__ = ["Box", "Lattice", "triangular_lattice", "EnergyModel", "Network", "make_network",
           "connectivity", "prune", "__version__"]
