"""What a Rerun view of a run shows, and where: entities, units, colours and log levels.

One description for the replay of a recording (tools/replay.py) and the live view of a running
system (tools/view.py), so the two cannot drift apart. Plots are per joint, in the joint's own
units (a prismatic joint's in m, a revolute one's in rad); every series has one colour and name
in every plot: desired (the controller's reference), measured (/joint_states), command (the
controller's effort). Tracking errors are plotted in mrad or mm, velocity errors apart from them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from shared import nodes, topics
from shared.messages import DiagnosticStatus, MotionStatus, TrajectoryStatus, WallStatus
from shared.recording.format import GAPS_KEY, PEERS_KEY
from shared.robot import urdf_joints

SIM_TIME = "sim_time"

# role -> (legend name, RGB): the same in every plot
ROLES: dict[str, tuple[str, tuple[int, int, int]]] = {
    "desired": ("desired (controller reference)", (66, 133, 244)),
    "measured": ("measured (/joint_states)", (255, 140, 0)),
    "command": ("command (controller effort)", (52, 168, 83)),
    "error": ("desired - measured", (219, 68, 55)),
}


@dataclass(frozen=True)
class Row:
    """One field of a stamped series topic drawn per joint: `pattern.format(joint)` is the entity."""

    field: str
    pattern: str
    role: str
    scale: float = 1.0     # to the plot's unit: 1e3 for rad -> mrad and m -> mm


# what is drawn from each stamped series topic: (its joint-names field, rows)
SERIES: dict[str, tuple[str, tuple[Row, ...]]] = {
    topics.JOINT_STATES.key: ("name", (
        Row("position", "position/{}/measured", "measured"),
        Row("velocity", "velocity/{}/measured", "measured"),
        Row("effort", "effort/{}/measured", "measured"))),
    # the controller's `actual` is /joint_states as it received them: drawn once, as measured
    topics.CONTROLLER_STATE.key: ("joint_names", (
        Row("desired.positions", "position/{}/desired", "desired"),
        Row("desired.velocities", "velocity/{}/desired", "desired"),
        Row("error.positions", "error/position/{}", "error", 1e3),
        Row("error.velocities", "error/velocity/{}", "error"),
        Row("effort_command", "effort/{}/command", "command"))),
}
MEASURED = "position/{}/measured"

# plot tab -> (entity of one joint's plot, unit of a revolute joint, unit of a prismatic one)
PLOTS: dict[str, tuple[str, str, str]] = {
    "position": ("/position/{}", "rad", "m"),
    "velocity": ("/velocity/{}", "rad/s", "m/s"),
    "position error": ("/error/position/{}", "mrad", "mm"),
    "velocity error": ("/error/velocity/{}", "rad/s", "m/s"),
    "effort": ("/effort/{}", "N m", "N"),
}


def joint_kinds(urdf: Path) -> dict[str, str]:
    """Movable joint name -> URDF type, in file order (the order of the plots); a mimic joint follows
    its leader and has no plots of its own."""
    return {j.name: j.type for j in urdf_joints(urdf) if j.mimic_of is None}


def unit(tab: str, kind: str) -> str:
    _, angular, linear = PLOTS[tab]
    return linear if kind == "prismatic" else angular


def series_styles(stream: rr.RecordingStream, joints: list[str]) -> None:
    """Every series' colour and legend name, static: logged once before any data."""
    for _names, rows in SERIES.values():
        for row in rows:
            name, rgb = ROLES[row.role]
            for j in joints:
                stream.log(row.pattern.format(j), rr.SeriesLines(colors=[rgb], names=[name], widths=[1.5]),
                           static=True)


def blueprint(robot: str | None, kinds: dict[str, str], live: bool = False, base: bool = False) -> rrb.Blueprint:
    """The 3-D view large on the left over the logs, one tab per quantity of per-joint plots; live,
    the time cursor follows the newest data (playing would crawl at the frame rate of a slow renderer).
    `base`: a mobile run, with a tab of the base's pose by ground truth and odometry (tools/lib/replay_base.py)."""
    def plots(tab: str) -> rrb.Container:
        origin = PLOTS[tab][0]
        views = [rrb.TimeSeriesView(name=f"{j} ({unit(tab, kind)})", origin=origin.format(j))
                 for j, kind in kinds.items()]
        return rrb.Grid(*views, name=tab, grid_columns=2) if views else rrb.Vertical(name=tab)

    hide = [f"- /{robot}/collision_geometries/**"] if robot else []
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name="robot", origin="/", contents=["+ /**", *hide]),
                rrb.Tabs(rrb.TextLogView(name="status", origin="/logs"),
                         rrb.TextDocumentView(name="launch.toml", origin="/run/launch.toml"),
                         rrb.TextDocumentView(name="metadata", origin="/run/metadata")),
                row_shares=[3, 1]),
            rrb.Tabs(*(plots(tab) for tab in PLOTS), *([base_plots()] if base else [])),
            column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=SIM_TIME, state="collapsed", play_state="following" if live else None),
        collapse_panels=False,
    )


