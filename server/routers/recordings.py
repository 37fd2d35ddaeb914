"""/api/recordings: the run files in the recordings folder."""
from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Depends, Query, Request, Response, status
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from ..deps import client_host, get_recordings, get_viewer, require_token
from engine.recording.export import MEDIA_TYPES, SUFFIXES, ExportError

from ..errors import Conflict, InvalidConfig
from ..index import IndexQueryError, parse_time
from ..index import Query as IndexQuery
from ..models import (Notes, NotesSaved, RecordingDetail, RecordingPage, RecordingSignals, RecordingSummary,
                      ReplayRequest, ReplayStarted, RetentionDone, RetentionRequest, answers)
from ..services import RecordingService, ViewerService
from ..services.recordings import chunks

router = APIRouter(prefix="/api/recordings", tags=["recordings"])
_NOT_SERVED = "a recording that is a symbolic link or not a regular file: never served"
_WRITTEN = "the file of a running run, being written: wait until the run ends"
_BINARY = {"schema": {"type": "string", "format": "binary"}}
WARNING_HEADER = "X-Recording-Warning"


def header_text(text: str) -> str:
    """``text`` as an HTTP header value: ASCII (others escaped), one line, bounded."""
    return " ".join(text.encode("ascii", "backslashreplace").decode("ascii").split())[:1000]


_PAGED = ("limit", "cursor", "sort", "preset", "rig", "compensator", "state", "mode", "since", "until", "q")


@router.get("", response_model=RecordingPage | list[RecordingSummary],
            responses=answers(422, _422="a sort, cursor, time or limit it cannot take (the entry says which)"))
def list_recordings(
        request: Request,
        limit: int = Query(50, ge=1, le=500, description="recordings per page"),
        cursor: str | None = Query(None, max_length=2000, description="next_cursor of the previous page"),
        sort: str = Query("-start", max_length=40, description="start, id, preset, rig, compensator, state, "
                          "duration, steps, size, nrms_pct, delay_ms, peak_pct, tau_hat or k_hat; a leading - "
                          "for descending"),
        preset: str | None = Query(None, max_length=200), rig: str | None = Query(None, max_length=200),
        compensator: str | None = Query(None, max_length=200),
        state: str | None = Query(None, max_length=40, description="completed, stopped, aborted, failed, "
                                  "incomplete, running, unreadable (and any state a newer reader gives)"),
        mode: str | None = Query(None, max_length=40, description="realtime or fast"),
        since: str | None = Query(None, max_length=64, description="runs started at or after: ISO 8601 date or "
                                  "time, UTC unless it says otherwise"),
        until: str | None = Query(None, max_length=64, description="runs started before: ISO 8601"),
        q: str | None = Query(None, max_length=200, description="text in the id, the notes or the preset"),
        recordings: RecordingService = Depends(get_recordings)):
    """The recordings, from the folder's index (never by opening every file).

    With any parameter: one page (``RecordingPage``), sorted and filtered,
    with the total that match and the cursor of the next page.  With none:
    the old answer, a list of the newest ``LIST_CAP`` (1000) recordings,
    newest first; page with ``limit``/``cursor`` for more."""
    if not any(k in request.query_params for k in _PAGED):
        return recordings.list()
    try:
        query = IndexQuery(limit=limit, cursor=cursor, sort=sort, preset=preset, rig=rig, compensator=compensator,
                           state=state, mode=mode, since_ns=parse_time("since", since),
                           until_ns=parse_time("until", until), q=q)
        return recordings.page(query)
    except IndexQueryError as exc:
        raise InvalidConfig([{"key": f"query.{exc.key}", "value": exc.value, "message": str(exc)}]) from None


@router.post("/retention", response_model=RetentionDone, dependencies=[Depends(require_token)],
             responses=answers(400, 401, 403, 409, 413, 422, _409="a recording of that name is in the archive already "
                               "(nothing was moved)", _422="neither older_than_days nor budget_mb, or out of range"))
def apply_retention(body: RetentionRequest, recordings: RecordingService = Depends(get_recordings)):
    """Archive or delete the recordings started more than ``older_than_days``
    ago, and/or the oldest until the folder holds at most ``budget_mb``;
    never the one a run is writing.  ``dry_run`` says what would be done."""
    if body.older_than_days is None and body.budget_mb is None:
        raise InvalidConfig([{"key": "older_than_days", "value": None,
                              "message": "give older_than_days, budget_mb or both"}])
    try:
        return recordings.retention(body.older_than_days, body.budget_mb, body.action, body.dry_run)
    except FileExistsError as exc:
        raise Conflict(str(exc)) from None


