"""What libraries would print on stderr during a command, held back and told in one gcdeform line.

numpy (``RuntimeWarning: overflow encountered in multiply``, with a source
path and line), numba, dataclasses_json and any other library warn through
:mod:`warnings`; trimesh and others log through :mod:`logging`, whose
last-resort handler prints records (and their tracebacks) on stderr.  A
command's stderr holds gcdeform's own lines only, so while it runs both are
caught here: a command that succeeds ends with one warning line saying how
many there were and the first; a command that fails prints its one error
line alone.  With ``--debug`` / ``GCDEFORM_DEBUG=1`` nothing is caught.

What a reader can tell about its file (trimesh's "failed to extract
face_normals" in an STL) it turns into its own error (see
:func:`gcdeform.io._common.library_log`); this is the net for the rest.
"""

import logging
import warnings


class HeldNoise:
    """Catch Python warnings and logging records (WARNING and up) from now until :meth:`close`."""

    def __init__(self):
        self.items = []  # one-line texts, in the order they came
        self._warnings = warnings.catch_warnings()
        self._warnings.__enter__()  # restores the filters and showwarning on close
        warnings.showwarning = self._warning
        self._handler = logging.Handler(logging.WARNING)
        self._handler.emit = self._record
        logging.getLogger().addHandler(self._handler)  # records reach it, so the last resort prints none

    def _warning(self, message, category, filename, lineno, file=None, line=None):
        self.items.append(f"{category.__name__}: {' '.join(str(message).split())}")

    def _record(self, record):
        self.items.append(f"{record.name}: {' '.join(record.getMessage().split())}")

    def report(self, echo):
        """One line for what was held, through ``echo`` (nothing when nothing was)."""
        if self.items:
            first = self.items[0][:160]
            n = len(self.items)
            echo(f"gcdeform: warning: {n} library warning{'s' if n > 1 else ''} held back (first: {first}); "
                 "the results may be affected; --debug shows them")
        self.items = []

    def close(self):
        logging.getLogger().removeHandler(self._handler)
        self._warnings.__exit__(None, None, None)


def hold_noise(debug):
    """A :class:`HeldNoise`, or None with ``--debug`` (libraries then print as they do)."""
    return None if debug else HeldNoise()
