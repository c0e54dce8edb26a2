"""The water works: network model, demand, step-wise hydraulics, constraints, the operator
emulation, operation data sets, the decision problem (observations, rewards, transitions)
and its Gymnasium environments (``pumpsched/PumpScheduling-v0``, one step a minute, and
``pumpsched/PumpSchedulingDecisions-v0``, the objective decision problem).

The names below are loaded on first use (PEP 562): ``import simulator`` and
``import simulator.errors`` load neither WNTR nor pandas, and ``simulator.HydraulicEngine``
imports :mod:`simulator.hydraulics` when it is first asked for. The environments are
registered with Gymnasium by importing :mod:`simulator.env` or :mod:`simulator.decision_env`,
by :func:`~simulator.registration.register_environments`, by asking for one of the names
of the environments here, and by ``import simulator`` itself when Gymnasium is already
imported (``import gymnasium`` before ``import simulator``, as isort orders them).

This package imports nothing else of the project's (``policies`` and ``app`` build on it).
"""

from __future__ import annotations

import importlib
import sys
from typing import TYPE_CHECKING, Any

from simulator.registration import DECISION_ENV_ID, ENV_ID, register_environments

if TYPE_CHECKING:  # the names as the type checker sees them; at run time: __getattr__
    from simulator.constraints import OperatingLimits, RunSummary, daily_constraints, summarize
    from simulator.dataset import Dataset, read_dataset, write_dataset
    from simulator.decision_env import PumpSchedulingDecisionEnv
    from simulator.env import EnvConfig, PumpSchedulingEnv, PumpSchedulingVectorEnv
    from simulator.errors import HydraulicError, InputError, NetworkError
    from simulator.hydraulics import EngineConfig, HydraulicEngine, StepResult, Trace
    from simulator.network import NOP, NetworkConfig, PlantLayout, build_network, load_network
    from simulator.problem import ObservationTracker, ProblemConfig
    from simulator.rewards import RewardConfig
    from simulator.transitions import Transitions, build_transitions

__all__ = [
    "DECISION_ENV_ID",
    "ENV_ID",
    "NOP",
    "Dataset",
    "EngineConfig",
    "EnvConfig",
    "HydraulicEngine",
    "HydraulicError",
    "InputError",
    "NetworkConfig",
    "NetworkError",
    "ObservationTracker",
    "OperatingLimits",
    "PlantLayout",
    "ProblemConfig",
    "PumpSchedulingDecisionEnv",
    "PumpSchedulingEnv",
    "PumpSchedulingVectorEnv",
    "RewardConfig",
    "RunSummary",
    "StepResult",
    "Trace",
    "Transitions",
    "build_network",
    "build_transitions",
    "daily_constraints",
    "load_network",
    "read_dataset",
    "register_environments",
    "summarize",
    "write_dataset",
]

#: The module of each name loaded on first use.
_LAZY: dict[str, str] = {
    **dict.fromkeys(
        ("OperatingLimits", "RunSummary", "daily_constraints", "summarize"), "constraints"
    ),
    **dict.fromkeys(("Dataset", "read_dataset", "write_dataset"), "dataset"),
    "PumpSchedulingDecisionEnv": "decision_env",
    **dict.fromkeys(("EnvConfig", "PumpSchedulingEnv", "PumpSchedulingVectorEnv"), "env"),
    **dict.fromkeys(("HydraulicError", "InputError", "NetworkError"), "errors"),
    **dict.fromkeys(("EngineConfig", "HydraulicEngine", "StepResult", "Trace"), "hydraulics"),
    **dict.fromkeys(
        ("NOP", "NetworkConfig", "PlantLayout", "build_network", "load_network"), "network"
    ),
    **dict.fromkeys(("ObservationTracker", "ProblemConfig"), "problem"),
    "RewardConfig": "rewards",
    **dict.fromkeys(("Transitions", "build_transitions"), "transitions"),
}


def __getattr__(name: str) -> Any:  # noqa: ANN401 - any of the package's names
    """Import the module that defines ``name`` (:data:`_LAZY`) and keep the name here."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'simulator' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"simulator.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


if "gymnasium" in sys.modules:  # registering costs nothing once Gymnasium is loaded
    register_environments()
