"""schemathesis hooks of .ci/schemathesis.sh: the request rules JSON Schema cannot state.

The server's document states every rule of a request that one member's schema can carry
(bounds, lengths, per-case layouts). Two rules of `POST /trainings` relate two members, which
JSON Schema cannot compare, so the document states them in words:

- each of `k_candidates` is at most half of `runs_per_scenario` (or of the default runs, 2000
  or the case's maximum if lower, when it is absent);
- `components` of kind `select` has `min <= max`.

A positive (schema-valid) request that breaks one of them is rightly refused with 422, which the
`positive_data_acceptance` check would report as a valid request rejected. Rather than allow 422
for the operation (which would hide every other wrongly refused request), this hook makes the
generated positive requests keep the two rules: it lowers each k to half the runs and orders
min and max.

Likewise `POST /diagnose` with a `classifier_id` and no `case`: the measurement must have the
layout of that classifier's case, which depends on the server's state (the document can only say
"one of the cases' layouts"). When the id names an existing classifier, the hook reshapes the
generated samples to its layout (read from `GET /classifiers/{id}`), keeping the drawn values.

And `PUT /cases/{case}/active`: a valid request names an existing classifier and its case, which
a generated UUID never does (the server answers 409 for a classifier_id naming none of the case's). The
hook picks one of the server's classifiers (chosen by the generated id, so the picks vary) and
its case for every positive request.

And `POST /cases`: a definition is valid only when its expressions parse and name its own
inputs, states and parameters, it has one equation per state, a distribution for every element
of ξ in every scenario, and a nominal test within the state bounds: rules across members that no
JSON Schema states. A generated definition almost never keeps them, so for positive requests the
hook sends the three-tank example (examples/three-tank.json) under the generated id and title;
the server then compiles, checks and reports a real definition (201, or 200/409 when the id is
taken). Negative requests still exercise every refusal.

And `tests` (several tests per diagnosis) in `POST /designs` and `POST /trainings`: a kind
`dynamic` is valid only for a case whose own test is dynamic (`test.kind` of `GET /cases/{case}`)
or that has a dynamic test of its own kind (the built-in `three-tank`), and a
training's `design` must name the inputs of its tests (`test{k}.<input>` with several, the case's
inputs with one), rules across members. For positive requests the hooks replace a list of kinds
the case cannot run by as many copies of its own test, and give a training with `design` the
case's nominal inputs under the names its tests need (without `tests`, a design job's `tests`
with `design_id`). And `POST /diagnose` with `case`: the measurement has the layout of the case's
active classifier, which may be of several tests; the hook reshapes the generated samples to the
layout `GET /cases/{case}` states, as it does for `classifier_id`.

Negative requests are left as generated.
"""

import json
import os
import urllib.parse
import urllib.request

import pathlib

import schemathesis
from schemathesis import GenerationMode

DEFAULT_RUNS = 2000


def _positive_body(case):
    """The body of a positive (schema-valid) request, or None: negative ones stay as generated."""
    meta = case.meta
    if meta is None or meta.generation.mode != GenerationMode.POSITIVE:
        return None
    return case.body


def _number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _default_runs(case, case_id):
    """2000, or the case's maximum runs per scenario when that is lower (from the document)."""
    try:
        schemas = case.operation.schema.raw_schema["components"]["schemas"]
        maximum = schemas[f"TrainingRequest_{case_id}"]["properties"]["runs_per_scenario"]["maximum"]
        return min(DEFAULT_RUNS, int(maximum))
    except (KeyError, TypeError, ValueError):
        return DEFAULT_RUNS


def _case_view(case_id):
    """GET /cases/{case} of the fuzzed server, or None."""
    if not isinstance(case_id, str):
        return None
    return _get(f"/cases/{urllib.parse.quote(case_id, safe='')}")


def _runnable_tests(body, view):
    """`tests` of a positive body made runnable for the case: a list of kinds with one the case
    has no test of becomes that many copies of its own test. Returns the number of tests."""
    tests = body.get("tests")
    own = ((view or {}).get("test") or {}).get("kind")
    dynamic = own == "dynamic" or (view or {}).get("id") == "three-tank"
    kinds = ["steady", "dynamic"] if dynamic else ["steady"]
    if isinstance(tests, list):
        if not all(k in kinds for k in tests):
            body["tests"] = len(tests)
        return len(tests)
    # JSON Schema's integers include 3.0, which the server reads as 3
    if _number(tests) and float(tests).is_integer():
        return int(tests)
    return 1


@schemathesis.hook("map_case").apply_to(name="POST /designs")
def tests_the_case_can_run(context, case):
    body = _positive_body(case)
    if isinstance(body, dict) and isinstance(body.get("tests"), list):
        _runnable_tests(body, _case_view(body.get("case")))
    return case


