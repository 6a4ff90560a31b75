"""Reading a Rerun recording (``.rrd``) back from Python with nothing but rerun-sdk itself.

rerun-sdk 0.46 no longer has ``rr.dataframe``; its query APIs (``rerun.chunk.ChunkStore.reader``,
``rerun.server.Server``) build DataFusion frames and need the ``datafusion`` package, which only
the ``rerun-sdk[catalog]`` / ``[all]`` extras install. What the base install does offer is
``rerun.chunk.RrdReader``: the file's chunks as Arrow record batches, for the recording and for
the blueprint stored with it. ``Recording`` builds on that alone::

    from robomatch_bt.viz_reader import Recording

    rec = Recording("run.rrd")
    sorted(rec.entities)                          # every entity path that holds data
    rec.rows("cameras/cam_left_wrist")            # how many frames
    rec.values("tree/nodes/clean_trash", "StateChange:state")   # [(tick, "RUNNING"), ...]
    [(v.name, v.kind, v.origin, sorted(rec.view_entities(v))) for v in rec.views()]  # the blueprint

Entity paths are given without the leading ``/``. Components are named as rerun 0.46 names
them, ``Archetype:field`` (``Scalars:scalars``, ``TextLog:text``, ``EncodedImage:blob``). A file
cut short by a crash reads up to its last complete message.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

_CONTROL = "rerun.controls.RowId"


@dataclass(frozen=True)
class ViewInfo:
    """One view of a recording's blueprint."""

    name: str
    kind: str
    """rerun's class identifier: ``3D``, ``2D``, ``TimeSeries``, ``StateTimeline``, ``TextLog``, ..."""
    origin: str
    contents: tuple[str, ...] = ("$origin/**",)
    """The view's entity query, one ``[+|-] path`` rule per entry."""

    def rules(self) -> list[tuple[bool, str]]:
        """``(include, path pattern)`` per contents rule, ``$origin`` substituted."""
        out = []
        origin = self.origin.strip("/")
        for raw in self.contents:
            for line in str(raw).splitlines():
                rule = line.strip()
                if not rule:
                    continue
                include = not rule.startswith("-")
                rule = rule.lstrip("+-").strip().replace("$origin", origin)
                out.append((include, rule.strip("/") if rule not in ("/", "/**") else rule.lstrip("/")))
        return out

    def matches(self, entity: str) -> bool:
        """Whether the view's contents take ``entity`` (excluding rules win over including ones)."""
        entity = entity.strip("/")
        hit = False
        for include, pattern in self.rules():
            if _match(pattern, entity):
                if not include:
                    return False
                hit = True
        return hit


def _match(pattern: str, entity: str) -> bool:
    if pattern in ("**", ""):
        return True
    if pattern.endswith("/**"):
        base = pattern[:-3]
        return entity == base or entity.startswith(base + "/")
    return entity == pattern


def _data_columns(batch: Any) -> list[str]:
    names = []
    for f in batch.schema:
        kind = (f.metadata or {}).get(b"rerun:kind")
        if kind == b"data" or (kind is None and ":" in f.name and f.name != _CONTROL):
            names.append(f.name)
    return names


@dataclass
class _Entity:
    static: list[Any] = field(default_factory=list)
    temporal: list[Any] = field(default_factory=list)


