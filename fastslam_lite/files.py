"""Writing files so that a crash never leaves half a file under its real name.

* :func:`atomic_target` - a temporary path beside the target, renamed onto it on success;
* :func:`atomic_write_bytes`, :func:`atomic_write_text` - the same for a whole buffer, flushed to disk;
* :func:`remove_leftovers` - delete the temporaries a killed process left behind.
"""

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


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically, as UTF-8."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def remove_leftovers(*directories) -> None:
    """Delete the temporaries (``.*.tmp*``, never a real name) that a killed writer left in ``directories``."""
    for d in directories:
        if Path(d).is_dir():
            for p in Path(d).glob(".*.tmp*"):
                with contextlib.suppress(OSError):
                    p.unlink()
