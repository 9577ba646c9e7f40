"""Report gates (gcdeform.analysis.gates): the grammar, each statistic against an independent computation,
and the gates through report_files and the command line."""

import json

import numpy as np
import pytest

import gcdeform
from gcdeform.analysis.gates import parse_gate
from gcdeform.errors import OptionError

from test_cli import ARM, ARM_CAGE, ARM_POSE, gcdeform_cmd


@pytest.mark.parametrize("text, canonical", [
    ("conformal.p95<=1.5", "conformal.p95<=1.5"), (" det . min > 0 ", "det.min>0"),
    ("isometric.max<=4", "isometric.max<=4"), ("inverted.fraction<=0.001", "inverted.fraction<=0.001"),
    ("conformal.above(2)<=0.01", "conformal.above(2)<=0.01"), ("symmetric_dirichlet.p99.9<1e3",
                                                               "symmetric_dirichlet.p99.9<1e3"),
])
def test_the_grammar(text, canonical):
    assert parse_gate(text).text == canonical


@pytest.mark.parametrize("text, part", [
    ("conformal.p95=<1.5", "expected METRIC.STAT OP NUMBER"), ("conformel.p95<=1", "unknown metric 'conformel'"),
    ("conformal.q95<=1", "unknown statistic 'q95'"), ("conformal.p101<=1", "not between p0 and p100"),
    ("conformal.p95<=x", "'x' is not a number"), ("inverted.max<=0", "count and fraction"),
    ("conformal.above(a)<=1", "above(a) needs a number"), ("conformal.p95", "expected METRIC.STAT OP NUMBER"),
])
def test_a_bad_gate_names_its_bad_part(text, part):
    with pytest.raises(OptionError, match=part.replace("(", r"\(").replace(")", r"\)")) as e:
        parse_gate(text)
    assert e.value.reason == "gate" and "\n" not in str(e.value)


def test_each_statistic_against_an_independent_computation():
    """Weighted statistics by a sort and cumulative weights, written here without the report's code; NaN
    values (points on the cage) and zero weights left out; every comparison at and beside its threshold."""
    rng = np.random.default_rng(0)
    n = 1000
    metrics = {m: 1 + rng.random(n) * 3 for m in ("conformal", "isometric", "symmetric_dirichlet")}
    metrics["det"] = rng.normal(1.0, 0.5, n)
    metrics["conformal"][:7] = np.nan
    w = rng.random(n)
    w[7:20] = 0
    x = metrics["conformal"]
    keep = np.isfinite(x) & (w > 0)
    xs, ws = x[keep], w[keep]
    order = np.argsort(xs)
    cum = np.cumsum(ws[order]) / ws.sum()

    def quantile(q):  # the smallest value whose cumulative weight reaches q
        return xs[order][np.searchsorted(cum, q)]

    expected = {"min": xs.min(), "max": xs.max(), "mean": np.sum(ws * xs) / ws.sum(), "median": quantile(0.5),
                "p95": quantile(0.95), "p12.5": quantile(0.125), "above(2.5)": ws[xs > 2.5].sum() / ws.sum()}
    for stat, value in expected.items():
        g = parse_gate(f"conformal.{stat}<=1")
        assert g.value(metrics, w) == pytest.approx(value, rel=1e-12), stat
    inverted = int(np.sum(metrics["det"] <= 0))
    assert parse_gate("inverted.count<=0").value(metrics, w) == inverted > 0
    assert parse_gate("inverted.fraction<=0").value(metrics, w) == inverted / n
    for op, below, at, above in (("<=", True, True, False), ("<", True, False, False), (">=", False, True, True),
                                 (">", False, False, True)):
        g = parse_gate(f"det.min{op}0.5")
        assert (g.holds(0.4), g.holds(0.5), g.holds(0.6)) == (below, at, above), op
    assert not parse_gate("det.min>0").holds(None) and not parse_gate("det.min<1").holds(float("nan"))
    assert parse_gate("conformal.max<=9").value({"conformal": np.full(3, np.nan)}, None) is None


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    d = tmp_path_factory.mktemp("gates")
    return gcdeform.bind_file(ARM, ARM_CAGE, d / "arm.npz").output


def test_the_report_evaluates_gates_as_its_statistics(arm):
    """A gate on a statistic the report prints has the report's value; the two flags are spellings of gates
    and keep their messages; every failing (cage, gate) is a failure, in order."""
    r = gcdeform.report_files(arm, [ARM_CAGE, ARM_POSE], max_distortion=1.2, no_inversions=True,
                              gates=["conformal.p95<=1.3", "isometric.median>=1", "conformal.above(1.2)<=0"])
    rest, posed = r.doc["cages"]
    for c in (rest, posed):
        checks = {k["gate"]: k for k in c["checks"]}
        assert checks["conformal.p95<=1.3"]["value"] == c["metrics"]["conformal"]["p95"]
        assert checks["isometric.median>=1"]["value"] == c["metrics"]["isometric"]["median"]
        assert checks["conformal.max<=1.2"]["value"] == c["metrics"]["conformal"]["max"]
        assert checks["inverted.count<=0"]["value"] == c["inverted"]
    assert rest["metrics"]["conformal"]["max"] < 1.2 < posed["metrics"]["conformal"]["max"]
    failed = [(f.cage, f.gate) for f in r.gate_failures]
    assert failed == [(str(ARM_POSE), "max_distortion")] + [
        (str(ARM_POSE), k["gate"]) for k in posed["checks"][2:] if not k["passed"]]
    assert str(r.gate_failures[0]).startswith(f"{ARM_POSE}: maximum conformal distortion ")
    assert not r.ok and r.doc["cages"][0]["checks"][0]["passed"]


