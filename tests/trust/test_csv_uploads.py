"""Bad (and oddly formatted good) CSV uploads, on SQLite and PostgreSQL.

Every variant is posted to `POST /v1/devices/{serial}/runs` as text/csv. Good ones in any
dialect (BOM, CRLF, CR, padding) store one run and are recognised as the same content; bad
ones are 4xx problem+json and write nothing (row counts unchanged).
"""

from __future__ import annotations

import pytest

from tests.trust.conftest import ADMIN

ROWS = [(0.0, 0.10, -0.20, 24.5), (1.0, 0.30, 0.00, 24.5), (2.0, 0.20, -0.10, 24.6)]


def _csv(header="t_s,x,y", rows=None, nl="\n", cols=3) -> bytes:
    rows = ROWS if rows is None else rows
    lines = [header] + [",".join(repr(v) for v in r[:cols]) for r in rows]
    return (nl.join(lines) + nl).encode()


BASE = _csv()
# (name, body, query, expected status). The same samples in any dialect are one run.
GOOD = [
    ("plain LF", BASE, "", 201),
    ("CRLF line ends", _csv(nl="\r\n"), "", 200),
    ("UTF-8 BOM", b"\xef\xbb\xbf" + BASE, "", 200),
    ("UTF-8 BOM and CRLF", b"\xef\xbb\xbf" + _csv(nl="\r\n"), "", 200),
    ("old-Mac CR line ends", _csv(nl="\r"), "", 200),
    ("no final newline", BASE.rstrip(b"\n"), "", 200),
    ("trailing blank lines", BASE + b"\n\n\n", "", 200),
    ("spaces around header names", b" t_s , x , y \n" + BASE.split(b"\n", 1)[1], "", 200),
    ("with temp_c column", _csv("t_s,x,y,temp_c", cols=4), "", 201),
    ("unit g", BASE, "?unit=g", 201),
]
BAD = [
    ("empty file", b"", "", 422),
    ("only a BOM", b"\xef\xbb\xbf", "", 422),
    ("only whitespace", b" \r\n\n\t", "", 422),
    ("header only", b"t_s,x,y\n", "", 422),
    ("header only with BOM and CRLF", b"\xef\xbb\xbft_s,x,y\r\n", "", 422),
    ("missing t_s column", _csv("x,y", rows=[r[1:] for r in ROWS]), "", 422),
    ("no axis column", _csv("t_s", cols=1), "", 422),
    ("a row missing a column", BASE + b"3.0,0.1\n", "", 422),
    ("every row missing a column", _csv(cols=2), "", 422),
    ("extra column in the header", _csv("t_s,x,y,w", cols=4), "", 422),
    ("extra column in a row", BASE + b"3.0,0.1,0.2,0.3\n", "", 422),
    ("extra column in every row", _csv(cols=4), "", 422),
    ("trailing comma everywhere", b"t_s,x,y,\n0,1,2,\n1,1,2,\n", "", 422),
    ("duplicate axis", b"t_s,x,x\n0,1,2\n1,1,2\n", "", 422),
    ("unknown axis name", b"t_s,q\n0,1\n1,1\n", "", 422),
    ("four axes", b"t_s,x,y,z,x\n0,1,2,3,4\n1,1,2,3,4\n", "", 422),
    ("temp_c before the axes", b"t_s,temp_c,x\n0,20,1\n1,20,1\n", "", 422),
    ("a word for a number", BASE + b"3.0,abc,0.1\n", "", 422),
    ("empty field", BASE + b"3.0,,0.1\n", "", 422),
    ("NaN value", BASE + b"3.0,nan,0.1\n", "", 422),
    ("inf value", BASE + b"3.0,inf,0.1\n", "", 422),
    ("-inf time", BASE + b"-inf,0.1,0.1\n", "", 422),
    ("time going backwards", BASE + b"1.5,0.1,0.1\n", "", 422),
    ("time repeated", BASE + b"2.0,0.1,0.1\n", "", 422),
    ("semicolon separated", b"t_s;x;y\n0;1;2\n1;1;2\n", "", 422),
    ("quoted fields", b'"t_s","x"\n"0","1"\n"1","1"\n', "", 422),
    ("UTF-16 with BOM", BASE.decode().encode("utf-16"), "", 422),
    ("latin-1 garbage header", b"t_s,\xe9\xe8\n0,1\n1,1\n", "", 422),
    ("binary garbage", bytes(range(256)) * 4, "", 422),
    ("unit lsb without lsb_per_g", BASE, "?unit=lsb", 422),
    ("unknown unit", BASE, "?unit=furlong", 422),
    ("negative lsb_per_g", BASE, "?unit=lsb&lsb_per_g=-1", 422),
    ("label too long", BASE, "?label=" + "a" * 300, 422),
]


def _post(client, body: bytes, query: str, content_type="text/csv"):
    return client.post(
        "/v1/devices/CSV-1/runs" + query,
        content=body,
        headers={**ADMIN, "Content-Type": content_type},
    )


def test_csv_dialects_and_bad_csv(client, row_counts, tally):
    first_id = None
    for name, body, query, status in GOOD:
        r = _post(client, body, query)
        tally("csv uploads: good dialects", f"{r.status_code}")
        assert r.status_code == status, (name, r.status_code, r.text)
        if query == "" and "temp_c" not in body.decode("utf-8", "replace"):
            first_id = first_id or r.json()["id"]
            assert r.json()["id"] == first_id, f"{name}: stored as another run"
    good_counts = row_counts()
    assert good_counts["runs"] == 3, good_counts  # BASE, BASE + temperature, BASE in g
    for name, body, query, status in BAD:
        r = _post(client, body, query)
        tally("csv uploads: bad files", f"{r.status_code}")
        assert r.status_code == status, (name, r.status_code, r.text)
        assert r.headers["content-type"].startswith("application/problem+json"), name
        problem = r.json()
        assert problem["status"] == status and problem["detail"], (name, problem)
        assert row_counts() == good_counts, f"{name}: wrote something"
    tally("csv uploads: rows written by bad files", "zero", 1)


@pytest.mark.parametrize(
    ("content_type", "status"),
    [
        ("text/csv; charset=utf-8", 200),
        ("TEXT/CSV", 200),
        ("text/plain", 415),
        ("application/octet-stream", 415),
        ("multipart/form-data; boundary=x", 415),
    ],
)
def test_csv_content_types(client, row_counts, tally, content_type, status):
    assert _post(client, BASE, "").status_code == 201
    before = row_counts()
    r = _post(client, BASE, "", content_type=content_type)
    tally("csv uploads: content types", f"{r.status_code}")
    assert r.status_code == status, r.text
    assert row_counts() == before
