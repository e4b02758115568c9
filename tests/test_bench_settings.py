"""benchmarks/_settings.py: the benchmarks' ``--set SECTION.KEY=VALUE`` option."""

import argparse
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def mod():
    spec = importlib.util.spec_from_file_location("_settings", ROOT / "benchmarks" / "_settings.py")
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    return m


def test_set_items_become_sections(mod):
    ap = argparse.ArgumentParser()
    mod.add_set_option(ap)
    args = ap.parse_args(
        ["--set", "impeller.clearance=0.015", "--set", "sand.radius=5e-3", "--set", "sand.x=1"]
    )
    assert mod.settings(args.set) == {
        "impeller": {"clearance": 0.015},
        "sand": {"radius": 0.005, "x": 1.0},
    }


def test_set_items_go_over_a_given_config(mod):
    cfg = {"steady": {"t_max": 5.0}, "sand": {"radius": 0.007}}
    out = mod.settings(["sand.radius=0.005"], cfg)
    assert out is cfg
    assert cfg == {"steady": {"t_max": 5.0}, "sand": {"radius": 0.005}}
    assert mod.settings([]) == {}


@pytest.mark.parametrize(
    "bad", ["sand.radius", "radius=0.005", ".radius=1", "sand.=1", "sand.radius=abc"]
)
def test_a_malformed_item_exits_with_its_text(mod, bad):
    with pytest.raises(SystemExit, match="SECTION.KEY=VALUE"):
        mod.settings([bad])


def test_a_drive_is_two_positive_numbers(mod):
    assert mod.drive("0.2657,2.2") == (0.2657, 2.2)
    for bad in ("0.2657", "0.2657,2.2,1", "a,b", "-0.1,2.2", "0.2,0"):
        with pytest.raises(SystemExit, match="PERIOD,T_STALL"):
            mod.drive(bad)


def test_a_bulk_density_is_a_moisture_and_a_positive_density(mod):
    assert mod.bulk_density("0:1400") == (0.0, 1400.0)
    assert mod.bulk_density("2.5:1318") == (2.5, 1318.0)
    for bad in ("1400", "0:1400:1", "a:b", "-1:1400", "0:0", "0:-5"):
        with pytest.raises(SystemExit, match="MOISTURE:KG_M3"):
            mod.bulk_density(bad)
