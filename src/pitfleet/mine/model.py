"""The Mine: grid, sites, truck types, fleet and random-event parameters, as plain data."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from pitfleet.errors import MineError
from pitfleet.mine.grid import Grid
from pitfleet.mine.network import RoadNetwork
from pitfleet.mine.sites import Depot, DumpPoint, FuelBay, LoadingPoint, Site
from pitfleet.mine.trucks import FleetEntry, TruckType, rescale_fleet


@dataclass(frozen=True)
class Events:
    """Random-event parameters; the simulator draws them from seeded generators. Zero turns an event off.

    Attributes:
        truck_mtbf_h: mean operating hours between breakdowns of one truck.
        truck_mttr_h: mean hours to repair a truck.
        shovel_mtbf_h: mean operating hours between breakdowns of one shovel.
        shovel_mttr_h: mean hours to repair a shovel.
        closure_rate_per_h: road closures per hour over the whole mine.
        closure_duration_min: mean minutes a closed road stays closed.
        service_time_cv: coefficient of variation of loading, dumping and spotting times (0 = deterministic).
    """

    truck_mtbf_h: float = 0.0
    truck_mttr_h: float = 0.0
    shovel_mtbf_h: float = 0.0
    shovel_mttr_h: float = 0.0
    closure_rate_per_h: float = 0.0
    closure_duration_min: float = 0.0
    service_time_cv: float = 0.1


@dataclass(frozen=True, eq=True)
class Mine:
    """Everything pitfleet knows about a mine. Build one with ``load_mine`` or ``preset``; check with ``validate``.

    Attributes:
        name: a readable name.
        grid: the cell layers.
        loaders: loading points (shovels).
        dumps: dump points.
        fuel_bays: fuel stations.
        depot: the parking area, or None.
        truck_types: the truck classes the fleet uses (and possibly more).
        fleet: how many trucks of each type.
        events: random-event parameters.
        description: free text.
        network: the road graph of a graph mine (``grid`` is then a placeholder, see ``mine.network``); None
            for a grid mine.
        shift_hours: the mine's default shift length, hours (None: the command's default).
    """

    name: str
    grid: Grid
    loaders: tuple[LoadingPoint, ...]
    dumps: tuple[DumpPoint, ...]
    fuel_bays: tuple[FuelBay, ...] = ()
    depot: Depot | None = None
    truck_types: tuple[TruckType, ...] = ()
    fleet: tuple[FleetEntry, ...] = ()
    events: Events = field(default_factory=Events)
    description: str = ""
    network: RoadNetwork | None = None
    shift_hours: float | None = None

    @property
    def is_graph(self) -> bool:
        """Whether the mine is a road graph (graph or matrix form) rather than a grid."""
        return self.network is not None

    def require_grid(self, feature: str, fix: str = "use a mine with a [map] section, or leave this feature out"
                     ) -> None:
        """Refuse a grid-only feature on a graph mine.

        Raises:
            MineError: naming the feature, when the mine is a road graph.
        """
        if self.network is not None:
            raise MineError(feature, f"needs a grid mine; {self.name} is a road graph ({self.network.form} form)", fix)

    @property
    def sites(self) -> tuple[Site, ...]:
        """All sites: loaders, dumps, fuel bays, then the depot."""
        return (*self.loaders, *self.dumps, *self.fuel_bays, *((self.depot,) if self.depot else ()))

    def site(self, symbol: str) -> Site:
        """The site marked ``symbol`` on the map."""
        for site in self.sites:
            if site.symbol == symbol:
                return site
        raise KeyError(f"no site with symbol {symbol!r}; sites are {[s.symbol for s in self.sites]}")

    def truck_type(self, name: str) -> TruckType:
        """The truck type called ``name``."""
        for truck in self.truck_types:
            if truck.name == name:
                return truck
        raise KeyError(f"no truck type {name!r}; types are {[t.name for t in self.truck_types]}")

    @property
    def n_trucks(self) -> int:
        """Trucks in the fleet."""
        return sum(entry.count for entry in self.fleet)

    def fleet_types(self) -> list[TruckType]:
        """The truck type of each truck, truck_0 first."""
        out = []
        for entry in self.fleet:
            out.extend([self.truck_type(entry.truck_type)] * entry.count)
        return out

    def used_truck_types(self) -> list[TruckType]:
        """Truck types that have at least one truck in the fleet, in fleet order."""
        return [self.truck_type(entry.truck_type) for entry in self.fleet if entry.count > 0]

    def with_fleet_size(self, n_trucks: int) -> Mine:
        """A copy whose fleet is rescaled to ``n_trucks`` keeping the mix of truck types."""
        return replace(self, fleet=rescale_fleet(self.fleet, n_trucks))
