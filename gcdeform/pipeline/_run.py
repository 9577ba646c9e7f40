"""One pipeline call: the :class:`Events` it reports to, the :class:`Run` that forwards them, and the
decorators that make a call one commit step (its outputs land together) and scope its compile notice."""

from __future__ import annotations

import functools


class Events:
    """What a pipeline call tells its caller while it runs. Override what you want shown.

    ``warning(message)`` gets each warning once; ``progress(total, desc, unit)``
    returns a callable ``update(done)`` for work of ``total`` units, and
    ``done(desc)`` closes it; ``notice(message)`` is news that is not a warning
    (e.g. a first run compiling the kernels). The default shows nothing.

    Examples
    --------
    >>> import gcdeform, os, tempfile
    >>> from gcdeform.data import example
    >>> class Say(gcdeform.Events):
    ...     def warning(self, message):
    ...         print("warning:", message.split(": ", 1)[1])
    >>> out = os.path.join(tempfile.mkdtemp(), "arm.stl")   # STL keeps no UVs: a warning
    >>> r = gcdeform.deform_files(example("arm.obj"), example("arm_cage.obj"), [example("arm_cage_pose1.obj")],
    ...                           out, events=Say())       # doctest: +ELLIPSIS
    warning: ...
    """

    def warning(self, message: str) -> None:
        """A warning, once each."""

    def notice(self, message: str) -> None:
        """News that is not a warning."""

    def progress(self, total: int, desc: str, unit: str):
        """A callable ``update(done)`` for work of ``total`` units of ``unit``, described by ``desc``."""
        return lambda done: None

    def done(self, desc: str) -> None:
        """The work ``desc`` of :meth:`progress` is over."""


class Run:
    """One pipeline call's events: warnings forwarded once each and kept for the result."""

    def __init__(self, events):
        self.events = events if events is not None else Events()
        self.warnings = []
        self._said = set()  # what each warning says, without the file it names
        self._told_compiling = False
        from ..kernels.notice import on_next_compile

        on_next_compile(self, "_compiling")  # the call's first kernel compile says so (a cold cache)

    def warn(self, messages):
        for m in [messages] if isinstance(messages, str) else (messages or ()):
            key = m.split(": ", 1)[-1]  # what a format drops is said once, not once per output
            if key not in self._said:
                self._said.add(key)
                self.warnings.append(m)
                self.events.warning(m)

    def kernels(self, *modules, scheduler=None):
        """For a job on a cluster (``scheduler``): say that kernels compile when one of ``modules`` (what its
        workers run) has no cached version yet. Compiles in this process say so themselves as they start
        (armed in ``__init__``), so a job that compiles nothing (:mod:`gcdeform.plain`) imports no numba."""
        from ..distributed import scheduler_address

        if scheduler_address(scheduler) is None:
            return
        from ..kernels.jit import is_cold

        self._cache_note()
        if not self._told_compiling and is_cold(*modules):
            self._compiling()

    def _cache_note(self):
        from ..kernels.jit import cache_note

        note = cache_note()  # an unusual cache place (a read-only install), said once per process
        if note:
            self.events.notice(note)

    def _compiling(self):
        from ..kernels.jit import CACHING

        self._cache_note()
        if not self._told_compiling:
            self._told_compiling = True
            if CACHING:  # else the note said that they compile on every run
                self.events.notice("compiling kernels (first run only; later runs load them from the cache)")

    def open_progress(self, desc, unit="test"):
        """Like :meth:`progress`, for work whose total only the first ``update(done, total)`` tells."""
        state = {}

        def update(done, total):
            if "bar" not in state:
                state["bar"], state["close"] = self.progress(total, desc, unit)
            state["bar"](done)

        return update, lambda: state.get("close", lambda: None)()

    def progress(self, total, desc, unit="pt"):
        """``(update(done, total=None), close())`` for ``total`` units of work (a front end shows a bar only
        for work that lasts: :data:`~gcdeform.constants.PROGRESS_DELAY`)."""
        update = self.events.progress(total, desc, unit)
        return (lambda done, _total=None: update(done)), (lambda: self.events.done(desc))


def outputs_together(fn):
    """Run a pipeline call as one commit step: its outputs are renamed into place together when it
    returns, or none is (:func:`gcdeform.io.atomic.output_batch`; ``force=False`` creates names only)."""

    scoped = notice_scoped(fn)

    @functools.wraps(fn)
    def call(*args, **kwargs):
        from ..io.atomic import output_batch

        with output_batch(replace=kwargs.get("force", True)):
            return scoped(*args, **kwargs)

    return call


def notice_scoped(fn):
    """A pipeline call that says nothing more once it has returned (see ``Run._compiling``)."""

    @functools.wraps(fn)
    def call(*args, **kwargs):
        from ..kernels.notice import disarm

        try:
            return fn(*args, **kwargs)
        finally:
            disarm()

    return call


def cluster(ctx, scheduler, budget):
    """(client or None, budget per worker thread): connect when a scheduler is given or set in the environment."""
    from ..distributed import connect, scheduler_address, worker_budget

    address = scheduler_address(scheduler)
    if address is None:
        return None, budget
    client = ctx.enter_context(connect(address))
    return client, worker_budget(client, budget)
