"""A run's view in Rerun: the entities, their units and colours, the
blueprint (``blueprint``) and the recording's name (``recording_name``).

One Rerun recording per run (application ``eadc-lab``, recording id = run id,
name = live or replay, preset and start time), on a duration timeline ``t``
(simulated time, s).  ``server.rerun_stream`` opens a stream with this view
and sends signals to these entities; ``server.rerun_live`` (a live run) and
``server.replay`` (a recording) feed it.

Entities, in the dashboard's units (ms, mm, kN), each panel's title
naming its unit::

    tau/tau_hat, tau/tau_true      ms
    k/k_hat, k/k_true              -
    displacement/d, /r, /y         mm
    error/y_minus_d                mm
    xy/r_y/points                  (r, y) mm
    xy/d_y/points                  (d, y) mm
    xy/F_y/points                  (y mm, F kN)
    opensees/target                mm (an OpenSees run)
    tau/tau_hat_2, k/k_hat_2       ms, - (two actuators: actuator 2's)
    actuator2/d, /r, /y            mm
    dofs/X/asked, dofs/X/imposed   mm (two actuators: the specimen's DOFs)
    dofs/theta/asked, /imposed     mrad

The series have a row per point shown; an XY diagram has a row per 0.1 s of
the run holding its points (``server.rerun_stream.XY_ROW_S``), which the
viewer draws at half the cost of a row a point.

A panel without data is left out: the true values on a real rig, the F-y
diagram on a rig that reports no force (``engine.rigs.reports_force``), the
OpenSees panel (its target against d and y) in any other than an OpenSees run,
and the second actuator's and the DOFs' panels in a run with one actuator.
A run with two actuators (``rig.kind = marths``) has no true first-order
values (its plant is not first order), so no true series either.
"""
from __future__ import annotations

from datetime import datetime, timezone

import rerun.blueprint as rrb

__all__ = ["ACTUATOR_2_SERIES", "APP_ID", "DOF_SERIES", "ERROR_SERIES", "FORCE_XY", "OPENSEES_SERIES", "SERIES",
           "TIMELINE", "TRUE_SERIES", "WINDOW_S", "XY", "blueprint", "recording_name"]

APP_ID = "eadc-lab"
TIMELINE = "t"
WINDOW_S = 10.0          # the scrolling window of a live view, s of simulated time

MS = MM = 1e3         # s -> ms, m -> mm
KN = 1e-3             # N -> kN
# entity -> (column, scale, legend name, colour); the true values only where simulated
SERIES = {
    "tau/tau_hat": ("tau_hat", MS, "tau_hat (ms)", (230, 80, 60)),
    "tau/tau_true": ("tau_true", MS, "tau true (ms)", (160, 160, 160)),
    "k/k_hat": ("k_hat", 1.0, "k_hat", (60, 140, 230)),
    "k/k_true": ("k_true", 1.0, "k true", (160, 160, 160)),
    "displacement/d": ("d", MM, "d desired (mm)", (120, 200, 90)),
    "displacement/r": ("r", MM, "r command (mm)", (240, 180, 50)),
    "displacement/y": ("y", MM, "y measured (mm)", (60, 140, 230)),
}
TRUE_SERIES = ("tau/tau_true", "k/k_true")
ERROR_SERIES = ("error/y_minus_d", "y - d (mm)", (210, 70, 170))
# entity -> (x column, x scale, y column, y scale, colour)
XY = {
    "xy/r_y/points": ("r", MM, "y", MM, (240, 180, 50)),
    "xy/d_y/points": ("d", MM, "y", MM, (120, 200, 90)),
    "xy/F_y/points": ("y", MM, "F", KN, (200, 120, 220)),
}
FORCE_XY = ("xy/F_y/points",)
# an OpenSees run: the target each step heads for (entity, column, scale, legend name, colour)
OPENSEES_SERIES = ("opensees/target", "target", MM, "target from OpenSees (mm)", (214, 39, 40))
MRAD = 1e3            # rad -> mrad
# two actuators (rig.kind = marths): actuator 2's and the DOFs', as SERIES
ACTUATOR_2_SERIES = {
    "tau/tau_hat_2": ("tau_hat_2", MS, "tau_hat actuator 2 (ms)", (250, 150, 120)),
    "k/k_hat_2": ("k_hat_2", 1.0, "k_hat actuator 2", (120, 190, 250)),
    "actuator2/d": ("d_2", MM, "d desired (mm)", (120, 200, 90)),
    "actuator2/r": ("r_2", MM, "r command (mm)", (240, 180, 50)),
    "actuator2/y": ("y_2", MM, "y measured (mm)", (60, 140, 230)),
}
DOF_SERIES = {
    "dofs/X/asked": ("X_target", MM, "X asked for (mm)", (120, 200, 90)),
    "dofs/X/imposed": ("X", MM, "X imposed (mm)", (60, 140, 230)),
    "dofs/theta/asked": ("theta_target", MRAD, "theta asked for (mrad)", (120, 200, 90)),
    "dofs/theta/imposed": ("theta", MRAD, "theta imposed (mrad)", (60, 140, 230)),
}


