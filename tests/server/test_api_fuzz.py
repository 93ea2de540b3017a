"""Schema fuzz of the REST API (schemathesis over its OpenAPI document): whatever a client sends
that the schema allows, or nearly allows, the server answers without a 5xx and as documented.

schemathesis' pytest plugin does not run on pytest 9 yet, so each operation's strategy is
driven through Hypothesis directly."""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings

from server.app import create_app
from server.db import Store
from server.runner import Runner
from tests.server.scripted import ScriptedLoop

TOKEN = "fuzz-token"


@pytest.fixture(scope="module")
def api_schema(tmp_path_factory, printed):
    store = Store(f"sqlite:///{tmp_path_factory.mktemp('fuzz') / 'densepack.db'}")
    runner = Runner(store, lambda order, finished: ScriptedLoop())
    runner.start()
    yield schemathesis.openapi.from_asgi("/openapi.json", create_app(runner, printed, token=TOKEN))
    runner.stop()


def test_the_api_answers_every_generated_request_as_documented(api_schema):
    operations = [result.ok() for result in api_schema.get_all_operations()]
    assert len(operations) >= 12  # orders, runs, events, catalog, sequences, station, health
    failures: dict[str, str] = {}
    calls: dict[str, int] = {}

    def fuzz_one(operation) -> None:
        label = operation.label

        @given(case=operation.as_strategy())
        @settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def fuzz(case):
            response = case.call(headers={"Authorization": f"Bearer {TOKEN}"})
            calls[label] = calls.get(label, 0) + 1
            assert response.status_code < 500, f"{response.status_code} for {case.method} {case.formatted_path}"
            case.validate_response(response)

        try:
            fuzz()
        except Exception as err:
            failures[label] = str(err)[:2000]

    for operation in operations:
        fuzz_one(operation)
    assert not failures, "\n\n".join(f"{label}:\n{why}" for label, why in failures.items())
    assert sum(calls.values()) >= 100
