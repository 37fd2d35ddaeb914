"""/api/presets, /api/config/schema and /api/health: what a run can be
configured with, and the server itself."""
from __future__ import annotations

from fastapi import APIRouter, Depends, Request
from starlette.concurrency import run_in_threadpool

from engine import __version__, report
from engine.config import RunConfig

from ..deps import client_host, get_services, require_token
from ..models import Health, Preset, RunPlan, RunRequest, answers
from ..services import Services

router = APIRouter(prefix="/api", tags=["config"])


@router.get("/presets", response_model=list[Preset], responses=answers())
def list_presets(services: Services = Depends(get_services)):
    """The paper's scenarios, each with the full config a run of it starts from."""
    return services.runs.presets()


@router.get("/config/schema", responses=answers())
def get_config_schema() -> dict:
    """JSON schema of the run config (``engine.config.RunConfig``): units,
    ranges and choices of every field."""
    return RunConfig.model_json_schema()


# a POST like every other (the token where one is set, the Origin check): its body is a run request
@router.post("/config/plan", response_model=RunPlan, dependencies=[Depends(require_token)],
             responses=answers(400, 401, 403, 413, 422))
async def plan_run(body: RunRequest, services: Services = Depends(get_services)):
    """What a run of this request would hold to, before it starts: its
    interlock limits (derived defaults filled in), what Stop and Emergency
    stop would do from rest, the realtime watchdog's limits.  The same
    engine rules the run uses (``engine.safety``); nothing moves, nothing is
    recorded.  A bad request is the 422 POST /api/runs would answer."""
    cfg = await run_in_threadpool(services.runs.build_config, body.preset, body.overrides, body.config)
    return services.runs.plan(cfg)


@router.get("/health", response_model=Health, tags=["server"], responses=answers())
async def get_health(request: Request, services: Services = Depends(get_services)):
    """Server version, the rig's current run, the viewer's URLs (by the name
    the client reached this server by), whether a token is needed."""
    s = services.settings
    return {"status": "ok", "version": __version__, "active_run": services.runs.active_run(),
            "rig": s.rig, "recordings": str(services.recordings.folder),
            "viewer": services.viewer.info(client_host(request)),
            "token_required": s.token is not None, "figures": list(report.FIGURES),
            "stream_clients": services.runs.stream_clients, "max_stream_clients": s.max_stream_clients,
            "alarms_latched": bool(pending := services.alarms.unacknowledged()), "alarms_unacknowledged": len(pending)}