def _design_for_tests(body):
    """A positive training with `design`: the case's nominal inputs, named for its tests."""
    if not isinstance(body.get("design"), dict) or body.get("design_id") is not None:
        return
    view = _case_view(body.get("case"))
    if view is None:
        return
    n = _runnable_tests(body, view)
    if isinstance(body.get("tests"), list):
        # kinds of the case's own test and others may name their inputs differently (levels of
        # a dynamic test): keep the count, whose names follow from the case's inputs
        body["tests"] = n
    nominal = view.get("nominal_design") or {}
    if n == 1:
        wanted = dict(nominal)
    else:
        wanted = {f"test{k}.{name}": v for k in range(1, n + 1) for name, v in nominal.items()}
    # a one-test design of the case's inputs keeps its generated (schema-bounded) values; the
    # schema does not bound a multi-test design's values, so those take the nominal inputs
    if n > 1 or set(body["design"]) != set(wanted):
        body["design"] = wanted


@schemathesis.hook("map_case").apply_to(name="POST /trainings")
def keep_cross_member_rules(context, case):
    body = _positive_body(case)
    if not isinstance(body, dict):
        return case
    _design_for_tests(body)
    components = body.get("components")
    if isinstance(components, dict) and components.get("kind") == "select":
        low, high = components.get("min"), components.get("max")
        if _number(low) and _number(high) and low > high:
            components["min"], components["max"] = high, low
    ks = body.get("k_candidates")
    if isinstance(ks, list):
        runs = body.get("runs_per_scenario")
        if not _number(runs):
            runs = _default_runs(case, body.get("case"))
        limit = max(1, int(runs) // 2)
        body["k_candidates"] = [min(k, limit) if _number(k) else k for k in ks]
    return case


def _get(path):
    """GET a path of the fuzzed server as JSON, with its token; None when it fails."""
    base = os.environ.get("AFDI_FUZZ_URL")
    if not base:
        return None
    try:
        request = urllib.request.Request(
            f"{base}{path}",
            headers={"Authorization": "Bearer " + os.environ.get("AFDI_FUZZ_TOKEN", "")},
        )
        with urllib.request.urlopen(request, timeout=10) as r:
            return json.load(r)
    except Exception:
        return None


@schemathesis.hook("map_case").apply_to(name="PUT /cases/{case}/active")
def an_existing_classifier_of_its_case(context, case):
    body = _positive_body(case)
    if not isinstance(body, dict) or not isinstance(body.get("classifier_id"), str):
        return case
    pick = sum(body["classifier_id"].encode())
    listing = _get("/classifiers")
    items = (listing or {}).get("items") or []
    if not items:
        return case
    chosen = items[pick % len(items)]
    body["classifier_id"] = chosen["id"]
    case.path_parameters = {**(case.path_parameters or {}), "case": chosen["case"]}
    return case


def _layout(classifier_id):
    """(samples, outputs) of an existing classifier, or None."""
    if not isinstance(classifier_id, str):
        return None
    # an unknown id (404) or a malformed one: None, and the request stays as generated
    classifier = _get(f"/classifiers/{classifier_id}")
    try:
        layout = classifier["layout"]
        return int(layout["samples"]), len(layout["outputs"])
    except (KeyError, TypeError, ValueError):
        return None


def _case_layout(case_id):
    """(samples, outputs) of the measurement `GET /cases/{case}` states, or None."""
    view = _case_view(case_id)
    try:
        measurement = view["measurement"]
        return int(measurement["samples"]), len(measurement["outputs"])
    except (KeyError, TypeError, ValueError):
        return None


@schemathesis.hook("map_case").apply_to(name="POST /diagnose")
def measurement_of_the_classifiers_case(context, case):
    body = _positive_body(case)
    if not isinstance(body, dict):
        return case
    if body.get("case") is not None:
        # with classifier_id too, the classifier's layout (it must be of the case)
        layout = _layout(body.get("classifier_id")) or _case_layout(body.get("case"))
    elif "classifier_id" in body:
        layout = _layout(body.get("classifier_id"))
    else:
        return case
    samples = body.get("samples")
    if layout is None or not isinstance(samples, list):
        return case
    rows, columns = layout
    values = [v for row in samples if isinstance(row, list) for v in row if _number(v)] or [0.0]
    body["samples"] = [
        [values[(r * columns + c) % len(values)] for c in range(columns)] for r in range(rows)
    ]
    return case


_EXAMPLE = pathlib.Path(__file__).resolve().parent.parent / "examples" / "three-tank.json"


@schemathesis.hook("map_case").apply_to(name="POST /cases")
def a_definition_that_compiles(context, case):
    body = _positive_body(case)
    if not isinstance(body, dict):
        return case
    definition = json.loads(_EXAMPLE.read_text())
    for member in ("id", "title"):
        if isinstance(body.get(member), str):
            definition[member] = body[member]
    case.body = definition
    return case
