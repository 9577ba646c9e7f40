"""Atomic writes: temporary names in the target folder, renamed into place together at the end.

Every output is written under a temporary name next to it,
``.<name>.tmp-<pid>-<8 hex>`` (a file, or a folder for a Zarr store), and is
renamed into place only once it is complete. Inside :func:`output_batch` (every
pipeline call is one) the renames wait until every output of the call is
complete: one commit step, all or nothing. On any failure, or a signal, the
temporaries are removed and existing files are left as they were.

Leftovers of a killed writer (``kill -9``, a power cut) are removed by the next
writer into that folder. A writer holds an ``flock`` on each of its
temporaries for as long as it exists, so a temporary whose lock can be taken
has lost its writer. A lock, unlike a pid, is right across pid namespaces
(containers sharing a folder) and after pid reuse; the pid in the name covers
the instant between creating a temporary and locking it (a temporary is only
stale if that pid is gone, or is a process started after the temporary was last
written), and tells a person whose it is.

Temporaries named ``.<name>.tmp-<8 hex>`` (:data:`OLD_TEMP_NAME`, the names
older gcdeform releases used: no pid, no lock) cannot be told a killed writer's
from a live one's but by time: a writer of ``name`` removes those of ``name`` not
written for :data:`OLD_TEMP_AGE` (24 hours; a live writer keeps writing, so its
temporary, or a file in its folder, is fresh).

The commit step renames with ``renameat2`` (Linux): ``RENAME_NOREPLACE`` to
create a name that must not exist (``--no-force``: of two concurrent writers,
exactly one wins, the other gets the ``reason="exists"`` error), and
``RENAME_EXCHANGE`` to replace, keeping the old file under the temporary name
until the whole step succeeded, so that a failed step swaps every output back.
Elsewhere: a hard link (files) or a claimed empty folder (stores), and
:func:`os.replace` (a failed step cannot then take back a replaced file, and of
two writers replacing one store at once one may fail; neither ever mixes two
outputs).
"""

import contextlib
import contextvars
import ctypes
import errno
import functools
import os
import re
import shutil
import signal
import stat
import threading
import time

from ..errors import MeshIOError

#: The temporaries this module names: ``.<name>.tmp-<pid>-<8 hex>``.
TEMP_NAME = re.compile(r"^\..+\.tmp-(\d+)-[0-9a-f]{8}$")
#: The temporaries of gcdeform before them, ``.<name>.tmp-<8 hex>``, with the output's name as group 1.
OLD_TEMP_NAME = re.compile(r"^\.(.+)\.tmp-[0-9a-f]{8}$")
#: Seconds without a write after which an old-format temporary is a dead writer's.
OLD_TEMP_AGE = 24 * 3600

_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_CLOEXEC, _NOFOLLOW = getattr(os, "O_CLOEXEC", 0), getattr(os, "O_NOFOLLOW", 0)
_NOREPLACE, _EXCHANGE = 1, 2  # renameat2 flags (linux/fs.h)
_batch = contextvars.ContextVar("gcdeform_output_batch", default=None)
_cleaned = set()  # folders whose stale temporaries this process has removed
_old_temps = {}  # folder -> {output name: [paths of its old-format temporaries]}, listed once per process
_commit_hooks = []
_before_commit_hooks = []
#: Staged outputs of a batch beyond this many give up their lock (one fd each) and rely on their pid alone.
MAX_LOCKS = 256


# ----------------------------------------------------------------------------- signals


@contextlib.contextmanager
def signals_deferred():
    """Hold SIGINT and SIGTERM back while a step that must not be cut in two runs (create-and-lock,
    the commit, the clean-up): a signal that arrives meanwhile is delivered when it ends."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def before_commit(fn):
    """Call ``fn()`` before an outermost batch commits; if it raises, nothing is put in place and the
    batch's temporaries are removed: the CLI stops there a command whose interrupt something swallowed."""
    if fn not in _before_commit_hooks:
        _before_commit_hooks.append(fn)


def on_commit(fn):
    """Call ``fn()`` each time an outermost batch (one no other batch encloses) has committed, signals still
    held back: the CLI uses it to know that its command's outputs are in place, whatever signal comes next."""
    if fn not in _commit_hooks:
        _commit_hooks.append(fn)


# ----------------------------------------------------------------------------- temporaries


def _lock(path):
    """An fd holding an exclusive flock on ``path`` (file or folder), or None where locks are not to be had."""
    try:
        import fcntl
    except ImportError:
        return None
    for attempt in range(2):
        try:
            fd = os.open(path, os.O_RDONLY | _CLOEXEC)
            break
        except OSError as e:
            if e.errno != errno.EMFILE or attempt:
                return None
            _raise_fd_limit()  # many outputs in one batch hold one lock each
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def _raise_fd_limit():
    try:
        import resource

        soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        if hard == resource.RLIM_INFINITY or soft < hard:
            resource.setrlimit(resource.RLIMIT_NOFILE, (hard if hard != resource.RLIM_INFINITY else 1 << 16, hard))
    except (ImportError, OSError, ValueError):
        pass


