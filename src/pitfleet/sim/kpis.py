"""Key performance indicators of a shift, as a typed result that serialises to JSON.

Key names are documented in docs/guide/simulation.md; they are stable (reports and result files use them).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

import numpy as np

from pitfleet.mine.physics import CO2_KG_PER_L
from pitfleet.sim.engine import Engine
from pitfleet.sim.state import TruckState


@dataclass(frozen=True)
class KPI:
    """One number of a shift's result: its key, what it means, its unit and how it is printed.

    Attributes:
        name: the attribute of :class:`ShiftResult` and the JSON key; ``a.b`` is entry ``b`` of the dict ``a``
            (``cycle_min.queue``).
        label: what it measures, in a few words.
        unit: the unit as the ``simulate`` table prints it (empty for a count).
        fmt: the format spec of its value (``format(value, fmt)``), e.g. ``",.0f"`` or ``".1%"``.
        table: printed in the ``pitfleet simulate`` table.
        row: copied into every ``pitfleet evaluate`` row (under ``name``).
    """

    name: str
    label: str
    unit: str
    fmt: str
    table: bool = True
    row: bool = True

    def value(self, result: ShiftResult) -> Any:
        """This KPI's value in ``result``."""
        name, _, part = self.name.partition(".")
        value = getattr(result, name)
        return value[part] if part else value

    def text(self, result: ShiftResult) -> str:
        """This KPI's value in ``result``, formatted (``nan`` where it is undefined, e.g. per cycle of none)."""
        return format(self.value(result), self.fmt)


CYCLE_PARTS = ("queue", "spot", "load", "haul", "dump", "return")
"""the parts of a haul cycle in :attr:`ShiftResult.cycle_min`, in order"""


