import pytest
import wntr
from wntr.epanet.toolkit import ENepanet

from simulator.errors import NetworkError
from simulator.network import (
    NetworkConfig,
    PipeConfig,
    PlantLayout,
    build_network,
    load_network,
    network_signature,
    write_network,
)

# the reference plant's single-pump operating points at tank levels 3 / 5 / 7 m
# (docs/engine.md; a check, not a source)
TABLE = {
    "NP1": ((1621, 1576, 1531), 324),
    "NP2": ((1313, 1277, 1240), 229),
    "NP3": ((1096, 1062, 1026), 197),
    "NP4": ((856, 826, 794), 168),
}


def test_reference_layout():
    layout = PlantLayout.from_network(build_network())
    assert layout.tank_name == "T"
    assert layout.tank_elevation_m == 47.0
    assert (layout.tank_min_level_m, layout.tank_max_level_m) == (0.0, 10.0)
    assert layout.tank_area_m2 == pytest.approx(1600.0, rel=1e-4)
    assert layout.tank_area_m2 * layout.tank_max_level_m == pytest.approx(16_000, rel=1e-4)
    assert layout.actions == ("NOP", "NP1", "NP2", "NP3", "NP4")
    assert layout.demand_weights == (("C", 1.0),)


def test_export_reads_back_to_the_same_network(tmp_path):
    wn = build_network()
    path = tmp_path / "worms.inp"
    write_network(wn, path)
    again = wntr.network.WaterNetworkModel(str(path))
    assert network_signature(again) == network_signature(wn)
    assert "CMH" in path.read_text()


def test_epanet_itself_reads_the_export(tmp_path):
    path = tmp_path / "worms.inp"
    write_network(build_network(), path)
    en = ENepanet()
    en.ENopen(str(path), str(tmp_path / "x.rpt"), "")
    try:
        assert en.ENgetcount(0) == 5  # nodes: R, S, D, C, T
        assert en.ENgetcount(2) == 7  # links: 3 pipes, 4 pumps
        tank = en.ENgetnodeindex("T")
        assert en.ENgetnodevalue(tank, 0) == pytest.approx(47.0)  # elevation
        assert en.ENgetnodevalue(tank, 17) == pytest.approx(45.135, abs=1e-3)  # diameter
        assert en.ENgetnodevalue(tank, 21) == pytest.approx(10.0)  # max level
        main = en.ENgetlinkindex("DT")
        assert en.ENgetlinkvalue(main, 1) == pytest.approx(4000.0)  # length m
        assert en.ENgetlinkvalue(main, 0) == pytest.approx(800.0)  # diameter mm
        assert en.ENgetlinkvalue(main, 2) == pytest.approx(120.0)  # roughness C
    finally:
        en.ENclose()


def test_signature_notices_a_changed_pipe():
    changed = NetworkConfig()
    wn = build_network()
    wn.get_link("DT").length = 4100.0
    assert network_signature(wn) != network_signature(build_network(changed))


@pytest.mark.parametrize("level_index,level", [(0, 3.0), (1, 5.0), (2, 7.0)])
def test_operating_points_match_the_reference_table(engine, level_index, level):
    for pump, (flows, power) in TABLE.items():
        flow_m3h, power_kw = engine.operating_point(level, pump)
        assert flow_m3h == pytest.approx(flows[level_index], rel=0.005), pump
        assert power_kw == pytest.approx(power, rel=0.02), pump
    # NP2 is the most efficient pump, NP1 the only one above the hot-day peak
    specific = {
        p: engine.operating_point(level, p)[1] / engine.operating_point(level, p)[0] for p in TABLE
    }
    assert min(specific, key=specific.get) == "NP2"


def _write(wn, path):
    wntr.network.write_inpfile(wn, str(path), units="CMH")
    return path


def test_a_network_without_tank_is_refused(tankless_inp):
    with pytest.raises(NetworkError, match="has no tank"):
        load_network(tankless_inp)


def test_two_tanks_are_refused(tmp_path):
    wn = build_network()
    wn.add_tank("T2", elevation=47, init_level=5, min_level=0, max_level=10, diameter=30)
    wn.add_pipe("CT2", "C", "T2", length=100, diameter=0.5, roughness=120)
    with pytest.raises(NetworkError, match=r"2 tanks \(T, T2\)"):
        load_network(_write(wn, tmp_path / "two.inp"))


def test_a_network_without_pumps_is_refused(tmp_path):
    reference = NetworkConfig()
    config = NetworkConfig(pumps=(), pipes=(*reference.pipes, PipeConfig("SD", "S", "D", 10, 1.0)))
    with pytest.raises(NetworkError, match="has no pump"):
        load_network(_write(build_network(config), tmp_path / "nopump.inp"))


def test_controls_on_pumps_are_refused(tmp_path):
    wn = build_network()
    pump = wn.get_link("NP2")
    tank = wn.get_node("T")
    condition = wntr.network.controls.ValueCondition(tank, "level", "<", 4.0)
    action = wntr.network.controls.ControlAction(pump, "status", 1)
    wn.add_control("fill", wntr.network.controls.Control(condition, action))
    with pytest.raises(
        NetworkError, match=r"1 control\(s\)/rule\(s\) acting on pumps \(control 1\)"
    ):
        load_network(_write(wn, tmp_path / "controls.inp"))


def test_no_demand_junction_is_refused(tmp_path):
    wn = build_network()
    wn.get_node("C").demand_timeseries_list[0].base_value = 0.0
    with pytest.raises(NetworkError, match="no demand junction"):
        load_network(_write(wn, tmp_path / "nodemand.inp"))


def test_unreadable_and_missing_files(tmp_path):
    broken = tmp_path / "broken.inp"
    broken.write_text("[JUNCTIONS]\n J1 not-a-number\n[END]\n")
    with pytest.raises(NetworkError, match="not a readable EPANET file"):
        load_network(broken)
    with pytest.raises(NetworkError, match="no such file"):
        load_network(tmp_path / "absent.inp")


def test_another_network_with_two_demand_nodes_splits_the_demand(tmp_path):
    wn = build_network()
    wn.add_junction("C2", base_demand=833.33 / 3600 / 3, elevation=8.0)
    wn.add_pipe("CC2", "C", "C2", length=500, diameter=0.4, roughness=110)
    layout = PlantLayout.from_network(load_network(_write(wn, tmp_path / "two_nodes.inp")))
    weights = dict(layout.demand_weights)
    assert weights["C"] == pytest.approx(0.75, abs=1e-4)
    assert weights["C2"] == pytest.approx(0.25, abs=1e-4)
    assert layout.demand_node == "C"
