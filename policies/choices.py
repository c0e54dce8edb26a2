"""Training defaults that the command line shows before it runs anything.

As :mod:`simulator.choices` is for the simulator, this module imports nothing (no torch,
NumPy or pandas): ``pumpsched train --help`` shows these defaults without loading a
learner, and :class:`policies.training.TrainConfig` and :mod:`policies.simil` take them
from here, so each is written once.
"""

from __future__ import annotations

__all__ = [
    "BEHAVIOUR_STEPS",
    "DEFAULT_K_CANDIDATES",
    "FBC_QUANTILE",
    "K_DAYS",
    "RHO",
    "SUBSAMPLE_MINUTES",
    "TRAIN_OPTION_DEFAULTS",
]

#: Candidate k of SIMIL's k selection (odd, so that two actions rarely tie).
DEFAULT_K_CANDIDATES: tuple[int, ...] = (1, 3, 5, 9, 15, 25)
#: ρ of SIMIL's density bonus, r′ = r + ρ·η (the paper: 0, 1 or 5).
RHO = 1.0
#: Held-out training days rolled out to choose k.
K_DAYS = 28
#: One SIMIL demonstration every this many minutes of the day.
SUBSAMPLE_MINUTES = 10
#: fbc clones the days whose return is in the top this many % .
FBC_QUANTILE = 10.0
#: topr: updates of the BC model giving the behaviour policy (0: as many as ``--steps``).
BEHAVIOUR_STEPS = 0
#: TrainConfig's defaults of the options ``pumpsched train`` leaves unset unless given
#: (``k`` None: chosen by the k selection).
TRAIN_OPTION_DEFAULTS: dict[str, object] = {
    "rho": RHO,
    "k": None,
    "k_candidates": DEFAULT_K_CANDIDATES,
    "k_days": K_DAYS,
    "subsample": SUBSAMPLE_MINUTES,
    "fbc_quantile": FBC_QUANTILE,
    "behaviour_steps": BEHAVIOUR_STEPS,
}