def _start_time(pid):
    """When process ``pid`` started (seconds since the epoch), from /proc; None where unknown."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            ticks = int(fh.read().rsplit(b")", 1)[1].split()[19])  # field 22, starttime
        with open("/proc/stat", "rb") as fh:
            btime = next(int(line.split()[1]) for line in fh if line.startswith(b"btime"))
        return btime + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return None


def _writer_alive(pid, written):
    """Whether process ``pid`` may be the writer of a temporary last written at ``written``."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # someone else's, alive
    except OSError:
        return False
    started = _start_time(pid)
    return started is None or started <= written + 1.0  # /proc's clock ticks and btime are coarse


def _remove(path, is_dir):
    with contextlib.suppress(OSError):
        if is_dir:
            shutil.rmtree(path)
        else:
            os.unlink(path)


def remove_stale(folder):
    """Remove the temporaries (:data:`TEMP_NAME`) in ``folder`` whose writer is gone: unlocked, and their pid
    not running or started after they were last written. Returns the names removed."""
    removed = []
    try:
        import fcntl
    except ImportError:  # no locks: a live writer's temporary cannot be told from a dead one's
        return removed
    try:
        entries = [e for e in os.scandir(folder) if TEMP_NAME.match(e.name)]
    except OSError:
        return removed
    for e in entries:
        try:
            fd = os.open(e.path, os.O_RDONLY | _NOFOLLOW | _CLOEXEC)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            st = os.fstat(fd)
            if not (stat.S_ISREG(st.st_mode) or stat.S_ISDIR(st.st_mode)):
                continue
            if _writer_alive(int(TEMP_NAME.match(e.name).group(1)), st.st_mtime):
                continue
            _remove(e.path, stat.S_ISDIR(st.st_mode))
            removed.append(e.name)
        except OSError:  # locked: its writer is alive
            continue
        finally:
            os.close(fd)
    return removed


def _newest_write(path, since):
    """The newest mtime of ``path`` and, for a folder (a Zarr store), of anything in it; stops early at
    one newer than ``since``. A live store writer adds chunk files deep inside, not at its top."""
    st = os.lstat(path)
    newest = st.st_mtime
    if stat.S_ISDIR(st.st_mode):
        for top, dirs, files in os.walk(path):
            for n in dirs + files:
                with contextlib.suppress(OSError):
                    newest = max(newest, os.lstat(os.path.join(top, n)).st_mtime)
            if newest > since:
                break
    return newest


def remove_old_format(folder, name):
    """Remove the old-format temporaries (:data:`OLD_TEMP_NAME`) of the output ``name`` in ``folder`` that
    were not written for :data:`OLD_TEMP_AGE` seconds; ``folder`` is listed once per process. Returns the
    names removed."""
    if folder not in _old_temps:
        found = {}
        with contextlib.suppress(OSError):
            for e in os.scandir(folder):
                m = OLD_TEMP_NAME.match(e.name)
                if m:
                    found.setdefault(m.group(1), []).append(e.path)
        _old_temps[folder] = found
    removed, cutoff = [], time.time() - OLD_TEMP_AGE
    for path in _old_temps[folder].pop(name, ()):
        try:
            mode = os.lstat(path).st_mode
            if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)) or _newest_write(path, cutoff) > cutoff:
                continue
        except OSError:
            continue
        _remove(path, stat.S_ISDIR(mode))
        removed.append(os.path.basename(path))
    return removed


class Committing:
    """A writer used as a context manager: a normal exit commits (:meth:`close`), an exit by exception
    abandons the output (:meth:`abort`); the exception goes on."""

    def close(self):
        raise NotImplementedError

    def abort(self):
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


class Temp:
    """A temporary file or folder ``.<name>.tmp-<pid>-<hex>`` next to ``final``, locked while it exists.

    :meth:`create` makes it (and first clears the folder's stale temporaries, once per process and
    folder, and the old-format ones of ``final``); :meth:`remove` deletes it. A file's :meth:`create`
    returns its fd, open for writing.
    """

    def __init__(self, final, *, folder=False):
        self.final = os.fspath(final)
        head, name = os.path.split(os.path.abspath(self.final))
        self.folder, self.is_dir = head, folder
        self.path = os.path.join(head, f".{name}.tmp-{os.getpid()}-{os.urandom(4).hex()}")
        self._lock = None

    def create(self):
        if self.folder not in _cleaned:
            remove_stale(self.folder)
            _cleaned.add(self.folder)
        remove_old_format(self.folder, os.path.basename(self.final))
        with signals_deferred():
            if self.is_dir:
                os.mkdir(self.path)  # 0o777 & ~umask, as the store it becomes
                fd = None
            else:
                fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _CLOEXEC, 0o600)
            self._lock = _lock(self.path)
        return fd

    def remove(self):
        with signals_deferred():
            _remove(self.path, self.is_dir)
            self.release()

    def relock(self):
        """Take the lock again, on the file now at the temporary's name: for a writer whose library replaces
        the file it was given by another (usd-core's first save of a layer does)."""
        with signals_deferred():
            self.release()
            self._lock = _lock(self.path)

    def release(self):
        if self._lock is not None:
            os.close(self._lock)
            self._lock = None


