"""Fixtures of the dashboard's browser test: headless Chromium, a real `drift serve` with a
simulated device already uploaded and trained, and per-step screenshots.

Chromium is Debian's /usr/bin/chromium driven by Playwright's sync API (never
`playwright install`). Without it the tests skip locally, with the reason printed, and fail
when the environment variable CI is set.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

from tests.processes import ADMIN_TOKEN, drift_command, drift_serve_process
from tests.skips import unavailable

CHROMIUM = Path(os.environ.get("DRIFT_TEST_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
]
SERIAL = "SIM-0001"
OTHER_SERIALS = ("SIM-0002", "ABC-1")
SCREENSHOTS = Path(__file__).resolve().parents[2] / "test-output" / "browser"


@pytest.fixture(scope="session")
def chromium_path() -> str:
    """The Chromium executable (skip locally / fail in CI when it is missing)."""
    if not CHROMIUM.exists():
        unavailable("Chromium", f"{CHROMIUM} does not exist (apt-get install chromium)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError as exc:  # pragma: no cover - it is a dev dependency
        unavailable("Chromium", f"the playwright package is not installed ({exc})")
    return str(CHROMIUM)


@dataclass
class Server:
    """A running `drift serve` and how to reach it."""

    url: str
    stream_url: str  # the data plane's
    database_url: str
    env: dict[str, str]
    log_path: Path
    headers: dict[str, str] = field(
        default_factory=lambda: {"Authorization": f"Bearer {ADMIN_TOKEN}"}
    )

    def get(self, path: str, **kw) -> httpx.Response:
        return httpx.get(self.url + path, headers=self.headers, timeout=30, **kw)

    def post(self, path: str, **kw) -> httpx.Response:
        return httpx.post(self.url + path, headers=self.headers, timeout=90, **kw)

    def create_key(self, name: str, scopes: str) -> str:
        """A new API key through the CLI (`drift keys create`), returning its token."""
        out = subprocess.run(
            [*drift_command(), "keys", "create", "--name", name, "--scopes", scopes],
            env=self.env,
            capture_output=True,
            text=True,
            check=True,
            timeout=60,
        )
        tokens = [
            line.strip() for line in out.stdout.splitlines() if line.strip().startswith("drk_")
        ]
        assert tokens, f"no token printed by drift keys create: {out.stdout!r} {out.stderr!r}"
        return tokens[0]


@pytest.fixture(scope="module")
def server(tmp_path_factory) -> Iterator[Server]:
    """`drift serve` on a free port with a temporary SQLite DB and DRIFT_ADMIN_TOKEN."""
    with drift_serve_process(tmp_path_factory.mktemp("dashboard")) as proc:
        yield Server(
            url=proc["url"],
            stream_url=proc["stream_url"],
            database_url=proc["database_url"],
            env=proc["env"],
            log_path=proc["log_path"],
        )


def _run_body(run, label: str) -> dict:
    return {
        "t_s": run.t_s.tolist(),
        "unit": "mg",
        "axes": {"x": run.axes["x"].tolist()},
        "reference": {"x": float(run.reference_mg.get("x", 0.0))},
        "label": label,
    }


@pytest.fixture(scope="module")
def seeded(server: Server) -> dict:
    """A simulated device's 4 runs uploaded (plus two other devices) and version 1 trained."""
    from models.simulate import simulate_runs

    runs = simulate_runs(n_runs=4, seed=11, n_samples=512)
    ids = []
    for i, run in enumerate(runs):
        r = server.post(f"/v1/devices/{SERIAL}/runs", json=_run_body(run, f"line 3 run {i}"))
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
    for serial in OTHER_SERIALS:
        r = server.post(f"/v1/devices/{serial}/runs", json=_run_body(runs[0], "other"))
        assert r.status_code == 201, r.text
    r = server.post(f"/v1/devices/{SERIAL}/models?wait=true", json={})
    assert r.status_code == 201, r.text
    assert r.json()["version"] == 1 and r.json()["active"]
    return {"run_ids": ids, "v1": r.json()}


@pytest.fixture(scope="module")
def browser(chromium_path: str):
    """Headless Chromium (one per module)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium_path, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(browser, server: Server):
    """A fresh page at 1280×800; JavaScript errors on it fail the test."""
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    pg = context.new_page()
    pg.set_default_timeout(15_000)
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(f"pageerror: {exc}"))
    pg.on(
        "console",
        lambda msg: (
            errors.append(f"console.error: {msg.text}")
            if msg.type == "error" and "favicon" not in msg.text and "status of 40" not in msg.text
            else None
        ),
    )
    pg.js_errors = errors
    try:
        yield pg
    finally:
        context.close()
    assert not errors, "JavaScript errors on the page:\n" + "\n".join(errors)


@pytest.fixture(scope="session")
def shot():
    """shot(page, name): a full-page screenshot under test-output/browser/."""
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)

    def take(pg, name: str) -> Path:
        path = SCREENSHOTS / f"{name}.png"
        pg.screenshot(path=str(path), full_page=True)
        return path

    return take
