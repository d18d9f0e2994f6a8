"""Output files: the output folder is checked before any work, and every result file is
written atomically, so a reader (or a crash) never sees a half-written file."""

from __future__ import annotations

import os
from pathlib import Path

from .validation import InputError


def check_output_dir(path: Path, option: str = "--out") -> None:
    """:class:`InputError` unless ``path`` is (or can be created as) a writable folder.

    Called before a command does any work, so that a long job never ends in a failed write.
    """
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise InputError(f"{option} {path}: exists and is not a folder")
        if not os.access(path, os.W_OK | os.X_OK):
            raise InputError(f"{option} {path}: folder is not writable")
        return
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{option} {path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{option} {path}: cannot create it ({parent} is not writable)")


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to a temporary name beside ``path``, then move it into place."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
