"""Slow and silent clients cannot hold the service: a body that stalls or trickles gets 408 and
frees its upload slot, one key's stalled uploads leave the other keys' slots free, and a
connection that never sends a complete request head is closed on both ports. A client that
leaves mid-body is still a 499 (logged at INFO), on every body, gzipped or not.

The servers run with small bounds (fractions of a second) and the tests allow many times
them, so that a slow machine passes and only a missing bound fails.
"""

from __future__ import annotations

import gzip
import json
import re
import socket
import subprocess
import time
from collections.abc import Iterator
from urllib.parse import urlsplit

import anyio
import httpx
import pytest
from websockets.sync.client import connect

from service.platform.auth import Principal
from service.platform.settings import Settings
from service.upload.body import UploadSlots
from tests.processes import ADMIN_TOKEN, Proc, drift_command, wait_until
from tests.trust.helpers import ws_url

BODY = {"t_s": [0.0, 1.0, 2.0], "unit": "mg", "axes": {"x": [1.0, 2.0, 3.0]}}
#: Bounds of the strict server, and the time the tests allow for each (many times them).
STRICT = {
    "body_idle_timeout_s": 0.5,
    "body_timeout_s": 1.0,
    "body_min_rate_bytes_s": 1000,
    "header_timeout_s": 0.5,
    "max_concurrent_uploads": 1,
}
ALLOWED_S = 5.0


@pytest.fixture(scope="module")
def strict(tmp_path_factory) -> Iterator[Proc]:
    """A real `drift serve` (SQLite) with the small bounds of STRICT and one upload slot."""
    proc = Proc.serve(tmp_path_factory.mktemp("strict"), "strict", log_level="INFO", **STRICT)
    try:
        proc.wait_healthy()
        yield proc
    finally:
        proc.stop()


def _address(url: str) -> tuple[str, int]:
    parts = urlsplit(url)
    return parts.hostname, parts.port


def _start_upload(
    url: str,
    path: str,
    token: str = ADMIN_TOKEN,
    prefix: bytes = b'{"t_s": [0, 1, 2',
    encoding: str | None = None,
) -> socket.socket:
    """A socket that sent an upload's headers (a 1 MB body declared) and `prefix`, no more."""
    host, port = _address(url)
    head = (
        f"POST {path} HTTP/1.1\r\nHost: {host}\r\nAuthorization: Bearer {token}\r\n"
        "Content-Type: application/json\r\nContent-Length: 1000000\r\n"
        + (f"Content-Encoding: {encoding}\r\n" if encoding else "")
        + "\r\n"
    ).encode()
    sock = socket.create_connection((host, port), timeout=ALLOWED_S)
    sock.sendall(head + prefix)
    return sock


def _read_until_closed(sock: socket.socket, timeout: float = ALLOWED_S) -> bytes:
    """Everything the server sends until it closes (socket.timeout if it does not)."""
    sock.settimeout(timeout)
    data = b""
    while chunk := sock.recv(65536):
        data += chunk
    return data


def _status(response: bytes) -> int:
    return int(response.split(b" ", 2)[1])


def _upload(url: str, serial: str, token: str = ADMIN_TOKEN) -> httpx.Response:
    return httpx.post(
        f"{url}/v1/devices/{serial}/runs",
        json=BODY,
        headers={"Authorization": f"Bearer {token}"},
        timeout=ALLOWED_S * 2,
    )


def _count(url: str, route: str, status: str) -> float:
    text = httpx.get(f"{url}/metrics", timeout=5).text
    pattern = (
        rf'drift_http_requests_total\{{method="POST",route="[^"]*{route}",status="{status}"\}}'
        r" (\S+)"
    )
    return sum(float(v) for v in re.findall(pattern, text))


