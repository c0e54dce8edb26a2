"""The operation data set: one row per minute of plant operation, in Parquet, with a manifest.

Generated data (``pumpsched data generate``) and imported SCADA logs
(``pumpsched data import``) share this layout, so every later stage reads one format.

A data set is a directory holding

``operation.parquet``
    one row per step (Δt = 60 s by default), ordered, without gaps:

    ============== ========= ==========================================================
    column         unit      meaning
    ============== ========= ==========================================================
    timestamp      —         start of the step; naive, plant standard time (no DST
                             jumps, so every day has 1,440 one-minute steps)
    tank_level_m   m         logged tank level above the bottom at the step start
    demand_m3h     m³/h      logged consumption (outflow of the tank to the city)
    flow_m3h       m³/h      logged flow of the running pump (0 with NOP)
    pump           —         the action of the step: ``NOP``, ``NP1`` … ``NP4``
    power_kw       kW        electric power of the running pump
    energy_kwh     kWh       electric energy of the step
    split          —         ``train`` (year 1), ``eval`` (year 2), ``test`` (year ≥ 3)
    ============== ========= ==========================================================

``manifest.json``
    what made it (source, seed, configuration), row counts per split, first and last
    timestamp, and the SHA-256 of the Parquet file, checked when the set is read.

Writes are atomic: a set is assembled in a temporary sibling directory and renamed into
place, so a failed run leaves nothing behind and an existing set is never half-replaced.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from simulator.choices import SPLITS
from simulator.errors import InputError
from simulator.files import file_sha256

__all__ = [
    "COLUMNS",
    "DATA_FILE",
    "FORMAT",
    "FORMAT_VERSION",
    "MANIFEST_FILE",
    "SPLITS",
    "Dataset",
    "action_indices",
    "check_output_directory",
    "read_dataset",
    "split_by_year",
    "validate_frame",
    "write_dataset",
]

DATA_FILE = "operation.parquet"
MANIFEST_FILE = "manifest.json"
FORMAT = "pumpsched-operation"
FORMAT_VERSION = 1
#: Column order of ``operation.parquet``.
COLUMNS = (
    "timestamp",
    "tank_level_m",
    "demand_m3h",
    "flow_m3h",
    "pump",
    "power_kw",
    "energy_kwh",
    "split",
)
_NUMERIC = ("tank_level_m", "demand_m3h", "flow_m3h", "power_kw", "energy_kwh")
# SPLITS (simulator.choices): year 1 trains, year 2 evaluates, year 3 (and any later one)
# is held out.


@dataclass(frozen=True)
class Dataset:
    """A data set in memory: the frame (:data:`COLUMNS`) and its manifest."""

    frame: pd.DataFrame
    manifest: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    def split(self, name: str) -> pd.DataFrame:
        """The rows of split ``name`` (one of :data:`SPLITS`)."""
        if name not in SPLITS:
            raise InputError(f"unknown split {name!r}: expected one of {', '.join(SPLITS)}")
        return self.frame[self.frame["split"] == name]

    @property
    def sha256(self) -> str:
        """Hash of the Parquet file (empty for a set that was never written)."""
        return str(self.manifest.get("sha256", ""))


def action_indices(pump: pd.Series | Sequence[str], actions: Sequence[str]) -> np.ndarray:
    """The action index (0 = ``actions[0]`` = NOP …) of each name of a ``pump`` column."""
    codes = pd.Categorical(np.asarray(pump, dtype=object), categories=list(actions)).codes
    unknown = codes < 0
    if unknown.any():
        k = int(np.argmax(unknown))
        raise InputError(
            f"row {k}: unknown pump {np.asarray(pump, dtype=object)[k]!r}; expected one of "
            f"{', '.join(actions)}"
        )
    return codes.astype(np.int64)


def split_by_year(timestamps: pd.DatetimeIndex | pd.Series, start: pd.Timestamp) -> np.ndarray:
    """The split of each timestamp: year 1 from ``start`` is train, 2 eval, ≥ 3 test.

    Years are calendar offsets from ``start`` (``start`` + 1 year, + 2 years), so with a
    start on 1 January they are calendar years.
    """
    times = pd.DatetimeIndex(timestamps)
    one, two = start + pd.DateOffset(years=1), start + pd.DateOffset(years=2)
    labels = np.full(len(times), SPLITS[2], dtype=object)
    labels[times < two] = SPLITS[1]
    labels[times < one] = SPLITS[0]
    return labels


def validate_frame(
    frame: pd.DataFrame,
    actions: Sequence[str],
    max_level_m: float,
    step_seconds: int = 60,
) -> None:
    """Check that ``frame`` has the data-set layout; :class:`InputError` names the problem.

    Columns and order, a regular ``step_seconds`` grid without gaps or duplicates, finite
    numbers, levels within [0, ``max_level_m``] m, non-negative flows, pumps in
    ``actions`` and splits in :data:`SPLITS`.
    """
    if tuple(frame.columns) != COLUMNS:
        raise InputError(
            f"data set columns are {', '.join(map(str, frame.columns))}; expected "
            f"{', '.join(COLUMNS)}"
        )
    if frame.empty:
        raise InputError("data set has no rows")
    times = pd.DatetimeIndex(frame["timestamp"])
    if times.tz is not None:
        raise InputError("data set timestamps must be naive (plant standard time)")
    steps = np.diff(times.as_unit("ns").asi8)
    bad = np.flatnonzero(steps != step_seconds * 1_000_000_000)
    if len(bad):
        k = int(bad[0])
        raise InputError(
            f"data set rows {k} and {k + 1} ({times[k]} → {times[k + 1]}) are not "
            f"{step_seconds} s apart: the grid must be regular, ordered and without gaps"
        )
    for column in _NUMERIC:
        values = frame[column].to_numpy(dtype=float)
        finite = np.isfinite(values)
        if not finite.all():
            k = int(np.argmin(finite))
            raise InputError(f"data set column {column} is {float(values[k])} at row {k}")
        high = max_level_m if column == "tank_level_m" else np.inf
        outside = (values < 0.0) | (values > high)
        if outside.any():
            k = int(np.argmax(outside))
            allowed = f"outside [0, {high:g}]" if np.isfinite(high) else "it must be >= 0"
            raise InputError(
                f"data set column {column} is {float(values[k]):g} at row {k}: {allowed}"
            )
    unknown = ~frame["pump"].isin(actions)
    if unknown.any():
        k = int(np.argmax(unknown.to_numpy()))
        raise InputError(
            f"data set row {k}: unknown pump {frame['pump'].iloc[k]!r}; expected one of "
            f"{', '.join(actions)}"
        )
    if not frame["split"].isin(SPLITS).all():
        raise InputError(f"data set splits must be among {', '.join(SPLITS)}")


def _summary(frame: pd.DataFrame) -> dict[str, Any]:
    counts = frame["split"].value_counts()
    return {
        "rows": len(frame),
        "rows_per_split": {name: int(counts.get(name, 0)) for name in SPLITS},
        "first_timestamp": pd.Timestamp(frame["timestamp"].iloc[0]).isoformat(),
        "last_timestamp": pd.Timestamp(frame["timestamp"].iloc[-1]).isoformat(),
        "action_shares": {
            str(k): float(v) for k, v in frame["pump"].value_counts(normalize=True).items()
        },
    }


def check_output_directory(directory: str | Path, overwrite: bool = False) -> Path:
    """``directory`` as a place a data set may be written: absent, empty, or (with
    ``overwrite``) an earlier data set; else :class:`InputError`. Called before the work
    that makes the set, so that a bad ``--out`` is said at once."""
    target = Path(directory)
    if target.exists() and not target.is_dir():
        raise InputError(f"output {target} exists and is not a directory")
    if target.is_dir() and any(target.iterdir()):
        if not overwrite:
            raise InputError(f"output directory {target} is not empty (use --overwrite)")
        if not (target / MANIFEST_FILE).is_file():
            raise InputError(
                f"output directory {target} holds files that are not a data set: "
                "refusing to replace it"
            )
    return target


def write_dataset(
    directory: str | Path,
    frame: pd.DataFrame,
    manifest: Mapping[str, Any],
    actions: Sequence[str],
    max_level_m: float,
    step_seconds: int = 60,
    overwrite: bool = False,
) -> Dataset:
    """Validate ``frame`` and write it with its manifest into ``directory``, atomically.

    ``manifest`` holds what made the set (source, seed, configuration …); the layout
    version, row counts, time span, action shares and the file hash are added here.
    An existing data set in ``directory`` is replaced only with ``overwrite``.
    """
    validate_frame(frame, actions, max_level_m, step_seconds)
    target = check_output_directory(directory, overwrite)
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}-", dir=target.parent))
    staging.chmod(0o755)  # mkdtemp makes it private; a data set is for every user
    try:
        frame = frame.assign(timestamp=pd.DatetimeIndex(frame["timestamp"]).as_unit("ns"))
        table = frame.copy()
        table["pump"] = table["pump"].astype("category")
        table["split"] = table["split"].astype("category")
        data_path = staging / DATA_FILE
        table.to_parquet(data_path, index=False)
        full = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            **manifest,
            "step_seconds": step_seconds,
            "columns": list(COLUMNS),
            **_summary(frame),
            "sha256": file_sha256(data_path),
        }
        (staging / MANIFEST_FILE).write_text(json.dumps(full, indent=2, default=str) + "\n")
        if target.exists():
            old = target.with_name(f".{target.name}-old-{os.getpid()}")
            target.rename(old)
            staging.rename(target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            staging.rename(target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return Dataset(frame=frame.reset_index(drop=True), manifest=full, path=target)


def read_dataset(
    directory: str | Path,
    actions: Sequence[str] | None = None,
    max_level_m: float | None = None,
    verify: bool = True,
) -> Dataset:
    """Read a data set written by :func:`write_dataset`; the hash is checked with ``verify``.

    ``actions`` and ``max_level_m``, when given, re-validate the rows against the network
    in use.
    """
    path = Path(directory)
    manifest_path, data_path = path / MANIFEST_FILE, path / DATA_FILE
    if not manifest_path.is_file() or not data_path.is_file():
        raise InputError(f"data set {path}: needs {MANIFEST_FILE} and {DATA_FILE}")
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"data set {path}: {MANIFEST_FILE} is not readable JSON ({exc})") from exc
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise InputError(f"data set {path}: {MANIFEST_FILE} is not a pumpsched manifest")
    if manifest.get("version") != FORMAT_VERSION:
        raise InputError(
            f"data set {path}: layout version {manifest.get('version')!r}; this pumpsched "
            f"reads version {FORMAT_VERSION}"
        )
    if verify and file_sha256(data_path) != manifest.get("sha256"):
        raise InputError(f"data set {path}: {DATA_FILE} does not match its manifest's hash")
    try:
        frame = pd.read_parquet(data_path)
    except Exception as exc:  # pyarrow raises many kinds for a broken file
        raise InputError(f"data set {path}: {DATA_FILE} cannot be read ({exc})") from exc
    for column in ("pump", "split"):
        if column in frame:
            frame[column] = frame[column].astype(str)
    if "timestamp" in frame:
        frame["timestamp"] = pd.DatetimeIndex(frame["timestamp"]).as_unit("ns")
    if actions is not None and max_level_m is not None:
        validate_frame(frame, actions, max_level_m, int(manifest.get("step_seconds", 60)))
    elif tuple(frame.columns) != COLUMNS:
        raise InputError(f"data set {path}: columns {', '.join(frame.columns)}")
    return Dataset(frame=frame, manifest=manifest, path=path)
