"""OpenMines interoperability: the import of both configs field by field, a hand-computable mine, the errors,
the export and the round trip. No test needs ``openmines`` installed."""

from __future__ import annotations

import copy
import json
from dataclasses import replace
from pathlib import Path

import pytest

from pitfleet.dispatch import make_dispatcher
from pitfleet.errors import MineError
from pitfleet.mine import Events, Router, dumps_mine, loads_mine, preset
from pitfleet.mine.openmines import export_openmines, import_openmines, load_openmines
from pitfleet.sim import SimConfig, simulate

DATA = Path(__file__).resolve().parent / "data" / "openmines"
NORTH = json.loads((DATA / "north_pit_mine_short.json").read_text(encoding="utf-8"))
RIDGE = json.loads((DATA / "ridge_quarry.json").read_text(encoding="utf-8"))


def length_m(mine, a: str, b: str) -> float:
    """The directed edge length from site ``a`` to site ``b`` (by name)."""
    names = [n.name for n in mine.network.nodes]
    for edge in mine.network.edges:
        if names[edge.a] == a and names[edge.b] == b:
            return edge.length_m
    raise KeyError((a, b))


def test_the_north_pit_config_imports_field_by_field():
    mine, notes = import_openmines(NORTH)
    assert mine.name == "NorthOpenPitMine" and mine.network.form == "matrix"
    assert mine.depot.name == "North Open-pit Mine Charging Station"
    assert [t.name for t in mine.truck_types] == ["Fuel Card", "Electric Card", "Truck"]
    assert [(e.truck_type, e.count) for e in mine.fleet] == [("Fuel Card", 1), ("Electric Card", 1), ("Truck", 1)]
    assert [t.payload_t for t in mine.truck_types] == [30.0, 120.0, 50.0]
    assert [(t.empty_speed_kmh, t.loaded_speed_kmh) for t in mine.truck_types] == [(25, 25), (10, 10), (25, 25)]
    assert [lp.name for lp in mine.loaders] == [f"North Open-pit Mine Load Site {i}" for i in (1, 2, 3)]
    assert [lp.bays for lp in mine.loaders] == [2, 1, 1]
    # tons per cycle over the cycle time (minutes): 0.5 t/min = 30 t/h; 10 t per 3 min = 200 t/h
    assert [lp.dig_rate_tph for lp in mine.loaders] == pytest.approx([30.0, 30.0, 200.0])
    assert all(lp.spot_time_s == 0 for lp in mine.loaders)
    assert [(d.bays, d.dump_time_s) for d in mine.dumps] == [(2, 60.0), (2, 60.0), (2, 60.0)]
    assert mine.shift_hours == 2.0
    assert mine.fuel_bays == () and all(t.idle_burn_lph == 0 for t in mine.truck_types)
    road = NORTH["road"]
    for i, lp in enumerate(mine.loaders):
        assert length_m(mine, mine.depot.name, lp.name) == road["charging_to_load_road_matrix"][i] * 1000
        for j, d in enumerate(mine.dumps):
            assert length_m(mine, lp.name, d.name) == road["l2d_road_matrix"][i][j] * 1000
            assert length_m(mine, d.name, lp.name) == road["d2l_road_matrix"][i][j] * 1000
    assert len(mine.network.edges) == 3 + 2 * 9
    # no road_event_params: OpenMines' defaults (1/120 per minute per road, 60 min), one rate per road pair
    assert mine.events.closure_rate_per_h == pytest.approx(60 / 120 * 12)
    assert mine.events.closure_duration_min == 60.0
    assert any("no fuel model" in n for n in notes) and any("[load][dump]" in n for n in notes)
    assert any("sim_time 120 min" in n for n in notes)


