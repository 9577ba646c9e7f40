"""JUnit XML of the gates of ``report`` and ``compare``: one testcase per (cage, gate), for CI systems.

GitLab, Jenkins, Azure Pipelines and the GitHub Actions test reporters show test
results from JUnit XML. :func:`junit_xml` builds the document from
:class:`Case` objects (nothing is evaluated here, nothing written:
:func:`gcdeform.pipeline.report.write_junit` writes it atomically).

The document, valid against the Jenkins JUnit schema (``jenkins-junit.xsd``,
``junit-4.xsd`` of Jenkins' dtkit; see ``tests/fixtures/junit/``)::

    <?xml version="1.0" encoding="UTF-8"?>
    <testsuites name= tests= failures= errors= time=>
      <testsuite name= tests= failures= errors= skipped="0" time= timestamp= hostname=>
        <properties><property name= value=/>...</properties>     (when there are any)
        <testcase classname= name= time=>
          <failure message= type="gate">text</failure>           (a failed gate)
          <error message= type="gate">text</error>               (a gate that could not be evaluated)
          <system-out>value=1.62 ...</system-out>                 (the case's properties, one a line)
        </testcase>
      </testsuite>
    </testsuites>

A testcase's properties go to ``<system-out>``, one ``name=value`` a line: the
Jenkins schemas have no ``<properties>`` in a testcase. Attributes are written
in the order above, properties in the caller's order, times in seconds with
three decimals, and characters that XML 1.0 does not allow (control characters
but tab, newline and carriage return; lone surrogates; U+FFFE, U+FFFF) as their
Python escape (``\\x1b``): the same input gives the same bytes.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import datetime, timezone

__all__ = ["Case", "junit_xml", "xml_text", "iso_timestamp"]

#: A character XML 1.0 does not allow (https://www.w3.org/TR/xml/#charsets).
_ILLEGAL = re.compile("[^\t\n\r\u0020-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")
#: The timestamp the Jenkins schema wants: ISO 8601, seconds, no fraction, no offset.
TIMESTAMP = re.compile(r"^[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}$")
#: ``type`` of a gate's ``<failure>`` and ``<error>``.
GATE_TYPE = "gate"


@dataclass
class Case:
    """One testcase: one gate of one deformed cage.

    Parameters
    ----------
    classname : str
        The cage, e.g. ``"gcdeform.report.arm_cage_pose1.obj"``.
    name : str
        The gate, e.g. ``"conformal.p95<=1.5"``.
    time : float
        Seconds spent on it (finite, >= 0).
    failure : str, optional
        The message printed on stderr, when the gate failed.
    error : str, optional
        Why the gate could not be evaluated (e.g. the statistic is NaN). A case
        has a failure or an error, not both.
    properties : dict, optional
        E.g. ``{"value": "1.62", "threshold": "1.5"}``; values through ``str``.

    Examples
    --------
    >>> Case("gcdeform.report.pose1.obj", "conformal.p95<=1.5", 0.01, failure="conformal.p95 = 1.62 > 1.5").failure
    'conformal.p95 = 1.62 > 1.5'
    """

    classname: str
    name: str
    time: float
    failure: str | None = None
    error: str | None = None
    properties: dict | None = None


def xml_text(value) -> str:
    """``str(value)`` with the characters XML 1.0 does not allow replaced by their Python escapes.

    Parameters
    ----------
    value : object
        Anything; ``str`` is taken of it.

    Returns
    -------
    str
        Text that any XML 1.0 parser reads back unchanged.

    Examples
    --------
    >>> xml_text("a\\x1bb\\tc")
    'a\\\\x1bb\\tc'
    """
    return _ILLEGAL.sub(lambda m: repr(m.group())[1:-1], str(value))


def iso_timestamp(when: datetime | str | None = None) -> str:
    """A timestamp as the Jenkins schema wants it: ``YYYY-MM-DDTHH:MM:SS``, UTC, no offset.

    Parameters
    ----------
    when : datetime or str, optional
        A datetime or an ISO 8601 string (``Z`` or an offset allowed); one with a
        time zone is turned to UTC, a naive one taken as it is; fractions of a
        second are dropped. None: now.

    Returns
    -------
    str
        E.g. ``"2026-12-25T16:55:35"``.

    Examples
    --------
    >>> iso_timestamp("2026-12-25T17:55:35.25+01:00")
    '2026-12-25T16:55:35'
    """
    if when is None:
        when = datetime.now(timezone.utc)
    elif isinstance(when, str):
        s = when.strip()
        try:
            when = datetime.fromisoformat(s[:-1] + "+00:00" if s[-1:] in ("Z", "z") else s)
        except ValueError:
            raise ValueError(f"timestamp {when!r} is not ISO 8601 (YYYY-MM-DDTHH:MM:SS)") from None
    if when.tzinfo is not None:
        when = when.astimezone(timezone.utc).replace(tzinfo=None)
    return when.replace(microsecond=0).isoformat(timespec="seconds")


def _seconds(t, what):
    t = float(t)
    if not math.isfinite(t) or t < 0:
        raise ValueError(f"{what}: time must be finite and >= 0 seconds, got {t!r}")
    return f"{t:.3f}"


def _counts(cases):
    return (str(len(cases)), str(sum(c.failure is not None for c in cases)),
            str(sum(c.error is not None for c in cases)))


def _outcome(parent, tag, message):
    text = xml_text(message)
    first = text.splitlines()[0] if text.strip() else text
    el = ET.SubElement(parent, tag, {"message": first, "type": GATE_TYPE})
    el.text = text


def junit_xml(suite: str, cases: list[Case], *, time: float, properties: dict | None = None,
              timestamp: str | None = None, hostname: str | None = None) -> bytes:
    """The JUnit XML document of one suite of gate results, UTF-8 with its XML declaration.

    Parameters
    ----------
    suite : str
        The suite's name (non-empty), e.g. ``"gcdeform.report"``; the name of
        ``<testsuites>`` and of its one ``<testsuite>``.
    cases : list of Case
        The testcases, in the order given.
    time : float
        Seconds the whole command took (finite, >= 0).
    properties : dict, optional
        The suite's ``<property name value>`` elements in the order given (the
        command line, gcdeform's version, the inputs' hashes...), values through
        ``str``; none: no ``<properties>``.
    timestamp : str, optional
        When the command ran, through :func:`iso_timestamp` (an offset is turned
        to UTC and dropped); none: no ``timestamp`` attribute.
    hostname : str, optional
        The machine; none: no ``hostname`` attribute.

    Returns
    -------
    bytes
        The document, ending with a newline.

    Raises
    ------
    ValueError
        An empty suite name, a time that is negative or not finite, a case with
        both a failure and an error, or a timestamp that is not ISO 8601.

    Examples
    --------
    >>> xml = junit_xml("gcdeform.report", [
    ...     Case("gcdeform.report.pose0.obj", "conformal.p95<=1.5", 0.004),
    ...     Case("gcdeform.report.pose1.obj", "conformal.p95<=1.5", 0.005, failure="conformal.p95 = 1.62 > 1.5",
    ...          properties={"value": "1.62", "threshold": "1.5"})],
    ...     time=1.25, timestamp="2026-12-25T16:55:35", hostname="ci")
    >>> print(xml.decode().splitlines()[1])
    <testsuites name="gcdeform.report" tests="2" failures="1" errors="0" time="1.250">
    """
    suite = xml_text(suite)
    if not suite.strip():
        raise ValueError("the suite needs a name")
    for c in cases:
        if c.failure is not None and c.error is not None:
            raise ValueError(f"{c.classname} {c.name}: a case has a failure or an error, not both")
    tests, failures, errors = _counts(cases)
    total = _seconds(time, suite)
    root = ET.Element("testsuites", {"name": suite, "tests": tests, "failures": failures, "errors": errors,
                                     "time": total})
    attrs = {"name": suite, "tests": tests, "failures": failures, "errors": errors, "skipped": "0",
             "time": total}
    if timestamp is not None:
        attrs["timestamp"] = iso_timestamp(timestamp)
    if hostname is not None:
        attrs["hostname"] = xml_text(hostname)
    ts = ET.SubElement(root, "testsuite", attrs)
    if properties:
        props = ET.SubElement(ts, "properties")
        for k, v in properties.items():
            ET.SubElement(props, "property", {"name": xml_text(k), "value": xml_text(v)})
    for c in cases:
        tc = ET.SubElement(ts, "testcase", {"classname": xml_text(c.classname), "name": xml_text(c.name),
                                             "time": _seconds(c.time, f"{c.classname} {c.name}")})
        if c.error is not None:
            _outcome(tc, "error", c.error)
        if c.failure is not None:
            _outcome(tc, "failure", c.failure)
        if c.properties:
            out = ET.SubElement(tc, "system-out")
            out.text = "".join(f"{xml_text(k)}={xml_text(v)}\n" for k, v in c.properties.items())
    ET.indent(root, space="  ")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode").encode() + b"\n"