class Recording:
    """The data and the blueprint of one ``.rrd`` file, read with ``rerun.chunk.RrdReader``."""

    def __init__(self, path: str | Path) -> None:
        from rerun.chunk import RrdReader

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"no recording at {self.path}")
        reader = RrdReader(str(self.path))
        self._entities: dict[str, _Entity] = defaultdict(_Entity)
        if reader.recordings():
            for chunk in reader.stream().to_chunks():
                if chunk.is_empty:
                    continue
                entry = self._entities[str(chunk.entity_path).lstrip("/")]
                (entry.static if chunk.is_static else entry.temporal).append(chunk.to_record_batch())
        self._views: list[ViewInfo] = []
        blueprints = reader.blueprints()
        if blueprints:
            self._views = _views(reader.stream(store=blueprints[-1]).to_chunks())

    # -- data ------------------------------------------------------------------------------
    @property
    def entities(self) -> set[str]:
        """Every entity path with at least one non-null component value."""
        return {e for e in self._entities if self.has_data(e)}

    def components(self, entity: str) -> set[str]:
        """The data components logged at ``entity`` (static or on a timeline)."""
        entry = self._entities.get(entity.strip("/"))
        if entry is None:
            return set()
        return {name for batch in entry.static + entry.temporal for name in _data_columns(batch)}

    def has_data(self, entity: str) -> bool:
        entry = self._entities.get(entity.strip("/"))
        if entry is None:
            return False
        for batch in entry.static + entry.temporal:
            for name in _data_columns(batch):
                if batch.column(name).null_count < batch.num_rows:
                    return True
        return False

    def has_data_under(self, path: str) -> bool:
        """Whether ``path`` or an entity below it holds data."""
        base = path.strip("/")
        return any(e == base or not base or e.startswith(base + "/") for e in self.entities)

    def rows(self, entity: str, component: str | None = None) -> int:
        """Rows on a timeline at ``entity`` (with a value of ``component``, when given)."""
        entry = self._entities.get(entity.strip("/"))
        if entry is None:
            return 0
        total = 0
        for batch in entry.temporal:
            names = [component] if component else _data_columns(batch)
            present = [batch.column(n) for n in names if n in batch.schema.names]
            if not present:
                continue
            if component:
                total += batch.num_rows - present[0].null_count
            else:
                total += batch.num_rows
        return total

    def values(self, entity: str, component: str, timeline: str = "tick") -> list[tuple[int | None, Any]]:
        """``(time, value)`` of every row with a value of ``component``, in time order.

        ``time`` is the row's ``timeline`` value (None for static rows, which come first); a
        value is what Arrow gives for the row: a list of the component's instances.
        """
        entry = self._entities.get(entity.strip("/"))
        if entry is None:
            return []
        out: list[tuple[int | None, Any]] = []
        for batch in entry.static:
            if component in batch.schema.names:
                out += [(None, v) for v in batch.column(component).to_pylist() if v is not None]
        timed: list[tuple[int, Any]] = []
        for batch in entry.temporal:
            if component not in batch.schema.names:
                continue
            col = batch.column(component).to_pylist()
            if timeline in batch.schema.names:
                times = batch.column(timeline).cast("int64").to_pylist()
            else:
                times = [0] * len(col)
            timed += [(int(t) if t is not None else 0, v) for t, v in zip(times, col, strict=True) if v is not None]
        timed.sort(key=lambda tv: tv[0])
        return out + [(t, v) for t, v in timed]

    def last_time(self, timeline: str = "tick") -> int | None:
        """The largest ``timeline`` value in the recording."""
        best: int | None = None
        for entry in self._entities.values():
            for batch in entry.temporal:
                if timeline in batch.schema.names and batch.num_rows:
                    top = max(
                        (int(t) for t in batch.column(timeline).cast("int64").to_pylist() if t is not None),
                        default=None,
                    )
                    if top is not None and (best is None or top > best):
                        best = top
        return best

    # -- blueprint -------------------------------------------------------------------------
    def views(self) -> list[ViewInfo]:
        """The views of the blueprint stored in the file (empty when it has none)."""
        return list(self._views)

    def view_entities(self, view: ViewInfo) -> set[str]:
        """The entities with data that ``view`` shows."""
        return {e for e in self.entities if view.matches(e)}


def _views(chunks: list[Any]) -> list[ViewInfo]:
    found: dict[str, dict[str, Any]] = defaultdict(dict)
    for chunk in chunks:
        path = str(chunk.entity_path).lstrip("/")
        if not path.startswith("view/"):
            continue
        batch = chunk.to_record_batch()
        parts = path.split("/")
        view_id = parts[1]
        for name in _data_columns(batch):
            values = [v for v in batch.column(name).to_pylist() if v is not None]
            if values:
                found[view_id][name] = values[-1]
    views = []
    for props in found.values():
        if "ViewBlueprint:class_identifier" not in props:
            continue

        def first(key: str, default: str = "", props: dict[str, Any] = props) -> str:
            value = props.get(key)
            if isinstance(value, list):
                value = value[0] if value else default
            return str(value) if value is not None else default

        contents = props.get("ViewContents:query") or ["$origin/**"]
        views.append(
            ViewInfo(
                name=first("ViewBlueprint:display_name"),
                kind=first("ViewBlueprint:class_identifier"),
                origin=first("ViewBlueprint:space_origin", "/"),
                contents=tuple(str(c) for c in contents),
            )
        )
    return sorted(views, key=lambda v: (v.origin, v.name))


def read_entities(path: str | Path) -> set[str]:
    """Entity paths with data in an ``.rrd`` file (without the leading ``/``)."""
    return Recording(path).entities
