"""Atomic file writes: a kill never leaves a half-written file that a later run trusts."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike) -> Iterator[BinaryIO]:
    """A binary file handle whose contents replace ``path`` only when the block ends without an error: written
    to a temp file beside ``path``, fsynced, then renamed over it (an error or a kill leaves ``path`` as it was)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to a temp file beside ``path``, fsync, then rename over ``path``."""
    with atomic_open(path) as fh:
        fh.write(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_png(path: str | os.PathLike, image, optimize: bool = False) -> None:
    """``image`` (a PIL image, or an (H, W) / (H, W, 3) uint8 array: 8-bit grey or RGB) as a PNG at ``path``,
    written atomically; no metadata chunks, so the same pixels give the same bytes. ``optimize``: PIL's smaller,
    slower encoding (figures kept in the repository)."""
    import io

    from PIL import Image

    buffer = io.BytesIO()
    (image if isinstance(image, Image.Image) else Image.fromarray(image)).save(buffer, format="PNG",
                                                                                optimize=optimize)
    atomic_write_bytes(path, buffer.getvalue())
