"""Rerun visualisation of a run: cameras, joint and quaternion series, the base trajectory, the
robot in 3-D (simulation), the tree's live status, transitions on a subtask timeline, the plan.

Logging is kept at the edge: ``RerunSink`` is fed by a ``RecordingRobot`` (a Robot decorator that
logs what it observes and commands) and by the executive's transition listeners. With no sink
nothing is imported or logged, so visualisation off costs nothing.

Entity layout (what the blueprint arranges and what tests read back):

- ``cameras/<name>``            JPEG-compressed images
- ``robot/qpos``                 14 joint positions (rad; grippers normalised), one series each
- ``robot/action``               14 commanded joint targets
- ``robot/ee_quat/<arm>``        end-effector IMU quaternion (w, x, y, z)
- ``robot/base_vel``             base velocity (v, omega)
- ``world/base_trajectory``      odometry path (x, y) as a 3-D line strip
- ``world/geoms/<kind>``         simulated geoms with their poses each tick (boxes, spheres, ...)
- ``tree/nodes/<path>``          each node's status as a state lane (RUNNING / SUCCESS / FAILURE)
- ``tree/subtasks``              the running skill as a state lane: the subtask timeline
- ``tree/transitions``           every transition as a text log line
- ``plan/instruction``, ``plan/reasoning``, ``plan/tree``  text documents
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hardware.interface import JOINT_NAMES, Action, Observation, RobotWrapper

if TYPE_CHECKING:
    from hardware.interface import Robot

log = logging.getLogger(__name__)

TIMELINE_TICK = "tick"
TIMELINE_SIM = "sim_time"

_STATUS_COLOURS = {
    "RUNNING": (66, 135, 245, 255),
    "SUCCESS": (46, 204, 113, 255),
    "FAILURE": (231, 76, 60, 255),
    "INVALID": (149, 165, 166, 255),
}


def _entity(path: str) -> str:
    """A tree path like ``root/0/child`` as an entity-path-safe string."""
    return "/".join(part.replace(" ", "_") for part in path.split("/") if part)


class RerunSink:
    """Writes a run to an ``.rrd`` file and/or a live viewer.

    Args:
        path: an ``.rrd`` file to write (parent folders are created).
        spawn: also start (or connect to) a live Rerun viewer.
        application_id: the recording's application id.
        camera_every: log camera images every N ticks (1 = every tick).
        jpeg_quality: JPEG quality of the logged camera images.
        geoms_every: log the simulated scene every N ticks (0 = never).
    """

    def __init__(
        self,
        path: str | Path | None = None,
        spawn: bool = False,
        application_id: str = "robomatch_bt",
        camera_every: int = 1,
        jpeg_quality: int = 80,
        geoms_every: int = 5,
    ) -> None:
        import rerun as rr

        if path is None and not spawn:
            raise ValueError("RerunSink needs a path to write, spawn=True, or both")
        self._rr = rr
        self.path = Path(path) if path is not None else None
        self.camera_every = max(1, int(camera_every))
        self.jpeg_quality = int(jpeg_quality)
        self.geoms_every = int(geoms_every)
        self.rec = rr.RecordingStream(application_id)
        blueprint = self.blueprint()
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(str(self.path), default_blueprint=blueprint)
        if spawn:
            if self.path is not None:
                log.warning("Rerun can write a file or feed a viewer from one stream; using the viewer")
            self.rec.spawn(default_blueprint=blueprint)
        self._tick = 0
        self._trajectory: list[tuple[float, float, float]] = []
        self._geom_cache: dict[str, Any] | None = None
        self._series_named = False
        self._closed = False
        self._log_static()

    # -- layout ----------------------------------------------------------------------------
    def blueprint(self) -> Any:
        import rerun.blueprint as rrb

        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Vertical(
                    rrb.Spatial3DView(origin="world", name="robot"),
                    rrb.Horizontal(
                        rrb.Spatial2DView(origin="cameras/cam_high", name="cam_high"),
                        rrb.Spatial2DView(origin="cameras/cam_left_wrist", name="left wrist"),
                        rrb.Spatial2DView(origin="cameras/cam_right_wrist", name="right wrist"),
                    ),
                    row_shares=[2, 1],
                ),
                rrb.Vertical(
                    rrb.StateTimelineView(origin="tree", name="behaviour tree"),
                    rrb.TimeSeriesView(origin="robot/qpos", name="joint positions"),
                    rrb.TimeSeriesView(origin="robot/ee_quat", name="end-effector quaternions"),
                    rrb.Tabs(
                        rrb.TextLogView(origin="tree/transitions", name="transitions"),
                        rrb.TextDocumentView(origin="plan", name="plan"),
                    ),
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
        self.rec.set_time(TIMELINE_TICK, sequence=self._tick)
        if sim_time is not None:
            self.rec.set_time(TIMELINE_SIM, duration=float(sim_time))

    # -- what a run produces ---------------------------------------------------------------
    def log_plan(self, instruction: str | None, reasoning: str, tree: dict[str, Any] | None) -> None:
        rr = self._rr
        if instruction:
            self.rec.log("plan/instruction", rr.TextDocument(instruction))
        self.rec.log("plan/reasoning", rr.TextDocument(reasoning or "(no reasoning given)", media_type="text/markdown"))
        if tree is not None:
            body = "```json\n" + json.dumps(tree, indent=2) + "\n```"
            self.rec.log("plan/tree", rr.TextDocument(body, media_type="text/markdown"))

    def log_observation(self, obs: Observation, images: bool = True) -> None:
        rr = self._rr
        if not self._series_named:
            self.rec.log("robot/qpos", rr.SeriesLines(names=list(JOINT_NAMES)), static=True)
            self.rec.log("robot/action", rr.SeriesLines(names=list(JOINT_NAMES)), static=True)
            for arm in ("left", "right"):
                self.rec.log(f"robot/ee_quat/{arm}", rr.SeriesLines(names=[f"{arm} {c}" for c in "wxyz"]), static=True)
            self.rec.log("robot/base_vel", rr.SeriesLines(names=["v (m/s)", "omega (rad/s)"]), static=True)
            self._series_named = True
        self.rec.log("robot/qpos", rr.Scalars(np.asarray(obs.qpos, dtype=np.float64)))
        for a, arm in enumerate(("left", "right")):
            self.rec.log(f"robot/ee_quat/{arm}", rr.Scalars(np.asarray(obs.ee_quat[a], dtype=np.float64)))
        self.rec.log("robot/base_vel", rr.Scalars(np.asarray(obs.base_vel, dtype=np.float64)))
        x, y = float(obs.base_pose[0]), float(obs.base_pose[1])
        if not self._trajectory or np.hypot(x - self._trajectory[-1][0], y - self._trajectory[-1][1]) > 0.005:
            self._trajectory.append((x, y, 0.01))
            if len(self._trajectory) % 10 == 1:
                self.rec.log("world/base_trajectory", rr.LineStrips3D([self._trajectory], radii=0.01))
        if images and obs.images and self._tick % self.camera_every == 0:
            import cv2

            for cam, img in obs.images.items():
                ok, buf = cv2.imencode(
                    ".jpg", np.ascontiguousarray(img[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
                )
                if ok:
                    self.rec.log(f"cameras/{cam}", rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"))

    def log_action(self, action: Action) -> None:
        self.rec.log("robot/action", self._rr.Scalars(np.asarray(action.qpos, dtype=np.float64)))

    def log_transition(self, event: Any) -> None:
        """Log one transition event (a ``TransitionEvent`` or anything with the same fields)."""
        rr = self._rr
        tick = getattr(event, "tick", None)
        if tick is not None:
            self.set_time(int(tick), getattr(event, "sim_time", None))
        path = str(getattr(event, "node_path", "") or getattr(event, "node_name", "node"))
        to_status = str(getattr(event, "to_status", ""))
        skill = getattr(event, "skill", None)
        reason = getattr(event, "reason", "") or ""
        self.rec.log(f"tree/nodes/{_entity(path)}", rr.StateChange(state=to_status))
        if skill:
            if to_status == "RUNNING":
                self.rec.log("tree/subtasks", rr.StateChange(state=str(skill)))
            elif to_status in ("SUCCESS", "FAILURE", "INVALID"):
                self.rec.log("tree/subtasks", rr.StateChange(state=f"{skill}: {to_status}"))
        level = "ERROR" if to_status == "FAILURE" else "INFO"
        label = skill or getattr(event, "node_name", path)
        text = f"{label} {getattr(event, 'from_status', '?')} -> {to_status}"
        if reason:
            text += f" ({reason})"
        self.rec.log("tree/transitions", rr.TextLog(text, level=level))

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
        rr = self._rr
        status = getattr(result, "status", "?")
        self.rec.log("tree/transitions", rr.TextLog(f"run finished: {status}", level="INFO"))

    def flush(self) -> None:
        self.rec.flush()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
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
    (one with ``model`` and ``data``) the 3-D scene is logged too.
    """

    def __init__(self, robot: Robot, sink: RerunSink) -> None:
        super().__init__(robot)
        self.sink = sink
        self._ticks = 0

    def observe(self) -> Observation:
        obs = self.robot.observe()
        try:
            self.sink.set_time(self._ticks, obs.t)
            self.sink.log_observation(obs)
            model, data = getattr(self.robot, "model", None), getattr(self.robot, "data", None)
            if model is not None and data is not None:
                self.sink.log_sim_scene(model, data)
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


def read_entities(path: str | Path) -> set[str]:
    """Entity paths stored in an ``.rrd`` file, read back with rerun-sdk's own reader."""
    from rerun.chunk import RrdReader

    chunks = RrdReader(str(path)).stream().to_chunks()
    return {str(chunk.entity_path).lstrip("/") for chunk in chunks}
