"""Where the commands that read a session (``gcs export``, ``gcs report``) may write: never
into the session folder they read (the report's own ``report/`` folder excepted), never over
an existing file unless ``--force`` is given, and through a temporary file replaced at the
end, so a failure leaves nothing half-written and a link is replaced, never followed."""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import BinaryIO

from gcs.session.errors import SessionError

REPORT_DIR = "report"
"""The one folder inside a session that takes what is written from it: ``gcs report``'s."""


def _inside(path: Path, folder: Path) -> bool:
    """``path`` is ``folder`` or under it, links resolved."""
    p, f = path.resolve(), folder.resolve()
    return p == f or f in p.parents


def check_output_file(path: Path, session_dir: Path, flag: str, force: bool) -> Path:
    """The file ``path`` that ``flag`` names, checked: SessionError naming it when it is in
    the session folder ``session_dir`` (or a link into it), a folder, or an existing file and
    not ``force``."""
    path = Path(path)
    if _inside(path, session_dir):
        raise SessionError(
            f"{flag} {path}: inside the session folder {session_dir} (a command never writes "
            "into the session it reads: choose a path outside it)"
        )
    if path.is_dir():
        raise SessionError(f"{flag} {path}: is a folder")
    if (path.exists() or path.is_symlink()) and not force:
        raise SessionError(f"{flag} {path}: exists (pass --force to overwrite it)")
    return path


def check_output_dir(
    out: Path, session_dir: Path, names: Iterable[str], flag: str, force: bool
) -> Path:
    """The folder ``out`` that ``flag`` names, about to take the files ``names``, checked:
    SessionError naming it when it is in the session folder ``session_dir`` but for its
    ``report/`` folder, or is not a folder, and naming the first of ``names`` it holds
    already unless ``force``."""
    out = Path(out)
    own = Path(session_dir).resolve() / REPORT_DIR
    if _inside(out, session_dir) and out.resolve() != own:
        raise SessionError(
            f"{flag} {out}: inside the session folder {session_dir} (only its {REPORT_DIR}/ "
            "folder takes a report: choose it or a folder outside the session)"
        )
    if (out.exists() or out.is_symlink()) and not out.is_dir():
        raise SessionError(f"{flag} {out}: not a folder")
    if not force:
        for name in names:
            if (out / name).exists() or (out / name).is_symlink():
                raise SessionError(f"{out / name}: exists (pass --force to overwrite it)")
    return out


@contextlib.contextmanager
def replacing(path: Path) -> Iterator[BinaryIO]:
    """A file to write ``path``'s new content into: a temporary file beside it, renamed over
    ``path`` when the block ends without error, removed when it raises."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_replacing(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` through :func:`replacing`."""
    with replacing(path) as f:
        f.write(text.encode("utf-8"))
