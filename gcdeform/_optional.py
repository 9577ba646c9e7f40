"""The optional dependencies: one check, one message, naming the extra that installs them.

Each extra of ``pyproject.toml`` serves one feature; the module that needs it
calls :func:`require` where it first imports it, so that a missing package is
one :class:`~gcdeform.errors.MissingDependencyError` (one line on the command
line) rather than an ``ImportError`` from deep inside.

>>> require("numpy", extra="none", what="this example").__name__
'numpy'
>>> require("no_such_module_here", extra="cage", what="cage generation", package="scikit-image")
Traceback (most recent call last):
...
gcdeform.errors.MissingDependencyError: cage generation needs scikit-image: pip install 'gcdeform[cage]'
"""

import importlib

from .errors import MissingDependencyError


def require(module, *, extra, what, package=None):
    """Import ``module`` and return it, or raise :class:`MissingDependencyError`.

    extra   : the extra that installs it (``pip install 'gcdeform[extra]'``)
    what    : the feature that needs it, as the message's subject ("cage generation")
    package : what to call the package in the message (its pip name); default ``module``

    A module that is there but fails to import (one of its own dependencies is
    missing, say) gets the same message with the import's error added.
    """
    try:
        return importlib.import_module(module)
    except ImportError as e:
        message = f"{what} needs {package or module}: pip install 'gcdeform[{extra}]'"
        top = module.partition(".")[0]
        if not (isinstance(e, ModuleNotFoundError) and e.name in (module, top)):
            lines = str(e).strip().splitlines() or [type(e).__name__]
            message += f" (importing {module} failed: {lines[0]})"
        raise MissingDependencyError(message, module=module, extra=extra) from None
