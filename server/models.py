"""The API's pydantic models: request bodies and responses (and so the
OpenAPI schema at /docs).  The run configuration itself is
``engine.config.RunConfig``; its schema is served at /api/config/schema."""
from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, model_validator
from pydantic_core import PydanticCustomError

from .errors import unsafe_text

UNSAFE_BODY = "unsafe_body"


class Body(BaseModel):
    """A request body: strict (``{"fastest": 0}`` is no boolean), and
    refused before validation where no answer could quote it back: a string
    or key holding a lone UTF-16 surrogate, or nesting deeper than
    ``server.errors.MAX_DEPTH`` (the 422 names the key, never the value)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    @model_validator(mode="before")
    @classmethod
    def _quotable(cls, data: Any) -> Any:
        found = unsafe_text(data)
        if found:
            key, message = found
            raise PydanticCustomError(UNSAFE_BODY, "{message}", {"key": key, "message": message})
        return data


class FieldError(BaseModel):
    """One bad field of a request."""

    key: str = Field(description="dotted key, e.g. rig.tau; (config) for a rule across fields")
    value: Any = Field(None, description="the value given (null for a whole section)")
    message: str = Field(description="what is wrong and what is allowed")


class ValidationErrorResponse(BaseModel):
    detail: list[FieldError]


class MessageResponse(BaseModel):
    detail: str = Field(description="what went wrong and what to do about it")


_ANSWERS = {
    400: "the body cannot be read: not UTF-8 text, nested too deeply for the JSON reader, or an integer of "
         "more than 4300 digits (the answer says which)",
    401: "this server has a token (eadc serve --token) and the request's was missing or wrong",
    403: "a cross-site request: its Origin is not this server's",
    429: "the server runs as many of these at once as it allows (the answer names the eadc serve flag)",
    502: "the network rig the run connects to failed: refused, timed out, or a bad handshake",
    404: "no such run or recording",
    409: "the state does not allow it now",
    413: "the request body is above the server's limit (eadc serve --max-body-kb)",
    421: "the Host header is not a name of this server (eadc serve --allowed-host)",
    422: "each bad field",
    503: "the server cannot do it (shutting down, no viewer, an unwritable recordings folder)",
    507: "the recordings folder is (nearly) full (eadc serve --min-free-mb)",
}


def answers(*codes: int, **described: str) -> dict:
    """The OpenAPI ``responses`` of a route's error answers: ``{"detail":
    a sentence}``, 422 ``{"detail": [FieldError, ...]}``.  Every route may
    answer 421; ``described`` overrides a description (``_409="..."``).
    Declaring 422 replaces FastAPI's own ``{loc, msg, type}``, which this
    server never sends."""
    out = {}
    for code in sorted({421, *codes}):
        model = ValidationErrorResponse if code == 422 else MessageResponse
        out[code] = {"model": model, "description": described.get(f"_{code}", _ANSWERS[code])}
    return out


class Event(BaseModel):
    model_config = ConfigDict(extra="allow")

    t: float = Field(description="run time of the event, s")
    kind: str
    severity: Literal["info", "warning", "alarm"] = Field(
        "warning", description="info: as planned; warning: needs the operator's eye; alarm: the test ends "
        "or ended for a fault (engine.events)")
    message: str
    values: dict[str, Any] = {}


class Timing(BaseModel):
    """Real-time health of a run (``engine.run.Run.status()["timing"]``):
    empty in fast mode on a simulated rig."""

    model_config = ConfigDict(extra="allow")

    overruns: int | None = Field(None, description="steps that started after their release time")
    overrun_pct: float | None = Field(None, description="overruns per step so far, %")
    lateness_p99_us: float | None = Field(None, description="99th percentile of the lateness over the last "
                                          "second (the whole run in the final metrics), us")
    lateness_max_us: float | None = Field(None, description="worst lateness of the run, us")
    stretched_s: float | None = Field(None, description="how much late steps stretched the test, s")
    max_consecutive_overruns: int | None = Field(None, description="watchdog: overruns in a row that end "
                                                 "the run (0: off)")
    max_overrun_fraction: float | None = Field(None, description="watchdog: fraction of late steps in a "
                                               "window that ends the run")
    overrun_window_steps: int | None = Field(None, description="watchdog: the window of that fraction, steps")
    rtt_p50_us: float | None = Field(None, description="network rig: median round trip (last second), us")
    rtt_p99_us: float | None = Field(None, description="network rig: 99th percentile round trip, us")


class SafetyLimits(BaseModel):
    """The interlock limits of a run with the derived defaults filled in
    (``engine.safety.limits``); a margin is a peak against one of them."""

    model_config = ConfigDict(extra="allow")

    max_r: float = Field(description="limit on |r|, m")
    max_y: float = Field(description="limit on |y|, m")
    max_F: float = Field(description="limit on |F|, N")
    max_error: float = Field(description="limit on |r_{k-1} - y_k|, m")
    max_rate: float | None = Field(None, description="limit on |r_k - r_{k-1}| / dt, m/s (null: none)")
    hold_time: float = Field(description="safe state: hold, s")
    ramp_time: float = Field(description="safe state: ramp to rest at least, s")
    rest_position: float = Field(description="safe state: where the ramp ends, m")
    emergency_ramp_time: float = Field(description="emergency stop without max_rate: its ramp, s")
    min_stability_margin: float | None = Field(
        None, description="a stability margin below this ends the run (null: not checked by this engine)")


class StopPlan(BaseModel):
    """What Stop and Emergency stop would do now, from the last command
    sent (``engine.safety.ramp_steps`` and ``emergency_ramp_steps``)."""

    paced: bool = Field(description="the safe state runs at dt on the wall clock (realtime, or a real rig); "
                        "otherwise it is computed at once")
    r_hold: float = Field(description="the command held, m (the last one sent)")
    hold_s: float = Field(description="Stop: hold the command this long, s")
    ramp_s: float = Field(description="Stop: then ramp to rest over this long, s")
    emergency_hold_s: float = Field(description="Emergency stop: one step of hold, s")
    emergency_ramp_s: float = Field(description="Emergency stop: ramp at max_rate (or over "
                                    "emergency_ramp_time without one), s")
    rate_limited: bool = Field(description="the emergency ramp runs at rig.safety.max_rate")


class RunStatus(BaseModel):
    """A run as ``engine.run.Run.status()`` reports it, plus where to find its
    recording in this API.  Fields the engine adds later pass through, as
    do ``actuators`` (2) and ``actuator_safety`` (each actuator's limits,
    as ``safety``: rig.safety with its own rig.actuators[i].safety), which
    only a run with two actuators has (declared fields would add nulls to
    every other run's answer)."""

    model_config = ConfigDict(extra="allow")

    id: str
    preset: str | None
    state: str = Field(description="created, running, completed, stopped, aborted or failed")
    reason: str | None = Field(None, description="why the run ended, where it did not complete; during a "
                               "safe state, why it began")
    verdict: str = Field("running", description="what the rig does or did (engine.run.VERDICTS): running, "
                         "safe-state, completed, completed-not-realtime, stopped, emergency-stopped, aborted "
                         "or failed; a refinement of state (docs/server.md)")
    cause: str | None = Field(None, description="the rule behind the verdict: interlock:<limit>, "
                              "watchdog:<limit>, stop, emergency-stop, late-steps, stretched, network, ...")
    progress: float = Field(description="0-1")
    steps: int = Field(description="steps done")
    n_steps: int = Field(description="steps planned")
    simulated_s: float = Field(description="simulated time reached, s")
    elapsed_s: float = Field(description="wall time since the start, s")
    started_at: str | None = Field(None, description="ISO 8601, UTC")
    latest: dict[str, float | None] = Field(
        description="tau_hat (s), k_hat, d (m), y (m), tracking_error y - d (m) of the last step drained")
    metrics: dict[str, Any] = Field(description="metrics (when the run has ended)")
    stability: dict[str, Any] | None = Field(
        None, description="RTHS runs: the latest live stability margin (engine.stability): t (s), margin "
        "(critical / effective delay, above 1 stable; null: stable whatever the delay, or a lead), "
        "critical_delay_ms, effective_delay_ms, frequency_hz, k_e (N/m), c_e (N s/m), delay_independent")
    events: list[Event] = []
    recording: str | None = Field(None, description="path of the MCAP file on the server")
    recording_id: str | None = Field(None, description="id of the file in /api/recordings")
    mode: str = Field(description="fast or realtime")
    rig: str = Field(description="rig kind")
    compensator: str = Field(description="compensator kind")
    timing: Timing = Field(default_factory=Timing)
    safety: SafetyLimits
    stop_plan: StopPlan
    has_force: bool = Field(description="the rig reports a specimen force F (a first-order plant does not)")
    config: dict[str, Any] | None = Field(
        None, description="the run's full config (GET and POST answers; not in the stream's status)")


class RunRequest(Body):
    """Either a preset with overrides, or a full configuration: ``config``
    goes with neither ``preset`` nor ``overrides`` (the schema says so with
    ``not``; such a body is a 422 naming ``config``)."""

    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra={
        "not": {"anyOf": [{"required": ["config", "preset"]}, {"required": ["config", "overrides"]}]},
        "examples": [
        {"preset": "sim3"},
        {"preset": "case1", "overrides": {"mode": "realtime", "compensator": {"alpha": 20}}},
        {"config": {"duration": 5, "excitation": {"kind": "sine", "frequency": 1.0, "ramp": 0.5}}},
    ]})

    preset: str | None = Field(None, description="one of GET /api/presets")
    overrides: dict[str, Any] | None = Field(
        None, description="nested keys of the run config applied on top of the preset")
    config: dict[str, Any] | None = Field(
        None, description="a full run config (schema: GET /api/config/schema); missing keys take defaults")