def _new_key(proc: Proc, name: str) -> str:
    out = subprocess.run(
        [*drift_command(), "keys", "create", "--name", name, "--scopes", "runs:write"],
        env=proc.env,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return out.stdout.strip()


# ------------------------------------------------------------------------------ slots


def test_a_key_waits_for_its_own_slots_and_leaves_the_others_theirs():
    slots = UploadSlots(total=4, per_key=1)
    a, b = (Principal(i, n, frozenset({"runs:write"})) for i, n in ((1, "a"), (2, "b")))
    began: list[str] = []

    async def main() -> None:
        release = anyio.Event()

        async def upload(principal: Principal, name: str) -> None:
            async with slots.hold(principal):
                began.append(name)
                await release.wait()

        async with anyio.create_task_group() as tg:
            for i in range(3):
                tg.start_soon(upload, a, f"a{i}")
            await anyio.wait_all_tasks_blocked()
            assert began == ["a0"]  # one slot a key: the other two wait for it
            tg.start_soon(upload, b, "b0")
            await anyio.wait_all_tasks_blocked()
            assert began == ["a0", "b0"]
            assert slots.total.borrowed_tokens == 2  # the waiting two hold none of the total
            release.set()

    anyio.run(main)
    assert sorted(began) == ["a0", "a1", "a2", "b0"]
    assert not slots._keys  # a key's limiter goes with its last upload


@pytest.mark.parametrize("total, per_key, expected", [(16, None, 4), (3, None, 1), (4, 9, 4)])
def test_a_keys_share_of_the_upload_slots(total, per_key, expected):
    settings = Settings(max_concurrent_uploads=total, max_concurrent_uploads_per_key=per_key)
    assert settings.upload_slots_per_key == expected


# ------------------------------------------------------------------------------ bodies


def test_a_stalled_body_gets_408_and_frees_its_slot(strict, tally):
    before = _count(strict.url, "runs", "408")
    with _start_upload(strict.url, "/v1/devices/STALL-1/runs") as sock:
        started = time.monotonic()
        response = _read_until_closed(sock)  # 408 carries Connection: close
    assert _status(response) == 408, response
    assert time.monotonic() - started < ALLOWED_S
    assert b"application/problem+json" in response and b"did not arrive in time" in response
    tally("slow client: body stalls after its headers", "408")
    # the only slot is free again: the same key's next upload is stored at once
    r = _upload(strict.url, "STALL-1")
    assert r.status_code == 201, r.text
    assert _count(strict.url, "runs", "408") == before + 1
    assert "request body timed out: POST /v1/devices/STALL-1/runs" in strict.log()


def test_a_trickling_body_gets_408(strict, tally):
    """A byte every 0.1 s never trips the idle bound, but is far below the minimum rate."""
    with _start_upload(strict.url, "/v1/devices/TRICKLE-1/runs") as sock:
        sock.settimeout(0.1)
        deadline = time.monotonic() + ALLOWED_S
        response = b""
        while not response and time.monotonic() < deadline:
            try:
                response = sock.recv(65536)
            except TimeoutError:
                sock.sendall(b" ")
    assert response and _status(response) == 408, response
    tally("slow client: body trickles below the minimum rate", "408")
    assert _upload(strict.url, "TRICKLE-1").status_code == 201


@pytest.mark.parametrize("encoding", [None, "gzip"])
@pytest.mark.parametrize("path", ["/v1/devices/STALL-2/runs", "/v1/devices/STALL-2/compensate"])
def test_a_stalled_body_gets_408_on_every_body(strict, tally, path, encoding):
    """Gzipped or not, an upload or a body FastAPI reads whole (/compensate)."""
    prefix = gzip.compress(json.dumps(BODY).encode())[:12] if encoding else b'{"t_s": [0'
    with _start_upload(strict.url, path, prefix=prefix, encoding=encoding) as sock:
        response = _read_until_closed(sock)
    assert _status(response) == 408, response
    route = path.rsplit("/", 1)[1]
    tally(f"slow client: body stalls ({route}, {encoding or 'identity'})", "408")


def test_one_keys_stalled_uploads_leave_other_keys_their_slots(procs, sqlite_url, tally):
    """Four slots, one a key: four uploads of one key stall (their bodies allowed a minute),
    and another key's upload is stored at once."""
    proc = procs(
        "serve",
        sqlite_url,
        max_concurrent_uploads=4,
        body_idle_timeout_s=60,
        body_timeout_s=60,
    )
    other = _new_key(proc, "line-4")
    stalled = [_start_upload(proc.url, f"/v1/devices/HOG-{i}/runs") for i in range(4)]
    try:
        # time for the four to pass their key lookups and take the slots they can; the
        # assertion does not hang on it: with the slots shared by all keys, the upload below
        # waits for a stalled one however long this is
        time.sleep(1.0)
        started = time.monotonic()
        r = _upload(proc.url, "LINE4-1", other)
        assert r.status_code == 201, r.text
        assert time.monotonic() - started < ALLOWED_S
        tally("slow client: one key's uploads stall; another key uploads", "201")
    finally:
        for sock in stalled:
            sock.close()


@pytest.mark.parametrize(
    "path, encoding",
    [("/v1/devices/LEAVER-2/compensate", None), ("/v1/devices/LEAVER-3/runs", "gzip")],
    ids=["compensate", "gzip-upload"],
)
def test_a_client_that_leaves_mid_body_is_499_not_a_fault(strict, tally, path, encoding):
    route = path.rsplit("/", 1)[1]
    before = _count(strict.url, route, "499")
    prefix = gzip.compress(json.dumps(BODY).encode())[:12] if encoding else b'{"t_s": [0'
    with _start_upload(strict.url, path, prefix=prefix, encoding=encoding):
        time.sleep(0.1)
    wait_until(lambda: _count(strict.url, route, "499") > before, ALLOWED_S, "the 499")
    assert _count(strict.url, route, "400") == 0 and _count(strict.url, route, "500") == 0
    assert f"client disconnected during POST {path}" in strict.log()
    assert "Traceback" not in strict.log()
    tally(f"slow client: leaves mid-body ({route}, {encoding or 'identity'})", "499")


# -------------------------------------------------------------------------- connections


def _read_response(sock: socket.socket) -> bytes:
    """One whole response (head and its Content-Length of body), however the server's
    writes are cut into segments."""
    data = b""
    while b"\r\n\r\n" not in data:
        data += sock.recv(65536)
    head, _, body = data.partition(b"\r\n\r\n")
    length = next(
        int(line.split(b":", 1)[1])
        for line in head.split(b"\r\n")
        if line.lower().startswith(b"content-length:")
    )
    while len(body) < length:
        body += sock.recv(65536)
    return data


def _closed_within(sock: socket.socket) -> float:
    """Seconds until the server closes `sock` (socket.timeout after ALLOWED_S)."""
    started = time.monotonic()
    assert _read_until_closed(sock) == b""
    return time.monotonic() - started


@pytest.mark.parametrize("port", ["api", "dataplane"])
@pytest.mark.parametrize(
    "sent", [b"", b"GET /healthz HTTP/1.1\r\nHost: x\r\n"], ids=["silent", "half-a-head"]
)
def test_a_connection_with_no_request_head_is_closed(strict, tally, port, sent):
    """Closed within a few times header_timeout_s (uvicorn by itself never closes it;
    picows by itself after 5 s)."""
    with socket.create_connection(_address(strict.base(port)), timeout=ALLOWED_S) as sock:
        sock.sendall(sent)
        assert _closed_within(sock) < 3.0
    tally(
        f"slow client: connection sends {'half a head' if sent else 'nothing'} ({port})", "closed"
    )


def test_a_kept_alive_connection_that_starts_a_head_and_stops_is_closed(strict, tally):
    host, port = _address(strict.url)
    with socket.create_connection((host, port), timeout=ALLOWED_S) as sock:
        sock.sendall(f"GET /healthz HTTP/1.1\r\nHost: {host}\r\n\r\n".encode())
        assert _read_response(sock).startswith(b"HTTP/1.1 200")
        sock.sendall(b"GET /hea")  # uvicorn's keep-alive timer stops at the first byte
        assert _closed_within(sock) < 3.0
    tally("slow client: kept-alive connection starts a head and stops", "closed")


def test_a_stream_on_the_api_port_outlives_the_head_bound(strict):
    """The bound ends with the head: an upgraded WebSocket is the stream's (its start
    message has its own, longer bound)."""
    with connect(ws_url(strict.url, "WS-1"), open_timeout=ALLOWED_S) as ws:
        time.sleep(4 * STRICT["header_timeout_s"])
        ws.send(json.dumps({"type": "start", "axes": ["x"], "token": ADMIN_TOKEN}))
        answer = json.loads(ws.recv(timeout=ALLOWED_S))
    # no model: the stream answers (an error), which it could not on a closed connection
    assert answer["type"] in ("ready", "error"), answer
