"""End to end: the dashboard in headless Chromium against a real `drift serve`.

One device is simulated (4 runs of 512 samples), uploaded and trained through the API; the
page then has to show it, plot a run with data, show the Table-1 evaluation with the very
numbers of the version's `metrics`, train and activate a version, stream live samples, and
say clearly when a token is wrong or lacks a scope. A screenshot per step goes to
test-output/browser/.
"""

from __future__ import annotations

import math
import re

import pytest

from tests.browser.conftest import SERIAL, Server
from tests.conftest import ADMIN_TOKEN

pytestmark = pytest.mark.usefixtures("seeded")

#: decimals the page shows per column of the evaluation table (see app.js METRIC_COLS)
COLUMNS = {
    "max_abs": 3,
    "mean": 3,
    "std": 3,
    "rms": 3,
    "std_reduction_pct": 1,
    "rms_reduction_pct": 1,
}

#: JS: how many pixels of a canvas are neither transparent nor (near) white
INK_JS = """(canvas) => {
  const ctx = canvas.getContext("2d");
  const d = ctx.getImageData(0, 0, canvas.width, canvas.height).data;
  let ink = 0;
  for (let i = 0; i < d.length; i += 4) {
    if (d[i + 3] > 0 && (d[i] < 235 || d[i + 1] < 235 || d[i + 2] < 235)) ink++;
  }
  return ink;
}"""


def connect(page, server: Server, token: str) -> None:
    """Open the dashboard and sign in with `token` from the keyboard (Enter submits)."""
    page.goto(server.url + "/dashboard")
    page.get_by_label("API token").fill(token)
    page.get_by_label("API token").press("Enter")


def read_eval_table(page) -> list[dict]:
    """The evaluation table as shown: [{name, max_abs: "1.234", ...}]."""
    return page.eval_on_selector_all(
        "#eval-table tbody tr",
        """trs => trs.map(tr => {
             const row = {name: tr.dataset.row};
             for (const td of tr.querySelectorAll("td[data-key]")) {
               row[td.dataset.key] = td.textContent;
             }
             return row;
           })""",
    )


def check_table(shown: list[dict], rows: list[dict]) -> None:
    """The page shows exactly the API's rows, each value rounded as the column says."""
    assert [r["name"] for r in shown] == [r["name"] for r in rows]
    for got, want in zip(shown, rows, strict=True):
        for key, decimals in COLUMNS.items():
            value = want.get(key)
            if value is None:
                assert got[key] == "—", (want["name"], key, got[key])
                continue
            text = got[key]
            assert re.fullmatch(r"-?\d+\.\d+", text), (want["name"], key, text)
            assert abs(float(text) - value) <= 0.5 * 10**-decimals + 1e-9, (
                want["name"],
                key,
                text,
                value,
            )


