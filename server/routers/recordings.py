"""/api/recordings: the run files in the recordings folder."""
from __future__ import annotations

from fastapi import APIRouter, Depends, Response, status
from fastapi.responses import FileResponse

from ..deps import get_service, require_token
from ..models import MessageResponse, RecordingDetail, RecordingSummary, ReplayRequest, ReplayStarted
from ..service import RunService

router = APIRouter(prefix="/api/recordings", tags=["recordings"])
_404 = {404: {"model": MessageResponse}}


@router.get("", response_model=list[RecordingSummary])
def list_recordings(service: RunService = Depends(get_service)):
    """Every ``.mcap`` file of the folder, newest first, read from the files."""
    return service.recordings_list()


@router.get("/{rec_id}", response_model=RecordingDetail, responses=_404)
def get_recording(rec_id: str, service: RunService = Depends(get_service)):
    """One file's metadata: the summary plus its config and the run info."""
    return service.recording(rec_id)


@router.get("/{rec_id}/mcap", response_class=FileResponse, responses=_404)
def download(rec_id: str, service: RunService = Depends(get_service)):
    """The MCAP file itself (readable by the stock mcap tools, Rerun and Foxglove)."""
    path = service.recording_path(rec_id)
    return FileResponse(path, media_type="application/octet-stream", filename=path.name)


@router.get("/{rec_id}/report/{figure}.png", response_class=Response, responses={
    **_404, 200: {"content": {"image/png": {}}, "description": "the figure"}})
def report_figure(rec_id: str, figure: str, service: RunService = Depends(get_service)):
    """One of the engine's report figures (see GET /api/health for the names)."""
    return Response(service.figure(rec_id, figure), media_type="image/png")


@router.post("/{rec_id}/replay", status_code=status.HTTP_202_ACCEPTED, response_model=ReplayStarted,
             dependencies=[Depends(require_token)],
             responses={**_404, 503: {"model": MessageResponse, "description": "no viewer"},
                        409: {"model": MessageResponse, "description": "file being written or unreadable"}})
def replay(rec_id: str, body: ReplayRequest | None = None, service: RunService = Depends(get_service)):
    """Stream the file into the Rerun viewer as a new recording (same blueprint);
    answers at once, the replay goes on in the server (its state is in
    GET /api/recordings/{id}).  The file is only read."""
    replay = service.replay(rec_id, (body or ReplayRequest()).speed)
    return {**replay, "viewer": service.viewer_info()}


@router.delete("/{rec_id}", status_code=status.HTTP_204_NO_CONTENT, dependencies=[Depends(require_token)],
               responses={**_404, 409: {"model": MessageResponse, "description": "the file of a running run"}})
def delete_recording(rec_id: str, service: RunService = Depends(get_service)):
    """Delete the file (refused for the file of the running run)."""
    service.delete_recording(rec_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
