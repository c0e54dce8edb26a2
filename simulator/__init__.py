"""The water works: network model, demand, step-wise hydraulics, constraints, the operator
emulation, operation data sets, the decision problem (observations, rewards, transitions)
and its Gymnasium environments (``pumpsched/PumpScheduling-v0``, one step a minute, and
``pumpsched/PumpSchedulingDecisions-v0``, the objective decision problem; registered on
import).

This package imports nothing else of the project's (``policies`` and ``app`` build on it).
"""

from simulator.constraints import OperatingLimits, RunSummary, daily_constraints, summarize
from simulator.dataset import Dataset, read_dataset, write_dataset
from simulator.decision_env import DECISION_ENV_ID, PumpSchedulingDecisionEnv
from simulator.env import ENV_ID, EnvConfig, PumpSchedulingEnv, PumpSchedulingVectorEnv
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
    "summarize",
    "write_dataset",
]
