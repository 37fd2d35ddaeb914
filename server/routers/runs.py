"""/api/runs: start, watch and stop tests on the rig."""
from __future__ import annotations

from fastapi import APIRouter, Depends, status
from starlette.concurrency import run_in_threadpool

from ..deps import get_service, require_token
from ..models import MessageResponse, RunRequest, RunStatus, ValidationErrorResponse
from ..service import RunService

router = APIRouter(prefix="/api/runs", tags=["runs"])


@router.post("", status_code=status.HTTP_201_CREATED, response_model=RunStatus,
             dependencies=[Depends(require_token)],
             responses={409: {"model": MessageResponse, "description": "the rig already runs a test"},
                        422: {"model": ValidationErrorResponse, "description": "each bad field"},
                        401: {"model": MessageResponse}})
async def start_run(body: RunRequest, service: RunService = Depends(get_service)):
    """Start a run from a preset with overrides, or from a full config.
    Returns as soon as the run is built and moving (state ``running``, or
    ``created`` if building takes long); a config or ground-motion file the
    engine refuses is a 422 and nothing is recorded."""
    cfg = service.build_config(body.preset, body.overrides, body.config)
    entry = service.start_run(cfg)
    await run_in_threadpool(service.wait_started, entry)
    return service.status(entry)


# cheap and non-blocking: answered on the event loop, no thread-pool round trip
@router.get("", response_model=list[RunStatus])
async def list_runs(service: RunService = Depends(get_service)):
    """Runs started by this server since it started, newest first."""
    return [service.status(e) for e in service.runs()]


@router.get("/{run_id}", response_model=RunStatus, responses={404: {"model": MessageResponse}})
async def get_run(run_id: str, service: RunService = Depends(get_service)):
    """State, progress, elapsed and simulated time, latest estimates, metrics, events."""
    return service.status(service.entry(run_id))


@router.post("/{run_id}/stop", response_model=RunStatus, dependencies=[Depends(require_token)],
             responses={404: {"model": MessageResponse}, 401: {"model": MessageResponse}})
async def stop_run(run_id: str, service: RunService = Depends(get_service)):
    """Put the run into its safe state at the next step (hold the command,
    ramp it to the rest position); answers once the run has ended
    ``stopped`` with a finished recording (at most 30 s: a longer safe state
    goes on, state ``running``).  Stopping an ended run returns it unchanged."""
    entry = await run_in_threadpool(service.stop, run_id)
    return service.status(entry)
