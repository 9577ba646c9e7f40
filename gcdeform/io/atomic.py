"""Atomic writes: a temporary file in the target folder, then a rename."""

import contextlib
import os
import secrets

from ..errors import MeshIOError


@contextlib.contextmanager
def atomic_write(path, mode="wb", *, encoding="utf-8"):
    """Context manager: write ``path`` atomically.

    Yields a file object on a temporary file in the target folder (a hidden
    name ``.<name>.tmp-XXXXXXXX``).  On normal exit it is flushed, fsync'ed and
    moved over ``path`` with :func:`os.replace` (the folder is fsync'ed too);
    the file gets the permissions of the file it replaces, or the usual
    ``0o666 & ~umask``.  On any exception the temporary file is removed and
    ``path`` is left as it was.  ``mode`` is ``"wb"`` or ``"w"``/``"wt"``
    (text: ``encoding``, ``"\\n"`` newlines).  The folder is not created: a
    missing folder raises :class:`MeshIOError`, as do OS errors while creating,
    syncing or renaming the file.

    A symbolic link is written through (the file it points to is replaced,
    the link kept), and an existing device or FIFO (``/dev/null``, a pipe) is
    written to directly: neither is ever replaced by a regular file.
    """
    if mode not in ("wb", "w", "wt"):
        raise ValueError(f"atomic_write mode must be 'wb', 'w' or 'wt', got {mode!r}")
    p = os.path.realpath(os.fspath(path)) if os.path.islink(os.fspath(path)) else os.fspath(path)
    if os.path.exists(p) and not os.path.isdir(p) and not os.path.isfile(p):
        with open(p, mode, **({} if "b" in mode else {"encoding": encoding, "newline": "\n"})) as fh:
            yield fh
        return
    folder = os.path.dirname(os.path.abspath(p))
    name = os.path.basename(p)
    if not name:
        raise MeshIOError(f"{p}: not a file name")
    if not os.path.isdir(folder):
        raise MeshIOError(f"{p}: output folder {folder} does not exist")
    if os.path.isdir(p):
        raise MeshIOError(f"{p}: is a folder")
    try:
        perm = os.stat(p).st_mode & 0o7777
    except OSError:
        umask = os.umask(0o022)
        os.umask(umask)
        perm = 0o666 & ~umask
    # The temporary file is created inside the try, so that an interrupt arriving
    # at any point after its creation (even before its name is known to us in a
    # variable of mkstemp's) still removes it.
    tmp = os.path.join(folder, f".{name}.tmp-{secrets.token_hex(4)}")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            fh = os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": encoding, "newline": "\n"}))
        except BaseException:
            os.close(fd)
            raise
        with fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, perm)
        os.replace(tmp, p)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, MeshIOError):
            raise MeshIOError(f"{p}: cannot write in {folder} ({exc.strerror or exc})") from exc
        raise
    fsync_folder(folder)


def fsync_folder(folder):
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
