"""Files written whole or not at all: the one way reports, journals and checkpoints reach disk.

Each writer goes through a hidden temporary file beside its target and a rename, so a reader, a
crash or an interrupt never leaves half a file under the real name, and an interrupted write
leaves no temporary file behind either. It lives in ``hardware`` (the bottom layer) so that every
package can use it.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path to write ``path``'s new contents to. On a clean exit it replaces ``path``
    in one rename; on any exception (an interrupt included) it is removed and ``path`` is as it
    was. The name holds the process id, so two processes writing the same file never share it.
    A target that exists and is not a regular file (a pipe, ``/dev/stdout``) is written directly."""
    target = Path(path)
    if target.exists() and not target.is_file():
        # a pipe, a terminal or a device (``--report /dev/stdout``): written to, never replaced
        yield target
        return
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` whole or not at all; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json_atomic(path: str | os.PathLike[str], data: Any) -> Path:
    """Write ``data`` as indented JSON to ``path`` whole or not at all; returns the path."""
    return write_text_atomic(path, json.dumps(data, indent=1))
