"""Fuzz targets for gcdeform's readers and the bind-file loader (issue 15), driven by Hypothesis.

``make fuzz`` (``python -m fuzz``) mutates seed files made from ``fixtures/``
(:mod:`fuzz.seeds`) with format-aware edits (:mod:`fuzz.mutate`), feeds them
to every reader entry point in process and, less often, to the real command
in a subprocess (:mod:`fuzz.targets`), and reports what :mod:`fuzz.check`
counts as a defect, each with its shrunk input (:mod:`fuzz.run`). The
minimised crashers worth keeping live in ``tests/fuzz_corpus/``, replayed by
``tests/test_fuzz_corpus.py``.
"""