def test_dashboard_end_to_end(page, server: Server, seeded: dict, shot) -> None:
    # 1. the page is open without a token and says what to do
    page.goto(server.url + "/dashboard")
    page.wait_for_selector("#token")
    assert "Connect with a token" in page.text_content("#placeholder")
    shot(page, "01-open")

    # 2. sign in (keyboard): the key's name and scopes are shown
    connect(page, server, ADMIN_TOKEN)
    page.wait_for_selector("#whoami strong")
    assert "admin-token" in page.text_content("#whoami")
    page.wait_for_selector(f"#device-list button[data-serial='{SERIAL}']")
    shot(page, "02-connected")

    # 3. search by serial prefix (server-side `q`): only SIM-* devices remain
    page.get_by_label("Serial prefix").fill("SIM")
    page.get_by_role("button", name="Search").click()
    page.wait_for_function(
        "() => [...document.querySelectorAll('#device-list button.device')]"
        ".map(b => b.dataset.serial).join(',') === 'SIM-0001,SIM-0002'"
    )
    meta = page.text_content(f"#device-list button[data-serial='{SERIAL}'] .meta")
    assert "4 runs" in meta and "active v1" in meta
    page.click(f"#device-list button[data-serial='{SERIAL}']")
    page.wait_for_selector("#runs-table tbody tr")
    assert page.locator("#runs-table tbody tr").count() == 4
    shot(page, "03-device")

    # 4. plot a run: the chart holds raw, denoised and compensated series with data, the band
    # of ±2σ the version's error model puts around the compensated trace, and drew ink
    page.get_by_role("button", name="Plot run line 3 run 2").click()
    # (the device's first run was plotted when it opened: wait for this one's note, which
    # is written once its samples and compensation have arrived, with its chart)
    page.wait_for_function(
        "() => { const u = window.driftDashboard.charts.run;"
        " return u && u.data.length === 6 && document.querySelector('#run-plot-name')"
        ".textContent === 'line 3 run 2' && document.querySelector('#run-plot-note')"
        ".textContent !== 'Loading…'; }"
    )
    lengths = page.evaluate(
        "() => window.driftDashboard.charts.run.data.map("
        "s => s.filter(v => v !== null && Number.isFinite(v)).length)"
    )
    assert lengths == [512] * 6, lengths
    labels = page.evaluate("() => window.driftDashboard.charts.run.series.map(s => s.label)")
    assert labels[1:] == ["raw drift", "BM-denoised", "compensated", "−2σ", "+2σ"], labels
    comp, lo, hi = page.evaluate("() => window.driftDashboard.charts.run.data.slice(3)")
    widths = [(b - a) / 4 for a, b in zip(lo, hi, strict=True)]  # σ per sample
    assert all(w > 0 for w in widths) and all(
        abs(c - (a + b) / 2) < 1e-9 for c, a, b in zip(comp, lo, hi, strict=True)
    )
    ink = page.eval_on_selector("#run-chart canvas", INK_JS)
    assert ink > 2000, f"the run chart drew only {ink} non-background pixels"
    page.wait_for_function(  # the chart of another run may still be there: wait for this one's
        "() => document.querySelector('#run-plot-note').textContent.includes('Compensated by')"
    )
    assert "Compensated by active version v1" in page.text_content("#run-plot-note")
    page.locator("#run-chart").scroll_into_view_if_needed()
    shot(page, "04-run-plot")

    # 5. Table 1 of v1 equals the API's metrics: LORO median, then one fold
    metrics = server.get(f"/v1/devices/{SERIAL}/models/1").json()["metrics"]
    loro = metrics["axes"]["x"]["loro"]
    page.wait_for_selector("#eval-table tbody tr[data-row='paper']")
    assert page.text_content("#eval-version") == "v1"
    check_table(read_eval_table(page), loro["median"])
    # why this model: the served choice and every candidate's errors, as stored
    served = metrics["axes"]["x"]["served"]
    assert served["reason"] in page.text_content("#why-choice")
    shown = page.eval_on_selector_all(
        "#why-table tbody tr",
        "trs => trs.map(tr => [tr.dataset.candidate, tr.querySelector('td').textContent])",
    )
    assert [name for name, _ in shown] == list(served["candidates"])
    for name, mean in shown:
        assert mean == f"{served['candidates'][name]['geometric_mean_error_mg']:.3f}"
    # each GRNN rung's σ path: how many σ it scored, by which rule σ was taken from them
    paths = dict(
        page.eval_on_selector_all(
            "#why-table tbody tr",
            "trs => trs.map(tr => [tr.dataset.candidate, tr.querySelector('td.path').textContent])",
        )
    )
    grnn = [n for n, r in served["candidates"].items() if r.get("sigma_path")]
    assert grnn, "no GRNN rung on the ladder: the σ path is not shown"
    for name, text in paths.items():
        path = served["candidates"][name].get("sigma_path")
        if path:
            rule = "lowest error" if path["rule"] == "min" else "one SE"
            assert text.startswith(f"{rule} of {len(path['sigma'])} σ"), (name, text)
            # ... ending on the error at the σ served, not the curve's minimum
            taken = path["rms_mg"][path["sigma"].index(served["candidates"][name]["sigma"])]
            assert text.endswith(f"→ {taken:.3f} mg"), (name, text)
        else:
            assert text == "—", (name, text)
    # ... and the axis's notes: why candidates were left out of its ladder
    notes = metrics["axes"]["x"]["notes"]
    assert (
        notes
        and page.eval_on_selector_all("#why-notes li", "lis => lis.map(l => l.textContent)")
        == notes
    )
    assert (
        page.eval_on_selector_all("#eval-notes li", "lis => lis.map(l => l.textContent)") == notes
    )
    page.get_by_label("Evaluation table").select_option("fold:1")
    page.wait_for_function(
        "() => document.querySelector('#eval-caption').textContent.includes('validation on')"
    )
    check_table(read_eval_table(page), loro["folds"][1]["rows"])
    assert page.eval_on_selector("#eval-bars", INK_JS) > 1000, "the reductions chart is empty"
    page.wait_for_function("() => window.driftDashboard.charts.sigma !== null")
    sigma = page.evaluate("() => window.driftDashboard.charts.sigma.data")
    assert len(sigma[0]) > 3 and all(math.isfinite(v) and v > 0 for v in sigma[0])
    page.locator("#eval-panel").scroll_into_view_if_needed()
    shot(page, "05-evaluation")

    # 6. train a new version from the page (not activated) and see it appear
    page.get_by_label("activate when ready").uncheck()
    page.get_by_role("button", name="Train a new version").click()
    page.wait_for_selector("#models-table tbody tr[data-version='2']", timeout=45_000)
    assert "Version 2 is ready" in page.text_content("#job-status")
    versions = server.get(f"/v1/devices/{SERIAL}/models").json()["items"]
    assert [(v["version"], v["active"]) for v in versions] == [(2, False), (1, True)]
    page.locator("#models-table").scroll_into_view_if_needed()
    shot(page, "06-trained")

    # 7. activate it from the page; the API reports it active
    page.get_by_role("button", name="Activate version 2").click()
    page.wait_for_selector("#models-table tbody tr[data-version='2'] .badge.active")
    assert server.get(f"/v1/devices/{SERIAL}").json()["active_version"] == 2
    assert page.get_by_role("button", name="Activate version 1").is_visible()
    shot(page, "07-activated")

    # 8. live: by default a run of this device is replayed over the WebSocket, on the page's
    # port and on the data plane (which /asyncapi.json names), and what comes back holds
    # less drift than what went out
    assert page.locator("#live-source").input_value() == "replay"
    for via, name in (("api", "08-live"), ("dataPlane", "08-live-data-plane")):
        page.select_option("#live-via", via)
        page.get_by_role("button", name="Start").click()
        page.wait_for_function(
            "(via) => { const l = window.driftDashboard.live;"
            " return l && l.via === via && l.received >= 100; }",
            arg=via,
        )
        live = page.evaluate(
            """() => { const l = window.driftDashboard.live;
                       return {received: l.received, nonFinite: l.nonFinite, via: l.via,
                               version: l.modelVersion, url: l.ws.url,
                               replay: l.replay && l.replay.run, ref: l.replay && l.replay.ref,
                               raw: l.raw.slice(0, l.compIdx),
                               values: l.comp.slice(0, l.compIdx),
                               withSigma: l.withSigma, sigma: l.sigma.slice(0, l.compIdx),
                               series: window.driftDashboard.charts.live.series.length}; }"""
        )
        assert live["received"] >= 100 and live["nonFinite"] == 0
        # the version has an error model: each sample comes with its σ, drawn as ±2σ
        assert live["withSigma"] and len(live["sigma"]) == len(live["values"])
        assert all(s is not None and s > 0 for s in live["sigma"])
        assert live["series"] == 5 and "σ now" in page.text_content("#live-stats")
        assert live["version"] == 2 and live["replay"]
        assert live["values"] and all(math.isfinite(v) for v in live["values"])
        port = server.url if via == "api" else server.stream_url
        assert live["url"].startswith(port.replace("http://", "ws://")), live["url"]

        def rms(values, ref=live["ref"]):
            return math.sqrt(sum((v - ref) ** 2 for v in values) / len(values))

        assert rms(live["values"]) < rms(live["raw"]), (rms(live["values"]), rms(live["raw"]))
        assert "RMS error raw" in page.text_content("#live-stats")
        page.get_by_role("button", name="Stop").click()
        page.wait_for_function("() => window.driftDashboard.live.closed !== null")
        assert page.evaluate("() => window.driftDashboard.live.closed.code") == 1000
        assert int(page.get_attribute("#live-stats", "data-received")) >= 100
        page.locator("#live-chart").scroll_into_view_if_needed()
        shot(page, name)
    page.select_option("#live-via", "api")

    # 9. a long run is drawn from the min/max envelope (max_points=2000), never every sample
    from models.simulate import simulate_runs

    (long_run,) = simulate_runs(n_runs=1, seed=12, n_samples=6000)
    body = {
        "t_s": long_run.t_s.tolist(),
        "unit": "mg",
        "axes": {"x": long_run.axes["x"].tolist()},
        "label": "long run",
    }
    assert server.post(f"/v1/devices/{SERIAL}/runs", json=body).status_code == 201
    page.click(f"#device-list button[data-serial='{SERIAL}']")
    page.get_by_role("button", name="Plot run long run").click()
    page.wait_for_function(
        "() => { const u = window.driftDashboard.charts.run;"
        " return u && u.data.length === 8 && document.querySelector('#run-plot-name')"
        ".textContent === 'long run'; }"
    )
    lengths = page.evaluate(
        "() => window.driftDashboard.charts.run.data.map("
        "s => s.filter(v => v !== null && Number.isFinite(v)).length)"
    )
    assert len(set(lengths)) == 1 and 0 < lengths[0] <= 1000, lengths
    labels = page.evaluate("() => window.driftDashboard.charts.run.series.map(s => s.label)")
    assert labels[1:] == [
        "raw drift (min)",
        "raw drift (max)",
        "BM-denoised (approx.)",
        "compensated (min)",
        "compensated (max)",
        "−2σ",
        "+2σ",
    ], labels
    assert "min/max envelope" in page.text_content("#run-plot-note")
    assert page.eval_on_selector("#run-chart canvas", INK_JS) > 2000
    page.locator("#run-chart").scroll_into_view_if_needed()
    shot(page, "09-long-run-envelope")

    # 10. tablet: one column, nothing wider than the screen
    page.set_viewport_size({"width": 820, "height": 1180})
    page.wait_for_timeout(300)  # the charts follow the resize (debounced 150 ms)
    overflow = page.evaluate(
        "() => document.documentElement.scrollWidth - document.documentElement.clientWidth"
    )
    assert overflow <= 0, f"the page is {overflow} px wider than a tablet screen"
    chart_width = page.evaluate("() => window.driftDashboard.charts.run.width")
    assert chart_width <= 820
    page.evaluate("() => window.scrollTo(0, 0)")
    shot(page, "10-tablet")


