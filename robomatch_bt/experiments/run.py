"""Running an experiment: every pending step of its plan through an executor, then the report.

The executor runs one ``robomatch`` command (``robomatch experiment`` runs them in its own
process through the CLI, after ``freeze_code`` has loaded every module: one version of the code
for the whole run) and returns its exit status; each step records the machines and code versions
it ran on. Wall time per step is added up in
``OUT/experiment.json`` across interruptions, so a table run over several sessions still states
what it cost. A rerun with another budget (``plan.BUDGET_FIELDS``) is refused: its data and
weights would not be the ones the folder holds. After the table, the results folder's page
(``index``: ``docs/results.md``) is written again.

Two processes may run other ``--methods`` of one folder at the same time (one per core): each
step's record is written into ``experiment.json`` as it is on disk, under the folder's lock.
Start the second once the demonstrations are collected (both would collect otherwise).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from hardware.atomic_file import write_json_atomic
from robomatch_bt.experiments import index, report
from robomatch_bt.experiments.plan import (
    STATE_FILE,
    ExperimentConfig,
    ExperimentError,
    Step,
    data_dir,
    partial_data_dir,
    plan,
    refresh,
)

log = logging.getLogger(__name__)

STATE_VERSION = 1

Executor = Callable[[Step, Path], int]
"""Runs ``step.argv`` as a ``robomatch`` command, its standard output into the given log file; returns
the exit status."""


class StepFailed(ExperimentError):
    """A step's command ended with a non-zero exit status (130 / 143: interrupted)."""

    def __init__(self, step: Step, code: int, log_file: Path) -> None:
        super().__init__(f"{step.name} failed (exit {code}); its output: {log_file}. Rerun to continue.")
        self.step = step
        self.code = code


def load_state(cfg: ExperimentConfig) -> dict[str, Any]:
    """``OUT/experiment.json`` (a new one when absent); ``ExperimentError`` when its budget differs."""
    path = cfg.out / STATE_FILE
    if not path.is_file():
        return {"format_version": STATE_VERSION, "budget": cfg.budget(), "steps": {}}
    try:
        state: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ExperimentError(f"{path} is not readable ({exc}); move it away to start the folder afresh") from exc
    if state.get("format_version") != STATE_VERSION:
        raise ExperimentError(f"{path}: format_version {state.get('format_version')!r}, expected {STATE_VERSION}")
    differ = {k: (v, cfg.budget()[k]) for k, v in state.get("budget", {}).items() if cfg.budget().get(k) != v}
    if differ:
        what = ", ".join(f"{k} {old!r} there, {new!r} asked" for k, (old, new) in differ.items())
        raise ExperimentError(
            f"{cfg.out} holds an experiment with another budget ({what}); "
            "pass the same settings to continue it, or another --out for a new one"
        )
    return state


def save_state(cfg: ExperimentConfig, state: dict[str, Any]) -> None:
    write_json_atomic(cfg.out / STATE_FILE, state)


@contextlib.contextmanager
def _locked(cfg: ExperimentConfig) -> Iterator[None]:
    """``OUT/.experiment.lock`` held: one process at a time reads and writes ``experiment.json``."""
    cfg.out.mkdir(parents=True, exist_ok=True)
    with open(cfg.out / ".experiment.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def save_step(cfg: ExperimentConfig, state: dict[str, Any], name: str, record: dict[str, Any]) -> None:
    """Write one step's record into ``experiment.json`` as it is on disk now, under the folder's
    lock: two processes running other ``--methods`` of one table each keep their own steps."""
    with _locked(cfg):
        path = cfg.out / STATE_FILE
        try:
            current = json.loads(path.read_text()) if path.is_file() else state
        except (OSError, ValueError):
            current = state
        current.setdefault("steps", {})[name] = record
        save_state(cfg, current)


def log_file(cfg: ExperimentConfig, step: Step) -> Path:
    return cfg.out / "logs" / f"{step.slug}.log"


class StepClock:
    """A step's wall time in ``OUT/experiment.json``, written every ``every`` seconds while it runs
    and once when it ends: a process killed outright (a session's end, SIGKILL) loses at most
    ``every`` seconds of the record, not the whole step."""

    def __init__(self, cfg: ExperimentConfig, state: dict[str, Any], step: Step, every: float = 60.0) -> None:
        self.cfg, self.state, self.every = cfg, state, every
        self.name = step.name
        self.record = state["steps"].setdefault(step.name, {"kind": step.kind, "seconds": 0.0, "runs": 0})
        self._base = float(self.record["seconds"])
        self._t0 = 0.0
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._keep, name="experiment-step-clock", daemon=True)

    def __enter__(self) -> StepClock:
        self._t0 = time.perf_counter()
        machines = self.record.setdefault("machines", [])
        if report.machine() not in machines:
            machines.append(report.machine())  # a table run over sessions may change machine
        codes = self.record.setdefault("code", [])
        if CODE_VERSION not in codes:
            codes.append(CODE_VERSION)  # ... and the code (each process runs the code it started with)
        self._write()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._done.set()
        self._thread.join()
        self.record["runs"] += 1
        self._write()

    def _keep(self) -> None:
        while not self._done.wait(self.every):
            self._write()

    def _write(self) -> None:
        with self._lock:
            self.record["seconds"] = round(self._base + time.perf_counter() - self._t0, 2)
            save_step(self.cfg, self.state, self.name, dict(self.record))


