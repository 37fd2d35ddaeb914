"""/api/campaigns: many simulation runs on a local Dask cluster, planned from
a spec (engine.campaign), watched, stopped, reported.  Never the rig."""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, status
from fastapi.responses import FileResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool

from ..deps import get_campaigns, require_token
from ..models import Body, answers
from ..services.campaigns import CampaignService, unavailable_without_dask

router = APIRouter(prefix="/api/campaigns", tags=["campaigns"])
_LINKED = "the campaign folder or its results file is a symbolic link: never read, nor written into"


class CampaignRequest(Body):
    """A campaign spec as ``eadc campaign SPEC.toml`` takes it, as JSON:
    ``preset`` (or ``config``: an inline config table, or a TOML file in the
    server's data folders), ``repeats``, ``set``, ``grid``, ``random``,
    ``keep_files``, ``rehearse`` (the id of a recording of this server)."""

    spec: dict[str, Any] = Field(description="the campaign spec (docs/campaigns.md)",
                                 examples=[{"preset": "sim3", "repeats": 2, "set": {"duration": 2.0},
                                            "grid": {"compensator.alpha": [10.0, 20.0]}}])
    workers: int | None = Field(None, ge=1, le=64, description="worker processes (default: eadc serve "
                                "--campaign-workers)")


class CampaignStatus(BaseModel):
    model_config = ConfigDict(extra="allow")

    id: str
    state: str = Field(description="running, completed, stopped, failed (or unreadable)")
    reason: str | None = None
    done: int = 0
    failed: int = 0
    total: int = 0
    progress: float = 0.0


class CampaignReport(BaseModel):
    id: str
    markdown: str
    figures: list[str]
    seconds: float


@router.post("", status_code=status.HTTP_201_CREATED, response_model=CampaignStatus,
             operation_id="start_campaign", dependencies=[Depends(require_token)],
             responses=answers(400, 401, 403, 409, 413, 422, 503,
                               _409="a realtime run is live, or another campaign runs",
                               _422="a bad spec or sample; a ground-motion file outside eadc serve --data-dir; "
                               "more samples than eadc serve --max-campaign-samples (default 10000), or more "
                               "simulated time (samples x the longest duration) than --max-campaign-hours "
                               "(default 30)",
                               _503="dask is not installed on this server"))
async def start_campaign(body: CampaignRequest, campaigns: CampaignService = Depends(get_campaigns)):
    """Plan and start a campaign (every sample is checked first: a bad one is
    a 422 and nothing runs).  Refused while a realtime run is live: the
    workers would take the loop's core.  Bounded before anything is
    planned: at most eadc serve --max-campaign-samples samples (default
    10000) and --max-campaign-hours of simulated time (default 30 h,
    samples x the longest duration a sample can have).  A sample's
    excitation.file must be in the server's data folders (--data-dir)."""
    await run_in_threadpool(unavailable_without_dask)   # importing dask takes ~0.3 s: not on the event loop
    entry = await run_in_threadpool(campaigns.start, body.spec, body.workers)
    return entry.status()


@router.get("", response_model=list[CampaignStatus], operation_id="list_campaigns", responses=answers())
async def list_campaigns(campaigns: CampaignService = Depends(get_campaigns)):
    """This server's campaigns and those in its campaigns folder, newest first."""
    return await run_in_threadpool(campaigns.list)


@router.get("/{campaign_id}", response_model=CampaignStatus, operation_id="get_campaign",
            responses=answers(403, 404, _403=_LINKED))
async def get_campaign(campaign_id: str, campaigns: CampaignService = Depends(get_campaigns)):
    """Progress (samples done and failed of the total), state and summary."""
    return (await run_in_threadpool(campaigns.entry, campaign_id)).status()


@router.post("/{campaign_id}/stop", response_model=CampaignStatus, operation_id="stop_campaign",
             dependencies=[Depends(require_token)], responses=answers(401, 403, 404, 413))
async def stop_campaign(campaign_id: str, campaigns: CampaignService = Depends(get_campaigns)):
    """Stop after the samples under way; the samples done stay in the results."""
    return (await run_in_threadpool(campaigns.stop, campaign_id)).status()


@router.get("/{campaign_id}/report", response_model=CampaignReport, operation_id="campaign_report",
            responses=answers(403, 404, 409, _409="the campaign is still running", _403=_LINKED))
async def campaign_report(campaign_id: str, campaigns: CampaignService = Depends(get_campaigns)):
    """Write the report (J2 heat maps, stable region, recommended setting) and
    return its Markdown and figure names."""
    return await run_in_threadpool(campaigns.report, campaign_id)


@router.get("/{campaign_id}/files/{name}", response_class=FileResponse, operation_id="campaign_file",
            responses={**answers(403, 404, _403=_LINKED), 200: {"content": {"image/png": {}, "application/octet-stream": {}},
                                             "description": "a figure (.png), the results (.parquet) or "
                                             "the report (.md)"}})
async def campaign_file(campaign_id: str, name: str, campaigns: CampaignService = Depends(get_campaigns)):
    """A file of the campaign's folder: its figures, results.parquet, report.md."""
    return FileResponse(await run_in_threadpool(campaigns.file, campaign_id, name))