def test_wrong_token_shows_the_problem(page, server: Server, shot) -> None:
    connect(page, server, "not-a-valid-token")
    error = page.locator("#error")
    error.wait_for(state="visible")
    text = error.text_content()
    assert "401 Unauthorized" in text and "unknown or revoked token" in text
    assert "Not connected" in page.text_content("#whoami")
    assert page.locator("#device-list button.device").count() == 0
    shot(page, "11-wrong-token")


def test_read_only_key_sees_no_write_controls(page, server: Server, shot) -> None:
    token = server.create_key("viewer", "read")
    connect(page, server, token)
    page.wait_for_selector(f"#device-list button[data-serial='{SERIAL}']")
    # keyboard only: prefix field → Search → the first device (ABC-1) → the next (SIM-0001)
    page.focus("#device-q")
    for _ in range(3):
        page.keyboard.press("Tab")
    assert page.evaluate("() => document.activeElement.dataset.serial") == "SIM-0001"
    page.keyboard.press("Enter")
    page.wait_for_selector("#models-table tbody tr[data-version]")
    assert page.text_content("#device-serial") == SERIAL
    assert page.locator("#train-form").is_hidden()
    assert "models:write" in page.text_content("#train-denied")
    assert page.locator("#models-table button.activate").count() == 0
    page.wait_for_function(
        "() => document.querySelector('#run-plot-note').textContent.includes('stream')"
    )
    assert page.evaluate("() => window.driftDashboard.charts.run.data.length") == 2  # raw only
    # a stream with this key is refused by the service, and the page says so
    page.get_by_role("button", name="Start").click()
    page.locator("#error").wait_for(state="visible")
    assert "403" in page.text_content("#error") and "stream" in page.text_content("#error")
    shot(page, "12-read-only-key")


