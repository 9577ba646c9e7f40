"""gcdeform's errors: one base class, one subclass per kind of bad input.

Every error the library raises on purpose derives from :class:`GcdeformError`;
its message is one line, in the library's terms (no command-line flags: the
CLI adds those, keyed by ``reason``). Anything else that escapes is a bug.
The classes also derive from :class:`ValueError`, so ``except ValueError`` in
older callers keeps working.

>>> import gcdeform
>>> issubclass(gcdeform.PointsOutsideCageError, gcdeform.GcdeformError)
True
"""

import numpy as np


class GcdeformError(ValueError):
    """Base of every error gcdeform raises about its input.

    ``reason`` is a short stable code (e.g. ``"inverted"``, ``"uv_seams"``) that
    lets a front end add advice of its own, such as the flag that fixes it.

    Attributes
    ----------
    reason : str or None
        The stable code.

    Examples
    --------
    >>> import gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> try:
    ...     gcdeform.bind([[0.5, 0.5, 0.5]], v, f[:, ::-1])
    ... except gcdeform.GcdeformError as e:
    ...     print(type(e).__name__, e.reason)
    CageError inverted
    """

    def __init__(self, message, *, reason=None):
        super().__init__(message)
        self.reason = reason

    def about(self, path):
        """This error, its message prefixed with the file it concerns (``path: ...``)."""
        self.args = (f"{path}: {self.args[0]}",) + self.args[1:]
        return self


class CageError(GcdeformError):
    """The cage, or a deformed cage, cannot be used as given."""


class PoseError(CageError):
    """A deformed cage does not match the rest cage (vertex count, faces, a collapsed face)."""


class MeshIOError(GcdeformError):
    """A mesh, cage or point file cannot be read or written; the message names the file."""


class BindFileError(MeshIOError):
    """A bind file is missing, corrupt, of another version or does not match its hashes."""


class OptionError(GcdeformError):
    """An option of a library call has a value it cannot take."""


class _PointsError(GcdeformError):
    """Points where coordinates cannot be given as asked; ``indices`` are their rows."""

    def __init__(self, message, indices, *, reason=None):
        self.indices = np.asarray(indices)
        super().__init__(message, reason=reason)


def _shown(indices, distances=None, limit=5):
    """The first ``limit`` indices, each with its distance when given."""
    items = [str(i) for i in indices[:limit]] if distances is None else [
        f"{i} ({d:.3g})" for i, d in zip(indices[:limit], distances[:limit], strict=True)]
    return ", ".join(items) + (", ..." if len(indices) > limit else "")


class PointsOnCageError(_PointsError):
    """Some points lie on the cage surface, where the coordinates are singular.

    Attributes
    ----------
    indices : ndarray of int
        Their rows in the input.
    """

    def __init__(self, indices, tol):
        indices = np.asarray(indices)
        super().__init__(
            f"{indices.size} point(s) lie on the cage surface (within {tol:g} x cage "
            f"diagonal): indices {_shown(indices)}", indices, reason="on_cage")


class PointsOutsideCageError(_PointsError):
    """Some points lie outside the cage, where the plain coordinates do not reproduce them.

    Attributes
    ----------
    count : int
        How many.
    indices : ndarray of int
        Some of them, the farthest first (of a sample when there are many).
    distances : ndarray or None
        Their distances to the cage, in the same order.
    """

    def __init__(self, count, indices, distances=None):
        self.count = int(count)
        self.distances = None if distances is None else np.asarray(distances)
        indices = np.asarray(indices)
        if self.distances is None:
            where = f"indices {_shown(indices)}"
        else:
            where = f"farthest, index (distance to cage): {_shown(indices, self.distances)}"
        super().__init__(f"{self.count} point(s) lie outside the cage; {where}; exit faces extend the "
                         "coordinates outside", indices, reason="outside")


class MissingDependencyError(GcdeformError):
    """A feature needs a package of an extra that is not installed; the message names the extra.

    Attributes
    ----------
    module : str
        The module that could not be imported.
    extra : str
        The extra that installs it (``pip install 'gcdeform[extra]'``); ``reason`` is
        ``"missing_dependency"``.
    """

    def __init__(self, message, *, module, extra):
        super().__init__(message, reason="missing_dependency")
        self.module = module
        self.extra = extra
