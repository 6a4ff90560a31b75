"""The behaviour tree as a Rerun recording shows it: one state lane per node, named by what the
node does, and a drawing of the tree whose colours follow the nodes' statuses.

``TreeView`` knows nothing of Rerun: it turns a plan's tree (the dict ``tree_to_dict`` writes)
and the transition events of a run into entity paths, labels, graph positions and statuses, and
``viz.RerunSink`` logs what it computes. A node's lane is named by the labels of the node and its
ancestors (``tree/nodes/clean_trash/0_grasp_trash``), not by its raw path (``root/0``): the
viewer labels a lane with its entity path. Sibling steps keep their index in front so lanes sort
in execution order, and a replanned tree whose node at ``root/0`` does something else gets a lane
of its own.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

STATUSES = ("RUNNING", "SUCCESS", "FAILURE", "INVALID")
"""The statuses a node's lane shows (py_trees' names)."""

STATUS_COLOURS: dict[str, tuple[int, int, int, int]] = {
    "RUNNING": (66, 135, 245, 255),
    "SUCCESS": (46, 204, 113, 255),
    "FAILURE": (231, 76, 60, 255),
    "INVALID": (149, 165, 166, 255),
}
"""RGBA of each status, used alike by the state lanes, the subtask lane and the tree graph."""

LANES = "tree/nodes"
GRAPH = "tree/graph"

_UNSAFE = re.compile(r"[^A-Za-z0-9_.\-]+")


def entity_part(text: str) -> str:
    """``text`` as one entity-path part that needs no escaping (the viewer shows escapes as ``\\``)."""
    part = _UNSAFE.sub("_", text.strip()).strip("_")
    return part or "node"


def node_name(node: dict[str, Any]) -> str:
    """What a node does, in a few words: its label, else its skill or checker, else its type."""
    if node.get("label"):
        return str(node["label"])
    kind = str(node.get("type", "node"))
    if kind == "skill" and node.get("name"):
        return str(node["name"])
    if kind == "condition" and node.get("checker"):
        return f"{node['checker']}?"
    if kind == "retry" and node.get("attempts"):
        return f"retry x{node['attempts']}"
    if kind == "parallel" and node.get("policy"):
        return f"parallel {node['policy']}"
    return kind


def _children(node: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """A tree dict's children with their path steps, as ``planners.spec`` names them."""
    if isinstance(node.get("children"), list):
        return [(str(i), c) for i, c in enumerate(node["children"]) if isinstance(c, dict)]
    if isinstance(node.get("child"), dict):
        return [("child", node["child"])]
    return []


@dataclass
class TreeNode:
    """One node of the plan as the recording shows it."""

    path: str
    """The executive's node path: ``root``, ``root/0``, ``root/0/child``."""
    name: str
    kind: str
    depth: int
    lane: str
    """Its state lane's entity path."""
    parent: str | None = None
    x: float = 0.0
    y: float = 0.0


@dataclass
class TreeView:
    """The nodes of the current plan, every lane used so far, and each lane's latest status."""

    x_spacing: float = 170.0
    y_spacing: float = 90.0
    nodes: dict[str, TreeNode] = field(default_factory=dict)
    """The current plan's nodes by path (replaced by ``set_tree`` on a replan)."""
    status: dict[str, str] = field(default_factory=dict)
    """Lane entity path -> latest status, over every plan of the run."""
    skills: list[str] = field(default_factory=list)
    """Skills of every plan so far, in order of first appearance."""

    def set_tree(self, tree: dict[str, Any] | None) -> None:
        """Take a (new) plan; lanes of earlier plans keep their statuses."""
        self.nodes = {}
        if not tree:
            return
        leaves = 0

        def walk(node: dict[str, Any], path: str, lane: str, depth: int, parent: str | None) -> float:
            nonlocal leaves
            name = node_name(node)
            item = TreeNode(path, name, str(node.get("type", "node")), depth, lane, parent, y=depth * self.y_spacing)
            self.nodes[path] = item
            if item.kind == "skill" and node.get("name") and str(node["name"]) not in self.skills:
                self.skills.append(str(node["name"]))
            kids = _children(node)
            width = len(str(len(kids) - 1))
            xs = []
            for step, child in kids:
                part = entity_part(node_name(child))
                if step != "child":
                    part = f"{step.zfill(width)}_{part}"
                xs.append(walk(child, f"{path}/{step}", f"{lane}/{part}", depth + 1, path))
            if xs:
                item.x = sum(xs) / len(xs)
            else:
                item.x = leaves * self.x_spacing
                leaves += 1
            return item.x

        walk(tree, "root", f"{LANES}/{entity_part(node_name(tree))}", 0, None)

    def lane(self, path: str, name: str | None = None) -> str:
        """The lane of the node at ``path`` (one outside the plan gets a lane from its path and name)."""
        node = self.nodes.get(path)
        if node is not None:
            return node.lane
        steps = [entity_part(s) for s in path.split("/") if s]
        if name:
            steps[-1:] = [f"{steps[-1]}_{entity_part(name)}" if steps else entity_part(name)]
        return "/".join([LANES, *steps]) if steps else f"{LANES}/node"

    def record(self, path: str, name: str | None, status: str) -> str:
        """Note a node's new status; returns its lane."""
        lane = self.lane(path, name)
        self.status[lane] = status
        return lane

    def final_statuses(self) -> dict[str, str]:
        """Every lane's status at the end: the last one it had, INVALID for a plan node that never ran."""
        out = dict(self.status)
        for node in self.nodes.values():
            out.setdefault(node.lane, "INVALID")
        return out

    def graph(self) -> tuple[list[str], list[str], list[tuple[float, float]], list[tuple[int, int, int, int]]]:
        """The current plan's graph nodes: ids (paths), labels, positions and status colours."""
        ids, labels, positions, colours = [], [], [], []
        for node in self.nodes.values():
            status = self.status.get(node.lane, "INVALID")
            ids.append(node.path)
            labels.append(f"{node.name}: {status}" if status != "INVALID" else node.name)
            positions.append((node.x, node.y))
            colours.append(STATUS_COLOURS.get(status, STATUS_COLOURS["INVALID"]))
        return ids, labels, positions, colours

    def edges(self) -> list[tuple[str, str]]:
        """Parent -> child edges of the current plan."""
        return [(n.parent, n.path) for n in self.nodes.values() if n.parent is not None]
