"""Who is told when a kernel starts compiling: one slot per process, with no numba import, so that
a pipeline call can arm it before any kernel module is loaded (and commands that load none pay nothing).
:mod:`.jit` fires it from numba's compile event (a cache miss, on a gcdeform kernel).
"""

import weakref

_armed = None  # (a weak reference to the owner, the name of its method)


def on_next_compile(owner, method):
    """Call ``owner.method()`` when this process next starts compiling a gcdeform kernel (none is in the
    cache for its types), once, until :func:`disarm`. ``owner`` is held weakly. The last call arms the
    slot. Compiles in other processes (a cluster's workers) are not seen."""
    global _armed
    _armed = (weakref.ref(owner), method)


def disarm():
    """Clear the slot (a pipeline call that has returned says nothing more)."""
    global _armed
    _armed = None


def fire():
    """Call what is armed, once; a failing callback never fails the compile it announces."""
    global _armed
    armed, _armed = _armed, None
    owner = armed and armed[0]()
    if owner is not None:
        try:
            getattr(owner, armed[1])()
        except Exception:
            pass