class RunPlan(BaseModel):
    """What a run would hold to, computed by the engine's rules before it
    starts.  A run with two actuators also has ``actuators`` (2) and
    ``actuator_safety`` (each actuator's limits, as RunStatus has them)."""

    model_config = ConfigDict(extra="allow")

    mode: str
    rig: str
    safety: SafetyLimits
    stop_plan: StopPlan
    watchdog: dict[str, Any] | None = Field(None, description="the realtime watchdog's limits (null: fast mode)")
    has_force: bool


class Preset(BaseModel):
    name: str
    description: str
    config: dict[str, Any] = Field(description="the full config a run of this preset starts from")


class ViewerInfo(BaseModel):
    web_url: str = Field(description="Rerun web viewer, connected to the gRPC server")
    grpc_url: str = Field(description="Rerun gRPC server (rerun+http://...): `rerun URL` connects a native viewer")
    web_port: int
    grpc_port: int


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    version: str
    active_run: str | None = Field(None, description="id of the run the rig is busy with")
    rig: str | None = Field(None, description="rig kind forced by `eadc serve --rig`, or null")
    recordings: str = Field(description="folder of the run files")
    viewer: ViewerInfo | None = Field(None, description="null when started with --no-viewer")
    token_required: bool = Field(description="POST and DELETE need Authorization: Bearer <token>")
    figures: list[str] = Field(description="report figures available for recordings")
    stream_clients: int = Field(0, description="WebSocket stream clients connected now")
    max_stream_clients: int = Field(description="stream clients at once (eadc serve --max-stream-clients)")
    alarms_latched: bool = Field(False, description="a trip waits for POST /api/alarms/ack (GET /api/alarms)")
    alarms_unacknowledged: int = Field(0, description="trips not acknowledged yet")


