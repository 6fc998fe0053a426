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
min and max. Negative requests are left as generated.
"""

import schemathesis
from schemathesis import GenerationMode

DEFAULT_RUNS = 2000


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


@schemathesis.hook("map_case").apply_to(name="POST /trainings")
def keep_cross_member_rules(context, case):
    meta = case.meta
    if meta is None or meta.generation.mode != GenerationMode.POSITIVE:
        return case
    body = case.body
    if not isinstance(body, dict):
        return case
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
