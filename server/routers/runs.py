"""/api/runs: start, watch and stop tests on the rig."""
from __future__ import annotations

from fastapi import APIRouter, Depends, status
from starlette.concurrency import run_in_threadpool

from ..deps import get_runs, require_token
from ..models import RunRequest, RunStatus, answers
from ..services import RunService

router = APIRouter(prefix="/api/runs", tags=["runs"])


@router.post("", status_code=status.HTTP_201_CREATED, response_model=RunStatus,
             dependencies=[Depends(require_token)],
             responses=answers(400, 401, 403, 409, 413, 422, 502, 503, 507,
                               _403="a cross-site request; or a network rig (rig.kind = openfresco-tcp) to an "
                               "address not allowed by eadc serve --rig-host (default: none), or on a server "
                               "without --token",
                               _409="the rig already runs a test (the answer names it and how to stop it)",
                               _502="the network rig cannot be used: connection refused, timed out, or a bad "
                               "handshake (what the peer sent is never quoted)",
                               _503="the server is shutting down, or the recordings folder cannot be written",
                               _507="the recordings folder has less free space than eadc serve --min-free-mb"))
async def start_run(body: RunRequest, runs: RunService = Depends(get_runs)):
    """Start a run from a preset with overrides, or from a full config.
    Returns as soon as the run is built and moving (state ``running``, or
    ``created`` if building takes long); a config or ground-motion file the
    engine refuses is a 422, a recordings folder that cannot take the run a
    507 or 503, and nothing is recorded."""
    # validating a large config takes a while: in a thread, so the event
    # loop keeps answering (GET /api/health, the streams) meanwhile
    cfg = await run_in_threadpool(runs.build_config, body.preset, body.overrides, body.config)
    entry = await run_in_threadpool(runs.start_run, cfg)
    await run_in_threadpool(runs.wait_started, entry)
    return runs.status(entry)


# cheap and non-blocking: answered on the event loop, no thread-pool round trip
@router.get("", response_model=list[RunStatus], responses=answers())
async def list_runs(runs: RunService = Depends(get_runs)):
    """Runs started by this server since it started, newest first."""
    return [runs.status(e) for e in runs.runs()]


@router.get("/{run_id}", response_model=RunStatus, responses=answers(404))
async def get_run(run_id: str, runs: RunService = Depends(get_runs)):
    """State, progress, elapsed and simulated time, latest estimates, metrics, events."""
    return runs.status(runs.entry(run_id))


@router.post("/{run_id}/stop", response_model=RunStatus, dependencies=[Depends(require_token)],
             responses=answers(401, 403, 404, 413))
async def stop_run(run_id: str, runs: RunService = Depends(get_runs)):
    """Put the run into its safe state at the next step (hold the command,
    ramp it to the rest position); answers once the run has ended
    ``stopped`` with a finished recording (at most 30 s: a longer safe state
    goes on, state ``running``).  Stopping an ended run returns it unchanged."""
    entry = await run_in_threadpool(runs.stop, run_id)
    return runs.status(entry)


@router.post("/{run_id}/emergency-stop", response_model=RunStatus, dependencies=[Depends(require_token)],
             responses=answers(401, 403, 404, 413))
async def emergency_stop_run(run_id: str, runs: RunService = Depends(get_runs)):
    """The shortest way to rest that is never a jump: one step of hold, then
    a ramp at ``rig.safety.max_rate`` (or over
    ``rig.safety.emergency_ramp_time`` where no rate is set), through a stop
    code of its own in the loop; it also shortens a Stop's ramp under way
    (``stop_plan`` in the run's status says how long each takes).  Answers
    once the run has ended ``stopped``, as Stop does."""
    entry = await run_in_threadpool(runs.emergency_stop, run_id)
    return runs.status(entry)
