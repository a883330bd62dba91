"""pitfleet: route planning and multi-agent RL dispatch of haul trucks in open-pit mines.

Importing pitfleet (and ``pitfleet.mine``) never imports torch.
"""

from pitfleet.errors import MineError, PitfleetError, RouteError

__version__ = "0.1.0"

__all__ = ["MineError", "PitfleetError", "RouteError", "__version__"]