class AlarmState(BaseModel):
    """The station's latch (``server.services.alarms``)."""

    latched: bool = Field(description="a trip (aborted or emergency-stopped run) follows the last "
                          "acknowledgement: the console keeps Start disabled")
    unacknowledged: int = Field(description="trips not acknowledged yet")
    pending: list[dict[str, Any]] = Field(description="those trips, oldest first: wall, run_id, verdict, "
                                          "cause, reason, t (run time of the first alarm, s)")
    entries: list[dict[str, Any]] = Field(description="the newest lines of the alarm log, newest first "
                                          "(kind trip or ack)")
    log: str = Field(description="the alarm log's file on the server")


class AlarmAck(AlarmState):
    kind: Literal["ack"] = "ack"
    wall: str = Field(description="when the acknowledgement was recorded, ISO 8601 UTC")
    client: str | None = Field(None, description="the address the acknowledgement came from")
    live_run: str | None = Field(None, description="the run on the rig then (the ack is in its events)")
    acknowledged: list[str | None] = Field(description="run ids of the trips acknowledged")


class DamagedStretch(BaseModel):
    """A part of a recording that cannot be read."""

    offset: int = Field(description="byte of the file where it begins")
    first_step: int = Field(description="the first step it lost")
    resumed_at: int | None = Field(description="the first step after the lost ones (= first_step: none "
                                   "lost; null: not known, the file ends unreadable)")
    why: str = Field(description="what is wrong there (CRC mismatch, a decompression error, no record)")


