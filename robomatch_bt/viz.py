"""Rerun visualisation of a run: every camera, joint positions and targets per arm, base velocity,
end-effector quaternions, the base trajectory, the robot in 3-D (simulation), the tree's live
status as named state lanes and as a graph, transitions and the library's log records as text
logs, and the plan as one document.

Logging is kept at the edge: ``RerunSink`` is fed by a ``RecordingRobot`` (a Robot decorator that
logs what it observes and commands) and by the executive's transition listeners. With no sink
nothing is imported or logged, so visualisation off costs nothing.

Entity layout (what the blueprint arranges and what tests read back):

- ``cameras/<name>``                 JPEG images of every camera the robot has (a simulated
                                     robot's cameras the run does not render are rendered for the
                                     recording at a reduced rate and size: ``viz_cameras``)
- ``robot/qpos/<arm>``               joint positions of one arm (rad; grippers normalised)
- ``robot/action/<arm>``             the commanded joint targets of one arm
- ``robot/base_vel/measured``        base velocity (v, omega) the robot reports
- ``robot/base_vel/commanded``       base velocity commanded
- ``robot/ee_quat/<arm>``            end-effector IMU quaternion (w, x, y, z)
- ``world/base_trajectory``          odometry path (x, y) as a 3-D line strip
- ``world/geoms/<kind>``             simulated geoms with their poses (boxes, spheres, ...)
- ``tree/nodes/<labels>``            each node's status as a state lane, named by the labels of
                                     the node and its ancestors (``viz_tree``); after the run, on
                                     the tick after the last, every node's final status
- ``tree/subtasks``                  the running skill as a state lane: the subtask timeline
- ``tree/graph``                     the tree as a graph, nodes coloured by status
- ``tree/transitions``               every transition as a text log line
- ``logs/<logger>``                  the library's log records (``viz_logs``)
- ``plan/document``                  instruction, what was heard, reasoning and tree: one document

Read a recording back with ``robomatch_bt.viz_reader.Recording``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hardware.interface import CAMERA_NAMES, DT, JOINT_NAMES, Action, Observation, RobotWrapper
from robomatch_bt.viz_cameras import ExtraCameras, model_cameras
from robomatch_bt.viz_logs import RerunLogHandler
from robomatch_bt.viz_reader import read_entities
from robomatch_bt.viz_tree import GRAPH, STATUS_COLOURS, STATUSES, TreeView

if TYPE_CHECKING:
    from hardware.interface import Robot

log = logging.getLogger(__name__)

__all__ = ["RecordingRobot", "RerunSink", "read_entities", "recorded_cameras", "arm_groups"]

TIMELINE_TICK = "tick"
TIMELINE_SIM = "sim_time"

PLAN_DOCUMENT = "plan/document"
TRANSITIONS = "tree/transitions"
SUBTASKS = "tree/subtasks"
QUAT_ARMS = ("left", "right")
"""The rows of ``Observation.ee_quat``."""


def arm_groups(joint_names: tuple[str, ...] | list[str]) -> dict[str, list[int]]:
    """Joint indices per arm, by the name's prefix (``left_waist`` -> ``left``), in joint order."""
    groups: dict[str, list[int]] = {}
    for i, name in enumerate(joint_names):
        arm = name.split("_", 1)[0] if "_" in name else "joints"
        groups.setdefault(arm, []).append(i)
    return groups


def recorded_cameras(robot: Any) -> tuple[str, ...]:
    """Every camera the robot has: a simulated robot's model cameras, else its spec's cameras."""
    model = getattr(robot, "model", None)
    if model is not None and hasattr(model, "ncam"):
        names = model_cameras(model)
        if names:
            return names
    spec = getattr(robot, "spec", None)
    return tuple(getattr(spec, "camera_names", CAMERA_NAMES) or CAMERA_NAMES)


