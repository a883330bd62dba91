"""Per-truck observations and the global state, normalised to [-1, 1] and named feature by feature.

A truck's observation depends on the mine (its sites and the patch size), never on the fleet size, so one
trained agent network can dispatch a fleet of any size on that mine.

A road-graph mine has its own layout: a truck's place is its node's drawing position (``node_x``, ``node_y``,
scaled to [-1, 1]) instead of its row and column, every site counts as seen (a graph has no cells to measure
a sensing radius in), and there is no cell patch. A policy trained on one layout is refused on the other.

Travel times come from the engine's cached node-to-node matrices (dispatch mode) or cell fields (grid mode),
so building all observations of a step costs a few array look-ups per truck.
"""

from __future__ import annotations

import math

import numpy as np

from pitfleet.env.config import EnvConfig
from pitfleet.mine.grid import ROAD, Terrain
from pitfleet.mine.render import graph_layout
from pitfleet.mine.sites import LoadingPoint
from pitfleet.sim.engine import Engine, Truck
from pitfleet.sim.grid_engine import GridEngine
from pitfleet.sim.queueing import bay_free_times
from pitfleet.sim.state import TruckState
from pitfleet.sim.view import SimView

_TRAVEL = (TruckState.TRAVEL_EMPTY, TruckState.TRAVEL_LOADED)
_STATES = list(TruckState)
_TERRAINS = list(Terrain)
# terrain code in the patch: faster surfaces higher; non-road cells 0 (their own channel says impassable)
_TERRAIN_CODE = {Terrain.ROAD: 1.0, Terrain.NORMAL: 0.5, Terrain.HILL: -0.25, Terrain.MUD: -1.0}
_QUEUE_SCALE = 5.0  # queue and inbound counts: 5 trucks reads as 1
_SPEED_SCALE_KMH = 70.0
_PAYLOAD_SCALE_T = 300.0
PRIOR_BROKEN_S = 86_400.0
"""the heuristic cost of sending a truck to a broken site: a day, plus the travel (longer than any real wait)"""


def encode_prior_cost(cost_s: np.ndarray, scale_s: float) -> np.ndarray:
    """Heuristic costs in seconds (0 to inf) as observation features in [-1, 1]: ``(c - 1) / (c + 1)`` with
    ``c = cost_s / scale_s`` (strictly increasing; 0 s reads -1, ``scale_s`` 0, inf 1)."""
    c = np.asarray(cost_s, dtype=np.float64) / scale_s
    with np.errstate(invalid="ignore"):
        return np.where(np.isinf(c), 1.0, 1.0 - 2.0 / (1.0 + c)).astype(np.float32)


def decode_prior_cost(feature: np.ndarray) -> np.ndarray:
    """The inverse of ``encode_prior_cost``: costs in units of ``scale_s`` (inf where the feature is 1)."""
    f = np.asarray(feature, dtype=np.float64)
    with np.errstate(divide="ignore"):
        return np.where(f >= 1.0, np.inf, 2.0 / (1.0 - f) - 1.0)


def target_sites(engine: Engine) -> list[str]:
    """Sites a dispatch action can name: loaders then dumps (fuel bays are left to automatic refuelling)."""
    return [loader.symbol for loader in engine.mine.loaders] + [dump.symbol for dump in engine.mine.dumps]