class RecordingSummary(BaseModel):
    """A run file, read from its MCAP metadata (no steps decoded)."""

    model_config = ConfigDict(extra="allow")

    id: str = Field(description="file name without .mcap (= the run id)")
    run_id: str | None = None
    preset: str | None = None
    start_time: str | None = Field(None, description="ISO 8601, UTC")
    state: str = Field(description="completed, stopped, aborted, failed, incomplete (cut file), "
                       "damaged (a chunk fails its CRC or decompression: first_bad_step, damage), "
                       "running (being written) or unreadable")
    reason: str | None = None
    verdict: str | None = Field(None, description="the run's verdict (as RunStatus.verdict; a file from "
                                "before verdicts: its state)")
    cause: str | None = Field(None, description="the rule behind the verdict (as RunStatus.cause)")
    duration_s: float | None = Field(None, description="simulated time recorded, s")
    metrics_start: float | None = Field(None, description="the run's metrics_start, s: a run that ended "
                                        "before it has metrics of its start-up only")
    n_steps: int = 0
    n_events: int = 0
    mode: str | None = None
    dt: float | None = Field(None, description="control period, s")
    rig: str | None = None
    compensator: str | None = Field(None, description="compensator kind (eadc, none, model-based, ...)")
    alpha: float | None = Field(None, description="eadc: the alpha of eq. (19)")
    inverse: str | None = Field(None, description="eadc: eq19 or exact (compensator.inverse; none: a recording "
                                "made before the setting, eq19)")
    feedback: str | None = Field(None, description="eadc: none or pi (compensator.feedback)")
    excitation: str | None = None
    notes: str | None = Field(None, description="the operator's notes (<id>.notes.json beside the file)")
    metrics: dict[str, Any] = {}
    complete: bool = False
    size_bytes: int = 0
    recovered_note: str | None = Field(None, description="a cut, damaged or recovered file: what was read "
                                       "and what is lost")
    first_bad_step: int | None = Field(None, description="damaged: the first step the damage lost")
    end_state: str | None = Field(None, description="damaged: the state the run ended with (its end record)")
    damage: list[DamagedStretch] = Field([], description="damaged: each unreadable stretch of the file "
                                         "(`eadc recover` salvages the steps around them)")
    error: str | None = Field(None, description="why the file cannot be read (state unreadable)")


class RecordingFacets(BaseModel):
    """The values each filter of the list can take, over every recording."""

    preset: list[str] = []
    rig: list[str] = []
    compensator: list[str] = []
    state: list[str] = []
    mode: list[str] = []


class RecordingPage(BaseModel):
    """One page of the recordings index."""

    items: list[RecordingSummary] = Field(description="at most limit recordings, in the order asked")
    total: int = Field(description="recordings that match the filters, over every page")
    next_cursor: str | None = Field(None, description="pass as cursor= (with the same sort and filters) for "
                                    "the next page; null: this is the last")
    facets: RecordingFacets = Field(description="the values each filter can take")


class RetentionRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    older_than_days: float | None = Field(None, ge=0, le=1e5, description="recordings started more than "
                                          "this many days ago")
    budget_mb: float | None = Field(None, ge=0, description="then the oldest, until the folder holds at most this")
    action: Literal["archive", "delete"] = Field("archive", description="archive: move with the notes into the "
                                                 "server's --archive folder; delete: remove them")
    dry_run: bool = Field(False, description="say what would be done, do nothing")


class RetentionDone(BaseModel):
    action: Literal["archive", "delete"]
    dry_run: bool
    ids: list[str] = Field(description="the recordings archived or deleted (or that would be, dry_run)")
    freed_bytes: int
    archive: str | None = Field(None, description="the archive folder (action archive)")
    held_bytes: int = Field(description="what the folder's recordings take now")


class RecordingDetail(RecordingSummary):
    config: dict[str, Any] | None = None
    info: dict[str, Any] | None = None
    figures: list[str] = Field([], description="names for /api/recordings/{id}/report/{figure}.png")
    replays: list[Replay] = Field([], description="replays into the viewer started by this server")


class ReplayRequest(Body):
    speed: float = Field(1.0, gt=0, le=1000, description="times real time: 1 real time, 10 ten times faster; "
                         "at least eadc serve --min-replay-speed (default 0.1)")
    fastest: StrictBool = Field(False, description="as fast as possible (speed is then ignored): true or "
                                "false, not 0 or 1")


class Replay(BaseModel):
    replay_id: str = Field(description="this server's id of the replay")
    recording_id: str
    speed: float = Field(description="times real time")
    fastest: bool = Field(description="as fast as possible")
    display_rate: float = Field(description="Hz: the replay shows the steps the live view showed, "
                                            "at the server's --display-rate")
    state: Literal["replaying", "done", "stopped", "failed"] = Field(
        description="stopped: by POST /api/replays/{id}/stop, what was sent stays in the viewer")
    rerun_recording_id: str | None = Field(
        None, description="id of the new recording in the Rerun viewer, known once the replay is done")
    error: str | None = None
    warning: str | None = Field(None, description="a cut or damaged file: the replay shows its readable "
                                "steps; this says which are lost")


class ReplayStarted(Replay):
    viewer: ViewerInfo


class SignalEnvelope(BaseModel):
    """One signal over the buckets: the minimum and maximum of each."""

    min: list[float | None]
    max: list[float | None]


class RecordingSignals(BaseModel):
    """A recording decimated for plotting: ``buckets`` consecutive runs of
    ``every`` steps, each with its first time and the minimum and maximum
    of every signal (so no peak is lost); at most ``points`` values per
    signal (two a bucket)."""

    id: str
    points: int = Field(description="the bound asked for: values per signal at most")
    every: int = Field(description="steps per bucket")
    n_steps: int
    dt: float
    t: list[float] = Field(description="first time of each bucket, s")
    signals: dict[str, SignalEnvelope] = Field(
        description="tau_hat (s), k_hat, tau_true, k_true (simulated rigs), d, r, y, error = y - d (m), F (N, "
        "where the rig reports one); a recording of two actuators also actuator 2's tau_hat_2, k_hat_2, d_2, "
        "r_2, y_2, error_2 = y_2 - d_2, F_2, and the DOFs' X_target, X, X_error = X - X_target (m), "
        "theta_target, theta, theta_error = theta - theta_target (rad)")
    metrics: dict[str, Any] = Field(description="the run's metrics: delay_ms (J1), nrms_pct (J2), peak_pct (J3)...")
    warning: str | None = Field(None, description="a cut or damaged file: the buckets hold its readable steps "
                                "(those of lost steps are null); this says which are lost")


class Notes(Body):
    text: str = Field("", max_length=4000, description="the operator's notes on a recording")


class NotesSaved(Notes):
    updated_at: str | None = Field(None, description="ISO 8601, UTC; null: never written")
