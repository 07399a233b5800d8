"""Request bodies and Content-Encoding: gzip inflated as it arrives (uploads, JSON and CSV, and
/compensate), the size limit on the inflated bytes (a gzip bomb is 413 after about the limit),
identity as none, and every other coding 415 naming what is accepted."""

from __future__ import annotations

import gzip
import json

import anyio
import pytest

from service.platform.middleware import (
    INFLATE_BYTES,
    BodyBounds,
    BodyTooLarge,
    DecodedBody,
)
from tests.service.helpers import ADMIN, make_client, seed_device, train

BODY = {"t_s": [0.0, 1.0, 2.0], "unit": "mg", "axes": {"x": [1.0, 2.0, 3.5]}}
CSV = b"t_s,x\n0.0,1.0\n1.0,2.0\n2.0,3.5\n"


def post(client, path: str, data: bytes, encoding: str | None, media: str = "application/json"):
    headers = {**ADMIN, "Content-Type": media}
    if encoding is not None:
        headers["Content-Encoding"] = encoding
    return client.post(path, content=data, headers=headers)


def bomb(limit: int) -> bytes:
    """gzip of a JSON run prefix that inflates to 100 times `limit` (a few KB sent)."""
    return gzip.compress(b'{"t_s": [' + b"0.0, " * (20 * limit), compresslevel=9)


@pytest.mark.parametrize("encoding", ["gzip", "GZIP", "x-gzip"])
def test_a_gzipped_json_upload_is_the_same_run_as_the_plain_one(client, encoding):
    plain = post(client, "/v1/devices/GZ-1/runs", json.dumps(BODY).encode(), None)
    assert plain.status_code == 201, plain.text
    zipped = post(
        client, "/v1/devices/GZ-1/runs", gzip.compress(json.dumps(BODY).encode()), encoding
    )
    assert zipped.status_code == 200, zipped.text  # the same content: already stored
    assert zipped.json()["id"] == plain.json()["id"]


def test_a_gzipped_csv_upload_and_several_gzip_members_are_one_body(client):
    r = post(client, "/v1/devices/GZ-2/runs", gzip.compress(CSV), "gzip", "text/csv")
    assert r.status_code == 201, r.text
    assert r.json()["n_samples"] == 3
    members = gzip.compress(CSV[:9]) + gzip.compress(CSV[9:])  # RFC 1952: one after another
    again = post(client, "/v1/devices/GZ-2/runs", members, "gzip", "text/csv")
    assert again.status_code == 200 and again.json()["id"] == r.json()["id"]


def test_identity_is_no_coding(client):
    zipped = post(client, "/v1/devices/GZ-3/runs", gzip.compress(json.dumps(BODY).encode()), "gzip")
    assert zipped.status_code == 201, zipped.text
    r = post(client, "/v1/devices/GZ-3/runs", json.dumps(BODY).encode(), "identity")
    assert r.status_code == 200 and r.json()["id"] == zipped.json()["id"], r.text


def test_a_gzipped_compensate_body_is_compensated(client):
    seed_device(client, "GZ-C")
    assert train(client, "GZ-C").status_code == 201
    body = json.dumps({"t_s": [10.0, 11.0, 12.0], "axes": {"x": [1.0, 2.0, 3.0]}}).encode()
    plain = post(client, "/v1/devices/GZ-C/compensate", body, None)
    assert plain.status_code == 200, plain.text
    zipped = post(client, "/v1/devices/GZ-C/compensate", gzip.compress(body), "gzip")
    assert zipped.status_code == 200, zipped.text
    assert zipped.json() == plain.json()


@pytest.mark.parametrize(
    "data, expected",
    [
        (json.dumps(BODY).encode(), "incorrect header check"),  # plain JSON labelled gzip
        (gzip.compress(json.dumps(BODY).encode())[:-6], "ends inside its gzip stream"),
        (gzip.compress(json.dumps(BODY).encode()) + b"trailing", "incorrect header check"),
    ],
    ids=["plain", "truncated", "trailing-garbage"],
)
@pytest.mark.parametrize("path", ["/v1/devices/GZ-4/runs", "/v1/devices/GZ-4/compensate"])
def test_a_body_that_is_not_gzip_is_400_and_writes_nothing(
    client, row_counts, path, data, expected
):
    before = row_counts()
    r = post(client, path, data, "gzip")
    assert r.status_code == 400, r.text
    assert r.headers["content-type"] == "application/problem+json"
    assert expected in r.json()["detail"] and "not valid gzip" in r.json()["detail"]
    assert row_counts() == before


@pytest.mark.parametrize(
    "encoding", ["br", "deflate", "compress", "zstd", "gzip, gzip", "identity, gzip", "rot13"]
)
@pytest.mark.parametrize("path", ["/v1/devices/GZ-5/runs", "/v1/devices/GZ-5/compensate"])
def test_any_other_coding_is_415_naming_what_is_accepted(client, row_counts, path, encoding):
    before = row_counts()
    r = post(client, path, gzip.compress(json.dumps(BODY).encode()), encoding)
    assert r.status_code == 415, r.text
    assert r.headers["content-type"] == "application/problem+json"
    assert r.headers["accept-encoding"] == "gzip, identity"
    assert "gzip" in r.json()["detail"] and repr(encoding) in r.json()["detail"]
    assert row_counts() == before


@pytest.mark.parametrize("path", ["/v1/devices/GZ-6/runs", "/v1/devices/GZ-6/compensate"])
def test_a_gzip_bomb_is_413(settings, path):
    limit = 200_000
    data = bomb(limit)
    assert len(data) < limit // 5  # sent: well within the limit
    with make_client(settings, max_body_bytes=limit) as client:
        r = post(client, path, data, "gzip")
    assert r.status_code == 413, r.text
    assert f"larger than {limit} bytes" in r.json()["detail"]


def test_a_bomb_is_refused_after_inflating_about_the_limit_and_reading_less():
    """The decoder itself: fed the bomb in wire chunks, it reads a few of them and inflates
    at most the limit plus one batch before BodyTooLarge, never the whole bomb."""
    limit = 1_000_000
    data = bomb(limit)  # inflates to ~100 MB
    chunks = [data[i : i + 4096] for i in range(0, len(data), 4096)]
    read = 0

    async def receive():
        nonlocal read
        read += 1
        return {"type": "http.request", "body": chunks[read - 1], "more_body": read < len(chunks)}

    body = DecodedBody(receive, BodyBounds(limit, 10.0, 10.0, 1.0), "gzip", "POST /test")

    async def drain() -> None:
        while True:
            await body()

    with pytest.raises(BodyTooLarge):
        anyio.run(drain)
    assert body.size <= limit + INFLATE_BYTES
    assert read < len(chunks) / 10, (read, len(chunks))