class Observer:
    """Builds observations and the global state of one engine's shift.

    Args:
        engine: the running shift (read only).
        config: the env settings (sensing radius, patch size, shift length).
    """

    def __init__(self, engine: Engine, config: EnvConfig) -> None:
        self.engine = engine
        self.config = config
        mine = engine.mine
        self.sites = target_sites(engine)
        self.site_cells = np.array([mine.site(s).cell for s in self.sites], dtype=float)
        self.site_nodes = np.array([engine.sites[s].node for s in self.sites])
        view = SimView(engine)
        self.service_s = np.array([view.site(s).service_s for s in self.sites])
        self.bays = np.array([engine.sites[s].site.bays for s in self.sites], dtype=float)
        self.rows, self.cols = mine.grid.shape
        self.graph_layout = mine.network is not None
        """whether the observation has the road-graph layout (see the module docstring)"""
        self._node_xy = np.zeros((0, 2))
        if mine.network is not None:
            xy = graph_layout(mine.network)
            low, span = xy.min(axis=0), np.maximum(np.ptp(xy, axis=0), 1e-9)
            self._node_xy = (xy - low) / span * 2 - 1
        # Travel times are scaled by the slowest finite node-to-node time of the mine (empty and loaded, every
        # truck type), so 1 means "as far as it gets here".
        longest = 1.0
        for kind in mine.fleet_types():
            for loaded in (False, True):
                times = engine.router.travel_times_s(kind, loaded)
                finite = times[np.isfinite(times)]
                if finite.size:
                    longest = max(longest, float(finite.max()))
        self.time_scale_s = longest
        r = config.patch_radius
        grid = mine.grid
        padded_kind = np.pad(grid.kind, r, constant_values=-1)
        self._impassable = np.where(padded_kind == ROAD, 0.0, 1.0)
        terrain = np.zeros(grid.shape)
        for t, code in _TERRAIN_CODE.items():
            terrain[(grid.terrain == t) & grid.road] = code
        self._terrain = np.pad(terrain, r)
        self._site_index = {s: i for i, s in enumerate(self.sites)}
        self.prior = config.prior_features != "none" and not isinstance(engine, GridEngine)
        loader_symbols = {loader.symbol for loader in mine.loaders}
        self._is_loader = np.array([s in loader_symbols for s in self.sites])
        # sites are the loaders, then the dumps
        self._dump_material: list[str | None] = [None] * len(mine.loaders) + [d.material for d in mine.dumps]
        self._own_service: dict[int, np.ndarray] = {}
        self._names = self._feature_names()
        self.obs_size = len(self._names)
        self.state_size = len(self._state_names())

    # --- names -----------------------------------------------------------------------------------------
    def _feature_names(self) -> list[str]:
        place = ["node_x", "node_y"] if self.graph_layout else ["row", "col"]
        names = ["loaded", "material_ore", "material_waste", "max_speed", "payload", "fuel", "time_left",
                 "deciding", "planning_ahead", *place]
        names += [f"state_{s.name.lower()}" for s in _STATES]
        names += [f"terrain_{t.name.lower()}" for t in _TERRAINS]
        for s in self.sites:
            names += [f"travel_time_{s}", f"seen_{s}", f"queue_{s}", f"inbound_{s}", f"busy_{s}", f"wait_{s}"]
        names += ["target_travel_time", "target_queue"]
        r = self.config.patch_radius
        for channel in ("terrain", "impassable", "trucks") if not self.graph_layout else ():
            names += [f"patch_{channel}_{dr:+d}_{dc:+d}" for dr in range(-r, r + 1) for dc in range(-r, r + 1)]
        if self.prior:
            names += self.prior_feature_names()
        return names

    def prior_feature_names(self) -> list[str]:
        """Names of the heuristic cost features, in action order (NOOP, then site x route)."""
        k = self.config.k_routes
        return ["prior_noop"] + [f"prior_{s}_route{r}" for s in self.sites for r in range(k)]

    def obs_feature_names(self) -> list[str]:
        """Name of every entry of a truck's observation, in order."""
        return list(self._names)

    def _state_names(self) -> list[str]:
        names = ["time_left"]
        for i in range(len(self.engine.trucks)):
            place = ("node_x", "node_y") if self.graph_layout else ("row", "col")
            names += [f"truck_{i}_{f}" for f in ("loaded", "fuel", *place, "eta")]
            names += [f"truck_{i}_state_{s.name.lower()}" for s in _STATES]
        for s in self.sites:
            names += [f"site_{s}_{f}" for f in ("queue", "in_service", "inbound", "broken")]
        return names

    def state_feature_names(self) -> list[str]:
        """Name of every entry of the global state, in order."""
        return self._state_names()

    # --- pieces ----------------------------------------------------------------------------------------
    def travel_times(self, truck: Truck) -> np.ndarray:
        """Fastest travel time from the truck's position to every target site, seconds (inf if none)."""
        engine = self.engine
        if isinstance(engine, GridEngine):
            cell = truck.cell
            return np.array([engine.cell_times_to(truck, s)[cell] for s in self.sites])
        times = engine.node_times(truck, truck.loaded)
        if truck.node >= 0:
            return times[truck.node, self.site_nodes]
        if truck.spawn_segment is not None:
            return np.array([engine.travel_time_s(truck, s) for s in self.sites])
        if truck.hops and truck.hop_i < len(truck.hops):
            edge, _ = truck.hops[truck.hop_i]
            if truck.hop_times and truck.hop_times[0] <= engine.now and truck.lane_wait_since < 0:
                node = int(engine.graph.edge_to[edge])
                return times[node, self.site_nodes] + max(0.0, truck.hop_times[-1] - engine.now)
            return times[int(engine.graph.edge_from[edge]), self.site_nodes]
        return np.full(len(self.sites), math.inf)

    def _scaled_time(self, seconds: np.ndarray) -> np.ndarray:
        out = np.where(np.isfinite(seconds), np.minimum(seconds / self.time_scale_s, 1.0), 1.0)
        return 2.0 * out - 1.0

    def site_counts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(queue, in service, inbound, broken) of every target site."""
        engine = self.engine
        queue = np.array([len(engine.sites[s].queue) for s in self.sites], dtype=float)
        busy = np.array([engine.sites[s].busy for s in self.sites], dtype=float)
        broken = np.array([engine.sites[s].broken for s in self.sites], dtype=float)
        index = {s: i for i, s in enumerate(self.sites)}
        inbound = np.zeros(len(self.sites))
        for t in engine.trucks:
            if t.state in _TRAVEL and t.destination in index:
                inbound[index[t.destination]] += 1
        return queue, busy, inbound, broken

    def bay_free_times(self, queue: np.ndarray, busy: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per site: (arrival times of the trucks ahead, earliest free bay after the first k of them are served).

        The same first-come-first-served replay as the ``sptf`` dispatcher's wait estimate: trucks in service
        free their bay after half a nominal service on average, queued trucks go next, then inbound trucks in
        ETA order. A truck arriving at time ``a`` waits ``free[k] - a`` where ``k`` trucks ahead arrive before it.
        """
        engine = self.engine
        now = engine.now
        etas: list[list[float]] = [[] for _ in self.sites]
        index = self._site_index
        for t in engine.trucks:
            i = index.get(t.destination) if t.destination else None
            if i is not None and t.state in _TRAVEL:
                etas[i].append(t.eta_s)
        out = []
        for i, service in enumerate(self.service_s):
            ahead = np.concatenate([np.full(int(queue[i]), now), np.sort(np.asarray(etas[i], dtype=float))])
            out.append((ahead, bay_free_times(now, float(service), int(self.bays[i]), int(busy[i]), ahead)))
        return out

    def expected_waits(self, times: np.ndarray, queue: np.ndarray, busy: np.ndarray,
                       broken: np.ndarray, replay: list[tuple[np.ndarray, np.ndarray]] | None = None) -> np.ndarray:
        """Expected queueing time (s) of each truck at each site if it drove there now; inf at broken sites.

        ``replay``: ``bay_free_times(queue, busy)`` when already computed."""
        now = self.engine.now
        waits = np.zeros_like(times)
        for i, (ahead, earliest) in enumerate(replay if replay is not None else self.bay_free_times(queue, busy)):
            arrival = now + times[:, i]
            queued = int(queue[i])  # already waiting: ahead of this truck even if it is at the site now
            k = queued + np.searchsorted(ahead[queued:], arrival, side="left")
            waits[:, i] = np.maximum(0.0, earliest[k] - arrival)
        waits[:, broken.astype(bool)] = math.inf
        waits[~np.isfinite(times)] = math.inf
        return waits

    # --- observations ----------------------------------------------------------------------------------
    def observations(self, deciding: set[int], planning: set[int]) -> np.ndarray:
        """Every truck's observation, (n_trucks, obs_size) float32 in [-1, 1]."""
        engine = self.engine
        trucks = engine.trucks
        n, n_sites = len(trucks), len(self.sites)
        n_states, n_terrain = len(_STATES), len(_TERRAINS)
        out = np.full((n, self.obs_size), -1.0, dtype=np.float32)
        rows = np.arange(n)
        queue, busy, inbound, broken = self.site_counts()
        queue_f = np.minimum(queue / _QUEUE_SCALE, 1.0) * 2 - 1
        inbound_f = np.minimum(inbound / _QUEUE_SCALE, 1.0) * 2 - 1
        positions = np.array([engine.position(t) for t in trucks], dtype=np.int64).reshape(n, 2)
        pr, pc = positions[:, 0], positions[:, 1]
        kinds = [t.kind for t in trucks]
        out[:, 0] = [1.0 if t.loaded else -1.0 for t in trucks]
        out[:, 1] = [1.0 if t.material == "ore" else -1.0 for t in trucks]
        out[:, 2] = [1.0 if t.material == "waste" else -1.0 for t in trucks]
        out[:, 3] = [min(k.max_speed_kmh / _SPEED_SCALE_KMH, 1.0) * 2 - 1 for k in kinds]
        out[:, 4] = [min(k.payload_t / _PAYLOAD_SCALE_T, 1.0) * 2 - 1 for k in kinds]
        out[:, 5] = [t.fuel_l / k.fuel_tank_l * 2 - 1 for t, k in zip(trucks, kinds, strict=True)]
        out[:, 6] = max(0.0, engine.end_s - engine.now) / engine.end_s * 2 - 1
        out[list(deciding), 7] = 1.0
        out[list(planning), 8] = 1.0
        if self.graph_layout:
            out[:, 9:11] = self._node_xy[pr]
        else:
            out[:, 9] = pr / max(1, self.rows - 1) * 2 - 1
            out[:, 10] = pc / max(1, self.cols - 1) * 2 - 1
        j = 11
        out[rows, j + np.array([int(t.state) for t in trucks], dtype=np.int64)] = 1.0
        j += n_states
        grid = engine.mine.grid
        on_road = grid.road[pr, pc]
        terrain = grid.terrain[pr, pc].astype(np.int64)
        out[rows[on_road], j + terrain[on_road]] = 1.0
        j += n_terrain
        times = np.stack([self.travel_times(t) for t in trucks]) if n else np.zeros((0, n_sites))
        if self.graph_layout:
            seen = np.ones((n, n_sites), dtype=bool)
        else:
            seen = np.hypot(self.site_cells[None, :, 0] - pr[:, None],
                            self.site_cells[None, :, 1] - pc[:, None]) <= self.config.sensing_radius_cells
        busy_f = busy / self.bays * 2 - 1
        replay = self.bay_free_times(queue, busy)
        waits_s = self.expected_waits(times, queue, busy, broken, replay) if n else times
        waits = self._scaled_time(waits_s) if n else times
        if self.prior and n:
            costs = self.prior_costs(times, waits_s, replay, queue, broken, deciding, planning)
            out[:, self.obs_size - costs.shape[1]:] = encode_prior_cost(costs, self.config.prior_scale_s)
        block = out[:, j:j + 6 * n_sites].reshape(n, n_sites, 6)
        block[:, :, 0] = self._scaled_time(times)
        block[:, :, 1] = np.where(seen, 1.0, -1.0)
        block[:, :, 2] = np.where(seen, queue_f[None, :], -1.0)
        block[:, :, 3] = np.where(seen, inbound_f[None, :], -1.0)
        block[:, :, 4] = np.where(seen, busy_f[None, :], -1.0)
        block[:, :, 5] = np.where(seen, waits, -1.0)
        out[:, j:j + 6 * n_sites] = block.reshape(n, -1)
        j += 6 * n_sites
        site_index = self._site_index
        for i, truck in enumerate(trucks):
            target = site_index.get(truck.destination) if truck.destination else None
            if target is not None:
                if truck.state in _TRAVEL:
                    out[i, j] = self._scaled_time(times[i, target:target + 1])[0]
                if seen[i, target]:
                    out[i, j + 1] = queue_f[target]
        j += 2
        if self.graph_layout:
            np.clip(out, -1.0, 1.0, out=out)
            return out
        r = self.config.patch_radius
        side = 2 * r + 1
        offsets = np.arange(side)
        win_r = pr[:, None, None] + offsets[None, :, None]  # padded coordinates: cell (pr, pc) sits at +r
        win_c = pc[:, None, None] + offsets[None, None, :]
        patch = side * side
        out[:, j:j + patch] = self._terrain[win_r, win_c].reshape(n, patch)
        out[:, j + patch:j + 2 * patch] = (self._impassable[win_r, win_c] * 2 - 1).reshape(n, patch)
        occupancy = np.zeros((self.rows + 2 * r, self.cols + 2 * r))
        np.add.at(occupancy, (pr + r, pc + r), 1.0)
        others = occupancy[win_r, win_c]
        others[:, r, r] -= 1.0  # the truck itself
        out[:, j + 2 * patch:j + 3 * patch] = (np.minimum(others / 2.0, 1.0) * 2 - 1).reshape(n, patch)
        np.clip(out, -1.0, 1.0, out=out)
        return out

    # --- heuristic costs (the residual-Q prior) --------------------------------------------------------
    def own_service(self, truck: Truck) -> np.ndarray:
        """The truck's own nominal service time at every site (s): spot plus load time for its payload at a
        loader, the site's service time at a dump (as ``sptf`` counts it)."""
        out = self._own_service.get(truck.kind_index)
        if out is None:
            mine = self.engine.mine
            out = self.service_s.astype(float).copy()
            for i, s in enumerate(self.sites):
                loader = mine.site(s)
                if isinstance(loader, LoadingPoint):
                    out[i] = loader.spot_time_s + loader.load_time_s(truck.kind.payload_t)
            self._own_service[truck.kind_index] = out
        return out

    def _legal(self, loaded: bool, material: str | None, times: np.ndarray) -> np.ndarray:
        """Sites a truck in this load state may be sent to (as ``Engine.legal_sites``, fuel bays aside)."""
        kind = np.array([m is not None and m == material for m in self._dump_material]) if loaded else self._is_loader
        return kind & np.isfinite(times)

    def prior_costs(self, times: np.ndarray, waits: np.ndarray, replay: list[tuple[np.ndarray, np.ndarray]],
                    queue: np.ndarray, broken: np.ndarray, deciding: set[int], planning: set[int]) -> np.ndarray:
        """The ``sptf`` cost (s) of every truck's every action, (n_trucks, 1 + sites x k_routes); see
        ``EnvConfig.prior_features``.

        Deciding trucks get the cost of each route; planning trucks each route's cost from where they will
        be when their service ends (its remaining seconds counted in the travel); other trucks, who may only
        choose NOOP, the site's cost from where they are on every route.
        """
        engine = self.engine
        trucks = engine.trucks
        now = engine.now
        k = self.config.k_routes
        n, n_sites = times.shape
        broken_b = broken.astype(bool)
        cost = np.empty((n, 1 + n_sites * k))
        own_all = np.stack([self.own_service(t) for t in trucks])
        site_cost = np.where(broken_b[None, :], PRIOR_BROKEN_S + times, times + waits + own_all)
        loaded = np.array([t.loaded for t in trucks])
        material = np.array([t.material for t in trucks], dtype=object)
        dumps_of = np.array(self._dump_material, dtype=object)[None, :] == material[:, None]
        legal_all = np.where(loaded[:, None], dumps_of, self._is_loader[None, :]) & np.isfinite(times)
        site_cost[~legal_all] = math.inf
        cost[:, 1:] = np.repeat(site_cost, k, axis=1)
        for i in sorted(deciding | planning):
            truck = trucks[i]
            start = 0.0
            if i in planning:
                truck = engine.after_service(truck)
                start = max(0.0, trucks[i].free_at - now)
                travel0 = self.travel_times(truck) + start
            else:
                travel0 = times[i]
            own = self.own_service(truck)
            legal = self._legal(truck.loaded, truck.material, travel0)
            for s in range(n_sites):
                row = cost[i, 1 + s * k:1 + (s + 1) * k]
                row[:] = math.inf
                if not legal[s]:
                    continue
                options = engine.route_options(truck, self.sites[s], k)
                for r in range(min(k, len(options))):
                    travel = travel0[s] if r == 0 else max(float(travel0[s]), options[r][0] + start)
                    row[r] = (PRIOR_BROKEN_S + travel if broken_b[s]
                              else travel + self._wait(s, travel, queue, replay) + own[s])
        cost[:, 0] = 0.0
        for i in deciding:
            finite = cost[i, 1:][np.isfinite(cost[i, 1:])]
            if finite.size:
                cost[i, 0] = self.config.wait_s + float(finite.min())
        return cost

    def _wait(self, site: int, travel: float, queue: np.ndarray, replay: list[tuple[np.ndarray, np.ndarray]]) -> float:
        """Expected queueing time (s) at a site for a truck arriving in ``travel`` seconds (``expected_waits``
        for one truck)."""
        ahead, earliest = replay[site]
        arrival = self.engine.now + travel
        queued = int(queue[site])
        j = queued + int(np.searchsorted(ahead[queued:], arrival, side="left"))
        return max(0.0, float(earliest[j]) - arrival)

    def state(self) -> np.ndarray:
        """The global state for the mixer: every truck's features, every site's queues, time; float32."""
        engine = self.engine
        parts = [np.array([max(0.0, engine.end_s - engine.now) / engine.end_s * 2 - 1])]
        n_states = len(_STATES)
        for truck in engine.trucks:
            r0, c0 = engine.position(truck)
            eta = (truck.eta_s - engine.now) / self.time_scale_s if truck.state in _TRAVEL else 0.0
            features = np.full(5 + n_states, -1.0)
            if self.graph_layout:
                x, y = (float(v) for v in self._node_xy[r0])
            else:
                x, y = r0 / max(1, self.rows - 1) * 2 - 1, c0 / max(1, self.cols - 1) * 2 - 1
            features[:5] = (1.0 if truck.loaded else -1.0, truck.fuel_l / truck.kind.fuel_tank_l * 2 - 1,
                            x, y, min(max(eta, 0.0), 1.0) * 2 - 1)
            features[5 + int(truck.state)] = 1.0
            parts.append(features)
        queue, busy, inbound, broken = self.site_counts()
        bays = np.array([engine.sites[s].site.bays for s in self.sites], dtype=float)
        sites = np.stack([np.minimum(queue / _QUEUE_SCALE, 1.0) * 2 - 1, busy / bays * 2 - 1,
                          np.minimum(inbound / _QUEUE_SCALE, 1.0) * 2 - 1, broken * 2 - 1], axis=1)
        parts.append(sites.ravel())
        return np.clip(np.concatenate(parts), -1.0, 1.0).astype(np.float32)
