"""/api/replays: the replays into the Rerun viewer, listed and stopped (a
replay is started from its recording: POST /api/recordings/{id}/replay)."""
from __future__ import annotations

from fastapi import APIRouter, Depends
from starlette.concurrency import run_in_threadpool

from ..deps import get_viewer, require_token
from ..models import Replay, answers
from ..services import ViewerService

router = APIRouter(prefix="/api/replays", tags=["recordings"])


@router.get("", response_model=list[Replay], responses=answers())
async def list_replays(viewer: ViewerService = Depends(get_viewer)):
    """Every replay of this server, newest first: all that run (at most
    eadc serve --max-replays) and the last 1000 that ended."""
    return viewer.all_replays()


@router.post("/{replay_id}/stop", response_model=Replay, dependencies=[Depends(require_token)],
             responses=answers(401, 403, 404, 413, _404="no such replay"))
async def stop_replay(replay_id: str, viewer: ViewerService = Depends(get_viewer)):
    """End the replay at its next batch (what it sent stays in the viewer);
    answers once its thread has ended, state ``stopped``.  Stopping an
    ended replay returns it unchanged."""
    return await run_in_threadpool(viewer.stop_replay, replay_id)