def _camera_title(name: str) -> str:
    """``cam_left_wrist`` -> ``left wrist``; ``cam_high`` stays as it is."""
    if name.startswith("cam_") and name != "cam_high":
        return name[4:].replace("_", " ")
    return name


def _rgba(colour: tuple[int, int, int, int]) -> int:
    r, g, b, a = colour
    return (r << 24) | (g << 16) | (b << 8) | a


class _SeriesBuffer:
    """Scalar rows gathered per entity and sent as columns, ``every`` rows at a time.

    One ``send_columns`` call per entity and batch instead of one ``log`` call per entity and
    tick: at 50 Hz with eight series entities the per-call cost of ``log`` was a sixth of the run.
    Rows carry the ``tick`` and ``sim_time`` they were observed at; ``flush`` sends what is left.
    """

    def __init__(self, rec: Any, every: int) -> None:
        self.rec = rec
        self.every = max(1, int(every))
        self._rows: dict[str, tuple[list[int], list[float], list[Any]]] = {}

    def add(self, entity: str, tick: int, sim_time: float, values: Any) -> None:
        ticks, times, rows = self._rows.setdefault(entity, ([], [], []))
        ticks.append(tick)
        times.append(sim_time)
        rows.append(np.asarray(values, dtype=np.float64))
        if len(rows) >= self.every:
            self._send(entity)

    def _send(self, entity: str) -> None:
        import rerun as rr

        ticks, times, rows = self._rows.pop(entity, ([], [], []))
        if not rows:
            return
        self.rec.send_columns(
            entity,
            indexes=[rr.TimeColumn(TIMELINE_TICK, sequence=ticks), rr.TimeColumn(TIMELINE_SIM, duration=times)],
            columns=rr.Scalars.columns(scalars=np.stack(rows)),
        )

    def flush(self) -> None:
        for entity in list(self._rows):
            self._send(entity)


