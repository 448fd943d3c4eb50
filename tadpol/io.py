"""Writing result files so that an interrupted write never leaves a half file behind."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

# The process's umask, read once at import (reading it means setting it, so not per write).
_UMASK = os.umask(0o022)
os.umask(_UMASK)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside `path`; on success it replaces `path` in one rename.

    The temporary name keeps the suffix, so writers that choose a format by extension
    (imageio, matplotlib, pandas) still do the right thing. On error the temporary is removed and
    whatever was at `path` before is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        # mkstemp makes the file private (0600); a result file gets the usual umask permissions.
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def shown_path(arg: str) -> str:
    """An absolute path as a reader of a committed file can follow it: relative to the checkout of
    this project that holds it (a sweep run from a second worktree writes into the first), any
    other argument unchanged."""
    if not arg.startswith("/"):
        return arg
    path = Path(arg)
    for checkout in path.parents:
        if (checkout / "tadpol" / "__init__.py").is_file() and (checkout / "sweeps").is_dir():
            return str(path.relative_to(checkout)) or "."
    return arg


def write_text(path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json(path, obj) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def write_figure(path, fig, dpi: int) -> None:
    """A drawn matplotlib figure written to `path` (its format by the suffix), then closed."""
    import matplotlib.pyplot as plt  # the caller has chosen the backend

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
