"""The public entry point for computing coordinates, whatever the dimension."""

import numpy as np


def green_coordinates(points, vertices, faces=None, **options):
    """Green Coordinates (phi, psi) of ``points`` w.r.t. a cage.

    3D: ``points`` (N,3), ``vertices`` (V,3), ``faces`` (T,3) counter-clockwise
    seen from outside -> phi (N,V), psi (N,T). See
    :func:`gcdeform.green3d.green_coordinates_3d` for the options
    (``dtype``, ``surface_tol``, ``on_cage``, ``progress``).

    Example
    -------
    >>> import gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> phi, psi = gcdeform.green_coordinates([[0.5, 0.5, 0.5]], v, f)
    >>> phi.shape, psi.shape
    ((1, 8), (1, 12))
    """
    dim = np.shape(vertices)[-1] if np.ndim(vertices) == 2 else None
    if dim == 3:
        from .green3d import green_coordinates_3d

        if faces is None:
            raise ValueError("a 3D cage needs faces")
        return green_coordinates_3d(points, vertices, faces, **options)
    raise ValueError(f"cage vertices must have shape (V, 3), got {np.shape(vertices)}")
