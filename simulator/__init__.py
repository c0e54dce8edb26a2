"""The water works: network model, demand, step-wise hydraulics, constraints.

This package imports nothing else of the project's (``policies`` and ``app`` build on it).
"""

from simulator.constraints import OperatingLimits, RunSummary, summarize
from simulator.errors import HydraulicError, InputError, NetworkError
from simulator.hydraulics import EngineConfig, HydraulicEngine, StepResult, Trace
from simulator.network import NOP, NetworkConfig, PlantLayout, build_network, load_network

__all__ = [
    "NOP",
    "EngineConfig",
    "HydraulicEngine",
    "HydraulicError",
    "InputError",
    "NetworkConfig",
    "NetworkError",
    "OperatingLimits",
    "PlantLayout",
    "RunSummary",
    "StepResult",
    "Trace",
    "build_network",
    "load_network",
    "summarize",
]