@dataclass(frozen=True)
class ShiftResult:
    """KPIs of one simulated shift. Times in minutes unless the name says otherwise.

    :attr:`KPIS` lists the KPIs that the ``simulate`` table prints and the ``evaluate`` rows carry, in order.
    """

    KPIS: ClassVar[tuple[KPI, ...]] = (
        KPI("tons_delivered", "tonnes dumped", "t", ",.0f"),
        KPI("ore_tons", "ore tonnes dumped", "t", ",.0f"),
        KPI("waste_tons", "waste tonnes dumped", "t", ",.0f"),
        KPI("cycles", "completed haul cycles", "loads dumped", ""),
        KPI("wait_load_min", "queueing at loaders", "truck-min queued at loaders", ",.1f"),
        KPI("wait_dump_min", "queueing at dumps", "truck-min queued at dumps", ",.1f"),
        KPI("wait_fuel_min", "queueing at fuel bays", "truck-min queued at fuel bays", ",.1f"),
        KPI("wait_congestion_min", "delays on roads", "truck-min delayed on roads", ",.1f"),
        KPI("wait_total_min", "all waiting", "truck-min", ",.1f", table=False),
        KPI("wait_min_per_cycle", "waiting per cycle", "min", ".2f"),
        *(KPI(f"cycle_min.{part}", f"{part} time per cycle", "min per cycle", ".2f", row=False)
          for part in CYCLE_PARTS),
        KPI("truck_utilisation", "productive share of truck time", "of truck time", ".1%"),
        KPI("truck_availability", "share of truck time not broken down", "of truck time", ".1%"),
        KPI("match_factor_static", "match factor from nominal figures", "trucks x load time / (loaders x cycle)",
            ".2f"),
        KPI("match_factor_observed", "match factor from the shift", "same, from the shift", ".2f"),
        KPI("fuel_l", "fuel burnt", "L", ",.0f"),
        KPI("litres_per_ton", "fuel per tonne", "L/t", ".3f"),
        KPI("co2_kg_per_ton", "CO2 per tonne", "kg/t", ".3f"),
        KPI("distance_km", "distance driven by the fleet", "km", ",.1f"),
        KPI("truck_breakdowns", "truck breakdowns", "", ""),
        KPI("shovel_breakdowns", "shovel breakdowns", "", ""),
        KPI("road_closures", "road closures", "", ""),
        KPI("refuels", "refuels", "", ""),
        KPI("deadlocks_resolved", "deadlocks broken", "", ""),
    )

    mine: str
    policy: str
    seed: int
    hours: float
    trucks: int
    tons_delivered: float
    ore_tons: float
    waste_tons: float
    cycles: int
    """completed haul cycles (loads dumped)"""
    loads_by_site: dict[str, int]
    dumps_by_site: dict[str, int]
    arrivals_by_site: dict[str, int]
    """every arrival at a site, counted as in the paper"""
    wait_load_min: float
    wait_dump_min: float
    wait_fuel_min: float
    wait_congestion_min: float
    wait_total_min: float
    wait_min_per_cycle: float
    cycle_min: dict[str, float]
    """minutes per completed cycle: queue, spot, load, haul, dump, return (the shift's time in each part over the
    completed cycles, so it includes the time of cycles still under way when the shift ends)"""
    truck_utilisation: float
    """share of truck time spent driving (less congestion delay), spotting, loading or dumping"""
    truck_availability: float
    """share of truck time not broken down"""
    shovel_utilisation: dict[str, float]
    shovel_idle_min: dict[str, float]
    match_factor_static: float
    match_factor_observed: float
    fuel_l: float
    litres_per_ton: float
    co2_kg_per_ton: float
    distance_km: float
    truck_breakdowns: int
    shovel_breakdowns: int
    road_closures: int
    refuels: int
    ran_dry: int
    deadlocks_resolved: int
    events: int
    extra: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Plain dict of every KPI (JSON-ready)."""
        return asdict(self)

    def to_json(self) -> str:
        """JSON text of every KPI, NaN written as null."""
        return json.dumps(_clean(self.to_dict()), indent=2, sort_keys=False)

    def kpi_rows(self) -> list[tuple[str, str, str]]:
        """(key, value text, unit) of every KPI the ``simulate`` table prints, in :attr:`KPIS` order."""
        return [(kpi.name, kpi.text(self), kpi.unit) for kpi in self.KPIS if kpi.table]

    def row_values(self) -> dict[str, Any]:
        """Key -> value of every KPI an ``evaluate`` row carries, NaN as None (JSON-ready)."""
        return {kpi.name: _clean(kpi.value(self)) for kpi in self.KPIS if kpi.row}


def _clean(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    return value


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else float("nan")


def static_match_factor(engine: Engine) -> float:
    """Match factor from nominal figures: trucks x loading time / (loaders x truck cycle time).

    Loading time is spot plus load at each loader; the cycle adds the fastest loaded haul to the nearest dump of
    the loader's material, the dump time and the empty return, averaged over loaders and the fleet's trucks.
    """
    mine = engine.mine
    loading, cycle = [], []
    for truck in engine.trucks:
        loaded_times = engine.router.travel_times_s(truck.kind, True)
        empty_times = engine.router.travel_times_s(truck.kind, False)
        for loader in mine.loaders:
            a = engine.sites[loader.symbol].node
            best = math.inf
            for dump in mine.dumps:
                if dump.material != loader.material:
                    continue
                b = engine.sites[dump.symbol].node
                best = min(best, loaded_times[a, b] + dump.dump_time_s + empty_times[b, a])
            load = loader.spot_time_s + loader.load_time_s(truck.kind.payload_t)
            loading.append(load)
            cycle.append(load + best)
    return _ratio(len(engine.trucks) * float(np.mean(loading)), len(mine.loaders) * float(np.mean(cycle)))


def shift_result(engine: Engine, policy: str) -> ShiftResult:
    """Compute the KPIs of a finished (or stopped) shift."""
    mine = engine.mine
    trucks = engine.trucks
    seconds = np.sum([t.time_in_state for t in trucks], axis=0)  # (n_states,)
    minutes = seconds / 60.0
    congestion_s = sum(t.congestion_s for t in trucks)
    dumps = {d.symbol: engine.sites[d.symbol].services for d in mine.dumps}
    loads = {s.symbol: engine.sites[s.symbol].services for s in mine.loaders}
    arrivals = {symbol: q.arrivals for symbol, q in engine.sites.items()}
    ore = sum(engine.sites[d.symbol].tons for d in mine.dumps if d.material == "ore")
    waste = sum(engine.sites[d.symbol].tons for d in mine.dumps if d.material == "waste")
    tons = ore + waste
    cycles = sum(dumps.values())
    state = TruckState
    wait_load = minutes[state.QUEUE_LOAD]
    wait_dump = minutes[state.QUEUE_DUMP]
    wait_fuel = minutes[state.QUEUE_FUEL]
    wait_congestion = congestion_s / 60.0
    wait_total = wait_load + wait_dump + wait_fuel + wait_congestion
    cycle_parts = {
        "queue": wait_load + wait_dump,
        "spot": minutes[state.SPOT],
        "load": minutes[state.LOAD],
        "haul": minutes[state.TRAVEL_LOADED],
        "dump": minutes[state.DUMP],
        "return": minutes[state.TRAVEL_EMPTY],
    }
    total_s = len(trucks) * engine.end_s
    productive = (seconds[state.TRAVEL_EMPTY] + seconds[state.TRAVEL_LOADED] - congestion_s + seconds[state.SPOT]
                  + seconds[state.LOAD] + seconds[state.DUMP])
    shovel_util, shovel_idle = {}, {}
    for loader in mine.loaders:
        queue = engine.sites[loader.symbol]
        busy = min(queue.busy_s, engine.end_s)
        shovel_util[loader.symbol] = busy / engine.end_s
        shovel_idle[loader.symbol] = max(0.0, engine.end_s - busy - queue.broken_s) / 60.0
    n_loads = sum(loads.values())
    observed_loading = _ratio(seconds[state.SPOT] + seconds[state.LOAD], n_loads)
    cycle_states = [state.TRAVEL_EMPTY, state.QUEUE_LOAD, state.SPOT, state.LOAD, state.TRAVEL_LOADED,
                    state.QUEUE_DUMP, state.DUMP]
    observed_cycle = _ratio(float(sum(seconds[s] for s in cycle_states)), cycles)
    fuel = sum(t.fuel_used_l for t in trucks)
    return ShiftResult(
        mine=mine.name,
        policy=policy,
        seed=engine.config.seed,
        hours=engine.config.hours,
        trucks=len(trucks),
        tons_delivered=tons,
        ore_tons=ore,
        waste_tons=waste,
        cycles=cycles,
        loads_by_site=loads,
        dumps_by_site=dumps,
        arrivals_by_site=arrivals,
        wait_load_min=float(wait_load),
        wait_dump_min=float(wait_dump),
        wait_fuel_min=float(wait_fuel),
        wait_congestion_min=float(wait_congestion),
        wait_total_min=float(wait_total),
        wait_min_per_cycle=float(_ratio(wait_total, cycles)),
        cycle_min={k: float(_ratio(v, cycles)) for k, v in cycle_parts.items()},
        truck_utilisation=float(productive / total_s),
        truck_availability=float(1.0 - seconds[state.BROKEN] / total_s),
        shovel_utilisation=shovel_util,
        shovel_idle_min=shovel_idle,
        match_factor_static=static_match_factor(engine),
        match_factor_observed=float(_ratio(len(trucks) * observed_loading, len(mine.loaders) * observed_cycle)),
        fuel_l=float(fuel),
        litres_per_ton=float(_ratio(fuel, tons)),
        co2_kg_per_ton=float(_ratio(fuel * CO2_KG_PER_L, tons)),
        distance_km=float(sum(t.distance_m for t in trucks) / 1000.0),
        truck_breakdowns=sum(t.breakdowns for t in trucks),
        shovel_breakdowns=sum(q.breakdowns for q in engine.sites.values()),
        road_closures=engine.closures,
        refuels=engine.refuels,
        ran_dry=sum(t.ran_dry for t in trucks),
        deadlocks_resolved=engine.deadlocks_resolved,
        events=engine.events_processed,
    )