def blueprint(simulated: bool, window_s: float | None = WINDOW_S, force: bool = True,
              opensees: bool = False, actuators: int = 1) -> rrb.Blueprint:
    """The run's view: tau_hat and k_hat (with the true values where the rig
    is simulated), d / r / y, the tracking error y - d, the target from
    OpenSees against d and y (an ``opensees`` run), and the XY diagrams
    r-y, d-y and F-y (where the rig reports a ``force``); with two
    ``actuators``, actuator 2's estimates beside actuator 1's, its d, r, y,
    and the DOFs X and theta asked for and imposed; every view shows
    the last ``window_s`` seconds before the time cursor (None: the whole
    run), and the time panel shows timeline ``t`` with its cursor following
    the newest data."""
    window = None if window_s is None else rrb.VisibleTimeRange(
        TIMELINE, start=rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s),
        end=rrb.TimeRangeBoundary.cursor_relative())

    def series(origin, name, *entities):
        return rrb.TimeSeriesView(origin=origin, name=name, contents=[f"$origin/{e}" for e in entities],
                                  time_ranges=window, plot_legend=rrb.Corner2D.LeftTop)

    def xy(origin, name):
        return rrb.Spatial2DView(origin=origin, name=name, time_ranges=window)

    true = shows_true(simulated, actuators)
    two = actuators > 1
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                series("/tau", "tau_hat (ms)", "tau_hat", *(["tau_true"] if true else []), *(["tau_hat_2"] if two else [])),
                series("/k", "k_hat (-)", "k_hat", *(["k_true"] if true else []), *(["k_hat_2"] if two else [])),
                series("/displacement", "actuator 1: d, r, y (mm)" if two else "d, r, y (mm)", "d", "r", "y"),
                *([series("/actuator2", "actuator 2: d, r, y (mm)", "d", "r", "y"),
                   series("/dofs/X", "X asked for and imposed (mm)", "asked", "imposed"),
                   series("/dofs/theta", "theta asked for and imposed (mrad)", "asked", "imposed")] if two else []),
                series("/error", "tracking error y - d (mm)", "y_minus_d"),
                *([series("/", "OpenSees target, d, y (mm)", OPENSEES_SERIES[0], "displacement/d", "displacement/y")]
                  if opensees else []),
            ),
            rrb.Vertical(
                xy("/xy/r_y", "r-y (mm): y against r"),
                xy("/xy/d_y", "d-y (mm): y against d"),
                *([xy("/xy/F_y", "F-y: F (kN) against y (mm)")] if force else []),
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        # the run's timeline, its cursor following the newest data: the window above shows
        # the run as it comes in, without a click (issue 17)
        rrb.TimePanel(state="expanded", timeline=TIMELINE, play_state="following"),
    )


def shows_true(simulated: bool, actuators: int = 1) -> bool:
    """Whether the view has the plant's true tau and k: a simulated rig of
    one actuator (a real rig has none; the maRTHS plant is not first order)."""
    return simulated and actuators == 1


def recording_name(preset: str | None, start_time: str | None, kind: str = "live") -> str:
    """``"<kind> <preset> <start time, UTC>"``, the name a run's recording
    shows: what it is comes first (``live``, ``replay x10``), because the
    viewer's recordings panel cuts long names at their end."""
    when = start_time or ""
    try:
        stamp = datetime.fromisoformat(when)
        if stamp.tzinfo is not None:
            stamp = stamp.astimezone(timezone.utc)
        when = stamp.strftime("%Y-%m-%d %H:%M:%S UTC")
    except ValueError:
        pass
    return f"{kind} {preset or 'custom'} {when}".strip()
