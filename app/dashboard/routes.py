"""The dashboard's routes: the page ``GET /``, its assets ``GET /dashboard/static/{name}``
and one small read-only helper, ``GET /dashboard/expected-demand``.

The page and its assets need no key and hold no data. The helper needs a key of role
``read`` like every other read: it gives the demand model's expectation
(:func:`simulator.demand.default_demand_m3h`, what ``POST /v1/schedules`` plans on when it
gets no forecast) in blocks, so that the page can scale it and send it back as
``demand_forecast_m3h`` for a what-if. None of these routes is in the OpenAPI document:
they serve the page, not the ``/v1`` API.

Every answer of the page carries a Content-Security-Policy that lets it load scripts,
styles, images and data from this service only (``'self'``): nothing is fetched from
anywhere else.
"""

from __future__ import annotations

import math
from datetime import datetime
from pathlib import Path
from typing import Annotated

import numpy as np
import pandas as pd
from fastapi import APIRouter, Depends, HTTPException, Query, status
from fastapi import Path as PathParam
from fastapi.responses import FileResponse, HTMLResponse
from pydantic import BaseModel, Field

from app.api.deps import require
from app.models import ApiKey
from app.schemas_planning import PLANT_TIME_ZONE, to_plant_time
from policies.planning import MAX_HORIZON_HOURS, expected_demand_m3h
from simulator.hydraulics import EngineConfig

__all__ = ["CSP", "STATIC_DIR", "ExpectedDemandOut", "router"]

#: The page's files (package data of :mod:`app.dashboard`).
STATIC_DIR = Path(__file__).resolve().parent / "static"
_MEDIA_TYPES = {
    ".css": "text/css; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".svg": "image/svg+xml",
}
#: Only this service: scripts and data from 'self'; inline styles for the report pages the
#: dashboard opens from a blob (they inherit this policy); data: images for their charts.
CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data: blob:; connect-src 'self'; font-src 'self'; base-uri 'none'; "
    "form-action 'self'; frame-ancestors 'none'"
)
_HEADERS = {
    "Content-Security-Policy": CSP,
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-cache",
}
#: The engine's control step (s): the schedules plan in these steps.
_STEP_SECONDS = EngineConfig().step_seconds
_EARLIEST = datetime(1970, 1, 1)
_LATEST = datetime(2200, 1, 1)

router = APIRouter(include_in_schema=False)


def _assets() -> dict[str, Path]:
    """The served assets by file name: the static folder's .js, .css and .svg files."""
    if not STATIC_DIR.is_dir():
        return {}
    return {p.name: p for p in sorted(STATIC_DIR.iterdir()) if p.suffix in _MEDIA_TYPES}


_ASSETS = _assets()


@router.get("/", response_class=HTMLResponse)
def dashboard_page() -> HTMLResponse:
    """The operator dashboard (no data in it: the page asks the API with the key)."""
    page = (STATIC_DIR / "index.html").read_text(encoding="utf-8")
    offset = PLANT_TIME_ZONE.utcoffset(None)
    minutes = round(offset.total_seconds() / 60) if offset is not None else 0
    # the page's clock: the plant's standard time, whatever the browser's time zone
    page = page.replace("{plant_utc_offset_minutes}", str(minutes), 1)
    return HTMLResponse(page, headers=_HEADERS)


@router.get("/dashboard/static/{name}")
def dashboard_asset(
    name: Annotated[str, PathParam(min_length=1, max_length=100)],
) -> FileResponse:
    """One of the page's scripts, style sheets or icons."""
    path = _ASSETS.get(name)
    if path is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no dashboard asset {name!r}")
    return FileResponse(path, media_type=_MEDIA_TYPES[path.suffix], headers=_HEADERS)


class ExpectedDemandOut(BaseModel):
    """The demand model's expectation in blocks of ``step_minutes`` from ``start``."""

    start: str = Field(description="the first block's start, plant standard time")
    step_minutes: int
    demand_m3h: list[float] = Field(description="mean demand of each block (m³/h)")
    volume_m3: float = Field(description="the demand's volume over the blocks (m³)")
    source: str


def _plant_time(value: datetime) -> datetime:
    """``value`` in plant standard time (an offset converted), floored to the minute."""
    try:
        plant = to_plant_time(value)
    except ValueError as exc:
        raise HTTPException(
            status.HTTP_422_UNPROCESSABLE_CONTENT,
            [{"type": "value_error", "loc": ["query", "start"], "msg": str(exc)}],
        ) from None  # fmt: skip
    return plant.replace(second=0, microsecond=0)


@router.get("/dashboard/expected-demand", response_model=ExpectedDemandOut)
def expected_demand(
    start: Annotated[datetime, Query(description="first block's start (plant time)")],
    _: Annotated[ApiKey, Depends(require("read"))],
    hours: Annotated[
        float, Query(gt=0, le=MAX_HORIZON_HOURS, allow_inf_nan=False, description="length (h)")
    ] = 24.0,
    step_minutes: Annotated[int, Query(ge=1, le=60, description="block length (min)")] = 15,
) -> ExpectedDemandOut:
    """The default demand forecast: each block's mean of the demand model's 1-min values
    (the last block may be shorter, up to the end of ``hours``)."""
    first = _plant_time(start)
    minutes = max(1, math.ceil(hours * 60 - 1e-9))
    values = expected_demand_m3h(pd.Timestamp(first), minutes, _STEP_SECONDS)
    blocks = math.ceil(minutes / step_minutes)
    padded = np.full(blocks * step_minutes, np.nan)
    padded[:minutes] = values
    means = np.nanmean(padded.reshape(blocks, step_minutes), axis=1)
    return ExpectedDemandOut(
        start=first.isoformat(),
        step_minutes=step_minutes,
        demand_m3h=[round(float(v), 3) for v in means],
        volume_m3=float(values.sum() * _STEP_SECONDS / 3600.0),
        source="demand model (expectation)",
    )
