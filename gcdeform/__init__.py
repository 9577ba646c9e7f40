"""gcdeform: shape-preserving cage deformation with Green Coordinates.

Lipman, Levin, Cohen-Or, "Green Coordinates", SIGGRAPH 2008.

In memory, a :class:`Binding` holds the coordinates of points with respect to
a cage, and deforms them by poses of the cage:

>>> import numpy as np, gcdeform
>>> v, f = gcdeform.unit_cube()
>>> b = gcdeform.bind([[0.25, 0.5, 0.75]], v, f)
>>> b.deform(3.0 * v).round(12).tolist()     # a uniform scale of the cage
[[0.75, 1.5, 2.25]]

The coordinates themselves, arrays in and arrays out:

>>> x = np.array([[0.25, 0.5, 0.75]])
>>> phi, psi = gcdeform.green_coordinates(x, v, f)
>>> y = gcdeform.deform(phi, psi, v, f, 3.0 * v)
>>> bool(np.allclose(y, 3.0 * x))
True

Files in, files out, for pipelines: :func:`bind_file`, :func:`apply_files`,
:func:`deform_files`, :func:`report_files` and the rest of :mod:`gcdeform.pipeline`.

Names are imported lazily, so ``import gcdeform`` (and the CLI's ``--help``)
stays fast and compiles nothing.
"""

__version__ = "0.1.0"

_EXPORTS = {
    # a bind in memory
    "Binding": "binding",
    "bind": "binding",
    "load": "binding",
    # the math: arrays in, arrays out
    "green_coordinates": "coordinates",
    "bind_points": "coordinates",
    "polygon_edges": "green2d",
    "green_gradients_3d": "jacobian",
    "mean_value_coordinates": "mvc",
    "mvc_gradients": "mvc",
    "mvc_jacobians": "mvc",
    "deform": "deformation",
    "scale_factors": "deformation",
    "jacobians": "jacobian",
    "distortion": "metrics",
    "split_cage": "polygons",
    "unit_cube": "arrays",
    "face_normals": "arrays",
    "repair_cage": "cagerepair",
    "generate_cage": "cagegen",
    # the pipeline: files in, result objects out
    "bind_file": "pipeline",
    "apply_files": "pipeline",
    "deform_files": "pipeline",
    "report_files": "pipeline",
    "check_files": "pipeline",
    "compare_files": "pipeline",
    "fit_files": "pipeline",
    "info_file": "pipeline",
    "cage_file": "pipeline",
    "repair_file": "pipeline",
    "Events": "pipeline",
    "BindResult": "pipeline",
    "ApplyResult": "pipeline",
    "DeformResult": "pipeline",
    "ReportResult": "pipeline",
    "GateFailure": "pipeline",
    "CheckResult": "pipeline",
    "CageResult": "pipeline",
    "RepairResult": "pipeline",
    "InfoResult": "pipeline",
    "CompareResult": "pipeline",
    "FitResult": "pipeline",
    "FitFrame": "pipeline",
    # errors
    "GcdeformError": "errors",
    "CageError": "errors",
    "PoseError": "errors",
    "MeshIOError": "errors",
    "BindFileError": "errors",
    "OptionError": "errors",
    "MissingDependencyError": "errors",
    "PointsOnCageError": "errors",
    "PointsOutsideCageError": "errors",
}

__all__ = sorted(_EXPORTS)


_SUBMODULES = ("analysis", "arrays", "binders", "bindfile", "binding", "budget", "cagegen", "cagerepair", "cli",
               "constants", "coordinates", "data", "deformation", "distance", "distributed", "errors", "exterior",
               "fitting", "green2d", "green3d", "io", "jacobian", "kernels", "metrics", "mvc", "normals", "pipeline",
               "plain", "polygons", "poses", "splats", "streaming", "warmup")


def __getattr__(name):
    import importlib

    if name in _SUBMODULES:  # gcdeform.io, gcdeform.pipeline, ... without an explicit import
        return importlib.import_module(f".{name}", __name__)
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'gcdeform' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + __all__)