class RerunSink:
    """Writes a run to an ``.rrd`` file and/or a live viewer.

    Args:
        path: an ``.rrd`` file to write (parent folders are created).
        spawn: also start (or connect to) a live Rerun viewer.
        application_id: the recording's application id.
        camera_every: log the observation's camera images every N ticks (1 = every tick).
        jpeg_quality: JPEG quality of the logged camera images.
        geoms_every: log the simulated scene every N ticks (0 = never).
        cameras: the cameras the blueprint shows (``recorded_cameras(robot)``; default the
            RoboMatch robot's three).
        joint_names: the robot's joints (``robot.spec.joint_names``), plotted one arm per view.
        extra_camera_every: render a simulated robot's cameras that its observation lacks every
            N ticks (0 = never), at ``extra_camera_size`` (height, width).
        log_level: the library's log records at this level and above go into the recording
            (None = none).
        series_batch: joint, quaternion and velocity series are sent this many ticks at a time
            (1 = every tick, for a live viewer that must not lag).
    """

    def __init__(
        self,
        path: str | Path | None = None,
        spawn: bool = False,
        application_id: str = "robomatch_bt",
        camera_every: int = 1,
        jpeg_quality: int = 80,
        geoms_every: int = 5,
        cameras: tuple[str, ...] | list[str] = CAMERA_NAMES,
        joint_names: tuple[str, ...] | list[str] = JOINT_NAMES,
        extra_camera_every: int = 10,
        extra_camera_size: tuple[int, int] = (120, 160),
        log_level: int | None = logging.INFO,
        series_batch: int = 25,
    ) -> None:
        import rerun as rr

        if path is None and not spawn:
            raise ValueError("RerunSink needs a path to write, spawn=True, or both")
        self._rr = rr
        self.path = Path(path) if path is not None else None
        self.camera_every = max(1, int(camera_every))
        self.jpeg_quality = int(jpeg_quality)
        self.geoms_every = int(geoms_every)
        self.cameras = tuple(cameras)
        self.joint_names = tuple(joint_names)
        self.arms = arm_groups(self.joint_names)
        self.extra_camera_every = int(extra_camera_every)
        self.extra_camera_size = (int(extra_camera_size[0]), int(extra_camera_size[1]))
        self.dt = DT
        self.rec = rr.RecordingStream(application_id)
        self.series = _SeriesBuffer(self.rec, series_batch)
        blueprint = self.blueprint()
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(str(self.path), default_blueprint=blueprint)
        if spawn:
            if self.path is not None:
                log.warning("Rerun can write a file or feed a viewer from one stream; using the viewer")
            self.rec.spawn(default_blueprint=blueprint)
        self.tree = TreeView()
        self._tick = 0
        self._last_tick = 0
        self._sim_time = 0.0
        self._now = 0.0
        self._trajectory: list[tuple[float, float, float]] = []
        self._geom_cache: dict[str, Any] | None = None
        self._series_named = False
        self._configured_lanes: set[str] = set()
        self._instruction: str | None = None
        self._heard: str | None = None
        self._plans: list[tuple[str, dict[str, Any] | None]] = []
        self._closed = False
        self._log_static()
        self.logs: RerunLogHandler | None = None
        if log_level is not None:
            self.logs = RerunLogHandler(self.rec, level=int(log_level))
            self.logs.attach()

    @classmethod
    def for_robot(cls, robot: Any, path: str | Path | None = None, **options: Any) -> RerunSink:
        """A sink whose blueprint shows ``robot``'s cameras and joints."""
        spec = getattr(robot, "spec", None)
        options.setdefault("cameras", recorded_cameras(robot))
        if spec is not None and getattr(spec, "joint_names", None):
            options.setdefault("joint_names", tuple(spec.joint_names))
        sink = cls(path, **options)
        if spec is not None and getattr(spec, "dt", None):
            sink.dt = float(spec.dt)
        return sink

    # -- layout ----------------------------------------------------------------------------
    def blueprint(self) -> Any:
        import rerun.blueprint as rrb

        arms = list(self.arms)
        cameras = [rrb.Spatial2DView(origin=f"cameras/{c}", name=_camera_title(c)) for c in self.cameras]
        joints = rrb.Horizontal(
            *[rrb.TimeSeriesView(origin=f"robot/qpos/{a}", name=f"{a} arm joint positions") for a in arms],
            name="joint positions",
        )
        quaternions = rrb.Horizontal(
            *[rrb.TimeSeriesView(origin=f"robot/ee_quat/{a}", name=f"{a} end-effector quaternion") for a in QUAT_ARMS],
            name="end-effector quaternions",
        )
        targets = rrb.Horizontal(
            *[rrb.TimeSeriesView(origin=f"robot/action/{a}", name=f"{a} arm joint targets") for a in arms],
            name="joint targets",
        )
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Vertical(
                    rrb.Spatial3DView(origin="world", name="robot"),
                    rrb.Horizontal(*cameras, name="cameras"),
                    row_shares=[2, 1],
                ),
                rrb.Vertical(
                    rrb.Tabs(
                        rrb.StateTimelineView(
                            origin="tree", contents=["+ $origin/nodes/**", f"+ /{SUBTASKS}"], name="behaviour tree"
                        ),
                        rrb.GraphView(origin=GRAPH, name="tree graph"),
                    ),
                    joints,
                    rrb.Tabs(
                        targets,
                        rrb.TimeSeriesView(origin="robot/base_vel", name="base velocity"),
                        quaternions,
                    ),
                    rrb.Tabs(
                        rrb.TextLogView(origin=TRANSITIONS, name="transitions"),
                        rrb.TextLogView(origin="logs", name="log"),
                        rrb.TextDocumentView(origin=PLAN_DOCUMENT, contents="$origin", name="plan"),
                    ),
                    row_shares=[4, 4, 4, 2],
                ),
                column_shares=[3, 2],
            ),
            collapse_panels=True,
        )

    def _log_static(self) -> None:
        rr = self._rr
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def set_time(self, tick: int, sim_time: float | None = None) -> None:
        self._tick = int(tick)
        self._last_tick = max(self._last_tick, self._tick)
        self.rec.set_time(TIMELINE_TICK, sequence=self._tick)
        if sim_time is not None:
            self._now = float(sim_time)
            self._sim_time = max(self._sim_time, self._now)
            self.rec.set_time(TIMELINE_SIM, duration=float(sim_time))

    # -- the plan --------------------------------------------------------------------------
    def log_plan(self, instruction: str | None, reasoning: str, tree: dict[str, Any] | None) -> None:
        """A plan (or a replan): the plan document, the tree graph and the lanes' names and colours."""
        if instruction:
            self._instruction = instruction
        self._plans.append((reasoning or "(no reasoning given)", tree))
        self.tree.set_tree(tree)
        self._log_document()
        self._configure_subtasks()
        self._log_graph(edges=True)

    def log_speech(self, heard: str) -> None:
        """What was heard (markdown), shown in the plan document above the plan."""
        self._heard = heard
        self._log_document()

    def _log_document(self) -> None:
        rr = self._rr
        parts = ["# Plan"]
        if self._instruction:
            parts.append(f"**Instruction:** {self._instruction}")
        if self._heard:
            parts.append(f"**Heard:** {self._heard}")
        if self._plans:
            reasoning, tree = self._plans[-1]
            title = "Reasoning" if len(self._plans) == 1 else f"Reasoning (plan {len(self._plans)})"
            parts += [f"## {title}", reasoning]
            if tree is not None:
                outline = [f"{'  ' * n.depth}- **{n.name}** ({n.kind}, `{n.path}`)" for n in self.tree.nodes.values()]
                parts += ["## Tree", "\n".join(outline), "```json\n" + json.dumps(tree, indent=2) + "\n```"]
            if len(self._plans) > 1:
                parts.append("## Earlier plans")
                parts += [f"{i + 1}. {r.splitlines()[0] if r else ''}" for i, (r, _) in enumerate(self._plans[:-1])]
        self.rec.log(PLAN_DOCUMENT, rr.TextDocument("\n\n".join(parts), media_type="text/markdown"))

    def _configure_lane(self, lane: str) -> None:
        if lane in self._configured_lanes:
            return
        self._configured_lanes.add(lane)
        rr = self._rr
        colours = np.array([_rgba(STATUS_COLOURS[s]) for s in STATUSES], dtype=np.uint32)
        self.rec.log(lane, rr.StateConfiguration(values=list(STATUSES), colors=colours), static=True)

    def _configure_subtasks(self) -> None:
        """The subtask lane: a skill's end and the run's end in the status colours."""
        rr = self._rr
        values, colours = [], []
        for status in ("SUCCESS", "FAILURE", "INVALID"):
            values.append(f"run {status}")
            colours.append(_rgba(STATUS_COLOURS[status]))
            for skill in self.tree.skills:
                values.append(f"{skill}: {status}")
                colours.append(_rgba(STATUS_COLOURS[status]))
        self.rec.log(
            SUBTASKS, rr.StateConfiguration(values=values, colors=np.array(colours, dtype=np.uint32)), static=True
        )

    def _log_graph(self, edges: bool = False) -> None:
        if not self.tree.nodes:
            return
        rr = self._rr
        ids, labels, positions, colours = self.tree.graph()
        self.rec.log(
            GRAPH,
            rr.GraphNodes(
                node_ids=ids,
                labels=labels,
                positions=np.asarray(positions, dtype=np.float32),
                colors=np.array([_rgba(c) for c in colours], dtype=np.uint32),
                show_labels=True,
            ),
        )
        if edges:
            self.rec.log(GRAPH, rr.GraphEdges(edges=self.tree.edges(), graph_type="directed"))

    # -- the robot -------------------------------------------------------------------------
    def _name_series(self) -> None:
        rr = self._rr
        for arm, idx in self.arms.items():
            names = [self.joint_names[i] for i in idx]
            self.rec.log(f"robot/qpos/{arm}", rr.SeriesLines(names=names), static=True)
            self.rec.log(f"robot/action/{arm}", rr.SeriesLines(names=[f"{n} target" for n in names]), static=True)
        for arm in QUAT_ARMS:
            self.rec.log(f"robot/ee_quat/{arm}", rr.SeriesLines(names=[f"{arm} {c}" for c in "wxyz"]), static=True)
        self.rec.log("robot/base_vel/measured", rr.SeriesLines(names=["v (m/s)", "omega (rad/s)"]), static=True)
        self.rec.log(
            "robot/base_vel/commanded",
            rr.SeriesLines(names=["v commanded (m/s)", "omega commanded (rad/s)"], widths=1.0),
            static=True,
        )
        self._series_named = True

    def log_observation(self, obs: Observation, images: bool = True) -> None:
        rr = self._rr
        if not self._series_named:
            self._name_series()
        tick, now = self._tick, self._now
        qpos = np.asarray(obs.qpos, dtype=np.float64)
        for arm, idx in self.arms.items():
            if max(idx) < qpos.shape[0]:
                self.series.add(f"robot/qpos/{arm}", tick, now, qpos[idx])
        for a, arm in enumerate(QUAT_ARMS):
            self.series.add(f"robot/ee_quat/{arm}", tick, now, obs.ee_quat[a])
        self.series.add("robot/base_vel/measured", tick, now, obs.base_vel)
        x, y = float(obs.base_pose[0]), float(obs.base_pose[1])
        if not self._trajectory or np.hypot(x - self._trajectory[-1][0], y - self._trajectory[-1][1]) > 0.005:
            self._trajectory.append((x, y, 0.01))
            if len(self._trajectory) % 10 == 1:
                self.rec.log("world/base_trajectory", rr.LineStrips3D([self._trajectory], radii=0.01))
        if images and obs.images and self._tick % self.camera_every == 0:
            self.log_images(obs.images)

    def log_images(self, images: Mapping[str, Any]) -> None:
        """Camera frames (RGB uint8, H x W x 3) as JPEG at ``cameras/<name>``."""
        import cv2

        rr = self._rr
        for cam, img in images.items():
            ok, buf = cv2.imencode(
                ".jpg", np.ascontiguousarray(img[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
            )
            if ok:
                self.rec.log(f"cameras/{cam}", rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"))

    def log_action(self, action: Action) -> None:
        if not self._series_named:
            self._name_series()
        tick, now = self._tick, self._now
        qpos = np.asarray(action.qpos, dtype=np.float64)
        for arm, idx in self.arms.items():
            if max(idx) < qpos.shape[0]:
                self.series.add(f"robot/action/{arm}", tick, now, qpos[idx])
        self.series.add("robot/base_vel/commanded", tick, now, action.base_vel)

    # -- the tree --------------------------------------------------------------------------
    def log_transition(self, event: Any) -> None:
        """Log one transition event (a ``TransitionEvent`` or anything with the same fields)."""
        rr = self._rr
        tick = getattr(event, "tick", None)
        if tick is not None:
            self.set_time(int(tick), getattr(event, "sim_time", None))
        path = str(getattr(event, "node_path", "") or getattr(event, "node_name", "node"))
        name = getattr(event, "node_name", None)
        to_status = str(getattr(event, "to_status", ""))
        skill = getattr(event, "skill", None)
        reason = getattr(event, "reason", "") or ""
        lane = self.tree.record(path, name, to_status)
        self._configure_lane(lane)
        self.rec.log(lane, rr.StateChange(state=to_status))
        if skill:
            if to_status == "RUNNING":
                self.rec.log(SUBTASKS, rr.StateChange(state=str(skill)))
            elif to_status in ("SUCCESS", "FAILURE", "INVALID"):
                self.rec.log(SUBTASKS, rr.StateChange(state=f"{skill}: {to_status}"))
        self._log_graph()
        level = "ERROR" if to_status == "FAILURE" else "INFO"
        label = skill or name or path
        text = f"{label} {getattr(event, 'from_status', '?')} -> {to_status}"
        if reason:
            text += f" ({reason})"
        self.rec.log(TRANSITIONS, rr.TextLog(text, level=level))

    def log_sim_scene(self, model: Any, data: Any) -> None:
        """The simulated robot and its scene: every visible geom with its current pose."""
        if self.geoms_every <= 0 or self._tick % self.geoms_every != 0:
            return
        import mujoco

        rr = self._rr
        if self._geom_cache is None:
            self._geom_cache = self._group_geoms(model, mujoco)
        for kind, info in self._geom_cache.items():
            ids = info["ids"]
            pos = data.geom_xpos[ids]
            quats = np.empty((len(ids), 4))
            for k, g in enumerate(ids):
                mujoco.mju_mat2Quat(quats[k], data.geom_xmat[g])
            xyzw = [rr.Quaternion(xyzw=[q[1], q[2], q[3], q[0]]) for q in quats]
            colors = info["colors"]
            if kind == "boxes":
                arch = rr.Boxes3D(
                    centers=pos, half_sizes=info["size"], quaternions=xyzw, colors=colors, fill_mode="solid"
                )
            elif kind == "spheres":
                arch = rr.Ellipsoids3D(
                    centers=pos, half_sizes=info["size"], quaternions=xyzw, colors=colors, fill_mode="solid"
                )
            elif kind == "cylinders":
                arch = rr.Cylinders3D(
                    centers=pos, lengths=info["length"], radii=info["radius"], quaternions=xyzw, colors=colors
                )
            else:  # capsules: rerun's capsule starts at its translation and runs along +z
                offs = np.array([data.geom_xmat[g].reshape(3, 3)[:, 2] for g in ids]) * (info["length"][:, None] / 2)
                arch = rr.Capsules3D(
                    translations=pos - offs,
                    lengths=info["length"],
                    radii=info["radius"],
                    quaternions=xyzw,
                    colors=colors,
                )
            self.rec.log(f"world/geoms/{kind}", arch)

    @staticmethod
    def _group_geoms(model: Any, mujoco: Any) -> dict[str, Any]:
        groups: dict[str, list[int]] = {"boxes": [], "spheres": [], "cylinders": [], "capsules": []}
        kinds = {
            int(mujoco.mjtGeom.mjGEOM_BOX): "boxes",
            int(mujoco.mjtGeom.mjGEOM_SPHERE): "spheres",
            int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "spheres",
            int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinders",
            int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsules",
        }
        for g in range(model.ngeom):
            kind = kinds.get(int(model.geom_type[g]))
            if kind is None or model.geom_rgba[g][3] < 0.05 or int(model.geom_group[g]) > 2:
                continue
            groups[kind].append(g)
        out: dict[str, Any] = {}
        for kind, ids in groups.items():
            if not ids:
                continue
            arr = np.asarray(ids)
            size = model.geom_size[arr]
            entry: dict[str, Any] = {"ids": arr, "colors": (model.geom_rgba[arr] * 255).astype(np.uint8)}
            if kind == "boxes":
                entry["size"] = size
            elif kind == "spheres":
                is_ell = model.geom_type[arr] == int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)
                entry["size"] = np.where(is_ell[:, None], size, np.repeat(size[:, :1], 3, axis=1))
            else:
                entry["radius"] = size[:, 0]
                entry["length"] = size[:, 1] * 2
            out[kind] = entry
        return out

    def log_result(self, result: Any) -> None:
        """The run's end, on the tick after the last: every node's final status, the run's status.

        Logged after the last tick, and held a while after it, so the final states have room on
        the timeline: a state logged on the last tick has no width there and the run never
        visibly ends.
        """
        rr = self._rr
        self.series.flush()
        status = str(getattr(result, "status", "?"))
        ticks = getattr(result, "ticks", None)
        end = max(self._last_tick, int(ticks) if isinstance(ticks, int | np.integer) else 0) + 1
        sim_time = getattr(result, "sim_time", None)
        end_time = (float(sim_time) if isinstance(sim_time, int | float) else self._sim_time) + self.dt
        self.set_time(end, end_time)
        finals = self.tree.final_statuses()
        for lane, final in finals.items():
            self._configure_lane(lane)
            self.rec.log(lane, rr.StateChange(state=final))
        self._log_graph()
        self.rec.log(SUBTASKS, rr.StateChange(state=f"run {status}"))
        reason = getattr(result, "reason", "") or ""
        text = f"run finished: {status}" + (f" ({reason})" if reason else "")
        self.rec.log(TRANSITIONS, rr.TextLog(text, level="INFO" if status == "SUCCESS" else "WARN"))
        # The timeline ends at the last thing logged: hold the final states a little longer
        # (a twentieth of the run, at least half a second) so they show as bars, not slivers.
        pad = max(25, end // 20)
        self.set_time(end + pad, end_time + pad * self.dt)
        for lane, final in finals.items():
            self.rec.log(lane, rr.StateChange(state=final))
        self.rec.log(SUBTASKS, rr.StateChange(state=f"run {status}"))

    def flush(self) -> None:
        self.series.flush()
        self.rec.flush()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.logs is not None:
            self.logs.detach()
        try:
            self.series.flush()
            self.rec.flush()
        finally:
            self.rec.disconnect()

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RecordingRobot(RobotWrapper):
    """A Robot decorator that logs every observation and command to a ``RerunSink``.

    The wrapped robot is driven exactly as before; the sink only reads. For a simulated robot
    (one with ``model`` and ``data``) the 3-D scene is logged too, and the cameras of its model
    that its observations lack are rendered for the recording alone (every
    ``sink.extra_camera_every`` ticks, at ``sink.extra_camera_size``), so every camera view of
    the recording has frames while the observation the skills see stays as it was.
    """

    def __init__(self, robot: Robot, sink: RerunSink) -> None:
        super().__init__(robot)
        self.sink = sink
        self._ticks = 0
        # The cameras the robot itself renders (on some ticks only, under ``RenderEvery``):
        # those are never rendered again for the recording.
        self._observed: set[str] = set(getattr(robot, "cameras", ()) or ())
        self.extra: ExtraCameras | None = None
        model, data = getattr(robot, "model", None), getattr(robot, "data", None)
        if model is not None and data is not None and sink.extra_camera_every > 0 and hasattr(model, "ncam"):
            wanted = tuple(c for c in sink.cameras if c in model_cameras(model))
            self.extra = ExtraCameras(
                model, data, every=sink.extra_camera_every, size=sink.extra_camera_size, cameras=wanted
            )

    def observe(self) -> Observation:
        obs = self.robot.observe()
        try:
            self.sink.set_time(self._ticks, obs.t)
            self.sink.log_observation(obs)
            model, data = getattr(self.robot, "model", None), getattr(self.robot, "data", None)
            if model is not None and data is not None:
                self.sink.log_sim_scene(model, data)
            if self.extra is not None:
                self._observed.update(obs.images or {})
                frames = self.extra.frames(self._ticks, self._observed)
                if frames:
                    self.sink.log_images(frames)
        except Exception:  # visualisation must never stop a robot
            log.exception("Rerun logging failed; the run goes on")
        return obs

    def act(self, action: Action) -> None:
        self.robot.act(action)
        try:
            self.sink.log_action(action)
        except Exception:
            log.exception("Rerun logging failed; the run goes on")
        self._ticks += 1

    def disconnect(self) -> None:
        if self.extra is not None:
            self.extra.close()
        self.robot.disconnect()