def test_page_files_are_open_and_helpers_answer(server: Server) -> None:
    """No browser needed: the page and its files need no token, nothing outside static/ is
    served, and the two read-only endpoints the page uses answer."""
    import httpx

    page = httpx.get(server.url + "/dashboard")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert "default-src 'self'" in page.headers["content-security-policy"]
    for path in ("app.js", "style.css", "vendor/uplot/uPlot.iife.min.js", "vendor/uplot/LICENSE"):
        assert httpx.get(f"{server.url}/dashboard/static/{path}").status_code == 200, path
    for path in ("../app.py", "%2e%2e/app.py", "..%2fapp.py", "nope.js"):
        assert httpx.get(f"{server.url}/dashboard/static/{path}").status_code == 404, path
    assert httpx.get(server.url + "/v1/whoami").status_code == 401
    me = server.get("/v1/whoami").json()
    assert me["name"] == "admin-token" and "admin" in me["scopes"]
    curves = server.get(f"/v1/devices/{SERIAL}/models/1/sigma-curve").json()
    x = curves["axes"]["x"]
    assert x["choice"] == "paper" and x["features"] == ["t"]
    assert x["searched"] and len(x["sigma"]) == len(x["rms_mg"]) > 3
    params = server.get(f"/v1/devices/{SERIAL}/models/1").json()["params"]
    assert x["sigma_chosen"] == pytest.approx(params["sigma_per_axis"]["x"])
    assert server.get(f"/v1/devices/{SERIAL}/models/99/sigma-curve").status_code == 404


def test_the_api_docs_render_without_internet(page, server: Server, shot):
    """/docs is Swagger UI from the app's own copy: it renders the OpenAPI document with
    no request leaving this origin."""
    outside: list[str] = []
    page.on(
        "request",
        lambda req: outside.append(req.url) if not req.url.startswith(server.url) else None,
    )
    page.goto(server.url + "/docs")
    title = page.wait_for_selector(".swagger-ui .info .title")
    assert "driftcomp" in title.text_content()
    page.wait_for_selector(".swagger-ui .opblock-tag")  # the operations, by tag
    assert not [u for u in outside if not u.startswith("data:")], outside
    shot(page, "10-api-docs")