def test_the_ridge_quarry_config_reads_both_matrices_load_by_dump():
    mine, _ = import_openmines(RIDGE)
    assert (len(mine.loaders), len(mine.dumps), mine.n_trucks) == (3, 2, 24)
    assert [t.payload_t for t in mine.truck_types] == [90.0, 45.0]
    assert [t.empty_speed_kmh for t in mine.truck_types] == [28.0, 32.0]
    assert [lp.bays for lp in mine.loaders] == [2, 1, 3]
    assert [lp.dig_rate_tph for lp in mine.loaders] == pytest.approx([180.0, 180.0, 120.0])
    assert [d.bays for d in mine.dumps] == [2, 3]
    # 3 x 2 matrices, both [load][dump]: d2l[0][1] = 6.4 km is Stockpile -> Bench1, not Bench2 -> Crusher
    assert length_m(mine, "RidgeQuarry-Stockpile", "RidgeQuarry-Bench1") == 6400.0
    assert length_m(mine, "RidgeQuarry-Bench1", "RidgeQuarry-Stockpile") == 7900.0
    assert length_m(mine, "RidgeQuarry-Crusher", "RidgeQuarry-Bench2") == 6600.0
    assert length_m(mine, "RidgeQuarry-Depot", "RidgeQuarry-Bench3") == 3800.0
    assert mine.shift_hours == 8.0
    assert mine.events.closure_rate_per_h == pytest.approx(0.01 * 60 * (3 + 6))
    assert mine.events.closure_duration_min == 40.0
    assert import_openmines(RIDGE, repairs="off")[0].events.closure_rate_per_h == 0


def test_an_imported_mine_saves_and_loads_unchanged():
    for config in (NORTH, RIDGE):
        mine, _ = import_openmines(config)
        assert loads_mine(dumps_mine(mine)) == mine


def hand_config() -> dict:
    """One truck (50 t, 30 km/h), one shovel (5 t a minute), one dumper (1 minute), known distances."""
    return {
        "mine": {"name": "Hand"},
        "charging_site": {"name": "Depot", "position": [0, 0],
                          "trucks": [{"type": "T", "count": 1, "capacity": 50, "speed": 30}]},
        "load_sites": [{"name": "Load", "position": [0, 1],
                        "shovels": [{"name": "S", "tons": 5, "cycle_time": 1, "position_offset": [0, 0]}],
                        "parkinglot": {"name": "LP", "position_offset": [0, 0]}}],
        "dump_sites": [{"name": "Dump", "position": [1, 1],
                        "dumpers": [{"count": 1, "cycle_time": 1, "position_offset": [0, 0]}],
                        "parkinglot": {"name": "DP", "position_offset": [0, 0]}}],
        "road": {"l2d_road_matrix": [[3.0]], "d2l_road_matrix": [[3.0]], "charging_to_load_road_matrix": [1.0]},
        "sim_time": 120,
    }


def test_a_hand_computable_mine_gives_the_hand_cycle_count():
    """Depot to load 1 km at 30 km/h: 2 min; loading 50 t at 5 t/min: 10 min; haul 3 km: 6 min; dump 1 min;
    back 6 min. Dumps end at 19, 42, 65, 88 and 111 min (a 23-minute cycle); the next would end at 134 > 120.
    So 5 loads, 250 t."""
    mine, _ = import_openmines(hand_config(), repairs="off")
    mine = replace(mine, events=Events(service_time_cv=0.0))  # OpenMines' breakdowns aside: a calculation
    result = simulate(mine, make_dispatcher("greedy"), SimConfig(hours=mine.shift_hours, seed=0))
    assert mine.shift_hours == 2.0
    assert result.cycles == 5 and result.tons_delivered == 250.0


