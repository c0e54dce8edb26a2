"""``/v1/datasets``: upload a SCADA log as a data set or generate one (admin), train a set's
demand forecaster (admin), list and read data sets (read)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, Path, Request, Response, UploadFile, status

from app import crud, dataset_jobs, datasets
from app.api.deps import (
    AdminKey,
    Limit,
    Offset,
    ReadKey,
    SessionDep,
    SettingsDep,
    WriteSessionDep,
)
from app.api.responses import errors
from app.schemas import NO_CONTROL, DataSetGenerate, DataSetJobOut, DataSetOut, Page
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
    name: Annotated[
        str | None,
        Form(max_length=200, pattern=NO_CONTROL, description="label (no control characters)"),
    ] = None,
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
    written then. A ``name`` with a control character (a line break, a NUL …) is a 422 on
    ``name`` before the log is read, as a generated set's. The set is registered at once;
    a set of at least 8 training days also gets a job that trains its demand forecaster
    (``forecaster`` in the answer: its state).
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
    with request.app.state.read_sessions() as session:
        return dataset_jobs.dataset_outs(session, settings, [row])[0]


@router.post(
    "/generate",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=DataSetJobOut,
    responses=errors(400, 401, 403, 413),
)
def generate_dataset(
    body: DataSetGenerate,
    response: Response,
    session: WriteSessionDep,
    settings: SettingsDep,
    _: AdminKey,
) -> DataSetJobOut:
    """Queue the generation of a data set (what ``pumpsched data generate`` makes: seeded
    demand, the operator emulation, the EPANET simulator); a worker generates it, registers
    it and trains its demand forecaster (poll ``GET /v1/dataset-jobs/{id}``; the set's id
    is the job's)."""
    row = dataset_jobs.submit_generate(session, settings, body)
    session.commit()
    response.headers["Location"] = f"/v1/dataset-jobs/{row.id}"
    return DataSetJobOut.of(row)


@router.get("", response_model=Page[DataSetOut], responses=errors(401, 403))
def list_datasets(
    session: SessionDep,
    settings: SettingsDep,
    _: ReadKey,
    limit: Limit = 100,
    offset: Offset = 0,
) -> Page[DataSetOut]:
    """Data sets, newest first, each with the state of its demand forecaster."""
    rows, total = crud.list_datasets(session, limit, offset)
    return Page[DataSetOut](items=dataset_jobs.dataset_outs(session, settings, rows), total=total)


@router.get("/{dataset_id}", response_model=DataSetOut, responses=errors(401, 403, 404))
def get_dataset(
    dataset_id: DataSetId, session: SessionDep, settings: SettingsDep, _: ReadKey
) -> DataSetOut:
    """One data set, with the state of its demand forecaster."""
    row = crud.get_dataset(session, dataset_id)
    return dataset_jobs.dataset_outs(session, settings, [row])[0]


@router.post(
    "/{dataset_id}/forecaster",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=DataSetJobOut,
    responses=errors(401, 403, 404, 409),
)
def train_forecaster(
    dataset_id: DataSetId,
    response: Response,
    session: WriteSessionDep,
    settings: SettingsDep,
    _: AdminKey,
) -> DataSetJobOut:
    """Queue the training of the set's demand forecaster (``mpc`` plans on it); 409 when it
    is trained or being trained already, or when the set is too short to learn one."""
    row = dataset_jobs.queue_forecaster(
        session, settings, crud.get_dataset(session, dataset_id), asked=True
    )
    assert row is not None  # asked: refused with a ConflictError instead
    session.commit()
    response.headers["Location"] = f"/v1/dataset-jobs/{row.id}"
    return DataSetJobOut.of(row)
