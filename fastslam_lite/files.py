"""Writing files so that a crash never leaves half a file under its real name."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path


@contextlib.contextmanager
def atomic_target(path, suffix: str = ""):
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    The temporary is named ``.<name>.tmp<pid><suffix>`` (``suffix`` for writers that need a file
    extension), in the same folder so that the rename is atomic; on an exception it is removed and
    ``path`` is left as it was.  A writer that wrote nothing installs nothing.  Missing parent
    folders are created.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}{suffix}")
    try:
        yield tmp
        if tmp.exists():
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (flushed to disk before the rename)."""
    with atomic_target(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return Path(path)