@router.get("/{rec_id}", response_model=RecordingDetail, responses=answers(403, 404, _403=_NOT_SERVED))
def get_recording(rec_id: str, recordings: RecordingService = Depends(get_recordings),
                  viewer: ViewerService = Depends(get_viewer)):
    """One file's metadata: the summary plus its config, the run info, the
    figures that apply and the replays started."""
    return {**recordings.detail(rec_id), "replays": viewer.replays(rec_id)}


@router.get("/{rec_id}/mcap", response_class=StreamingResponse, responses={
    **answers(403, 404, 409, _403=_NOT_SERVED, _409=_WRITTEN),
    200: {"content": {"application/octet-stream": _BINARY}, "description": "the MCAP file"}})
def download_recording(rec_id: str, recordings: RecordingService = Depends(get_recordings)):
    """The MCAP file itself (readable by the stock mcap tools, Rerun and
    Foxglove).  Refused (409) while its run is writing it: the file is
    complete, with its summary and footer, once the run has ended."""
    f, size = recordings.open(rec_id)
    return StreamingResponse(chunks(f, size), media_type="application/octet-stream", headers={
        "Content-Length": str(size), "Content-Disposition": f'attachment; filename="{rec_id}.mcap"'})


_EXPORT_TYPES = {**MEDIA_TYPES, "json": "application/json"}


@router.get("/{rec_id}/export", response_class=StreamingResponse, responses={
    **answers(403, 404, 409, 422, _403=_NOT_SERVED, _409=f"{_WRITTEN}; or the file cannot be read",
              _422="a format, channel, every, from or to it cannot take (the entry says which)"),
    200: {"content": {t: _BINARY for t in _EXPORT_TYPES.values()},
          "description": "the export, streamed as the recording is read chunk by chunk"}})
def export_recording(
        rec_id: str,
        format: Literal["parquet", "csv", "mat", "h5", "json"] = Query(
            description="parquet (units in field metadata, the rest in key-value metadata), csv (the table; "
            "its sidecar is format=json), mat (MATLAB v5 structs), h5 (HDF5: dataset /steps, attributes), "
            "json (the CSV's sidecar: columns and units, events, config, info, metrics, run)"),
        channels: str | None = Query(None, max_length=2000, description="comma-separated fields (d,y,tau_hat) "
                                     "or topics (/eadc/estimates); t always; default every field"),
        every: int = Query(1, ge=1, le=10**9, description="keep steps 0, every, 2 every, ..."),
        t_from: float | None = Query(None, alias="from", description="first time kept, s from the run's start"),
        t_to: float | None = Query(None, alias="to", description="last time kept, s"),
        recordings: RecordingService = Depends(get_recordings)):
    """The recording as one table of its steps (a column per field, with
    its unit) and its events and config where the format keeps them; the
    same files as ``eadc export``.  Streamed: the file is read chunk by
    chunk, never whole (MATLAB and HDF5 are written to a temporary file of
    the folder first, as their libraries need to seek)."""
    names = [c for c in (channels or "").split(",") if c] or None
    try:
        pieces = recordings.export(rec_id, format, names, every, t_from, t_to)
    except ExportError as exc:
        raise InvalidConfig([{"key": "query", "value": None, "message": str(exc)}]) from None
    suffix = ".json" if format == "json" else SUFFIXES[format]
    name = f"{rec_id}.csv.json" if format == "json" else f"{rec_id}{suffix}"
    return StreamingResponse(pieces, media_type=_EXPORT_TYPES[format],
                             headers={"Content-Disposition": f'attachment; filename="{name}"'})


@router.get("/{rec_id}/report/{figure}.png", response_class=Response, responses={
    **answers(403, 404, 409, _403=_NOT_SERVED, _409=f"{_WRITTEN}; or the file cannot be read"),
    200: {"content": {"image/png": _BINARY}, "description": "the figure", "headers": {WARNING_HEADER: {
        "description": "a cut or damaged file: the steps read and the steps lost", "schema": {"type": "string"}}}}})
