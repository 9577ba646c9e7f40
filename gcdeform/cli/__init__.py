from ._legacy import main  # noqa: F401
