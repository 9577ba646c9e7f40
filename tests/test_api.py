"""The public API's habits: every name of gcdeform.__all__ documented the numpydoc way, typed, and
loadable without compiling anything."""

import inspect
import subprocess
import sys

import pytest

import gcdeform

NAMES = sorted(gcdeform.__all__)


def _sections(obj):
    """The numpydoc section titles of a docstring: each line underlined by dashes."""
    lines = [line.strip() for line in (inspect.getdoc(obj) or "").splitlines()]
    return {title for title, rule in zip(lines, lines[1:], strict=False) if rule and set(rule) == {"-"}}


@pytest.mark.parametrize("name", NAMES)
def test_every_public_name_has_a_numpydoc_docstring(name):
    obj = getattr(gcdeform, name)
    doc = inspect.getdoc(obj)
    assert doc and len(doc.splitlines()[0]) <= 120, name
    found = _sections(obj)
    if inspect.isfunction(obj):
        params = [p for p in inspect.signature(obj).parameters if p not in ("self",)]
        want = {"Returns", "Examples"} | ({"Parameters"} if params else set())
        assert want <= found, f"{name}: missing {sorted(want - found)}"
        assert "Example" not in found, f"{name}: numpydoc's section is 'Examples'"
    elif inspect.isclass(obj) and name.endswith("Result"):
        assert "Attributes" in found, name
    elif name in ("Binding", "Events", "GcdeformError"):
        assert "Examples" in found or "Attributes" in found, name


@pytest.mark.parametrize("name", [n for n in NAMES if inspect.isfunction(getattr(gcdeform, n))])
def test_every_public_function_is_typed(name):
    sig = inspect.signature(getattr(gcdeform, name))
    untyped = [p for p, v in sig.parameters.items() if v.annotation is inspect.Parameter.empty]
    assert not untyped and sig.return_annotation is not inspect.Signature.empty, (name, untyped)


def test_the_package_is_marked_typed():
    from importlib.resources import files

    assert files("gcdeform").joinpath("py.typed").is_file()


def test_every_public_name_loads_without_numba():
    # names load lazily: resolving all of them (what a type checker or an IDE does) compiles nothing
    code = "import sys, gcdeform; [getattr(gcdeform, n) for n in gcdeform.__all__]; print('numba' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "False", r.stderr
