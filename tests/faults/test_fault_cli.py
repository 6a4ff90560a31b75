"""Faults at the command line: real SIGINT and SIGTERM to real ``robomatch`` processes, and tree
files that must be refused before any robot exists."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from hardware.episodes import EpisodeReader, list_episodes
from robomatch_bt.cli import main
from robomatch_bt.cli._signals import Terminated
from robomatch_bt.transitions import read_transitions

ENV = {**os.environ, "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}
EXIT = {signal.SIGINT: 130, signal.SIGTERM: 143}
SIGNALS = [pytest.param(signal.SIGINT, id="SIGINT"), pytest.param(signal.SIGTERM, id="SIGTERM")]


def _default_sigint() -> None:
    # A background job starts with SIGINT ignored, and Python then never turns it into
    # KeyboardInterrupt: give the child the default disposition, as a terminal would.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def interrupt(args: list[str], ready: Callable[[], bool], sig: signal.Signals, cwd: Path) -> tuple[int, str, str]:
    """Start ``robomatch ARGS``, wait until ``ready()``, send ``sig``; (exit code, stdout, stderr)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "robomatch_bt", *args],
        env=ENV,
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,
    )
    deadline = time.monotonic() + 90
    try:
        while time.monotonic() < deadline and proc.poll() is None and not ready():
            time.sleep(0.05)
        assert proc.poll() is None, f"finished before the signal: {proc.communicate()[1][-2000:]}"
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "Traceback" not in err, err[-3000:]
    return proc.returncode, out, err


def _log_started(logs: Path) -> Callable[[], bool]:
    def ready() -> bool:
        files = list(logs.glob("*.jsonl"))
        return bool(files) and files[0].read_text().count("\n") >= 3

    return ready


def assert_log_closed(logs: Path) -> None:
    [path] = list(logs.glob("*.jsonl"))
    events = read_transitions(path)
    last: dict[str, str] = {}
    for e in events:
        last[e.node_path] = e.to_status
    assert last and all(s in ("SUCCESS", "FAILURE", "INVALID") for s in last.values()), last


@pytest.mark.parametrize("sig", SIGNALS)
def test_run_tree(tmp_path: Path, sig: signal.Signals) -> None:
    tree = Path(__file__).resolve().parents[2] / "examples" / "trees" / "clean_trash_robust.json"
    logs = tmp_path / "logs"
    code, out, err = interrupt(
        ["run-tree", str(tree), "--task", "clean_trash", "--log-dir", str(logs), "--json"],
        _log_started(logs),
        sig,
        tmp_path,
    )
    assert code == EXIT[sig], err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["status"] == "INTERRUPTED" and summary["interrupted_by"] == sig.name
    assert_log_closed(logs)


@pytest.mark.parametrize("sig", SIGNALS)
def test_run(tmp_path: Path, sig: signal.Signals) -> None:
    logs = tmp_path / "logs"
    code, out, err = interrupt(
        ["run", "clean up the trash", "--task", "clean_trash", "--log-dir", str(logs), "--json"],
        _log_started(logs),
        sig,
        tmp_path,
    )
    assert code == EXIT[sig], err
    assert json.loads(out.strip().splitlines()[-1])["status"] == "INTERRUPTED"
    assert_log_closed(logs)


@pytest.mark.parametrize("sig", SIGNALS)
def test_collect_keeps_only_whole_episodes(tmp_path: Path, sig: signal.Signals) -> None:
    out_dir = tmp_path / "eps"
    code, _, err = interrupt(
        ["collect", "--task", "transfer_cube", "--episodes", "20", "--out", str(out_dir), "--cameras", "none"],
        lambda: len(list_episodes(out_dir)) >= 1,
        sig,
        tmp_path,
    )
    assert code == EXIT[sig], err
    time.sleep(0.5)  # the workers finish unwinding
    kept = list_episodes(out_dir)
    assert kept and not [p for p in out_dir.iterdir() if p.suffix == ".tmp"], err[-3000:]
    for p in kept:
        with EpisodeReader(p) as r:
            assert len(r) > 100


@pytest.mark.parametrize("sig", SIGNALS)
def test_eval_leaves_a_resumable_report(tmp_path: Path, sig: signal.Signals) -> None:
    report = tmp_path / "ct.json"
    code, _, err = interrupt(
        ["eval", "--skills", "sim-experts", "--task", "clean_trash", "--seeds", "0-40", "--report", str(report)],
        lambda: report.exists() and json.loads(report.read_text())["n"] >= 1,
        sig,
        tmp_path,
    )
    assert code == EXIT[sig], err
    saved = json.loads(report.read_text())
    assert 1 <= saved["n"] < 41 and len(saved["outcomes"]) == saved["n"]


@pytest.mark.parametrize("sig", SIGNALS)
def test_sim(tmp_path: Path, sig: signal.Signals) -> None:
    started = tmp_path / "never"
    t0 = time.monotonic()
    code, _, err = interrupt(
        ["sim", "--task", "deliver_tool", "--seed", "0", "--video", str(tmp_path / "v.mp4")],
        lambda: time.monotonic() - t0 > 4.0 or started.exists(),
        sig,
        tmp_path,
    )
    assert code == EXIT[sig], err
    assert f"interrupted by {sig.name}" in err


@pytest.mark.parametrize("sig", SIGNALS)
def test_teleop_in_simulation_keeps_the_partial_episode(tmp_path: Path, sig: signal.Signals) -> None:
    out_dir = tmp_path / "tele"
    code, _, err = interrupt(
        ["teleop", "--sim", "--task", "clean_trash", "--out", str(out_dir), "--cameras", "none"],
        lambda: out_dir.exists() and any(out_dir.iterdir()),
        sig,
        tmp_path,
    )
    assert code == EXIT[sig], err
    time.sleep(0.2)
    names = [p.name for p in out_dir.iterdir()]
    assert not [n for n in names if n.endswith(".tmp")], names


