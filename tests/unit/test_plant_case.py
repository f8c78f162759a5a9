"""Case files: built-ins load, bad files are rejected with every problem named, data matches its source."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from voltswarm.errors import CaseError
from voltswarm.plant.case import CASES_DIR, builtin_cases, case_from_dict, load_case, save_case


def _data(name: str = "pogaku-4dg") -> dict:
    return tomllib.loads((CASES_DIR / f"{name}.toml").read_text())


def test_builtin_cases_load(cigre, pogaku):
    assert [g.bus for g in cigre.iidgs] == ["Bus 2", "Bus 5", "Bus 7", "Bus 11"]
    assert cigre.pilot_bus == "Bus 8" and len(cigre.buses) == 11
    assert len(pogaku.iidgs) == 4 and {g.current_loop for g in pogaku.iidgs} == {"pi"}
    # every deviation from the source is written down in the case file
    assert len(cigre.notes) >= 8 and any("12.47" in n for n in cigre.notes)


def test_the_eight_and_sixteen_iidg_cases_are_cigre_mv_with_more_iidgs(cigre):
    case = load_case("cigre-mv-8iidg")
    assert {"cigre-mv-8iidg", "cigre-mv-16iidg"} <= set(builtin_cases())
    assert case.buses == cigre.buses and case.lines == cigre.lines and case.loads == cigre.loads
    assert case.iidgs[:4] == cigre.iidgs and case.pilot_bus == cigre.pilot_bus
    assert [g.bus for g in case.iidgs[4:]] == ["Bus 3", "Bus 6", "Bus 9", "Bus 10"]
    for g in case.iidgs[4:]:  # the same kind of IIDG, with its own transformer as coupling impedance
        assert dataclasses.replace(g, name="IIDG1", bus="Bus 2") == cigre.iidgs[0]
    assert case.notes[: len(cigre.notes)] == cigre.notes
    assert sum("Deviation from cigre-mv" in n for n in case.notes) == 3
    big = load_case("cigre-mv-16iidg")
    assert big.buses == cigre.buses and big.lines == cigre.lines and big.loads == cigre.loads
    assert big.iidgs[:8] == case.iidgs and len(big.iidgs) == 16 and big.pilot_bus == cigre.pilot_bus
    assert {g.bus for g in big.iidgs} == {b.name for b in cigre.buses}  # every bus of the feeder has one
    for g in big.iidgs[8:]:
        assert dataclasses.replace(g, name="IIDG1", bus="Bus 2") == cigre.iidgs[0]
    assert big.notes[: len(cigre.notes)] == cigre.notes
    assert sum("Deviation from cigre-mv" in n for n in big.notes) == 3


def test_save_and_load_round_trip(tmp_path: Path, cigre):
    path = tmp_path / "copy.toml"
    save_case(cigre, path)
    again = load_case(path)
    assert again.buses == cigre.buses and again.lines == cigre.lines and again.iidgs == cigre.iidgs
    assert again.loads == cigre.loads and again.notes == cigre.notes


def test_unknown_case_name_lists_builtins():
    with pytest.raises(CaseError, match="cigre-mv, cigre-mv-16iidg, cigre-mv-8iidg, pogaku-4dg"):
        load_case("no-such-case")


def test_not_toml(tmp_path: Path):
    p = tmp_path / "x.toml"
    p.write_text("[case\nname=")
    with pytest.raises(CaseError, match="not valid TOML"):
        load_case(p)


@pytest.mark.parametrize(
    ("edit", "key", "text"),
    [
        (lambda d: d["case"].update(colour="red"), "case.colour", "unknown key"),
        (lambda d: d["line"][0].update(lenght_km=1.0), "line[0].lenght_km", "did you mean 'length_km'"),
        (lambda d: d["line"][1].update(r_ohm_per_km="0.3"), "line[1].r_ohm_per_km", "must be a number"),
        (lambda d: d["line"][1].update(length_km=-2.0), "line[1].length_km", "must be > 0"),
        (lambda d: d["load"][0].update(bus="Bus 9"), "load[0].bus", "unknown bus 'Bus 9'"),
        (lambda d: d["iidg"][2].update(name="DG1"), "iidg[2].name", "duplicate name"),
        (lambda d: d["iidg"][0].pop("kpv"), "iidg[0].kpv", "missing required key"),
        (lambda d: d["iidg"][0].update(current_loop="fast"), "iidg[0].current_loop", "must be one of"),
        (lambda d: d["case"].update(pilot_bus="Bus 7"), "case.pilot_bus", "unknown bus"),
        (lambda d: d["bus"].append({"name": "Bus 5", "vn_kv": 0.38}), "bus[4]", "not connected to any IIDG"),
        (lambda d: d["line"][0].update(to_bus="Bus 1"), "line[0]", "two different buses"),
    ],
)
def test_bad_case_names_the_key(edit, key, text):
    data = _data()
    edit(data)
    with pytest.raises(CaseError) as err:
        case_from_dict(data, source="bad.toml")
    msg = str(err.value)
    assert "bad.toml" in msg and key in msg and text in msg, msg


def test_every_problem_is_reported_at_once():
    data = _data()
    data["case"]["f_hz"] = 0.0
    data["line"][0]["x_ohm_per_km"] = -1.0
    data["iidg"][3]["ff"] = 2.0
    with pytest.raises(CaseError) as err:
        case_from_dict(data, source="bad.toml")
    assert len(err.value.problems) == 3
    assert "the following 3 errors occurred" in str(err.value)


def test_cigre_lines_match_pandapower_benchmark(cigre):
    """Acceptance 2: the exported net carries pandapower's own CIGRE MV line data for the modeled feeder."""
    import pandapower.networks as pn

    from voltswarm.plant.pandapower_io import line_table, to_pandapower

    ours = line_table(to_pandapower(cigre))
    ref = line_table(pn.create_cigre_network_mv(with_der=False))
    feeder1 = {n for n in ref if all(1 <= int(b) <= 11 for b in n.split()[1].split("-"))}
    assert set(ours) == feeder1 and len(feeder1) == 12
    for name in feeder1:
        assert ours[name] == pytest.approx(ref[name], rel=1e-12), name


def test_from_pandapower_rebuilds_the_builtin_case(cigre):
    """The built-in case is what from_pandapower makes of pandapower's benchmark, islanded."""
    import pandapower.networks as pn

    from voltswarm.plant.pandapower_io import from_pandapower

    net = pn.create_cigre_network_mv(with_der=False)
    net.switch.loc[net.switch.et == "t", "closed"] = False  # substation breakers open: an island
    iidgs = [{**dataclasses.asdict(g), "bus": int(g.bus.split()[1])} for g in cigre.iidgs]
    case = from_pandapower(net, iidgs, name="cigre-mv", pilot_bus=8, load_scale=0.3)
    assert case.buses == cigre.buses and case.lines == cigre.lines and case.iidgs == cigre.iidgs
    assert [(ld.name, ld.bus) for ld in case.loads] == [(ld.name, ld.bus) for ld in cigre.loads]
    for a, b in zip(case.loads, cigre.loads, strict=True):
        assert (a.p_mw, a.q_mvar) == pytest.approx((b.p_mw, b.q_mvar), rel=1e-12)
    assert [ln.name for ln in case.lines if not ln.in_service] == ["Line 6-7", "Line 11-4"]


def test_reference_pages_are_up_to_date():
    from voltswarm.commands import docgen
    assert docgen.main(["--check"]) == 0, "run: python -m voltswarm.commands.docgen"
