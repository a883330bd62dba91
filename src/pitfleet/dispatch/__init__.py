"""Non-learned dispatchers behind one protocol, selectable by name, and the mine's productivity upper bound."""

from pitfleet.dispatch.base import Dispatcher, dispatcher_names, make_dispatcher, register
from pitfleet.dispatch.heuristics import MTCT, SPTF, AdaptiveRouting, Auction, Fixed, ShortestQueue
from pitfleet.dispatch.lp import FlowPlan, LPDispatcher, solve_flow, upper_bound_tons
from pitfleet.dispatch.rollout import LOOKAHEAD_DISPATCHERS, Rollout
from pitfleet.dispatch.simple import GreedyDispatcher, RandomDispatcher

register("random", RandomDispatcher)
register("greedy", GreedyDispatcher, aliases=("nearest",))
register("fixed", Fixed)
register("shortest_queue", ShortestQueue)
register("sptf", SPTF)
register("mtct", MTCT)
register("auction", Auction)
register("adaptive_routing", AdaptiveRouting, aliases=("adaptive",))
register("lp_dispatch", LPDispatcher, aliases=("lp",))
register("rollout", Rollout)
register("rollout_auction", lambda: Rollout(base="auction"))

__all__ = [
    "LOOKAHEAD_DISPATCHERS", "MTCT", "SPTF", "AdaptiveRouting", "Auction", "Dispatcher", "Fixed", "FlowPlan",
    "GreedyDispatcher", "LPDispatcher", "RandomDispatcher", "Rollout", "ShortestQueue", "dispatcher_names",
    "make_dispatcher", "register", "solve_flow", "upper_bound_tons",
]
