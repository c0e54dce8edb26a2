"""Names and defaults that the command line offers before it runs anything.

The command line builds its parser (``--help``, ``choices``, the defaults in the help
texts) from this module, which imports nothing: not WNTR, pandas nor NumPy. Each name is
defined here once; the modules that use it import it from here (and re-export it:
``simulator.dataset.SPLITS`` is this ``SPLITS``).
"""

from __future__ import annotations

__all__ = [
    "GENERATE_INITIAL_LEVEL_M",
    "GENERATE_START",
    "IMPORT_MAX_FILL_MINUTES",
    "IMPORT_MAX_GAP_MINUTES",
    "OBJECTIVE_KINDS",
    "OBSERVATION_VERSION",
    "OBSERVATION_VERSIONS",
    "REWARD_KINDS",
    "SPLITS",
]

#: A data set's splits, its years from its first day: train, eval, then test
#: (:mod:`simulator.dataset`).
SPLITS: tuple[str, ...] = ("train", "eval", "test")
#: The paper's rewards: ``pi1`` (efficiency, Π1) and ``pi2`` (electricity, Π2)
#: (:mod:`simulator.rewards`).
REWARD_KINDS: tuple[str, ...] = ("pi1", "pi2")
#: The objective rewards: ``energy`` (kWh) and ``cost`` (€ under a tariff)
#: (:mod:`simulator.objective`).
OBJECTIVE_KINDS: tuple[str, ...] = ("energy", "cost")
#: The decision observation made by default, and the versions read
#: (:mod:`simulator.decisions`; 1 is the paper's minute observation).
OBSERVATION_VERSION = 2
OBSERVATION_VERSIONS: tuple[int, ...] = (2, 3)
#: First day of a generated data set (:attr:`simulator.generate.GenerateConfig.start`).
GENERATE_START = "2019-01-01"
#: Tank level (m) a generated data set starts from
#: (:attr:`simulator.generate.GenerateConfig.initial_level_m`).
GENERATE_INITIAL_LEVEL_M = 6.0
#: A hole longer than this (min) between two rows of a SCADA log is a gap
#: (:attr:`simulator.scada.ImportConfig.max_gap_minutes`).
IMPORT_MAX_GAP_MINUTES = 15.0
#: ``--repair`` never fills a gap longer than this (min)
#: (:attr:`simulator.scada.ImportConfig.max_fill_minutes`).
IMPORT_MAX_FILL_MINUTES = 360.0
