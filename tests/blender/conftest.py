"""The files here are scripts that Blender runs (``blender -b --python FILE``), importing ``bpy``: pytest,
which would import every module under tests/ for its doctests, leaves them alone."""

collect_ignore_glob = ["*.py"]