def test_the_command_line(arm):
    ok = gcdeform_cmd("report", arm, ARM_POSE, "--gate", "conformal.p95<=10", "--gate", "det.min>0", "-q")
    assert ok.returncode == 0, ok.stderr
    bad = gcdeform_cmd("report", arm, ARM_CAGE, ARM_POSE, "--gate", "conformal.p95<=1.01", "--json")
    assert bad.returncode == 3
    lines = bad.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"gcdeform: gate failed (--gate conformal.p95<=1.01): {ARM_POSE}:")
    assert [c["checks"][0]["passed"] for c in json.loads(bad.stdout)["cages"]] == [True, False]
    usage = gcdeform_cmd("report", arm, ARM_POSE, "--gate", "conformal.p95 <= one")
    assert usage.returncode == 2 and "'one' is not a number" in usage.stderr


def test_compare_gates_each_kind(tmp_path):
    """The same gate on Green and mean value coordinates: each kind's value is its own p95, and the failure
    names the kind (mean value coordinates shear the arm: K p95 1.8 against Green's 1.3)."""
    r = gcdeform.compare_files(ARM, ARM_CAGE, [ARM_POSE], kinds="green,mvc", gates=["conformal.p95<=1.5"])
    kinds = r.doc["poses"][0]["kinds"]
    for kind in ("green", "mvc"):
        assert kinds[kind]["checks"][0]["value"] == kinds[kind]["metrics"]["conformal"]["p95"]
    assert kinds["green"]["checks"][0]["passed"] and not kinds["mvc"]["checks"][0]["passed"]
    assert [(f.cage, f.gate) for f in r.gate_failures] == [(f"{ARM_POSE} (mvc)", "conformal.p95<=1.5")]
    cli = gcdeform_cmd("compare", ARM, ARM_CAGE, ARM_POSE, "--gate", "conformal.p95<=1.5", "-q")
    assert cli.returncode == 3 and cli.stderr.count("gate failed") == 1 and "(mvc)" in cli.stderr


# ----------------------------------------------------------------------------- JUnit


def _junit(path, schema):
    import xml.etree.ElementTree as ET

    schema.validate(str(path))  # Jenkins' JUnit schema (tests/fixtures/junit)
    return ET.parse(path).getroot()


@pytest.fixture(scope="module")
def schema():
    from test_junit import XSD

    from facilities import require_module

    return require_module("xmlschema").XMLSchema(str(XSD))


def test_report_junit_has_a_testcase_per_cage_and_gate(arm, tmp_path, schema):
    """Written when gates fail (that is when it matters): valid, a testcase per (cage, gate), the failures
    the lines stderr gets, the run's time and the inputs' hashes in the properties."""
    import hashlib

    out = tmp_path / "gates.xml"
    r = gcdeform_cmd("report", arm, ARM_CAGE, ARM_POSE, "--gate", "conformal.p95<=1.2", "--gate", "det.min>0",
                     "--max-distortion", "1.3", "--junit", out, "-q")
    assert r.returncode == 3
    root = _junit(out, schema)
    suite = root.find("testsuite")
    cases = suite.findall("testcase")
    assert (suite.get("tests"), suite.get("failures"), suite.get("errors")) == ("6", "2", "0")
    assert [c.get("name") for c in cases] == ["conformal.max<=1.3", "conformal.p95<=1.2", "det.min>0"] * 2
    failed = [c.find("failure").get("message") for c in cases if c.find("failure") is not None]
    said = [line.removeprefix("gcdeform: ") for line in r.stderr.strip().splitlines()]
    assert len(failed) == len(said) == 2 and all(str(ARM_POSE) in m for m in failed)
    assert float(suite.get("time")) > 0
    props = {p.get("name"): p.get("value") for p in suite.find("properties")}
    assert props["input 2"].endswith(hashlib.sha256(ARM_POSE.read_bytes()).hexdigest())
    assert "--junit" in props["command"]


def test_compare_junit_and_refusals(tmp_path, schema):
    out = tmp_path / "cmp.xml"
    r = gcdeform.compare_files(ARM, ARM_CAGE, [ARM_POSE], gates=["conformal.p95<=1.5"], junit=out)
    suite = _junit(out, schema).find("testsuite")
    assert suite.get("name") == "gcdeform.compare" and (suite.get("tests"), suite.get("failures")) == ("2", "1")
    assert not r.ok
    with pytest.raises(Exception, match=r"\.xml"):
        gcdeform.compare_files(ARM, ARM_CAGE, [ARM_POSE], gates=["det.min>0"], junit=tmp_path / "x.json")
    with pytest.raises(Exception, match="does not exist"):  # before any work
        gcdeform.compare_files(ARM, ARM_CAGE, [ARM_POSE], gates=["det.min>0"], junit=tmp_path / "no" / "x.xml")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cmp.xml"]
