"""gcdeform.analysis.junit: the JUnit XML of report/compare gates, valid against Jenkins' schema, escaped,
counted, deterministic, and written atomically."""

import os
import pathlib
import re
import xml.etree.ElementTree as ET

import pytest

from gcdeform.analysis.junit import Case, iso_timestamp, junit_xml, xml_text
from gcdeform.errors import MeshIOError
from gcdeform.io import atomic
from gcdeform.pipeline.report import write_junit

from facilities import require_module

XSD = pathlib.Path(__file__).resolve().parent / "fixtures" / "junit" / "jenkins-junit.xsd"
NASTY = 'conformal.p95 = 1.62 > 1.5 <b> & "q" \'s\' \x07bell \x1b[31m é ü 形 \U0001f600'
PROPS = {"command": "gcdeform report arm.npz pose*.obj --gate conformal.p95<=1.5", "gcdeform": "0.9.0",
         "sha256:arm.npz": "ab" * 32}


@pytest.fixture(scope="module")
def schema():
    xmlschema = require_module("xmlschema")
    return xmlschema.XMLSchema(str(XSD))


def _passing():
    return [Case(f"gcdeform.report.pose{i}.obj", gate, 0.001 * (i + 1))
            for i in range(2) for gate in ("conformal.p95<=1.5", "no_inversions")]


def _failing():
    return [
        Case("gcdeform.report.arm_cage_pose0.obj", "conformal.p95<=1.5", 0.002,
             properties={"value": "1.21", "threshold": "1.5"}),
        Case("gcdeform.report.arm_cage_pose1.obj", "conformal.p95<=1.5", 0.003,
             failure="arm_cage_pose1.obj: conformal.p95 = 1.62 > 1.5",
             properties={"value": "1.62", "threshold": "1.5"}),
        Case("gcdeform.report.arm_cage_pose1.obj", "no_inversions", 0.0, failure="arm_cage_pose1.obj: 12 inverted"),
        Case("gcdeform.report.arm_cage_pose2.obj", "conformal.p95<=1.5", 0.0,
             error="arm_cage_pose2.obj: conformal.p95 is NaN (every point on the cage)"),
    ]


def _doc(cases, **kw):
    kw = {"time": 1.5, "properties": PROPS, "timestamp": "2026-12-25T16:55:35", "hostname": "ci-runner-3", **kw}
    return junit_xml("gcdeform.report", cases, **kw)


# ----------------------------------------------------------------------------- the schema


@pytest.mark.parametrize("cases", [_passing(), _failing(), []], ids=["passing", "failing", "empty"])
def test_valid_against_the_jenkins_schema(schema, cases):
    schema.validate(_doc(cases).decode("utf-8"))
    schema.validate(junit_xml("gcdeform.compare", cases, time=0.0).decode("utf-8"))  # the optional parts left out


def test_nasty_text_valid_against_the_jenkins_schema(schema):
    cases = [Case(NASTY, NASTY, 0.0, failure=NASTY, properties={NASTY: NASTY}), Case("c", "g", 0.0, error=NASTY)]
    schema.validate(_doc(cases, properties={NASTY: NASTY}, hostname=NASTY).decode("utf-8"))


def test_the_schema_check_can_fail(schema):
    """The validator is live: what the schema forbids is refused (a testcase without a name, a failure after
    its system-out, an empty properties)."""
    good = _doc(_failing()).decode("utf-8")
    assert schema.is_valid(good)
    no_name = re.sub(r'(<testcase classname="[^"]*") name="[^"]*"', r"\1", good, count=1)
    assert no_name != good and not schema.is_valid(no_name)
    out_first = good.replace('<system-out>value=1.62\nthreshold=1.5\n</system-out>', "", 1).replace(
        '<failure message="arm_cage_pose1.obj: conformal.p95 = 1.62 &gt; 1.5"',
        '<system-out>x</system-out><failure message="m"', 1)
    assert out_first != good and not schema.is_valid(out_first)
    empty_props = re.sub(r"<properties>.*?</properties>", "<properties />", good, count=1, flags=re.S)
    assert empty_props != good and not schema.is_valid(empty_props)


# ----------------------------------------------------------------------------- structure and counts


