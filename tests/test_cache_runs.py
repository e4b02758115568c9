"""benchmarks/cache_runs.py: a run cache as one CSV row per run."""

import json

import pandas as pd
import pytest

from _bench import load_bench, unload


@pytest.fixture(scope="module")
def bench():
    mod = load_bench("cache_runs.py")
    yield mod
    unload(mod)


def _entry(folder, key, created, sand=None, rpm=150.0):
    params = {
        "mass": 10.0,
        "ced": 1500.0,
        "period": 0.19,
        "t_stall": 2.6,
        "seed": 1,
        "dt_scale": 1.0,
        "bulk_density": 1040.0,
    }
    if sand:
        params["sand"] = sand
    result = {
        "status": "ok",
        "rpm": rpm,
        "rpm_se": 2.5,
        "steady": True,
        "sand_torque": 0.6,
        "wall_s": 120.0,
    }
    (folder / f"{key}.json").write_text(
        json.dumps(
            {"key": key, "format": 1, "created": created, "params": params, "result": result}
        )
    )


def test_rows_are_in_finishing_order_with_the_runs_contact_law(bench, tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    _entry(runs, "b" * 64, "2026-12-21T10:02:00+00:00", rpm=140.0)
    _entry(
        runs,
        "a" * 64,
        "2026-12-21T10:05:00+00:00",
        sand=[["rolling_friction", 0.02], ["wall_friction", 0.2]],
    )
    df = bench.rows(tmp_path)
    assert list(df.key) == ["b" * 16, "a" * 16]
    assert list(df.sand) == ["", "rolling_friction=0.02;wall_friction=0.2"]
    assert df.rpm.tolist() == [140.0, 150.0] and df.mass_kg.tolist() == [10.0, 10.0]
    out = tmp_path / "runs.csv"
    assert bench.main([str(tmp_path), "--out", str(out), "--comment", "two runs"]) == 0
    text = out.read_text()
    assert text.startswith("# two runs\nfinished_utc,key,mass_kg")
    back = pd.read_csv(out, comment="#", keep_default_na=False)
    assert back.bulk_density_kg_m3.tolist() == [1040.0, 1040.0]


def test_a_file_that_is_not_an_entry_is_named(bench, tmp_path, capsys):
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / "broken.json").write_text('{"key": "x"}')
    assert bench.main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "broken.json" in err and "not a run-cache entry" in err
