"""The example shipped with gcdeform: the arm of SuperCages (MIT licence, see ``arm/SOURCE.md``).

- ``arm.obj``: 2,089 vertices, 4,156 triangles;
- ``arm_cage.obj``: its cage, 58 vertices, 112 triangles;
- ``arm_cage_pose1.obj``: the cage posed (keyframe 1 of ``arm_cageAnim.txt``);
- ``arm_cage_anim.pc2``: the cage animation of ``arm_cageAnim.txt`` as Blender's PC2 exporter writes it,
  73 frames at 24 fps (``tools/make_cage_anim.py``);
- ``arm_sleeve.obj``, ``arm_new.obj``: a garment around the forearm and a new body shape, derived from
  ``arm.obj`` for ``gcdeform fit`` (``tools/make_fit_examples.py``).

The repository's ``fixtures/arm`` is the same folder, for the shell examples.

>>> import os
>>> os.path.basename(example("arm.obj"))
'arm.obj'
"""

import os

EXAMPLES = ("arm.obj", "arm_cage.obj", "arm_cage_pose1.obj", "arm_cageAnim.txt", "arm_cage_anim.pc2", "arm_sleeve.obj",
            "arm_new.obj")


def example(name: str) -> str:
    """The path of one of the bundled example files (:data:`EXAMPLES`), from any working folder.

    Parameters
    ----------
    name : str
        A file name of :data:`EXAMPLES`.

    Returns
    -------
    str
        Its absolute path inside the installed package.

    Examples
    --------
    >>> from gcdeform.data import example
    >>> example("arm_cage.obj").endswith(os.path.join("arm", "arm_cage.obj"))
    True
    """
    if name not in EXAMPLES:
        raise ValueError(f"no bundled example {name!r}; choose from {', '.join(EXAMPLES)}")
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), "arm", name)
