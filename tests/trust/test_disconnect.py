"""A client that goes away mid-upload: no server fault. It is counted as 499 (nginx's "client
closed request") and logged at INFO, never as a 500 with a traceback."""

from __future__ import annotations

import re
import socket
import time
from urllib.parse import urlsplit

import httpx

from tests.processes import ADMIN_TOKEN


def _leave_mid_body(url: str, path: str) -> None:
    """Send a request's headers and a few bytes of a long body, then close."""
    parts = urlsplit(url)
    head = (
        f"POST {path} HTTP/1.1\r\nHost: {parts.hostname}\r\n"
        f"Authorization: Bearer {ADMIN_TOKEN}\r\nContent-Type: application/json\r\n"
        "Content-Length: 1000000\r\n\r\n"
    ).encode()
    with socket.create_connection((parts.hostname, parts.port), timeout=5) as s:
        s.sendall(head + b'{"t_s": [0, 1, 2')
        time.sleep(0.2)


def _count(text: str, status: str) -> float:
    pattern = (
        rf'drift_http_requests_total\{{method="POST",route="[^"]*runs",status="{status}"\}} (\S+)'
    )
    return sum(float(v) for v in re.findall(pattern, text))


def test_a_client_that_leaves_mid_upload_is_counted_as_499_at_info(procs, sqlite_url, tally):
    proc = procs("serve", sqlite_url)
    for _ in range(3):
        _leave_mid_body(proc.url, "/v1/devices/LEAVER-1/runs")
    deadline = time.monotonic() + 10
    while True:
        text = httpx.get(f"{proc.url}/metrics", timeout=5).text
        if _count(text, "499") >= 3 or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    assert _count(text, "499") == 3, text
    assert _count(text, "500") == 0
    for _ in range(3):
        tally("disconnect: client left mid-upload", "499")
    log = proc.log()
    assert "client disconnected during POST /v1/devices/LEAVER-1/runs" in log
    assert "unhandled error" not in log and "Traceback" not in log, log[-3000:]
    # the server goes on: a whole upload after them is stored
    body = {"t_s": [0.0, 1.0, 2.0], "unit": "mg", "axes": {"x": [1.0, 2.0, 3.0]}}
    headers = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
    r = httpx.post(f"{proc.url}/v1/devices/LEAVER-1/runs", json=body, headers=headers)
    assert r.status_code == 201, r.text
