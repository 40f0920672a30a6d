"""Recording a running rig to MCAP over HTTP: ``POST`` starts one, ``GET``
gives its state, ``DELETE`` ends it. The file lies inside the service's data
folder, as the files of a rig given over HTTP do, and an existing file is
kept unless the request asks to overwrite it."""

from __future__ import annotations

import time
from typing import Annotated, Any, Literal, get_args

from fastapi import APIRouter, Request
from pydantic import BaseModel, ConfigDict, Field
from rigsync.rig.persist import Problem, confine_path
from rigsync.rig.recording import McapSink, RecordingError
from rigsync.rig.ros2 import DEFAULT_TOPICS, RESULT_TOPICS

from ..auth import RequireToken
from .deps import RigDep, errors
from .manage import data_root, refuse

router = APIRouter(tags=["recording"])

Topic = Literal[
    "depth/image_rect",
    "disparity",
    "scan/horizontal",
    "scan/vertical",
    "points2",
    "left/image_raw/compressed",
    "right/image_raw/compressed",
    "image_combine",
]
assert set(get_args(Topic)) == set(RESULT_TOPICS)  # one list of topics


class RecordingRequest(BaseModel):
    """What to record: the file (inside the data folder), for how long (no
    ``seconds`` or ``pairs``: until ``DELETE``), which derived topics (the
    raw pairs and camera infos always), and how chunks are compressed."""

    model_config = ConfigDict(extra="forbid")

    path: Annotated[str, Field(min_length=1, examples=["flights/sim.mcap"])]
    seconds: Annotated[float, Field(gt=0)] | None = None
    pairs: Annotated[int, Field(ge=1)] | None = None
    topics: list[Topic] | None = None
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    overwrite: bool = False


class RecordingState(BaseModel):
    """A recording's books: ``state`` waiting (no pair yet), recording,
    stopped or failed (``error`` says why); ``bytes`` on disk, ``pairs``
    written, ``dropped`` (pairs the recorder fell behind on), ``seconds`` of
    the rig recorded, ``files`` written."""

    rig: str
    state: str
    path: str
    files: list[str]
    pairs: int
    bytes: int
    dropped: int
    seconds: float
    topics: list[str]
    error: str | None


def _state(rig: RigDep, books: dict[str, Any]) -> dict[str, Any]:
    sink = rig.recording
    return {
        **books,
        "rig": rig.name,
        "path": str(sink.template),
        "topics": sorted(sink.mapping.topics),
    }


@router.post(
    "/rigs/{rig}/recording",
    response_model=RecordingState,
    status_code=201,
    responses=errors(
        401,
        404,
        409,
        422,
        e409="a recording of this rig is under way, or the file exists (overwrite: true)",
        e422="a field refused, or the path lies outside the service's data folder",
    ),
    summary="Start recording the rig to an MCAP file",
)
def start_recording(
    request: Request, _: RequireToken, rig: RigDep, body: RecordingRequest
) -> dict[str, Any]:
    path, problem = confine_path(body.path, data_root(request), "path")
    if problem is not None:
        raise refuse(422, [problem])
    assert path is not None
    if path.suffix != ".mcap":
        raise refuse(422, [Problem("path", f"must end in .mcap, got {body.path!r}")])
    if path.exists() and not body.overwrite:
        raise refuse(
            409, [Problem("path", f"{body.path!r} exists; give overwrite: true to replace it")]
        )
    if rig.recording is not None and not rig.recording.done.is_set():
        raise refuse(409, [Problem("rig", f"rig {rig.name!r} is recording already")])
    try:
        sink = _sink(rig, path, body)
    except ValueError as exc:  # a placeholder it does not know
        raise refuse(422, [Problem("path", str(exc).removeprefix("path: "))]) from None
    try:
        sink.open(time.time_ns())  # the file made (or refused) now, not at the first pair
    except RecordingError as exc:
        raise refuse(409, [Problem("path", str(exc))]) from None
    try:
        rig.start_recording(sink)
    except RuntimeError as exc:  # another request started one meanwhile
        sink.close()
        raise refuse(409, [Problem("rig", str(exc))]) from None
    return _state(rig, rig.recording_status() or sink.books())


def _sink(rig: Any, path: Any, body: RecordingRequest) -> McapSink:
    return McapSink(
        rig.name,
        path,
        topics=body.topics if body.topics is not None else sorted(DEFAULT_TOPICS),
        compression=body.compression,
        overwrite=body.overwrite,
        max_pairs=body.pairs,
        max_seconds=body.seconds,
        metadata={"config": {"rig": rig.config.model_dump_json()}},
    )


@router.get(
    "/rigs/{rig}/recording",
    response_model=RecordingState,
    responses=errors(401, 404, 422, e404="no rig of that name, or it was never recorded"),
    summary="The rig's recording: state, bytes, pairs, drops",
)
def get_recording(_: RequireToken, rig: RigDep) -> dict[str, Any]:
    return _state(rig, _recorded(rig, rig.recording_status()))


@router.delete(
    "/rigs/{rig}/recording",
    response_model=RecordingState,
    responses=errors(401, 404, 422, e404="no rig of that name, or it was never recorded"),
    summary="End the rig's recording (the file closed whole)",
)
def stop_recording(_: RequireToken, rig: RigDep) -> dict[str, Any]:
    books = _recorded(rig, rig.end_recording())
    return _state(rig, rig.recording_status() or books)


def _recorded(rig: RigDep, books: dict[str, Any] | None) -> dict[str, Any]:
    if books is None:
        raise refuse(404, [Problem("rig", f"rig {rig.name!r} has not been recorded")])
    return books
