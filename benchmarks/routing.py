"""Routing: k = 3 distinct routes for every loader-dump pair, truck type and load, per spur-search backend.

Yen's algorithm runs one shortest-path search per spur node. ``scipy`` builds a CSR matrix and calls
``scipy.sparse.csgraph.dijkstra`` for each; ``python`` runs a heap Dijkstra that stops at the target. Both give
the same routes (checked here). Prints one JSON row per (mine, backend) and one with the speed-up ratio.

    python benchmarks/routing.py [--repeat 5]
"""

from __future__ import annotations

import argparse

from _common import add_json_option, emit, git_revision, median_time, use_json
from pitfleet.mine import Router, preset


def route_tables(mine, backend: str):
    router = Router(mine, spur_search=backend)
    out = []
    for loader in mine.loaders:
        for dump in mine.dumps:
            for truck in mine.used_truck_types():
                for loaded, (a, b) in ((True, (loader.symbol, dump.symbol)), (False, (dump.symbol, loader.symbol))):
                    out.append([r.edges for r in router.routes(a, b, truck, loaded, k=3)])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    revision = git_revision()
    for difficulty in ("simple", "moderate", "difficult"):
        mine = preset(difficulty, 1)
        walls = {}
        results = {}
        for backend in ("scipy", "python"):
            walls[backend], results[backend] = median_time(lambda b=backend, m=mine: route_tables(m, b), args.repeat)
            pairs = len(results[backend])
            emit({"bench": "routing", "revision": revision, "mine": mine.name, "backend": backend, "k": 3,
                  "pairs": pairs, "wall_s": round(walls[backend], 4),
                  "ms_per_pair": round(1000 * walls[backend] / pairs, 3)})
        assert results["scipy"] == results["python"], "backends disagree"
        emit({"bench": "routing_ratio", "revision": revision, "mine": mine.name,
              "pairs": pairs,
              "scipy_ms_per_pair": round(1000 * walls["scipy"] / pairs, 3),
              "python_ms_per_pair": round(1000 * walls["python"] / pairs, 3),
              "scipy_over_python": round(walls["scipy"] / walls["python"], 2), "same_routes": True})


if __name__ == "__main__":
    main()
