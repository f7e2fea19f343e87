"""The OpenAPI document is the API: a property-based fuzzer generates requests from it alone
(schemathesis, seeded) and sends them to a live loopback server that has a token set.

Every answer must be what the document says: no 5xx, a documented status code, a documented
content type and headers, a body matching the documented schema. Requests the document
allows but that the service rejects on their meaning (an upload whose bytes are no mesh, a
camera inside out) are fine: their 4xx is documented, so `positive_data_acceptance` is the
one check left out.
"""
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from service_support import Server, missing

try:
    import schemathesis
except ImportError:  # pragma: no cover - the test extra installs it
    schemathesis = None

TOKEN = "fuzz-token"
EXAMPLES = 30  # per operation: ~10 operations, about 300 requests
#: mesh ids the generated requests use half of the time: random ids only ever meet a 404,
#: these reach the frames and stats (the built-ins; deletes of them are a documented 403)
MESH_IDS = ("teapot", "bunny", "menger")


def _with_known_mesh(case_and_pick):
    case, pick = case_and_pick
    if pick is not None and case.path_parameters and "mesh_id" in case.path_parameters:
        case.path_parameters["mesh_id"] = pick
    return case


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    srv = Server(d / "data", d / "server.log", env={"VOXCAST_TOKEN": TOKEN, "VOXCAST_WARMUP": "false",
                                                     "VOXCAST_MAX_RESOLUTION": "64"})
    srv.start()
    yield srv
    srv.stop()


def test_every_answer_is_what_the_openapi_document_says(fuzz_server):
    if schemathesis is None:
        missing("schemathesis (the Python package)", "pip install -e '.[test]'")
    schema = schemathesis.openapi.from_url(fuzz_server.url + "/openapi.json")
    failures: dict[tuple[str, str], int] = {}
    statuses: set[tuple[str, int]] = set()
    cases = 0
    for result in schema.get_all_operations():
        op = result.ok()

        @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                  suppress_health_check=list(HealthCheck), phases=[Phase.generate])
        @given(st.tuples(op.as_strategy(), st.one_of(st.none(), st.sampled_from(MESH_IDS))).map(_with_known_mesh))
        def run(case):
            nonlocal cases
            cases += 1
            try:
                r = case.call_and_validate(headers={"Authorization": f"Bearer {TOKEN}"}, timeout=60,
                                           excluded_checks=[schemathesis.checks.positive_data_acceptance])
                statuses.add((op.label, r.status_code))
            except BaseException as e:  # noqa: BLE001  (a failure group: count each kind once)
                for sub in getattr(e, "exceptions", [e]):
                    key = (op.label, str(sub).strip().splitlines()[0][:200])
                    failures[key] = failures.get(key, 0) + 1

        run()
    assert cases >= 5 * EXAMPLES
    # the fuzz reached the work, not only the front door
    for answered in (("GET /meshes/{mesh_id}/frame", 200), ("GET /meshes/{mesh_id}/frame", 422),
                     ("GET /meshes/{mesh_id}/stats", 200), ("POST /meshes/{mesh_id}/frame", 422)):
        assert answered in statuses, (answered, sorted(statuses))
    assert not failures, "\n".join(f"{n}x {label}: {what}" for (label, what), n in failures.items())
