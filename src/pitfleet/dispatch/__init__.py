"""Non-learned dispatchers behind one protocol, selectable by name."""

from pitfleet.dispatch.base import Dispatcher, dispatcher_names, make_dispatcher, register
from pitfleet.dispatch.simple import GreedyDispatcher, RandomDispatcher

register("random", RandomDispatcher)
register("greedy", GreedyDispatcher, aliases=("nearest",))

__all__ = ["Dispatcher", "GreedyDispatcher", "RandomDispatcher", "dispatcher_names", "make_dispatcher", "register"]
