"""Schemathesis over the OpenAPI document: generated requests never make the server fail.

Bounded (a few examples per operation) so it stays a test, not a soak; with the token, so the
state-changing operations are exercised past the auth check too. Each operation's strategy is
run through hypothesis directly, which keeps this independent of schemathesis' pytest plugin.
"""

from __future__ import annotations

import schemathesis
from hypothesis import HealthCheck, given, settings

from tests.api.conftest import TOKEN, Live

EXAMPLES_PER_OPERATION = 8


def test_no_generated_request_makes_a_server_error(live: Live) -> None:
    schema = schemathesis.openapi.from_url(f"{live.url}/openapi.json")
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 15, "the OpenAPI document lists fewer operations than the API has"
    failures: list[str] = []
    calls = 0
    for op in operations:

        @given(case=op.as_strategy())
        @settings(max_examples=EXAMPLES_PER_OPERATION, deadline=None, derandomize=True,
                  suppress_health_check=list(HealthCheck), database=None)
        def check(case: schemathesis.Case) -> None:
            nonlocal calls
            calls += 1
            before = live.target_key()
            response = case.call(headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10)
            if response.status_code >= 500:
                failures.append(f"{case.method} {case.formatted_path}: {response.status_code} {response.text[:200]}")
            elif response.status_code >= 400 and case.method in ("PUT", "POST", "DELETE"):
                assert live.target_key() == before, f"a rejected {case.method} {case.formatted_path} changed the target"

        check()
    assert calls >= 4 * len(operations), f"only {calls} requests for {len(operations)} operations"
    assert not failures, "\n".join(failures[:10])
