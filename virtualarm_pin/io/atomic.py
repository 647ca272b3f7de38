"""Every file the project writes is written beside its path and renamed over it.

A full disk or a file-size limit (``ulimit -f``) used to leave a truncated file where a whole one
had been: an HTML replay of 1.1 MB became 512 kB, a plot 20 kB. :func:`replacing` gives a
temporary path in the same folder; once the writer is done the file is flushed to disk and
renamed over ``path`` (one rename, atomic on POSIX), so the path holds the old file or the new
one, whole; on any error the temporary file is removed and the old one stays.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; renamed over ``path`` when the block ends well."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    os.close(handle)
    part = Path(name)
    try:
        yield part
        with part.open("rb+") as written:
            os.fsync(written.fileno())
        os.chmod(part, 0o644 & ~_umask())
        os.replace(part, path)
    except BaseException:
        part.unlink(missing_ok=True)
        raise


def write_text(path: str | Path, text: str) -> Path:
    """``path`` holding ``text`` (UTF-8), written as :func:`replacing` writes."""
    with replacing(path) as part:
        part.write_text(text, encoding="utf-8")
    return Path(path)


def _umask() -> int:
    """The process's umask (read by setting it, then set back)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask
