"""Shared pieces of the planner tests: a skill library with the simulated tasks' skill names, and
a real threaded chat-completions server on 127.0.0.1 that answers with scripted replies."""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hardware.interface import Action, Observation
from skills.base import Check, Policy, Skill, SkillSpec, SuccessChecker
from skills.library import SkillLibrary


class _Hold(Policy):
    def reset(self, args: BaseModel) -> None:
        pass

    def act(self, obs: Observation) -> Action:
        return Action(qpos=obs.qpos.copy())


class _Never(SuccessChecker):
    def check(self, obs: Observation) -> Check:
        return Check(done=False)


class MoveBaseArgs(BaseModel):
    model_config = ConfigDict(extra="forbid")
    x: float
    y: float
    theta: float = 0.0


class ArmArgs(BaseModel):
    model_config = ConfigDict(extra="forbid")
    arm: Literal["left", "right"]


class SortArgs(BaseModel):
    model_config = ConfigDict(extra="forbid")
    colour: Literal["red", "green", "blue", "yellow"] = Field(description="colour of the piece to sort")


TASK_SKILLS: dict[str, list[str]] = {
    "clean_trash": ["grasp_trash", "move_to_bin", "throw_trash", "return_to_start"],
    "transfer_cube": ["grasp_cube", "handover_cube"],
    "insertion": ["grasp_peg_and_socket", "insert_peg"],
    "wipe_table": ["grasp_sponge", "wipe_patch", "place_sponge"],
    "sort_workpiece": ["sort_workpiece"],
    "deliver_tool": [
        "move_to_tool_table",
        "grasp_screw",
        "grasp_pouch",
        "move_to_workbench",
        "put_tools",
        "return_to_start",
    ],
}


def skill(name: str, args: type[BaseModel] | None = None, task: str | None = None, description: str = "") -> Skill:
    spec = SkillSpec(name=name, description=description or name.replace("_", " "), task=task, arms="both")
    if args is not None:
        spec = SkillSpec(name=name, description=spec.description, args=args, task=task)
    return Skill(spec=spec, policy=_Hold(), checker=_Never())


def sim_like_library(tasks: list[str] | None = None, classical: bool = True) -> SkillLibrary:
    """Skills named like the simulated tasks' subtasks (plus the classical ones), doing nothing."""
    lib = SkillLibrary()
    for task, names in TASK_SKILLS.items():
        if tasks is not None and task not in tasks:
            continue
        for n in names:
            if n in lib:
                continue
            lib.add(skill(n, SortArgs if n == "sort_workpiece" else None, task=task))
    if classical:
        lib.add(skill("move_base", MoveBaseArgs, description="drive the base to (x, y, theta) in the odometry frame"))
        lib.add(skill("home_arms", description="move both arms to the start pose"))
        lib.add(skill("open_gripper", ArmArgs, description="open one gripper"))
    return lib


# -- the scripted chat-completions server --------------------------------------------------------


@dataclass
class Reply:
    """One scripted answer: a chat completion with ``content``, or a raw status/body."""

    content: str | None = None
    status: int = 200
    body: bytes | None = None
    headers: dict[str, str] = field(default_factory=dict)
    delay_s: float = 0.0
    chunked: bool = False
    """Send without Content-Length (the body ends when the connection closes)."""
    reasoning_content: str | None = None
    finish_reason: str = "stop"


def completion(content: str, reasoning_content: str | None = None, finish_reason: str = "stop") -> bytes:
    message: dict[str, Any] = {"role": "assistant", "content": content}
    if reasoning_content is not None:
        message["reasoning_content"] = reasoning_content
    return json.dumps(
        {
            "id": "chatcmpl-test",
            "object": "chat.completion",
            "model": "test-vlm",
            "choices": [{"index": 0, "message": message, "finish_reason": finish_reason}],
        }
    ).encode()


class ChatServer:
    """A ThreadingHTTPServer on 127.0.0.1 speaking POST /v1/chat/completions from a script.

    Each request pops the next ``Reply``; when the script runs out, the last reply repeats.
    Every request body and its headers are recorded in ``requests``.
    """

    def __init__(self) -> None:
        self.script: deque[Reply] = deque()
        self.last: Reply | None = None
        self.requests: list[dict[str, Any]] = []
        self.request_times: list[float] = []
        self.reject_response_format = False
        self.models = ["test-vlm"]
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, format: str, *args: Any) -> None:
                pass

            def do_GET(self) -> None:
                if self.path.endswith("/models"):
                    self._send(200, json.dumps({"data": [{"id": m} for m in server.models]}).encode())
                else:
                    self._send(404, b'{"error": "not found"}')

            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length", "0"))
                body = json.loads(self.rfile.read(length) or b"{}")
                server.requests.append({"path": self.path, "headers": dict(self.headers), "body": body})
                server.request_times.append(time.monotonic())
                if not self.path.endswith("/v1/chat/completions"):
                    self._send(404, b'{"error": "unknown path"}')
                    return
                if server.reject_response_format and "response_format" in body:
                    self._send(400, b'{"error": {"message": "response_format json_schema is not supported"}}')
                    return
                reply = server.script.popleft() if server.script else server.last
                server.last = reply
                if reply is None:
                    self._send(500, b'{"error": "no scripted reply"}')
                    return
                if reply.delay_s:
                    time.sleep(reply.delay_s)
                data = (
                    reply.body
                    if reply.body is not None
                    else completion(reply.content or "", reply.reasoning_content, reply.finish_reason)
                )
                self._send(reply.status, data, reply.headers, reply.chunked)

            def _send(
                self, status: int, data: bytes, headers: dict[str, str] | None = None, chunked: bool = False
            ) -> None:
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", "application/json")
                    for k, v in (headers or {}).items():
                        self.send_header(k, v)
                    if chunked:
                        self.send_header("Connection", "close")
                        self.close_connection = True
                    else:
                        self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    for i in range(0, len(data), 65536):
                        self.wfile.write(data[i : i + 65536])
                except (BrokenPipeError, ConnectionResetError):
                    pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host}:{port}/v1"

    def push(self, *replies: Reply) -> None:
        self.script.extend(replies)

    def start(self) -> ChatServer:
        self.thread.start()
        return self

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=5)


def tree_reply(tree: dict[str, Any], reasoning: str = "1. the scene shows the task objects. 2. run the skills.") -> str:
    return json.dumps({"reasoning": reasoning, "tree": tree})


def seq(*names: str) -> dict[str, Any]:
    return {"type": "sequence", "children": [{"type": "skill", "name": n, "args": {}} for n in names]}


def scene_image(h: int = 120, w: int = 160) -> np.ndarray:
    img = np.full((h, w, 3), 200, dtype=np.uint8)
    img[40:60, 50:70] = (220, 30, 30)
    return img
