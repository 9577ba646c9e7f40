"""Output names and the checks made on them before any work: folders that exist and are writable, no
output over an input, patterns with ``{stem}`` and ``{index}``, formats that can be written."""

from __future__ import annotations

import os

from ..errors import MeshIOError, OptionError


def check_folder(path, folder):
    """Refuse an output whose folder is missing or where this process cannot create a file (tried, so that
    a read-only file system or a folder of another user is found before any work, not after it)."""
    import tempfile

    shown = os.path.dirname(os.fspath(path).rstrip("/")) or "."
    if not os.path.isdir(folder):
        raise MeshIOError(f"{path}: output folder {shown} does not exist", reason="no_folder")
    try:
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as e:
        raise MeshIOError(f"{path}: output folder {shown} is not writable ({e.strerror or e})",
                          reason="not_writable") from None


def early_folder_check(output):
    """The folder of an output name or pattern, tried first thing when it holds no placeholder (the names of
    a pattern come from the poses, read later): a job never works for nothing into a folder it cannot write."""
    if output is None or "://" in os.fspath(output):
        return
    out = os.path.abspath(os.fspath(output).rstrip("/"))
    folder = os.path.dirname(out)
    special = os.path.exists(out) and not os.path.isfile(out) and not os.path.isdir(out)
    if "{" not in folder and not special:
        check_folder(output, folder)


def check_output(path, inputs, force):
    """Refuse an output that would overwrite an input, lands in a missing or unwritable folder or
    (force=False) exists."""
    out = os.path.abspath(path)
    for p in inputs:
        if os.path.exists(p) and os.path.exists(out) and os.path.samefile(p, out):
            raise MeshIOError(f"{path}: output would overwrite the input {p}", reason="clobbers_input")
    if os.path.exists(out) and not os.path.isfile(out) and not os.path.isdir(out):
        return  # a device or a pipe (/dev/null, /dev/stdout): written directly, its folder never touched
    check_folder(path, os.path.dirname(out))
    if os.path.isdir(out):
        raise MeshIOError(f"{path}: is a directory")
    if not force and os.path.exists(out):
        raise MeshIOError(f"{path}: exists, and replacing outputs was not allowed", reason="exists")


def check_outputs(paths, inputs, force):
    """:func:`check_output` for each path, and no two outputs the same file."""
    real = [os.path.realpath(p) for p in paths]
    for p, r in zip(paths, real, strict=True):
        if real.count(r) > 1:
            raise OptionError(f"{p}: named for two different outputs")
        check_output(p, inputs, force)


def require_extension(path, ext, what):
    if path and not str(path).lower().endswith(ext):
        raise OptionError(f"{path}: {what} is written as {ext}; name it *{ext}")


def output_names(pattern, stems, many):
    """Output paths from a pattern with ``{stem}`` and/or ``{index}``; several outputs need one.

    >>> output_names("out/{stem}_{index:02d}.ply", ["a", "b"], True)
    ['out/a_00.ply', 'out/b_01.ply']
    """
    pattern = os.fspath(pattern)
    if "{" not in pattern:
        if many:
            raise OptionError(f"{pattern}: several cages need an output pattern with {{stem}} or {{index}}, "
                              "e.g. 'out/{stem}.ply' or 'frames/f{index:04d}.ply'")
        return [pattern]
    try:
        names = [pattern.format(stem=s, index=i) for i, s in enumerate(stems)]
    except (KeyError, IndexError, ValueError) as e:
        raise OptionError(f"{pattern}: bad output pattern ({e}); use {{stem}} and/or {{index}}") from None
    if len(set(names)) != len(names):
        raise OptionError(f"{pattern}: gives the same file name to several cages; add {{index}}")
    return names


def stores_normals(path):
    """Recompute vertex normals for the formats that store them (OBJ, PLY, glTF)."""
    return os.path.splitext(path)[1].lower() in (".obj", ".ply", ".glb", ".gltf")


def check_bind_name(path):
    """A bind file is an .npz, or a Zarr store (a folder or fsspec URL ending in .zarr)."""
    from ..bindfile import is_store

    if not (is_store(path) or str(path).lower().endswith(".npz")):
        raise OptionError(f"{path}: a bind file is written as .npz, or as a Zarr store named *.zarr")


def check_bind_output(path, inputs, force):
    """:func:`check_output` for an .npz; for a local .zarr store its folder, and what it would replace."""
    from ..bindfile import is_store

    if not is_store(path):
        return check_output(path, inputs, force)
    if "://" in path:
        return None  # a URL: the store writer says what is wrong with it
    out = os.path.abspath(path.rstrip("/"))
    check_folder(path, os.path.dirname(out))
    if os.path.lexists(out):
        if not force:
            raise MeshIOError(f"{path}: exists, and replacing outputs was not allowed", reason="exists")
        if not os.path.isfile(os.path.join(out, "zarr.json")):
            raise MeshIOError(f"{path}: exists and is not a Zarr store; it is not replaced", reason="not_a_store")
    return None


def writable_formats(names):
    from ..io import WRITE_FORMATS
    from ._animations import CACHE_OUTPUTS, USD_OUTPUTS

    for name in names:
        ext = os.path.splitext(name)[1].lower()
        if ext not in WRITE_FORMATS + CACHE_OUTPUTS:
            raise MeshIOError(f"{name}: cannot write '{ext or '(no extension)'}' files; use one of "
                              f"{' '.join(WRITE_FORMATS + CACHE_OUTPUTS)}")
        if ext in USD_OUTPUTS:  # the extra, before any work
            from ..io.usd import require_usd

            require_usd("writing USD caches (.usdc, .usda, .usd)")
