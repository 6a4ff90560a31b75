"""Atomic writes: a file is replaced whole or not at all, and an interrupted write leaves nothing."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest

from hardware.atomic_file import atomic_path, write_json_atomic, write_text_atomic


def test_a_json_file_is_written_and_read_back_and_its_folder_is_made(tmp_path: Path) -> None:
    target = tmp_path / "deep" / "report.json"
    assert write_json_atomic(target, {"seeds": [1, 2]}) == target
    assert json.loads(target.read_text()) == {"seeds": [1, 2]}
    assert sorted(p.name for p in target.parent.iterdir()) == ["report.json"]


def test_a_failed_write_keeps_the_old_contents_and_leaves_no_temporary_file(tmp_path: Path) -> None:
    target = write_text_atomic(tmp_path / "state.json", "old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half of the new")
        raise RuntimeError("disk went away")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["state.json"]
    with pytest.raises(TypeError):  # not JSON: nothing written, the old file stands
        write_json_atomic(target, {"x": object()})
    assert target.read_text() == "old"


def test_a_signal_in_the_middle_of_a_write_leaves_the_old_file_and_no_temporary_one(tmp_path: Path) -> None:
    """A real SIGTERM to a real process that is part way through replacing the file."""
    target = write_text_atomic(tmp_path / "journal.json", "old")
    ready = tmp_path / "ready"
    script = textwrap.dedent(
        f"""
        import signal, sys, time
        from pathlib import Path
        from hardware.atomic_file import atomic_path
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(3))
        with atomic_path({str(target)!r}) as tmp:
            tmp.write_text("new, unfinished")
            Path({str(ready)!r}).touch()
            time.sleep(30)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=Path(__file__).resolve().parents[1])
    try:
        for _ in range(300):
            if ready.exists() or proc.poll() is not None:
                break
            subprocess.run(["sleep", "0.05"], check=True)
        assert ready.exists(), "the writer did not start"
        assert any(p.name.endswith(".tmp") for p in tmp_path.iterdir())
        os.kill(proc.pid, signal.SIGTERM)
        assert proc.wait(timeout=10) == 3
    finally:
        proc.kill()
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["journal.json", "ready"]


def test_a_pipe_is_written_to_and_not_replaced(tmp_path: Path) -> None:
    """``--report /dev/stdout`` and the like: a rename would replace the special file itself."""
    fifo = tmp_path / "report.fifo"
    os.mkfifo(fifo)
    got: list[str] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_text()), daemon=True)
    reader.start()
    write_json_atomic(fifo, {"n": 50})
    reader.join(timeout=10)
    assert json.loads(got[0]) == {"n": 50}
    assert stat.S_ISFIFO(fifo.stat().st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.fifo"]
