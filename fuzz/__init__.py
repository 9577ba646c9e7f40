"""Fuzz targets for gcdeform's readers and the bind-file loader (issue 15), driven by Hypothesis.

``make fuzz`` (``python -m fuzz``) mutates seed files made from ``fixtures/``
(:mod:`fuzz.seeds`) with format-aware edits (:mod:`fuzz.mutate`), feeds them
to every reader entry point in process and, for a quarter of the time, to
the real command in a subprocess (:mod:`fuzz.targets`), and reports what
:mod:`fuzz.check` counts as a defect, each with its shrunk input, saved under
``findings/`` (:mod:`fuzz.run`). ``python -m fuzz.corpus findings/T/NN``
cuts a finding down further and adds it to ``tests/fuzz_corpus/``, which
``tests/test_fuzz_corpus.py`` replays, one case per file.

Targets: obj, off, ply_ascii, ply_binary, stl_ascii, stl_binary, glb, gltf,
npy, xyz, polygon2d (2D cage files), bind_npz, bind_zarr.
"""
