"""The types the public API's signatures share."""

from __future__ import annotations

import os
from typing import Union

from numpy.typing import ArrayLike, NDArray

#: a file name: a str or any os.PathLike (pathlib.Path)
PathLike = Union[str, "os.PathLike[str]"]
#: a memory budget: bytes, a size such as ``"2GB"``, or None for the default
Memory = Union[int, str, None]

__all__ = ["ArrayLike", "Memory", "NDArray", "PathLike"]