CODE_PACKAGES = ("hardware", "planners", "skills", "robomatch_bt")
CODE_VERSION = ""
"""The code version ``freeze_code`` loaded (``report.code_version``), recorded per step."""


def freeze_code() -> str:
    """Import every module of the project's packages now, and return the code version loaded.

    The steps run in this process and their commands import what they use lazily: a run that
    lasts hours would otherwise load some modules as they were when it started and others as an
    edit of the repository left them (seen: a new arbiter calling the old arms merge, every seed
    of an evaluation failing on a TypeError). With everything loaded at the start, the whole run
    is one version of the code; edits take effect at the next start (every step resumes)."""
    import importlib
    import pkgutil

    global CODE_VERSION
    CODE_VERSION = report.code_version()
    for name in CODE_PACKAGES:
        package = importlib.import_module(name)
        for info in pkgutil.walk_packages(package.__path__, f"{name}."):
            if info.name.endswith(".__main__"):
                continue
            try:
                importlib.import_module(info.name)
            except Exception as exc:  # an optional dependency missing: that module is not used
                log.debug("not preloaded: %s (%s)", info.name, exc)
    return CODE_VERSION


def crashed_seeds(report_path: Path) -> list[tuple[int, str]]:
    """The seeds of an evaluation report that could not run (an exception, a dead worker), with why:
    a skill report's ``error``, a whole-task report's ``ERROR`` tree status."""
    try:
        outcomes = json.loads(report_path.read_text()).get("outcomes", [])
    except (OSError, ValueError):
        return []
    return [
        (int(o["seed"]), str(o.get("error") or o.get("reason") or ""))
        for o in outcomes
        if o.get("error") or o.get("tree_status") == "ERROR"
    ]


def _refuse_crashed(step: Step) -> None:
    """A table counts what the skills did: an evaluation in which seeds crashed is set aside
    (``<report>.crashed.json``), not counted as their failures, and the run stops."""
    bad = crashed_seeds(step.output)
    if not bad:
        return
    for path in [step.output, step.output.with_suffix(".md"), step.output.with_suffix(".png")]:
        if path.exists():
            path.rename(path.with_name(f"{path.stem}.crashed{path.suffix}"))
    seed, why = bad[0]
    raise ExperimentError(
        f"{step.name}: {len(bad)} seeds could not run (seed {seed}: {why}); the report is set aside as "
        f"{step.output.with_name(step.output.stem + '.crashed.json')}. Fix the cause and rerun to evaluate again."
    )


def write_table(cfg: ExperimentConfig, partial: bool = False) -> dict[str, Any]:
    """Build the table from what the work folder holds (with what other processes on it recorded),
    write it and the results page; ``partial``: only the rows evaluated so far (``report.build``)."""
    with _locked(cfg):
        state = load_state(cfg)
    summary = report.build(cfg, state, partial=partial)
    report.write(cfg, summary)
    index.write_index(cfg.results)
    return summary


def _write_partial(cfg: ExperimentConfig) -> None:
    """The table so far, so a run of hours shows its results as they come; a table that cannot be
    written now is left for the end of the run."""
    try:
        write_table(cfg, partial=True)
    except Exception:
        log.warning("the partial table could not be written; it is written at the end of the run", exc_info=True)


def run(
    cfg: ExperimentConfig,
    execute: Executor,
    on_step: Callable[[Step, int, int], None] | None = None,
    clock_every: float = 60.0,
) -> dict[str, Any]:
    """Run the steps not done yet, in order, then write the report; returns the report.

    ``on_step(step, index, total)`` is called before each step (done ones included), with the
    status it has at that moment. A failed step raises ``StepFailed``; what finished stays.
    ``clock_every``: how often a running step's wall time is saved (``StepClock``)."""
    with _locked(cfg):
        state = load_state(cfg)
        if not (cfg.out / STATE_FILE).is_file():
            save_state(cfg, state)
    steps = plan(cfg)
    for i, planned in enumerate(steps):
        step = refresh(cfg, planned)
        steps[i] = step
        if on_step is not None:
            on_step(step, i, len(steps))
        if step.status == "done":
            continue
        log.info("%s: %s", step.name, step.command)
        target = log_file(cfg, step)
        target.parent.mkdir(parents=True, exist_ok=True)
        with StepClock(cfg, state, step, clock_every):
            code = execute(step, target)
        if code != 0:
            raise StepFailed(step, code, target)
        if step.kind in ("eval", "eval_skill"):
            _refuse_crashed(step)
            _write_partial(cfg)
        if step.kind == "collect":
            partial_data_dir(cfg).rename(data_dir(cfg))
    return write_table(cfg)