def base_plots() -> rrb.Container:
    """The mobile base's x, y and yaw by ground truth and odometry, and the odometry's error."""
    return rrb.Grid(*(rrb.TimeSeriesView(name=name, origin=origin) for name, origin in (
        ("x (m)", "/base/x"), ("y (m)", "/base/y"), ("yaw (rad)", "/base/yaw"),
        ("odometry error (m, rad)", "/base/odom_error"))), name="base", grid_columns=2)


# --- events as text logs -------------------------------------------------------------------------

def _state_names(cls: type) -> dict[int, str]:
    return {v: k for k, v in vars(cls).items() if k.isupper() and isinstance(v, int)}


MOTION_STATES = _state_names(MotionStatus)
TRAJECTORY_STATES = _state_names(TrajectoryStatus)
WALL_STATES = _state_names(WallStatus)
BAD_STATES = {"ABORTED", "REJECTED"}
DIAG_LEVELS = {DiagnosticStatus.OK: "DEBUG", DiagnosticStatus.WARN: "WARN", DiagnosticStatus.ERROR: "ERROR",
               DiagnosticStatus.STALE: "WARN"}
LogEntry = tuple[str, float, str, str]   # (entity, sim time s, text, level)
EVENTS = {topics.GOAL_STATUS.key, topics.CONTROLLER_STATUS.key, topics.DIAGNOSTICS.key, topics.WALL_STATUS.key,
          topics.ARM_CONTACTS.key, GAPS_KEY, PEERS_KEY}


def _with_reason(text: str, reason: str) -> str:
    return f"{text}: {reason}" if reason else text


def log_entries(key: str, msg: Any) -> list[LogEntry]:
    """The text log lines one event message gives (none for a topic that is not an event)."""
    t = msg.header.stamp.ns * 1e-9
    if key == topics.GOAL_STATUS.key:
        state = MOTION_STATES.get(msg.state, str(msg.state))
        return [("logs/planner", t, _with_reason(f"goal {msg.goal_id or '?'}: {state}, segment {msg.segment}/"
                                                 f"{msg.segment_count}", msg.message),
                 "WARN" if state in BAD_STATES else "INFO")]
    if key == topics.WALL_STATUS.key:
        state = WALL_STATES.get(msg.state, str(msg.state))
        text = f"wall {msg.goal_id or '?'}: {state}, brick {msg.brick}/{msg.brick_count}"
        return [("logs/planner/wall", t, _with_reason(text + (f" ({msg.phase})" if msg.phase else ""), msg.message),
                 "WARN" if state in BAD_STATES else "INFO")]
    if key == topics.CONTROLLER_STATUS.key:
        state = TRAJECTORY_STATES.get(msg.state, str(msg.state))
        text = f"trajectory {msg.trajectory_stamp.ns * 1e-9:.3f} s: {state}"
        if msg.state in (TrajectoryStatus.SUCCEEDED, TrajectoryStatus.ABORTED) and msg.max_position_error:
            text += f", largest arm joint error {msg.max_position_error * 1e3:.2f} mrad"
        return [("logs/controller", t, _with_reason(text, msg.message), "WARN" if state in BAD_STATES else "INFO")]
    if key == topics.ARM_CONTACTS.key:
        return [("logs/sim/contacts", t, f"arm contact: {', '.join(msg.pairs) or '?'} ({msg.steps} steps)", "WARN")]
    if key == topics.DIAGNOSTICS.key:
        return [(f"logs/diagnostics/{st.name or '?'}", t, st.message or st.name, DIAG_LEVELS.get(st.level, "WARN"))
                for st in msg.status if nodes.goodbye_of(st) is None]   # goodbyes: the peers' log says them
    if key == GAPS_KEY:
        return [("logs/recorder", t, st.message, "WARN") for st in msg.status]
    if key == PEERS_KEY:
        return [("logs/recorder/peers", t, f"{st.name} {st.message}",
                 "INFO" if st.level == DiagnosticStatus.OK else "ERROR") for st in msg.status]
    return []
