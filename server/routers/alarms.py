"""/api/alarms: the station's latched trips and their acknowledgement."""
from __future__ import annotations

from fastapi import APIRouter, Depends, Request

from ..deps import get_services, require_token
from ..models import AlarmAck, AlarmState, answers
from ..services import Services

router = APIRouter(prefix="/api/alarms", tags=["alarms"])


@router.get("", response_model=AlarmState, responses=answers())
def get_alarms(services: Services = Depends(get_services)):
    """Whether a trip is latched, the trips not acknowledged yet and the
    newest entries of the alarm log (``alarms.jsonl`` in the recordings
    folder, kept across restarts)."""
    return services.alarms.state()


@router.post("/ack", response_model=AlarmAck, dependencies=[Depends(require_token)], responses=answers(401, 403, 413))
def acknowledge(request: Request, services: Services = Depends(get_services)):
    """Acknowledge every trip so far: releases the latch that keeps the
    console's Start disabled.  Recorded with the wall-clock time and the
    client's address in the alarm log, and in the live run's events if a
    run is on the rig."""
    client = request.client.host if request.client else None
    entry = services.runs.acknowledge(client)
    return {**entry, **services.alarms.state()}
