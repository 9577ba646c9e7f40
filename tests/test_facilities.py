"""tests/facilities.py: a test that needs what the machine lacks skips with its reason, or under CI=true fails."""

import types

import pytest

import facilities


def test_ci_is_read_from_the_environment():
    assert all(facilities.ci_from({"CI": v}) for v in ("true", "TRUE", "1", "yes", " true\n"))
    assert not any(facilities.ci_from({"CI": v}) for v in ("", "false", "0", "no"))
    assert not facilities.ci_from({})


def test_a_missing_facility_skips_with_its_reason(monkeypatch):
    monkeypatch.setattr(facilities, "CI", False)
    facilities.require(True, "never said")
    with pytest.raises(pytest.skip.Exception, match="^needs a thing$"):
        facilities.require(False, "needs a thing")
    with pytest.raises(pytest.skip.Exception, match="needs the Python package no_such_module_here"):
        facilities.require_module("no_such_module_here")
    assert facilities.require_module("json") is __import__("json")


def test_under_ci_a_missing_facility_fails(monkeypatch):
    monkeypatch.setattr(facilities, "CI", True)
    facilities.require(True, "never said")
    with pytest.raises(pytest.fail.Exception, match="^CI=true and the machine lacks .*: needs a thing$"):
        facilities.require(False, "needs a thing")
    with pytest.raises(pytest.fail.Exception, match="no_such_module_here"):
        facilities.require_module("no_such_module_here")


def _item(*markers):
    return types.SimpleNamespace(get_closest_marker=lambda name: object() if name in markers else None)


@pytest.mark.parametrize("ci, outcome", [(False, pytest.skip.Exception), (True, pytest.fail.Exception)])
def test_a_marker_checks_its_facility(monkeypatch, ci, outcome):
    monkeypatch.setattr(facilities, "CI", ci)
    checked = []
    monkeypatch.setattr(facilities, "FACILITIES", {
        "needs_here": (lambda: checked.append("here") or True, "never said"),
        "needs_gone": (lambda: checked.append("gone") or False, "needs gone"),
    })
    facilities.check_markers(_item())  # an unmarked test checks nothing
    facilities.check_markers(_item("needs_here"))
    assert checked == ["here"]
    with pytest.raises(outcome, match="needs gone"):
        facilities.check_markers(_item("needs_here", "needs_gone"))


def test_every_facility_marker_is_registered(pytestconfig):
    registered = {line.split(":")[0].strip() for line in pytestconfig.getini("markers")}
    assert set(facilities.FACILITIES) | {"slow"} <= registered
