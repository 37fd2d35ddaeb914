"""/api/recordings: the run files in the recordings folder."""
from __future__ import annotations

from fastapi import APIRouter, Depends, Query, Request, Response, status
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from ..deps import client_host, get_recordings, get_viewer, require_token
from ..models import (Notes, NotesSaved, RecordingDetail, RecordingSignals, RecordingSummary, ReplayRequest,
                      ReplayStarted, answers)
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


@router.get("", response_model=list[RecordingSummary], responses=answers())
def list_recordings(recordings: RecordingService = Depends(get_recordings)):
    """Every ``.mcap`` file of the folder, newest first, read from the files."""
    return recordings.list()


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