@pytest.mark.parametrize("sig", SIGNALS)
def test_an_interrupt_landing_in_a_callback_is_delivered_again_not_lost(sig: signal.Signals) -> None:
    """Python drops an exception raised in a ``__del__`` or weakref callback (printing a
    traceback): a signal that lands there must still interrupt the command."""
    import gc

    from robomatch_bt.cli._signals import interrupt_on_sigterm

    class SignalledWhileCollected:
        def __del__(self) -> None:
            os.kill(os.getpid(), sig)  # the handler runs inside this __del__
            time.sleep(0.01)

    expected = KeyboardInterrupt if sig == signal.SIGINT else Terminated
    # a launcher that starts us as a background job hands down SIGINT ignored (and the command
    # rightly keeps it so): give this test the handler an interactive shell gives
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(expected), interrupt_on_sigterm():
            SignalledWhileCollected()
            gc.collect()
            time.sleep(2.0)  # the redelivered signal interrupts this sleep
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handlers put back
    finally:
        signal.signal(signal.SIGINT, inherited)


def test_a_signal_landing_while_the_handler_starts_its_redelivery_is_redelivered_again(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """On a loaded machine the redelivered signal can arrive while the first handler is still
    inside ``Timer.start`` (in the callback): raised there it would be dropped like the first."""
    import sys
    import threading
    from types import FrameType

    from robomatch_bt.cli import _signals

    seen: list[bool] = []

    class Probe:
        def __init__(self, *args: object) -> None: ...

        def start(self) -> None:  # Thread.start waits on an Event, which waits on a Condition
            self._event_wait()

        def _event_wait(self) -> None:
            self._condition_wait()

        def _condition_wait(self) -> None:  # where the second signal lands, 3 frames below the handler
            frame: FrameType | None = sys._getframe()
            seen.append(_signals._in_ignored_callback(frame))

    class Collected:
        def __del__(self) -> None:
            _signals._on_signal(signal.SIGTERM, sys._getframe())

    monkeypatch.setattr(threading, "Timer", Probe)
    Collected()
    assert seen == [True]
    outside: FrameType | None = sys._getframe()
    assert not _signals._in_ignored_callback(outside)  # ordinary code is interrupted at once


# -- tree files refused before any robot exists --------------------------------------------------------


def _deep(n: int) -> str:
    text = '{"type": "skill", "name": "grasp_trash"}'
    for _ in range(n):
        text = '{"type": "sequence", "children": [' + text + "]}"
    return text


BAD_TREES = [
    pytest.param(_deep(1000).encode(), "nested too deeply", id="1000-deep"),
    pytest.param(b'{"type": "skill", "name": "gr\xffsp"}', "not UTF-8", id="invalid-utf8"),
    pytest.param(b'{"version": 99, "tree": {"type": "skill", "name": "grasp_trash"}}', "version 99", id="version-99"),
    pytest.param(b'{"type": "skill", "name": "grasp_trash", "timeout_s": Infinity}', "Infinity", id="infinity"),
    pytest.param(b'{"type": "skill", "name": "grasp_trash", "name": "throw_trash"}', "duplicate key", id="dup-keys"),
    pytest.param(b'{"type": "skill", "name": "grasp_trahs"}', "unknown skill 'grasp_trahs'", id="unknown-skill"),
    pytest.param(b'{"type": "skill", "name": "move_base", "args": {"x": "far"}}', "move_base", id="bad-args"),
    pytest.param(b'{"type": "sequence", "children": []}', "children", id="empty-sequence"),
    pytest.param(b"[1, 2", "not valid JSON", id="torn-json"),
]


@pytest.mark.parametrize(("content", "words"), BAD_TREES)
def test_a_malformed_tree_is_refused_in_one_line_before_any_robot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, content: bytes, words: str
) -> None:
    import hardware.sim.robot as sim_robot

    built: list[object] = []
    original = sim_robot.SimRobot.__init__

    def spy(self: object, *a: object, **kw: object) -> None:
        built.append(self)
        original(self, *a, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(sim_robot.SimRobot, "__init__", spy)
    tree = tmp_path / "tree.json"
    tree.write_bytes(content)
    logs = tmp_path / "logs"
    assert main(["run-tree", str(tree), "--task", "clean_trash", "--log-dir", str(logs)]) == 1
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1, err
    assert not built, "a robot was built for a tree that cannot run"
    assert not logs.exists() or not any(logs.iterdir())


def test_an_interrupt_inside_a_ctypes_argument_conversion_is_delivered_again() -> None:
    """SIGINT while PyOpenGL converts an EGL call's arguments (offscreen rendering) would become a
    ``ctypes.ArgumentError`` and fail the run (seen once in CI): the handler defers it instead,
    as it does for weakref callbacks; ordinary code gets the interrupt at once."""
    import ctypes
    import inspect

    from robomatch_bt.cli._signals import _in_ignored_callback

    class Param:
        @classmethod
        def from_param(cls, value: object) -> object:
            assert _in_ignored_callback(inspect.currentframe())
            raise KeyboardInterrupt  # what the handler would raise here, without the deferral

    fn = ctypes.CFUNCTYPE(None, ctypes.c_int)(lambda x: None)
    fn.argtypes = [Param]
    with pytest.raises(ctypes.ArgumentError, match="KeyboardInterrupt"):
        fn(1)  # ctypes wraps whatever from_param raised: the interrupt would be lost as a failure
    assert not _in_ignored_callback(inspect.currentframe())
