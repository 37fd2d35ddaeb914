"""/api/presets and /api/config/schema: what a run can be configured with."""
from __future__ import annotations

from fastapi import APIRouter, Depends

from engine.config import RunConfig

from ..deps import get_service
from ..models import Health, Preset
from ..service import RunService

router = APIRouter(prefix="/api", tags=["config"])


@router.get("/presets", response_model=list[Preset])
def list_presets(service: RunService = Depends(get_service)):
    """The paper's scenarios, each with the full config a run of it starts from."""
    return service.presets()


@router.get("/config/schema")
def config_schema() -> dict:
    """JSON schema of the run config (``engine.config.RunConfig``): units,
    ranges and choices of every field."""
    return RunConfig.model_json_schema()


@router.get("/health", response_model=Health, tags=["server"])
async def health(service: RunService = Depends(get_service)):
    """Server version, the rig's current run, the viewer's URLs, whether a token is needed."""
    return service.health()