async def get_report_figure(rec_id: str, figure: str, recordings: RecordingService = Depends(get_recordings)):
    """One of the engine's report figures (see GET /api/health for the names).
    A cut or damaged file is drawn from its readable steps: the figure's
    title says so, and the ``X-Recording-Warning`` header says which steps
    are lost.  A file with no readable step is a 409."""
    png = await run_in_threadpool(recordings.figure, rec_id, figure)
    warning = await run_in_threadpool(recordings.warning, rec_id)
    headers = {WARNING_HEADER: header_text(warning)} if warning else None
    return Response(png, media_type="image/png", headers=headers)


@router.post("/{rec_id}/replay", status_code=status.HTTP_202_ACCEPTED, response_model=ReplayStarted,
             dependencies=[Depends(require_token)],
             responses=answers(400, 401, 403, 404, 409, 413, 422, 429, 503,
                               _503="this server runs no viewer (--no-viewer)",
                               _409=f"{_WRITTEN}; or the file cannot be read",
                               _422="speed below eadc serve --min-replay-speed (default 0.1), or out of range",
                               _429="eadc serve --max-replays replays run already (default 2): stop one with "
                               "POST /api/replays/{id}/stop"))
def replay_recording(rec_id: str, request: Request, body: ReplayRequest | None = None,
                     viewer: ViewerService = Depends(get_viewer)):
    """Stream the file into the Rerun viewer as a new recording (same blueprint),
    at ``speed`` times real time or, with ``fastest``, as fast as possible;
    answers at once, the replay goes on in the server (its state is in
    GET /api/recordings/{id} and GET /api/replays; stop it with
    POST /api/replays/{id}/stop).  At most eadc serve --max-replays run at
    once (default 2), none slower than --min-replay-speed (default 0.1).
    The file is only read."""
    body = body or ReplayRequest()
    started = viewer.replay(rec_id, body.speed, body.fastest)
    return {**started, "viewer": viewer.info(client_host(request))}


@router.get("/{rec_id}/signals", response_model=RecordingSignals,
            responses=answers(403, 404, 409, 422, _403=_NOT_SERVED, _409=f"{_WRITTEN}; or the file cannot be read",
                              _422="points out of range (2-20000)"))
async def get_recording_signals(rec_id: str, points: int = Query(
        2000, ge=2, le=20000, description="values per signal at most (a minimum and a maximum per bucket)"),
        recordings: RecordingService = Depends(get_recordings)):
    """The recording decimated for a plot (a cut or damaged file: its readable
    steps, with a ``warning`` naming the lost ones; no readable step: 409):
    per bucket of steps the minimum and maximum of tau_hat, k_hat, d, r, y, y - d, F (and the true values on a
    simulated rig), never more than ``points`` values a signal; with the
    run's metrics (J1 delay_ms, J2 nrms_pct, J3 peak_pct).  What the
    dashboard's compare view overlays."""
    return await run_in_threadpool(recordings.signals, rec_id, points)


@router.get("/{rec_id}/notes", response_model=NotesSaved,
            responses=answers(403, 404, 409, _403="the notes file is a symbolic link: never read",
                              _409="the notes file is not notes (it says how to fix it)"))
def get_recording_notes(rec_id: str, recordings: RecordingService = Depends(get_recordings)):
    """The operator's notes on a recording (``<id>.notes.json`` beside it)."""
    return recordings.notes(rec_id)


@router.post("/{rec_id}/notes", response_model=NotesSaved, dependencies=[Depends(require_token)],
            responses=answers(400, 401, 403, 404, 413, 422, 503, 507,
                              _503="the notes cannot be written (the recording is untouched)",
                              _507="the disk is full (the recording is untouched)"))
def save_recording_notes(rec_id: str, body: Notes, recordings: RecordingService = Depends(get_recordings)):
    """Replace the notes on a recording: written to ``<id>.notes.json`` beside
    it, whole; the MCAP file is never rewritten.  Deleted with the recording."""
    return recordings.save_notes(rec_id, body.text)


@router.delete("/{rec_id}", status_code=status.HTTP_204_NO_CONTENT, dependencies=[Depends(require_token)],
               responses=answers(401, 403, 404, 409, 413, _409=_WRITTEN))
def delete_recording(rec_id: str, recordings: RecordingService = Depends(get_recordings),
                     viewer: ViewerService = Depends(get_viewer)):
    """Delete the file and its notes (refused for the file of the running run)."""
    recordings.delete(rec_id)
    viewer.forget(rec_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