def test_structure_and_counts():
    root = ET.fromstring(_doc(_failing()))
    assert root.tag == "testsuites"
    assert dict(root.attrib) == {"name": "gcdeform.report", "tests": "4", "failures": "2", "errors": "1",
                                 "time": "1.500"}
    (suite,) = root
    assert suite.tag == "testsuite"
    assert dict(suite.attrib) == {"name": "gcdeform.report", "tests": "4", "failures": "2", "errors": "1",
                                  "skipped": "0", "time": "1.500", "timestamp": "2026-12-25T16:55:35",
                                  "hostname": "ci-runner-3"}
    props, *cases = suite
    assert props.tag == "properties"
    assert [(p.get("name"), p.get("value")) for p in props] == list(PROPS.items())
    assert [c.tag for c in cases] == ["testcase"] * 4
    assert [(c.get("classname"), c.get("name"), c.get("time")) for c in cases] == [
        ("gcdeform.report.arm_cage_pose0.obj", "conformal.p95<=1.5", "0.002"),
        ("gcdeform.report.arm_cage_pose1.obj", "conformal.p95<=1.5", "0.003"),
        ("gcdeform.report.arm_cage_pose1.obj", "no_inversions", "0.000"),
        ("gcdeform.report.arm_cage_pose2.obj", "conformal.p95<=1.5", "0.000")]
    assert [[e.tag for e in c] for c in cases] == [["system-out"], ["failure", "system-out"], ["failure"], ["error"]]
    f = cases[1].find("failure")
    assert f.get("type") == "gate" and f.get("message") == f.text == "arm_cage_pose1.obj: conformal.p95 = 1.62 > 1.5"
    assert cases[1].find("system-out").text == "value=1.62\nthreshold=1.5\n"
    e = cases[3].find("error")
    assert e.get("type") == "gate" and e.text == "arm_cage_pose2.obj: conformal.p95 is NaN (every point on the cage)"
    assert len(root.findall(".//failure")) == int(suite.get("failures"))
    assert len(root.findall(".//error")) == int(suite.get("errors"))


def test_passing_suite_has_no_failures():
    root = ET.fromstring(_doc(_passing()))
    assert (root.get("tests"), root.get("failures"), root.get("errors")) == ("4", "0", "0")
    assert root.find(".//failure") is None and root.find(".//error") is None


@pytest.mark.parametrize("props", [None, {}])
def test_optional_parts_left_out(schema, props):
    """No timestamp, hostname, properties or system-out when none is given: the schema wants at least one
    property in a <properties>."""
    doc = junit_xml("s", [Case("c", "g", 0.0, properties=props)], time=0.25, properties=props)
    schema.validate(doc.decode())
    suite = ET.fromstring(doc)[0]
    assert "timestamp" not in suite.attrib and "hostname" not in suite.attrib
    assert suite.find("properties") is None and suite.find(".//system-out") is None


def test_declaration_encoding_and_attribute_order():
    doc = _doc(_failing())
    assert doc.startswith(b'<?xml version="1.0" encoding="UTF-8"?>\n<testsuites ') and doc.endswith(b"\n")
    doc.decode("utf-8")
    text = doc.decode()
    assert re.search(r'<testsuites name="[^"]*" tests="4" failures="2" errors="1" time="1.500">', text)
    assert re.search(r'<testsuite name="[^"]*" tests="4" failures="2" errors="1" skipped="0" time="1.500" '
                     r'timestamp="2026-12-25T16:55:35" hostname="ci-runner-3">', text)
    assert re.search(r'<testcase classname="[^"]*" name="[^"]*" time="0.003">', text)
    assert re.search(r'<failure message="[^"]*" type="gate">', text)


# ----------------------------------------------------------------------------- escaping


def test_nasty_text_round_trip():
    """<, &, quotes, non-ASCII and astral characters come back unchanged; a control character, which XML 1.0
    cannot hold, as its Python escape."""
    want = NASTY.replace("\x07", "\\x07").replace("\x1b", "\\x1b")
    doc = junit_xml(NASTY, [Case(NASTY, NASTY, 0.0, failure=NASTY, properties={"value": NASTY})], time=0.0,
                    properties={NASTY: NASTY}, hostname=NASTY)
    assert b"\x07" not in doc and b"\x1b" not in doc
    root = ET.fromstring(doc)
    suite = root[0]
    assert root.get("name") == suite.get("name") == suite.get("hostname") == want
    prop = suite.find("properties/property")
    assert prop.get("name") == prop.get("value") == want
    case = suite.find("testcase")
    assert case.get("classname") == case.get("name") == want
    f = case.find("failure")
    assert f.get("message") == f.text == want
    assert case.find("system-out").text == f"value={want}\n"


def test_multiline_message():
    msg = "pose1.obj: conformal.p95 = 1.62 > 1.5\n  at 3 of 2089 points\r\n\tworst: vertex 17"
    f = ET.fromstring(junit_xml("s", [Case("c", "g", 0.0, failure=msg)], time=0.0)).find(".//failure")
    assert f.text == msg.replace("\r\n", "\n")  # a parser's end-of-line handling; the text is not indented
    assert f.get("message") == "pose1.obj: conformal.p95 = 1.62 > 1.5"