# ----------------------------------------------------------------------------- renames


@functools.lru_cache(maxsize=1)
def _libc_renameat2():
    try:
        return ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return None


def _renameat2(src, dst, flags):
    """``renameat2(src, dst, flags)``; False where the system or the file system does not have it."""
    fn = _libc_renameat2()
    if fn is None:
        return False
    at_fdcwd = -100
    if fn(at_fdcwd, os.fsencode(src), at_fdcwd, os.fsencode(dst), ctypes.c_uint(flags)) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), src, None, dst)


def rename_noreplace(src, dst):
    """Move ``src`` (a file or folder) to ``dst``, which must not exist: :class:`FileExistsError` if it does,
    even when another process creates it at the same moment."""
    if _renameat2(src, dst, _NOREPLACE):
        return
    if os.path.isdir(src) and not os.path.islink(src):
        os.mkdir(dst)  # the claim: a folder can be renamed over an empty one only
        try:
            os.rename(src, dst)
        except BaseException:
            with contextlib.suppress(OSError):
                os.rmdir(dst)
            raise
    else:
        try:
            os.link(src, dst)
        except FileExistsError:
            raise
        except OSError:  # no hard links here (FAT, some network file systems): as close as it gets
            if os.path.lexists(dst):
                raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), dst) from None
            os.rename(src, dst)
            return
        os.unlink(src)


class _Staged:
    """A complete temporary waiting for the commit step: put in place by :meth:`commit`, taken back by
    :meth:`undo` (until :meth:`settle` removes what it replaced), or removed by :meth:`discard`."""

    def __init__(self, temp, shown, replace, perm=None, may_replace=None):
        self.temp, self.shown, self.replace, self.perm = temp, shown, replace, perm
        self.may_replace = may_replace  # checked on what is about to be replaced (a folder: is it a store?)
        self.state = "staged"           # -> "created" | "exchanged" | "replaced" (no way back)

    def commit(self):
        t = self.temp
        if self.perm is not None:
            os.chmod(t.path, self.perm)
        try:
            rename_noreplace(t.path, t.final)
            self.state = "created"
            return
        except FileExistsError:
            if not self.replace:
                raise MeshIOError(f"{self.shown}: exists, and replacing outputs was not allowed",
                                  reason="exists") from None
        if self.may_replace is not None:
            self.may_replace()
        if _renameat2(t.path, t.final, _EXCHANGE):
            self.state = "exchanged"  # the old one is under the temporary name now
        elif t.is_dir:
            # A folder is not renamed over a folder: the old one aside first, under a name that no clean-up
            # removes (a kill between the two renames must not lose it).
            old = os.path.join(t.folder, f".{os.path.basename(t.final)}.old-{os.getpid()}-{os.urandom(4).hex()}")
            os.rename(t.final, old)
            try:
                os.rename(t.path, t.final)
            except OSError:  # another writer's store came in meanwhile: it stays, and ours is discarded
                try:
                    os.rename(old, t.final)
                except OSError:
                    _remove(old, True)
                raise
            _remove(old, True)
            self.state = "replaced"
        else:
            os.replace(t.path, t.final)
            self.state = "replaced"

    def undo(self):
        t = self.temp
        with contextlib.suppress(OSError):
            if self.state == "created":
                os.rename(t.final, t.path)
            elif self.state == "exchanged":
                _renameat2(t.path, t.final, _EXCHANGE)
        self.state = "staged"

    def settle(self):
        """After the whole step: remove what was replaced (the old file, now under the temporary name)."""
        if self.state == "exchanged":
            _remove(self.temp.path, self.temp.is_dir)
        self.temp.release()

    def discard(self):
        if self.state == "staged":
            self.temp.remove()
        self.temp.release()


