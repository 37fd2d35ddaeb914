"""/api/recordings: the run files in the recordings folder."""
from __future__ import annotations

from fastapi import APIRouter, Depends, Response, status
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from ..deps import get_recordings, get_viewer, require_token
from ..models import RecordingDetail, RecordingSummary, ReplayRequest, ReplayStarted, answers
from ..services import RecordingService, ViewerService
from ..services.recordings import chunks

router = APIRouter(prefix="/api/recordings", tags=["recordings"])
_NOT_SERVED = "a recording that is a symbolic link or not a regular file: never served"
_WRITTEN = "the file of a running run, being written: wait until the run ends"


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
    200: {"content": {"application/octet-stream": {}}, "description": "the MCAP file"}})
def download(rec_id: str, recordings: RecordingService = Depends(get_recordings)):
    """The MCAP file itself (readable by the stock mcap tools, Rerun and
    Foxglove).  Refused (409) while its run is writing it: the file is
    complete, with its summary and footer, once the run has ended."""
    f, size = recordings.open(rec_id)
    return StreamingResponse(chunks(f, size), media_type="application/octet-stream", headers={
        "Content-Length": str(size), "Content-Disposition": f'attachment; filename="{rec_id}.mcap"'})


@router.get("/{rec_id}/report/{figure}.png", response_class=Response, responses={
    **answers(403, 404, 409, _403=_NOT_SERVED, _409=f"{_WRITTEN}; or the file cannot be read"),
    200: {"content": {"image/png": {}}, "description": "the figure"}})
async def report_figure(rec_id: str, figure: str, recordings: RecordingService = Depends(get_recordings)):
    """One of the engine's report figures (see GET /api/health for the names)."""
    png = await run_in_threadpool(recordings.figure, rec_id, figure)
    return Response(png, media_type="image/png")


@router.post("/{rec_id}/replay", status_code=status.HTTP_202_ACCEPTED, response_model=ReplayStarted,
             dependencies=[Depends(require_token)],
             responses=answers(400, 401, 403, 404, 409, 413, 422, 503, _503="this server runs no viewer (--no-viewer)",
                               _409=f"{_WRITTEN}; or the file cannot be read"))
def replay(rec_id: str, body: ReplayRequest | None = None, viewer: ViewerService = Depends(get_viewer)):
    """Stream the file into the Rerun viewer as a new recording (same blueprint);
    answers at once, the replay goes on in the server (its state is in
    GET /api/recordings/{id}).  The file is only read."""
    started = viewer.replay(rec_id, (body or ReplayRequest()).speed)
    return {**started, "viewer": viewer.info()}


@router.delete("/{rec_id}", status_code=status.HTTP_204_NO_CONTENT, dependencies=[Depends(require_token)],
               responses=answers(401, 403, 404, 409, 413, _409=_WRITTEN))
def delete_recording(rec_id: str, recordings: RecordingService = Depends(get_recordings),
                     viewer: ViewerService = Depends(get_viewer)):
    """Delete the file (refused for the file of the running run)."""
    recordings.delete(rec_id)
    viewer.forget(rec_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