@pytest.mark.parametrize(("edit", "field"), [
    (lambda c: c.update(extra=1), "extra"),
    (lambda c: c["road"].update(l2d_road_matrix=[[1.0, 2.0]]), "road.l2d_road_matrix[0]"),
    (lambda c: c["road"].update(d2l_road_matrix=[[3.0], [4.0]]), "road.d2l_road_matrix"),
    (lambda c: c["road"].update(d2l_road_matrix=[[-3.0]]), "road.d2l_road_matrix[0][0]"),
    (lambda c: c["road"].update(l2d_road_matrix=[[0.0]]), "road.l2d_road_matrix[0][0]"),
    (lambda c: c["road"].update(charging_to_load_road_matrix=[1.0, 2.0]), "road.charging_to_load_road_matrix"),
    (lambda c: c["road"].update(l2d_road_matrix="far"), "road.l2d_road_matrix"),
    (lambda c: c["charging_site"]["trucks"][0].update(capacity=0), "charging_site.trucks[0].capacity"),
    (lambda c: c["charging_site"]["trucks"][0].update(count=0), "charging_site.trucks[0].count"),
    (lambda c: c["charging_site"]["trucks"][0].update(speed=-5), "charging_site.trucks[0].speed"),
    (lambda c: c["charging_site"]["trucks"][0].update(colour="red"), "charging_site.trucks[0].colour"),
    (lambda c: c["load_sites"][0]["shovels"][0].update(tons="lots"), "load_sites[0].shovels[0].tons"),
    (lambda c: c["load_sites"][0].update(shovels=[]), "load_sites[0].shovels"),
    (lambda c: c["road"].update(road_event_params={"lambda_repair": -1}), "road.road_event_params.lambda_repair"),
    (lambda c: c.update(sim_time=0), "sim_time"),
    (lambda c: c.pop("road"), "road"),
    (lambda c: c["dump_sites"].append({**copy.deepcopy(c["dump_sites"][0]), "name": "Dump 2"}),
     "road.l2d_road_matrix[0]"),
    (lambda c: c["dump_sites"].append(copy.deepcopy(c["dump_sites"][0])), "dump_sites"),
])
def test_config_mistakes_are_one_line_errors_naming_the_key(edit, field):
    config = hand_config()
    edit(config)
    with pytest.raises(MineError) as info:
        import_openmines(config)
    assert info.value.field == field, str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(("edit", "field", "said"), [
    (lambda c: c["road"].update(l2d_road_matrix=[[1e300]]), "road.l2d_road_matrix[0][0]",
     "between 0.001 and 200 km, got 1e+300; give the road length in km"),
    (lambda c: c.update(sim_time=1e12), "sim_time", "between 0.6 and 10080 min"),
    (lambda c: c["road"].update(road_event_params={"lambda_repair": 1e9}), "road.road_event_params.lambda_repair",
     "per minute per road"),
    (lambda c: c["charging_site"]["trucks"][0].update(count=10**9), "charging_site.trucks[].count", "limit of 2000"),
])
def test_range_errors_speak_the_configs_own_units(edit, field, said):
    config = hand_config()
    edit(config)
    with pytest.raises(MineError) as info:
        import_openmines(config)
    assert info.value.field == field and said in str(info.value), str(info.value)


def test_a_config_that_is_not_an_object_names_the_top_level():
    with pytest.raises(MineError, match="top level: expected a JSON object, got list"):
        import_openmines([1, 2])