class _Batch:
    def __init__(self, replace, top):
        self.replace, self.top = replace, top  # top: no batch encloses it (its commit ends the work)
        self.staged = []

    def commit(self):
        """Put every staged output in place, claims of new names first (a lost ``--no-force`` race stops
        the step before anything was replaced); on any failure take back what was done."""
        try:
            for fn in _before_commit_hooks if self.top else ():
                fn()
        except BaseException:
            self.discard()
            raise
        with signals_deferred():
            order = sorted(self.staged, key=lambda s: s.replace)
            at = None
            try:
                for at in order:
                    at.commit()
            except BaseException as exc:
                for s in reversed(order):
                    s.undo()
                for s in order:
                    s.discard()
                if isinstance(exc, OSError):
                    raise MeshIOError(f"{at.shown}: cannot put it in place ({exc.strerror or exc})") from exc
                raise
            for s in order:
                s.settle()
            for folder in {s.temp.folder for s in order}:
                fsync_folder(folder)
            for fn in _commit_hooks if self.top else ():
                fn()

    def discard(self):
        with signals_deferred():
            for s in self.staged:
                s.discard()


@contextlib.contextmanager
def output_batch(*, replace=True, own=False):
    """Every output written inside (:func:`atomic_write`, :func:`stage`) is renamed into place at the end,
    together, only if the block ends normally; otherwise they are all removed and existing files kept.

    ``replace``: whether outputs may replace existing files (``False`` is ``--no-force``; a name that exists
    at the commit is then a :class:`MeshIOError` with ``reason="exists"``). An inner batch joins the outer one
    (its outputs wait for the outer end) unless ``own=True``.
    """
    outer = _batch.get()
    if outer is not None and not own:
        yield outer
        return
    b = _Batch(replace, top=outer is None)
    token = _batch.set(b)
    try:
        yield b
    except BaseException:
        _batch.reset(token)
        b.discard()
        raise
    _batch.reset(token)
    b.commit()


def stage(temp, shown=None, *, replace=None, perm=None, may_replace=None):
    """Hand a complete :class:`Temp` to the current batch (or commit it now if there is none)."""
    with output_batch(replace=True if replace is None else replace) as b:
        b.staged.append(_Staged(temp, shown or temp.final, b.replace if replace is None else replace,
                                perm, may_replace))
        if len(b.staged) > MAX_LOCKS:  # thousands of frames: keep clear of the fd limit
            temp.release()


# ----------------------------------------------------------------------------- files


def _text_args(mode, encoding):
    return {} if "b" in mode else {"encoding": encoding, "newline": "\n"}


@contextlib.contextmanager
def atomic_write(path, mode="wb", *, encoding="utf-8", replace=None):
    """Context manager: write ``path`` atomically.

    Yields a file object on a temporary file in the target folder (a hidden name
    ``.<name>.tmp-<pid>-XXXXXXXX``, locked while it exists; see the module). On
    normal exit it is flushed, fsync'ed and handed to the current
    :func:`output_batch`, which renames it into place with the batch's other
    outputs; outside a batch that happens at once. The file gets the permissions
    of the file it replaces, or the usual ``0o666 & ~umask``. On any exception
    the temporary file is removed and ``path`` is left as it was. ``mode`` is
    ``"wb"`` or ``"w"``/``"wt"`` (text: ``encoding``, ``"\\n"`` newlines);
    ``replace`` (default: the batch's) whether an existing ``path`` may be
    replaced. The folder is not created: a missing folder raises
    :class:`MeshIOError`, as do OS errors while creating, syncing or renaming.

    A symbolic link is written through (the file it points to is replaced,
    the link kept), and an existing device or FIFO (``/dev/null``, a pipe) is
    written to directly: neither is ever replaced by a regular file.
    """
    if mode not in ("wb", "w", "wt"):
        raise ValueError(f"atomic_write mode must be 'wb', 'w' or 'wt', got {mode!r}")
    p = os.path.realpath(os.fspath(path)) if os.path.islink(os.fspath(path)) else os.fspath(path)
    if os.path.exists(p) and not os.path.isdir(p) and not os.path.isfile(p):
        with open(p, mode, **_text_args(mode, encoding)) as fh:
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
    temp = Temp(p)
    try:
        # Created inside the try, so that an interrupt at any point after its creation still removes it.
        fd = temp.create()
        try:
            fh = os.fdopen(fd, mode, **_text_args(mode, encoding))
        except BaseException:
            os.close(fd)
            raise
        with fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException as exc:
        temp.remove()
        if isinstance(exc, OSError) and not isinstance(exc, MeshIOError):
            raise MeshIOError(f"{p}: cannot write in {folder} ({exc.strerror or exc})") from exc
        raise
    stage(temp, p, replace=replace, perm=perm)


@contextlib.contextmanager
def scratch_folder(near):
    """A temporary folder next to ``near`` (a :class:`Temp`), removed with what is in it at the end; a kill
    leaves a stale temporary that the next writer removes. Write in it in a batch of its own
    (``output_batch(own=True)``) to read the files back."""
    temp = Temp(near, folder=True)
    try:
        temp.create()
        yield temp.path
    finally:
        temp.remove()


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
