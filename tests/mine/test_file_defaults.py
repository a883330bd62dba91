"""A mine file leaves out what the model defaults: the reader takes each default from its dataclass."""

from __future__ import annotations

import dataclasses

import pytest

from pitfleet.mine import loads_mine
from pitfleet.mine.model import Events
from pitfleet.mine.sites import DumpPoint, FuelBay, LoadingPoint
from pitfleet.mine.trucks import TruckType

from .test_file_errors import TINY

OMITTED = {
    LoadingPoint: ("bays", "spot_time_s"),  # loader W gives neither
    DumpPoint: ("dump_time_s",),  # neither dump gives it
    FuelBay: ("bays", "setup_time_s"),
    TruckType: ("efficiency", "bsfc_g_per_kwh", "refuel_threshold_pct"),  # retarder_kw 0 means 1.5 x power
    Events: ("shovel_mtbf_h", "shovel_mttr_h", "service_time_cv"),
}


def _default(cls: type, name: str):
    return next(item.default for item in dataclasses.fields(cls) if item.name == name)


def _values(mine, cls: type, name: str) -> list:
    objects = {LoadingPoint: [mine.loaders[1]], DumpPoint: list(mine.dumps), FuelBay: list(mine.fuel_bays),
               TruckType: list(mine.truck_types), Events: [mine.events]}[cls]
    return [getattr(obj, name) for obj in objects]


@pytest.mark.parametrize(("cls", "name"), [(cls, name) for cls, names in OMITTED.items() for name in names])
def test_an_omitted_field_gets_the_dataclass_default(cls: type, name: str) -> None:
    mine = loads_mine(TINY)
    assert _values(mine, cls, name) == [_default(cls, name)] * len(_values(mine, cls, name))


@pytest.mark.parametrize(("cls", "name", "value"), [
    (LoadingPoint, "spot_time_s", 45.0), (DumpPoint, "dump_time_s", 75.0), (FuelBay, "setup_time_s", 90.0),
    (TruckType, "bsfc_g_per_kwh", 200.0), (Events, "service_time_cv", 0.2),
])
def test_the_reader_has_no_copy_of_a_default(monkeypatch: pytest.MonkeyPatch, cls: type, name: str,
                                             value: float) -> None:
    """Changing the dataclass's default changes what the reader fills in: the default is written once."""
    item = next(item for item in dataclasses.fields(cls) if item.name == name)
    monkeypatch.setattr(item, "default", value)
    assert set(_values(loads_mine(TINY), cls, name)) == {value}
