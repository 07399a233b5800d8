"""Stream starts under the per-key rate limit: the HTTP requests' bucket, 429 then 1013."""

from __future__ import annotations

import json

import pytest
from starlette.websockets import WebSocketDisconnect

from tests.service.helpers import make_client, seed_device, train
from tests.service.test_asyncapi import Contract

URL = "/v1/devices/S-1/stream"
#: Tokens per minute and bucket size of the limited clients: one token comes back every
#: 20 s, so none does during a test.
N = 3


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def start_stream(open_ws, client, token: str) -> tuple[dict, int]:
    """Start a stream with `token`: (the server's first message, the close code); a started
    stream is stopped at once (1000)."""
    with open_ws(client, URL, headers=bearer(token)) as ws:
        ws.send_json({"type": "start", "axes": ["x", "y"]})
        first = ws.receive_json()
        if first["type"] == "ready":
            ws.send_json({"type": "stop"})
        with pytest.raises(WebSocketDisconnect) as closed:
            while True:
                ws.receive_json()
    return first, closed.value.code


def new_key(client, name: str, scopes: list[str]) -> str:
    from service.platform.db import session_scope
    from service.queries.keys import create_key

    with session_scope(client.app.state.session_factory) as session:
        return create_key(session, name, scopes)[1]


@pytest.fixture
def limited(settings):
    """A client with the limit at N per minute, burst N, and a trained device S-1 (the
    admin token's requests setting it up spend the admin's bucket, not the keys')."""
    with make_client(settings, rate_limit_per_min=N, rate_limit_burst=N) as c:
        seed_device(c, "S-1", axes=("x", "y"))
        assert train(c, "S-1").status_code == 201
        yield c


def test_n_starts_pass_then_429_and_1013_other_keys_unaffected(open_ws, limited):
    a = new_key(limited, "a", ["stream"])
    b = new_key(limited, "b", ["stream"])
    for _ in range(N):
        ready, code = start_stream(open_ws, limited, a)
        assert ready["type"] == "ready" and code == 1000, ready
    refused, code = start_stream(open_ws, limited, a)
    assert code == 1013
    assert refused["type"] == "error" and refused["status"] == 429, refused
    assert 1 <= refused["retry_after_s"] <= 60 / N
    assert f"retry after {refused['retry_after_s']} s" in refused["detail"]
    # the refused start holds no stream slot; another key has its own bucket
    assert limited.app.state.streams.total == 0
    ready, code = start_stream(open_ws, limited, b)
    assert ready["type"] == "ready" and code == 1000


def test_starts_and_requests_share_the_key_bucket(open_ws, limited):
    key = new_key(limited, "both", ["stream", "read"])
    assert limited.get("/v1/devices", headers=bearer(key)).status_code == 200
    assert start_stream(open_ws, limited, key)[0]["type"] == "ready"
    assert limited.get("/v1/devices", headers=bearer(key)).status_code == 200  # N spent
    assert start_stream(open_ws, limited, key)[0]["status"] == 429
    r = limited.get("/v1/devices", headers=bearer(key))
    assert r.status_code == 429 and int(r.headers["Retry-After"]) >= 1


def test_the_refusal_conforms_to_the_document(open_ws, limited):
    document = limited.get("/asyncapi.json").json()
    assert "rate limit" in document["channels"]["stream"]["x-close-codes"]["1013"]
    key = new_key(limited, "doc", ["stream"])
    for _ in range(N):
        start_stream(open_ws, limited, key)
    refused, _code = start_stream(open_ws, limited, key)
    Contract(document).check_text("server", json.dumps(refused))


def test_limit_zero_is_off(open_ws, settings):
    with make_client(settings) as c:
        seed_device(c, "S-1", axes=("x", "y"))
        assert train(c, "S-1").status_code == 201
        key = new_key(c, "free", ["stream"])
        for _ in range(10):
            ready, code = start_stream(open_ws, c, key)
            assert ready["type"] == "ready" and code == 1000
