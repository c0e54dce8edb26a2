"""``/v1/datasets``: upload a SCADA log as a data set (admin), list and read data sets."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, Path, Request, UploadFile, status

from app import crud, datasets
from app.api.deps import AdminKey, Limit, Offset, ReadKey, SessionDep, SettingsDep
from app.api.responses import errors
from app.schemas import DataSetOut, Page
from simulator.scada import ImportConfig

__all__ = ["router"]

router = APIRouter(prefix="/datasets", tags=["data sets"])

DataSetId = Annotated[str, Path(min_length=1, max_length=64)]
_MINUTES_PER_WEEK = 7 * 24 * 60


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=DataSetOut,
    responses=errors(400, 401, 403, 413),
)
def upload_dataset(
    request: Request,
    settings: SettingsDep,
    _: AdminKey,
    file: Annotated[
        UploadFile,
        File(
            description="SCADA log, .csv or .parquet: timestamp, tank_level_m, pump (or one "
            "on/off column per pump), demand_m3h and/or flow_m3h, optional power_kw"
        ),
    ],
    name: Annotated[str | None, Form(max_length=200, description="label")] = None,
    repair: Annotated[
        bool, Form(description="drop bad rows and fill gaps instead of refusing the log")
    ] = False,
    max_gap_minutes: Annotated[
        float,
        Form(
            gt=0,
            le=_MINUTES_PER_WEEK,
            allow_inf_nan=False,
            description="a longer hole between rows is a gap (min)",
        ),
    ] = ImportConfig.max_gap_minutes,
    max_fill_minutes: Annotated[
        float,
        Form(
            gt=0,
            le=_MINUTES_PER_WEEK,
            allow_inf_nan=False,
            description="repair never fills a longer gap (min)",
        ),
    ] = ImportConfig.max_fill_minutes,
) -> DataSetOut:
    """Import a SCADA log through the validated importer of ``pumpsched data import``.

    A bad row refuses the whole log (422 naming its lines) unless ``repair``; nothing is
    written then.
    """
    config = ImportConfig(max_gap_minutes=max_gap_minutes, max_fill_minutes=max_fill_minutes)
    row = datasets.import_upload(
        request.app.state.sessions,
        settings,
        file.file,
        file.filename,
        name=name,
        repair=repair,
        config=config,
    )
    return DataSetOut.of(row)


@router.get("", response_model=Page[DataSetOut], responses=errors(401, 403))
def list_datasets(
    session: SessionDep, _: ReadKey, limit: Limit = 100, offset: Offset = 0
) -> Page[DataSetOut]:
    """Data sets, newest first."""
    rows, total = crud.list_datasets(session, limit, offset)
    return Page[DataSetOut](items=[DataSetOut.of(row) for row in rows], total=total)


@router.get("/{dataset_id}", response_model=DataSetOut, responses=errors(401, 403, 404))
def get_dataset(dataset_id: DataSetId, session: SessionDep, _: ReadKey) -> DataSetOut:
    """One data set."""
    return DataSetOut.of(crud.get_dataset(session, dataset_id))