def test_a_file_that_is_not_json_is_one_line(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text("{ not json", encoding="utf-8")
    with pytest.raises(MineError, match=r"^bad\.json: is not valid JSON"):
        load_openmines(path)
    with pytest.raises(MineError, match="no such file"):
        load_openmines(tmp_path / "missing.json")


def test_import_export_import_is_identity_on_what_the_format_holds():
    for config in (NORTH, RIDGE):
        first, _ = import_openmines(config)
        exported, _ = export_openmines(first)
        for key in ("l2d_road_matrix", "d2l_road_matrix"):
            for row, expected in zip(exported["road"][key], config["road"][key], strict=True):
                assert row == pytest.approx(expected), key
        assert exported["road"]["charging_to_load_road_matrix"] == pytest.approx(
            config["road"]["charging_to_load_road_matrix"])
        again, _ = import_openmines(json.loads(json.dumps(exported)))
        assert [(e.a, e.b) for e in again.network.edges] == [(e.a, e.b) for e in first.network.edges]
        assert [e.length_m for e in again.network.edges] == pytest.approx([e.length_m for e in first.network.edges])
        assert (len(again.loaders), len(again.dumps)) == (len(first.loaders), len(first.dumps))
        assert [(e.truck_type, e.count) for e in again.fleet] == [(e.truck_type, e.count) for e in first.fleet]
        assert [lp.bays for lp in again.loaders] == [lp.bays for lp in first.loaders]
        assert [lp.dig_rate_tph for lp in again.loaders] == pytest.approx([lp.dig_rate_tph for lp in first.loaders])
        assert [d.bays for d in again.dumps] == [d.bays for d in first.dumps]
        assert again.events.closure_rate_per_h == pytest.approx(first.events.closure_rate_per_h)
        assert again.shift_hours == first.shift_hours


def test_a_grid_preset_exports_as_a_config_the_importer_takes():
    mine = preset("simple", 1)
    config, notes = export_openmines(mine)
    assert len(config["road"]["l2d_road_matrix"]) == len(mine.loaders)
    assert all(len(row) == len(mine.dumps) for row in config["road"]["d2l_road_matrix"])
    assert sum(t["count"] for t in config["charging_site"]["trucks"]) == mine.n_trucks
    # the distances are the fastest routes' lengths
    router = Router(mine)
    truck = mine.used_truck_types()[0]
    route = router.shortest_route(mine.loaders[0].symbol, mine.dumps[0].symbol, truck, True)
    assert config["road"]["l2d_road_matrix"][0][0] == pytest.approx(route.length_m / 1000, rel=1e-6)
    imported, _ = import_openmines(config)
    assert (len(imported.loaders), len(imported.dumps), imported.n_trucks) == (len(mine.loaders), len(mine.dumps),
                                                                             mine.n_trucks)
    assert any("mean speed" in n for n in notes)


def test_imported_mines_run_every_shift_to_the_end():
    for config in (NORTH, RIDGE):
        mine, _ = import_openmines(config)
        result = simulate(mine, make_dispatcher("sptf"), SimConfig(hours=mine.shift_hours, seed=1))
        assert result.tons_delivered > 0


def import_error(edit) -> MineError:
    config = hand_config()
    edit(config)
    with pytest.raises(MineError) as info:
        import_openmines(config)
    return info.value


def test_a_repair_of_zero_minutes_names_the_json_field_and_offers_no_zero():
    err = import_error(lambda c: c["road"].update(road_event_params={"lambda_repair": 0.01, "mu_repair_duration": 0}))
    assert err.field == "road.road_event_params.mu_repair_duration", str(err)
    assert "between 1 and 1440 min, got 0" in str(err) and "0 (off)" not in str(err)
    err = import_error(lambda c: c["road"].update(road_event_params={"lambda_repair": 0.01,
                                                                     "mu_repair_duration": 1e6}))
    assert err.field == "road.road_event_params.mu_repair_duration" and "0 (off)" not in str(err), str(err)
    assert "--repairs off" in err.fix


def test_a_repair_rate_states_only_its_real_bound_in_readable_figures():
    """Two roads (depot-load, load-dump): 10 closures an hour at most is 10 / 60 / 2 = 0.0833333 per minute per
    road; a rate under the low end is imported as no closures, so it is no bound."""
    err = import_error(lambda c: c["road"].update(road_event_params={"lambda_repair": 1000}))
    assert err.field == "road.road_event_params.lambda_repair"
    assert "must be at most 0.0833 per minute per road" in str(err) and "between" not in str(err), str(err)
    mine, _ = import_openmines({**hand_config(), "road": {**hand_config()["road"],
                                                               "road_event_params": {"lambda_repair": 0.0833}}})
    assert mine.events.closure_rate_per_h == pytest.approx(0.0833 * 120)


@pytest.mark.parametrize(("edit", "field", "said"), [
    (lambda c: c["load_sites"][0]["shovels"][0].update(tons=1e6), "load_sites[0].shovels[0].tons",
     "give between 0.0167 and 333 t for a cycle_time of 1 min"),
    (lambda c: c["load_sites"][0]["shovels"][0].update(cycle_time=1e6), "load_sites[0].shovels[0].cycle_time",
     "must be between 0.0167 and 10 min, got 1e+06"),
    (lambda c: c["dump_sites"][0]["dumpers"][0].update(cycle_time=1e6), "dump_sites[0].dumpers[0].cycle_time",
     "must be between 0.0167 and 10 min, got 1e+06"),
])
def test_shovel_and_dumper_limits_name_the_field_in_the_configs_units(edit, field, said):
    err = import_error(edit)
    assert err.field == field and said in str(err), str(err)
