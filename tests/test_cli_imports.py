"""The command line starts fast: importing ``app.cli`` and building its whole parser loads
none of the heavy libraries (checked by ``sys.modules`` in a fresh interpreter, never by
time), and ``--help`` still lists every option."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

EXE = shutil.which("pumpsched", path=str(Path(sys.executable).parent)) or "pumpsched"
#: What a command's handler may import, never the parser.
HEAVY = ("wntr", "torch", "ray", "sklearn", "pandas", "matplotlib", "gymnasium", "fastapi",
         "sqlalchemy", "uvicorn", "scipy", "pydantic", "alembic", "app.main", "app.db")  # fmt: skip


def loaded_after(code):
    """The heavy modules in ``sys.modules`` after running ``code`` in a fresh interpreter."""
    report = f"print(json.dumps(sorted(m for m in {list(HEAVY)!r} if m in sys.modules)))"
    probe = f"{code}\nimport json, sys\n{report}"
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_importing_the_cli_and_building_its_parser_loads_nothing_heavy():
    assert loaded_after("import app.cli\napp.cli.build_parser()") == []


def test_every_help_loads_nothing_heavy():
    code = """
import contextlib, io
import app.cli

def commands(parser, prefix=()):
    for action in parser._actions:
        if action.__class__.__name__ == "_SubParsersAction":
            for name, sub in action.choices.items():
                yield (*prefix, name)
                yield from commands(sub, (*prefix, name))

for command in [(), *commands(app.cli.build_parser())]:
    with contextlib.redirect_stdout(io.StringIO()):
        try:
            app.cli.main([*command, "--help"])
        except SystemExit as stop:
            assert stop.code == 0, command
"""
    assert loaded_after(code) == []


@pytest.mark.parametrize(
    "module", ["simulator", "simulator.errors", "simulator.choices", "simulator.registration",
               "policies", "app.service_cli", "app.experiments"],
)  # fmt: skip
def test_the_light_modules_stay_light(module):
    assert loaded_after(f"import {module}") == []


def test_the_lazy_simulator_package_gives_its_names_and_registers_the_environments():
    code = """
import simulator
assert "wntr" not in sys.modules
from simulator import HydraulicEngine, InputError
import simulator.hydraulics, simulator.errors
assert HydraulicEngine is simulator.hydraulics.HydraulicEngine
assert InputError is simulator.errors.InputError
for name in simulator.__all__:
    getattr(simulator, name)
import gymnasium as gym
assert simulator.ENV_ID in gym.registry and simulator.DECISION_ENV_ID in gym.registry
"""
    result = subprocess.run([sys.executable, "-c", "import sys\n" + code], capture_output=True,
                            text=True)  # fmt: skip
    assert result.returncode == 0, result.stderr


def test_import_simulator_after_gymnasium_registers_without_loading_the_engine():
    code = (
        "import sys, gymnasium as gym, simulator\n"
        "assert simulator.ENV_ID in gym.registry, 'not registered'\n"
        "assert 'wntr' not in sys.modules and 'simulator.env' not in sys.modules\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_unknown_names_of_the_simulator_package_are_attribute_errors():
    import simulator

    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        simulator.nothing  # noqa: B018


@pytest.mark.parametrize(
    "command,options",
    [
        ((), ["simulate", "train", "evaluate", "report", "serve", "experiment", "forecast"]),
        (("simulate",), ["--schedule", "--start", "--days", "--initial-level", "--demand"]),
        (("data", "generate"), ["--years", "--days", "--start", "--initial-level", "2019-01-01"]),
        (("data", "import"), ["--repair", "--max-gap", "--max-fill", "default 15", "default 360"]),
        (("train",), ["--algo", "--replay", "--cql-alpha", "--select-days", "--encoder"]),
        (("evaluate",), ["--policies", "--period", "{train,eval,test,all}", "--tariff"]),
        (("experiment", "objective"), ["--algos", "--cql-alpha", "--no-shield"]),
        (("apikey", "create"), ["--role", "{read,operate,admin}"]),
    ],
)
def test_help_through_the_installed_script_lists_the_options(command, options):
    result = subprocess.run([EXE, *command, "--help"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("usage: pumpsched")
    for option in options:
        assert option in result.stdout, (command, option)