@pytest.mark.parametrize("ch", ["\x00", "\x01", "\x08", "\x0b", "\x0c", "\x1f", "\ud800", "\ufffe", "\uffff"])
def test_every_illegal_character_escaped(ch):
    text = xml_text(f"a{ch}b")
    assert text == "a" + repr(ch)[1:-1] + "b" and ch not in text
    ET.fromstring(junit_xml("s", [Case("c", "g", 0.0, failure=f"a{ch}b")], time=0.0))  # parses


def test_legal_characters_kept():
    s = "\t\n\r \x7f\x85\u00e9\ud7ff\ue000\ufffd\U00010000\U0010ffff"
    assert xml_text(s) == s
    assert xml_text(1.5) == "1.5"


# ----------------------------------------------------------------------------- determinism and refusals


def test_deterministic_bytes():
    a, b = _doc(_failing()), _doc(_failing())
    assert a == b
    assert _doc(_failing(), time=1.25) != a  # the bytes do depend on the input


def test_property_order_kept():
    root = ET.fromstring(junit_xml("s", [], time=0.0, properties={"z": 1, "a": 2, "m": 3}))
    assert [p.get("name") for p in root.iter("property")] == ["z", "a", "m"]
    assert [p.get("value") for p in root.iter("property")] == ["1", "2", "3"]


@pytest.mark.parametrize("kw, match", [
    ({"time": float("nan")}, "finite"), ({"time": -1.0}, ">= 0"), ({"time": float("inf")}, "finite"),
    ({"timestamp": "yesterday"}, "ISO 8601"),
])
def test_bad_suite_arguments_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        junit_xml("s", [], **{"time": 0.0, **kw})


def test_bad_cases_refused():
    with pytest.raises(ValueError, match="not both"):
        junit_xml("s", [Case("c", "g", 0.0, failure="f", error="e")], time=0.0)
    with pytest.raises(ValueError, match="finite"):
        junit_xml("s", [Case("c", "g", float("nan"))], time=0.0)
    with pytest.raises(ValueError, match="name"):
        junit_xml(" ", [], time=0.0)


@pytest.mark.parametrize("given, want", [
    ("2026-12-25T16:55:35", "2026-12-25T16:55:35"),
    ("2026-12-25T16:55:35.999", "2026-12-25T16:55:35"),
    ("2026-12-25T16:55:35Z", "2026-12-25T16:55:35"),
    ("2026-12-25T17:55:35+01:00", "2026-12-25T16:55:35"),
    ("2026-12-25T00:10:00-05:00", "2026-12-25T05:10:00"),
])
def test_timestamp_without_offset(given, want):
    assert iso_timestamp(given) == want
    assert ET.fromstring(junit_xml("s", [], time=0.0, timestamp=given))[0].get("timestamp") == want


def test_timestamp_now():
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d", iso_timestamp())


# ----------------------------------------------------------------------------- the file


def _entries(folder):
    return sorted(os.listdir(folder))


def test_write_junit(tmp_path, schema):
    doc = _doc(_failing())
    write_junit(tmp_path / "gates.xml", doc)
    assert (tmp_path / "gates.xml").read_bytes() == doc
    assert _entries(tmp_path) == ["gates.xml"]
    schema.validate(str(tmp_path / "gates.xml"))


def test_write_junit_replaces(tmp_path):
    (tmp_path / "gates.xml").write_bytes(b"old")
    write_junit(tmp_path / "gates.xml", _doc(_passing()))
    assert (tmp_path / "gates.xml").read_bytes() == _doc(_passing())


def test_exception_in_the_batch_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError, match="later step"), atomic.output_batch():
        write_junit(tmp_path / "gates.xml", _doc(_failing()))
        assert _entries(tmp_path) != []  # the temporary, waiting for the commit
        raise RuntimeError("a later step of the command")
    assert _entries(tmp_path) == []


def test_exception_in_the_batch_keeps_the_old_file(tmp_path):
    (tmp_path / "gates.xml").write_bytes(b"old")
    with pytest.raises(RuntimeError), atomic.output_batch():
        write_junit(tmp_path / "gates.xml", _doc(_failing()))
        raise RuntimeError("a later step")
    assert _entries(tmp_path) == ["gates.xml"] and (tmp_path / "gates.xml").read_bytes() == b"old"


def test_failed_write_leaves_nothing(tmp_path, monkeypatch):
    def broken_fsync(fd):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(atomic.os, "fsync", broken_fsync)
    with pytest.raises(MeshIOError, match="cannot write"):
        write_junit(tmp_path / "gates.xml", _doc(_failing()))
    assert _entries(tmp_path) == []


def test_write_junit_refuses_text_and_missing_folders(tmp_path):
    with pytest.raises(TypeError, match="bytes"):
        write_junit(tmp_path / "gates.xml", _doc(_failing()).decode())
    with pytest.raises(MeshIOError, match="does not exist"):
        write_junit(tmp_path / "no" / "gates.xml", _doc(_failing()))
    assert _entries(tmp_path) == []
