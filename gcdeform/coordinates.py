"""The public entry point for computing coordinates, whatever the dimension."""

import numpy as np


def green_coordinates(points, vertices, faces=None, **options):
    """Green Coordinates (phi, psi) of ``points`` w.r.t. a cage.

    3D: ``points`` (N,3), ``vertices`` (V,3), ``faces`` (T,3) counter-clockwise
    seen from outside -> phi (N,V), psi (N,T). See
    :func:`gcdeform.green3d.green_coordinates_3d` for the options
    (``dtype``, ``surface_tol``, ``on_cage``, ``progress``).

    2D: ``points`` (N,2), ``vertices`` (V,2) one counter-clockwise polygon, or a
    list of (Vk,2) loops (outer counter-clockwise, holes clockwise); ``faces``
    are then the (E,2) edges, or ``None`` to take them from the loops (see
    :func:`gcdeform.green2d.polygon_edges`) -> phi (N,V), psi (N,E). See
    :func:`gcdeform.green2d.green_coordinates_2d` for the options (also
    ``gradients``).

    Example
    -------
    >>> import gcdeform
    >>> v, f = gcdeform.unit_cube()
    >>> phi, psi = gcdeform.green_coordinates([[0.5, 0.5, 0.5]], v, f)
    >>> phi.shape, psi.shape
    ((1, 8), (1, 12))
    >>> phi, psi = gcdeform.green_coordinates([[0.3, 0.6]], [[0, 0], [1, 0], [1, 1], [0, 1]])
    >>> phi.shape, psi.shape
    ((1, 4), (1, 4))
    """
    from .green2d import is_loop_list

    if is_loop_list(vertices):
        dim = 2
    else:
        dim = np.shape(vertices)[-1] if np.ndim(vertices) == 2 else None
    if dim == 2:
        from .green2d import green_coordinates_2d

        return green_coordinates_2d(points, vertices, faces, **options)
    if dim == 3:
        from .green3d import green_coordinates_3d

        if faces is None:
            raise ValueError("a 3D cage needs faces")
        return green_coordinates_3d(points, vertices, faces, **options)
    raise ValueError(f"cage vertices must have shape (V, 3) or (V, 2), got {np.shape(vertices)}")
