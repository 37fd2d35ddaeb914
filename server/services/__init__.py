"""The server's state, in three services that the routers are given
(FastAPI's "bigger applications": thin routers over objects that own the
state, injected through ``server.deps``):

* ``RecordingService`` -- the recordings folder and which file is written;
* ``ViewerService`` -- the Rerun viewer, live logging into it, replays;
* ``RunService`` -- the rig: one run at a time, the runs table, the taps;
* ``AlarmLog`` -- trips that latch until acknowledged, in alarms.jsonl;
* ``CampaignService`` -- simulation campaigns on a local Dask cluster, one
  at a time, never while a realtime run is live.

They know nothing of HTTP and refuse with ``server.errors`` exceptions.
``Services`` builds them in their order of dependence and starts and
closes them together.
"""
from __future__ import annotations

from dataclasses import dataclass

from .. import heap
from ..settings import Settings
from .alarms import AlarmLog
from .campaigns import CampaignService
from .recordings import IndexProgress, RecordingService
from .runs import RunService
from .viewer import ViewerService

__all__ = ["AlarmLog", "CampaignService", "RecordingService", "RunService", "Services", "ViewerService"]


@dataclass
class Services:
    settings: Settings
    recordings: RecordingService
    viewer: ViewerService
    runs: RunService
    campaigns: CampaignService
    alarms: AlarmLog

    @classmethod
    def build(cls, settings: Settings) -> "Services":
        recordings = RecordingService(settings)
        viewer = ViewerService(settings, recordings)
        runs = RunService(settings, recordings, viewer)
        alarms = AlarmLog(recordings.folder)
        runs.alarms = alarms
        campaigns = CampaignService(settings, recordings)
        # the two refuse each other: a campaign's workers would take a realtime loop's core
        runs.campaign_running = campaigns.busy
        campaigns.realtime_live = runs.realtime_live
        return cls(settings, recordings, viewer, runs, campaigns, alarms)

    def start(self) -> None:
        """The recordings folder, then the viewer (raises ``ViewerError``)."""
        heap.keep_large_blocks_mapped()    # a server runs for weeks: see server.heap
        self.recordings.start(progress=IndexProgress(self.recordings.folder))
        self.alarms.start()
        self.viewer.start()

    def close(self) -> None:
        """Stop the running test (safe state, finished file), then the viewer."""
        try:
            self.campaigns.close()
            self.runs.close()
        finally:
            try:
                self.viewer.close()
            finally:
                self.recordings.close()
