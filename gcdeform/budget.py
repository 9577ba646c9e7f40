"""The memory budget: how many points a chunk holds and how many poses a group, for a given number of bytes.

Every streaming job (bind, apply, deform, report) works on point chunks and
pose groups sized from one budget: ``--memory`` on the command line,
``GCDEFORM_MEMORY`` in the environment, else :data:`DEFAULT_MEMORY`. The
budget covers the working buffers; the mesh, the cage and one pose group's
outputs are not counted (they are the job's inputs and results).

Chunks are also capped at :data:`~gcdeform.constants.STREAM_CHUNK_BYTES`:
beyond a few tens of MB a bigger chunk computes no faster, it only holds more
memory and reports progress less often.
"""

import os
import re

from .constants import POSE_GROUP, STREAM_CHUNK_BYTES
from .errors import OptionError

#: 1 GB, when neither ``--memory`` nor ``GCDEFORM_MEMORY`` says otherwise.
DEFAULT_MEMORY = 10**9

#: The smallest budget accepted: below it the interpreter and its libraries alone do not fit.
MIN_MEMORY = 16 * 10**6

_UNITS = {"": 1, "b": 1, "k": 10**3, "kb": 10**3, "m": 10**6, "mb": 10**6, "g": 10**9, "gb": 10**9,
          "t": 10**12, "tb": 10**12, "kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40}


def parse_memory(text):
    """Bytes from a size such as ``"1GB"``, ``"512M"``, ``"1.5GiB"`` or ``"2000000000"``.

    Decimal units (kB, MB, GB, TB; the B is optional) and binary ones (KiB,
    MiB, GiB, TiB), case-insensitive.

    >>> parse_memory("1GB"), parse_memory("512MiB"), parse_memory("2.5g")
    (1000000000, 536870912, 2500000000)
    """
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:e[0-9]+)?)\s*([a-z]*)\s*", str(text).lower())
    if not m or m.group(2) not in _UNITS:
        raise OptionError(f"memory budget {text!r} is not a size; write e.g. 1GB, 512MB or 2GiB", reason="memory")
    value = int(float(m.group(1)) * _UNITS[m.group(2)])
    if value < MIN_MEMORY:
        raise OptionError(f"memory budget {text!r} is below the {MIN_MEMORY // 10**6} MB gcdeform needs to run",
                          reason="memory")
    return value


def memory_budget(value=None):
    """The budget in bytes: ``value`` (bytes or a size string), else ``GCDEFORM_MEMORY``, else 1 GB."""
    if value is None:
        env = os.environ.get("GCDEFORM_MEMORY", "").strip()
        return parse_memory(env) if env else DEFAULT_MEMORY
    return parse_memory(value) if isinstance(value, str) else max(int(value), MIN_MEMORY)


def chunk_rows(budget, row_bytes, *, share=0.5, cap_bytes=STREAM_CHUNK_BYTES):
    """Points per chunk: ``share`` of the budget over the bytes one point's row needs, within the cap; at least 1.

    >>> chunk_rows(10**9, 8 * 1922)      # a 1,280-face cage's float64 coordinates: capped at 32 MiB
    2182
    >>> chunk_rows(16 * 2**20, 8 * 1922)
    545
    """
    return max(1, int(min(share * budget, cap_bytes) // max(1, row_bytes)))


def coordinate_rows(budget, columns, itemsize, *, sets=1):
    """Points per chunk of coordinates: ``sets`` sets of buffers of ``columns = (V, T)`` columns, each
    point computed in float64 and stored in ``itemsize`` bytes, in half the budget and ``sets`` caps
    (:func:`chunk_rows`). Two sets: a bind writes one chunk while it computes the next.

    >>> coordinate_rows(10**9, (642, 1280), 8), coordinate_rows(10**9, (642, 1280), 8, sets=2)
    (1091, 1091)
    >>> coordinate_rows(32 * 10**6, (642, 1280), 8, sets=2)
    260
    """
    return chunk_rows(budget, sets * sum(columns) * (8 + itemsize), cap_bytes=sets * STREAM_CHUNK_BYTES)


def pose_group(budget, pose_bytes, *, share=0.5, cap=POSE_GROUP):
    """Poses per group: as many whose per-pose buffers (``pose_bytes`` each) fit in ``share`` of the budget.

    At least 1 and at most ``cap``: poses are read (or their coordinates
    computed) once per group, so bigger groups mean fewer passes.

    >>> pose_group(10**9, 2_000_000 * 3 * 8)   # 2M points: 10 poses of positions in half a GB
    10
    """
    return max(1, min(cap, int(share * budget // max(1, pose_bytes))))


def ranges(n, step):
    """``(start, stop)`` over [0, n) in steps of ``step``.

    >>> list(ranges(5, 2))
    [(0, 2), (2, 4), (4, 5)]
    """
    return [(s, min(n, s + step)) for s in range(0, n, max(1, step))]
