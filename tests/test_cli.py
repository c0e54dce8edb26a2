"""The command line, run as a user runs it: through the installed ``pumpsched`` script."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import wntr

from app.cli import build_parser, main
from simulator.network import build_network, network_signature

ROOT = Path(__file__).resolve().parents[1]
EXE = shutil.which("pumpsched", path=str(Path(sys.executable).parent)) or "pumpsched"
DEMO = ROOT / "data" / "examples" / "demo_schedule.csv"


def run(*args, cwd=None):
    return subprocess.run([EXE, *map(str, args)], capture_output=True, text=True, cwd=cwd)


def subcommands(parser, prefix=()):
    for action in parser._actions:
        if action.__class__.__name__ == "_SubParsersAction":
            for name, sub in action.choices.items():
                yield (*prefix, name)
                yield from subcommands(sub, (*prefix, name))


def test_every_command_has_help(capsys):
    commands = [(), *subcommands(build_parser())]
    assert ("network", "export") in commands and ("data", "import") in commands
    for command in commands:  # in-process: the parser is the one the script uses
        with pytest.raises(SystemExit) as exit_info:
            main([*command, "--help"])
        assert exit_info.value.code == 0, command
        assert "usage: pumpsched" in capsys.readouterr().out
    result = run("data", "--help")  # and once through the installed script
    assert result.returncode == 0 and "generate" in result.stdout


def test_network_export_reads_back(tmp_path):
    out = tmp_path / "worms.inp"
    result = run("network", "export", "--out", out)
    assert result.returncode == 0, result.stderr
    assert "tank T, pumps NP1, NP2, NP3, NP4" in result.stdout
    assert network_signature(wntr.network.WaterNetworkModel(str(out))) == network_signature(
        build_network()
    )
    # and a utility's own file goes through the same way
    again = tmp_path / "again.inp"
    assert run("network", "export", "--network", out, "--out", again).returncode == 0
    assert network_signature(wntr.network.WaterNetworkModel(str(again))) == network_signature(
        build_network()
    )


def test_network_info_json_gives_operating_points():
    result = run("network", "info", "--json", "--levels", "5")
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    np2 = next(p for p in info["operating_points"] if p["pump"] == "NP2")
    assert np2["flow_m3h"] == pytest.approx(1277, rel=0.005)
    assert np2["specific_energy_wh_m3"] == pytest.approx(179, rel=0.01)


def test_simulate_writes_steps_and_a_summary(tmp_path):
    out = tmp_path / "run.csv"
    result = run(
        "simulate", "--schedule", DEMO, "--start", "2026-06-01T00:00", "--days", 2,
        "--out", out, "--json",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    table = pd.read_csv(out)
    assert list(table.columns[:2]) == ["timestamp", "pump"]
    for column in ("tank_level_m", "demand_m3h", "flow_m3h", "power_kw", "energy_kwh"):
        assert column in table.columns
    assert len(table) == 2 * 1440 == summary["steps"]
    assert table["timestamp"].iloc[0] == "2026-06-01T00:00:00"
    assert table["pump"].iloc[0] == "NP2" and table["pump"].iloc[6 * 60] == "NOP"
    assert summary["energy_kwh"] == pytest.approx(table["energy_kwh"].sum(), rel=1e-6)
    assert summary["delivered_m3"] == pytest.approx(40_000, rel=1e-3)  # default curve
    assert summary["switches"] == 12  # 11 changes, and NP2 started at the first step
    assert summary["minutes_below_safety"] == 0 and summary["minutes_overflow"] == 0
    assert summary["pump_starts"] == {"NP1": 1, "NP2": 4, "NP3": 2, "NP4": 1}
    # plain output: one line
    plain = run("simulate", "--schedule", DEMO, "--start", "2026-06-01", "--days", 1, "--out", out)
    assert plain.returncode == 0 and len(plain.stdout.strip().splitlines()) == 1
    assert "kWh/m³" in plain.stdout and "min below safety level" in plain.stdout


def test_simulate_counts_a_shortage_and_takes_a_demand_file(tmp_path):
    schedule = tmp_path / "idle.csv"
    schedule.write_text("timestamp,pump\n2026-06-01T00:00,NOP\n")
    demand = tmp_path / "demand.csv"
    demand.write_text("timestamp,demand_m3h\n2026-06-01T00:00,1600\n2026-06-01T12:00,1600\n")
    out = tmp_path / "run.csv"
    result = run(
        "simulate", "--schedule", schedule, "--start", "2026-06-01T00:00", "--days", 1,
        "--out", out, "--initial-level", 4, "--demand", demand, "--json",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    # 1,600 m³/h out of 1,600 m²: the level falls 1 m an hour, below 3 m after one hour
    # and empty after four
    assert summary["minutes_below_safety"] == pytest.approx(24 * 60 - 60, abs=2)
    assert summary["minutes_empty"] == pytest.approx(20 * 60, abs=2)
    assert summary["delivered_m3"] == pytest.approx(4 * 1600, rel=0.01)
    assert summary["energy_kwh"] == 0


def write(path, text):
    path.write_text(text)
    return path


BAD_INPUTS = [
    ("unknown pump", "timestamp,pump\n2026-06-01T00:00,NP2\n2026-06-01T03:00,NP7\n", {},
     "line 3: unknown pump 'NP7'; expected one of NOP, NP1, NP2, NP3, NP4"),
    ("out of order", "timestamp,pump\n2026-06-01T05:00,NP2\n2026-06-01T03:00,NOP\n", {},
     "line 3: timestamp 2026-06-01 03:00:00 is not after the previous row's"),
    ("unparsable", "timestamp,pump\n2026-06-01T00:00,NP2\nyesterday,NOP\n", {},
     "line 3: cannot parse timestamp 'yesterday'"),
    ("empty", "timestamp,pump\n", {}, "is empty"),
    ("no header", "", {}, "cannot be read"),
    ("wrong columns", "time,pumps\n2026-06-01T00:00,NP2\n", {},
     "missing column(s) timestamp, pump"),
    ("starts late", "timestamp,pump\n2026-06-01T08:00,NP2\n", {}, "after the simulation start"),
    ("NaN level", "timestamp,pump\n2026-06-01T00:00,NP2\n", {"--initial-level": "nan"},
     "initial tank level nan m is impossible"),
    ("negative level", "timestamp,pump\n2026-06-01T00:00,NP2\n", {"--initial-level": "-1"},
     "initial tank level -1.0 m is impossible: it must lie in [0, 10] m"),
    ("level above the tank", "timestamp,pump\n2026-06-01T00:00,NP2\n", {"--initial-level": "10.5"},
     "initial tank level 10.5 m is impossible"),
    ("zero days", "timestamp,pump\n2026-06-01T00:00,NP2\n", {"--days": "0"},
     "--days 0.0: it must be a positive number of days"),
    ("negative days", "timestamp,pump\n2026-06-01T00:00,NP2\n", {"--days": "-3"},
     "--days -3.0: it must be a positive number of days"),
    ("bad start", "timestamp,pump\n2026-06-01T00:00,NP2\n", {"--start": "soon"},
     "start 'soon' is not an ISO 8601 timestamp"),
]  # fmt: skip


@pytest.mark.parametrize(
    "name,schedule,options,message", BAD_INPUTS, ids=[b[0] for b in BAD_INPUTS]
)
def test_bad_input_is_one_clear_line_and_no_output(tmp_path, name, schedule, options, message):
    path = write(tmp_path / "schedule.csv", schedule)
    out = tmp_path / "out.csv"
    args = {"--start": "2026-06-01T00:00", "--days": "1", **options}
    result = run("simulate", "--schedule", path, "--out", out, *sum(args.items(), ()))
    assert result.returncode == 2
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert lines[-1].startswith("pumpsched: error: ")
    assert len([line for line in lines if "error" in line]) == 1
    assert message in lines[-1]
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [path]  # no temporary left behind either


def test_an_existing_output_survives_a_failed_run(tmp_path):
    out = write(tmp_path / "out.csv", "precious\n")
    bad = write(tmp_path / "s.csv", "timestamp,pump\n2026-06-01T00:00,NPX\n")
    result = run("simulate", "--schedule", bad, "--start", "2026-06-01", "--days", 1, "--out", out)
    assert result.returncode == 2
    assert out.read_text() == "precious\n"


BAD_DEMANDS = [
    ("nan", "timestamp,demand_m3h\n2026-06-01T00:00,800\n2026-06-01T01:00,nan\n",
     "line 3: demand_m3h 'nan' is not a finite number >= 0 (m³/h)"),
    ("negative", "timestamp,demand_m3h\n2026-06-01T00:00,-5\n", "line 2: demand_m3h '-5'"),
    ("units", "timestamp,demand_m3h\n2026-06-01T00:00,480000\n", "is implausible for this network"),
    ("no units", "timestamp,demand\n2026-06-01T00:00,800\n", "missing column(s) demand_m3h"),
    ("too short", "timestamp,demand_m3h\n2026-06-01T00:00,800\n2026-06-01T01:00,800\n",
     "before the last step of the simulation"),
]  # fmt: skip


@pytest.mark.parametrize("name,demand,message", BAD_DEMANDS, ids=[b[0] for b in BAD_DEMANDS])
def test_bad_demand_files(tmp_path, name, demand, message):
    schedule = write(tmp_path / "s.csv", "timestamp,pump\n2026-06-01T00:00,NP2\n")
    demand_file = write(tmp_path / "d.csv", demand)
    out = tmp_path / "out.csv"
    result = run(
        "simulate", "--schedule", schedule, "--start", "2026-06-01", "--days", 1, "--out", out,
        "--demand", demand_file,
    )  # fmt: skip
    assert result.returncode == 2
    assert message in result.stderr
    assert not out.exists()


def test_a_network_without_tank_is_refused_by_the_cli(tmp_path, tankless_inp):
    inp = tankless_inp
    out = tmp_path / "x.inp"
    result = run("network", "export", "--network", inp, "--out", out)
    assert result.returncode == 2
    assert result.stderr.strip() == (
        f"pumpsched: error: {inp} has no tank: pumpsched needs exactly one storage tank"
    )
    assert not out.exists()
