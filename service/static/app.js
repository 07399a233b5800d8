/* driftcomp dashboard — vanilla JS, no build step. Talks only to this origin:
 * the service's HTTP API (docs/api.md; Bearer token) and its WebSocket stream
 * (token inside the start message, since browsers cannot set headers on a WebSocket).
 * Charts: uPlot (vendored, global `uPlot`); the reductions bar chart is drawn on a canvas.
 * Everything user-provided is put into the DOM with textContent (never innerHTML).
 */
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  const TOKEN_KEY = "driftcomp.token";
  const DEVICE_PAGE = 20;
  const RUN_PAGE = 100;
  const MAX_POINTS = 2000;
  const LIVE_WINDOW = 3000;
  const COLORS = {
    raw: "#8a94a3", denoised: "#d9822b", comp: "#1f5fbf", band: "#7fa3dc", chosen: "#c0392b",
    max: "#6c8ebf", mean: "#d9822b", std: "#2e9e5b",
  };

  /** Everything the page knows; exposed as window.driftDashboard for tests and debugging. */
  const state = {
    token: null,
    me: null,
    devices: { q: "", cursors: [null], page: 0, next: null, items: [] },
    serial: null,
    device: null,
    runs: [],
    runsNext: null,
    run: null,
    models: [],
    evalVersion: null,
    job: null,
    charts: { run: null, sigma: null, live: null },
    streamHosts: {}, // where streams go besides this page's port (findStreamHosts)
    runPlot: null,
    live: null,
  };
  window.driftDashboard = state;

  // ------------------------------------------------------------------ helpers

  /** h("td", {class: "num"}, "1.0") — an element with attributes and text/element children. */
  function h(tag, attrs, ...children) {
    const el = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (v === null || v === undefined || v === false) continue;
      if (k === "class") el.className = v;
      else if (k === "dataset") Object.assign(el.dataset, v);
      else if (k.startsWith("on")) el.addEventListener(k.slice(2), v);
      else el.setAttribute(k, v === true ? "" : String(v));
    }
    for (const c of children.flat()) {
      if (c === null || c === undefined || c === false) continue;
      el.append(c instanceof Node ? c : document.createTextNode(String(c)));
    }
    return el;
  }

  function fmt(v, digits = 3) {
    return v === null || v === undefined || !Number.isFinite(v) ? "—" : v.toFixed(digits);
  }

  /** σ for display: one number, or one per feature ([s, °C]) as "a, b". */
  function fmtSig(v, digits = 4) {
    if (Array.isArray(v)) return v.map((x) => fmtSig(x, digits)).join(", ");
    return v === null || v === undefined || !Number.isFinite(v) ? "—" : Number(v.toPrecision(digits)).toString();
  }

  function fmtTime(iso) {
    if (!iso) return "—";
    const d = new Date(iso);
    return Number.isNaN(d.getTime()) ? iso : d.toISOString().slice(0, 16).replace("T", " ") + " UTC";
  }

  /** mg per unit of a run (the API's units), to put a run's reference into mg. */
  function mgPerUnit(unit, lsbPerG) {
    if (unit === "g") return 1000;
    if (unit === "m/s2") return 1000 / 9.80665;
    if (unit === "lsb") return 1000 / lsbPerG;
    return 1;
  }

  function scopeAllows(scope) {
    const s = state.me ? state.me.effective_scopes || state.me.scopes || [] : [];
    return s.includes(scope) || s.includes("admin");
  }

  function activeModel() {
    return state.models.find((m) => m.active) || null;
  }

  // ------------------------------------------------------------------ API

  class ApiError extends Error {
    constructor(status, title, detail, body) {
      super(`${status} ${title}: ${detail}`);
      this.status = status;
      this.title = title;
      this.detail = detail;
      this.body = body;
    }
  }

  /** fetch with the bearer token; returns {status, data}; problem+json → ApiError. */
  async function apiRaw(path, { method = "GET", body, query } = {}) {
    let url = path;
    if (query) {
      const qs = new URLSearchParams();
      for (const [k, v] of Object.entries(query)) if (v !== null && v !== undefined && v !== "") qs.set(k, v);
      const s = qs.toString();
      if (s) url += "?" + s;
    }
    const headers = { Accept: "application/json" };
    if (state.token) headers.Authorization = "Bearer " + state.token;
    if (body !== undefined) headers["Content-Type"] = "application/json";
    let res;
    try {
      res = await fetch(url, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
    } catch (e) {
      throw new ApiError(0, "Network error", `could not reach the service (${e.message})`);
    }
    let data = null;
    const text = await res.text();
    if (text) {
      try { data = JSON.parse(text); } catch (_e) { data = { detail: text }; }
    }
    if (!res.ok) {
      const title = (data && data.title) || res.statusText || "Error";
      let detail = (data && data.detail) || "";
      if (data && Array.isArray(data.errors) && data.errors.length) {
        detail += " (" + data.errors.map((e) => `${(e.loc || []).join(".")}: ${e.msg}`).join("; ") + ")";
      }
      throw new ApiError(res.status, title, detail, data);
    }
    return { status: res.status, data };
  }

  async function api(path, opts) {
    return (await apiRaw(path, opts)).data;
  }

  const enc = encodeURIComponent;
  const devPath = (serial) => `/v1/devices/${enc(serial)}`;

  // ------------------------------------------------------------------ messages

  function showError(err, context) {
    const box = $("error");
    let title, detail;
    if (err instanceof ApiError) {
      title = err.status ? `${err.status} ${err.title}` : err.title;
      detail = err.detail || "";
      if (err.status === 401) detail += " — check the API token and press Connect.";
      else if (err.status === 403) detail += " — this key is not allowed to do that (scope or serial pattern).";
    } else {
      title = "Error";
      detail = err && err.message ? err.message : String(err);
    }
    $("error-title").textContent = (context ? context + ": " : "") + title;
    $("error-detail").textContent = detail;
    box.hidden = false;
  }

  function clearError() {
    $("error").hidden = true;
  }

  // ------------------------------------------------------------------ token / whoami

  async function connect(token) {
    state.token = token || null;
    clearError();
    stopLive();
    if (!state.token) {
      state.me = null;
      $("whoami").textContent = "Not connected. Enter a token.";
      renderDevices([]);
      return;
    }
    try {
      state.me = await api("/v1/whoami");
    } catch (e) {
      state.me = null;
      $("whoami").textContent = "Not connected.";
      renderDevices([]);
      $("device-panel").hidden = true;
      $("placeholder").hidden = false;
      showError(e, "Sign-in failed");
      return;
    }
    sessionStorage.setItem(TOKEN_KEY, state.token);
    const w = $("whoami");
    w.textContent = "";
    w.append(
      "Connected as ", h("strong", {}, state.me.name),
      state.me.serial_pattern ? ` (devices ${state.me.serial_pattern})` : "",
      " · scopes:",
      ...state.me.scopes.map((s) => h("span", { class: "scope" }, s)),
    );
    state.devices.cursors = [null];
    state.devices.page = 0;
    await loadDevices();
    if (state.serial) await selectDevice(state.serial);
  }

  // ------------------------------------------------------------------ devices

  async function loadDevices() {
    const d = state.devices;
    try {
      // The API has a server-side serial-prefix search (`q`), so the list is never filtered here.
      const page = await api("/v1/devices", { query: { limit: DEVICE_PAGE, cursor: d.cursors[d.page], q: d.q } });
      d.items = page.items;
      d.next = page.next_cursor;
      renderDevices(page.items);
    } catch (e) {
      showError(e, "Devices");
    }
  }

  function renderDevices(items) {
    const ul = $("device-list");
    ul.textContent = "";
    const d = state.devices;
    if (!items.length) {
      ul.append(h("li", { class: "muted" }, state.me ? (d.q ? `No device starts with “${d.q}”.` : "No devices yet.") : ""));
    }
    for (const dev of items) {
      const meta = `${dev.n_runs} run${dev.n_runs === 1 ? "" : "s"} · ` +
        (dev.active_version ? `active v${dev.active_version}` : "no active model") +
        ` · last upload ${fmtTime(dev.last_upload_at)}`;
      ul.append(h("li", {},
        h("button", {
          type: "button", class: "device", "aria-current": dev.serial === state.serial ? "true" : "false",
          dataset: { serial: dev.serial }, onclick: () => selectDevice(dev.serial),
        }, h("span", { class: "serial" }, dev.serial), h("span", { class: "meta" }, meta)),
      ));
    }
    $("dev-prev").disabled = d.page === 0;
    $("dev-next").disabled = !d.next;
    $("dev-page").textContent = state.me ? `page ${d.page + 1}` : "";
  }

  async function selectDevice(serial) {
    clearError();
    if (state.serial !== serial) stopLive();
    state.serial = serial;
    for (const b of document.querySelectorAll("#device-list button.device")) {
      b.setAttribute("aria-current", b.dataset.serial === serial ? "true" : "false");
    }
    $("placeholder").hidden = true;
    $("device-panel").hidden = false;
    $("device-serial").textContent = serial;
    try {
      state.device = await api(devPath(serial));
    } catch (e) {
      showError(e, `Device ${serial}`);
      return;
    }
    renderDeviceSummary();
    await Promise.all([loadRuns(true), loadModels()]);
    renderTrainControls();
    const active = activeModel();
    const liveAxis = $("live-axis");
    const axes = active ? active.axes : ["x"];
    liveAxis.textContent = "";
    for (const a of axes) liveAxis.append(h("option", { value: a }, a));
    if (active) showEvaluation(active.version);
    else $("eval-panel").hidden = true;
    if (state.runs.length && (!state.run || state.run.serial !== serial)) plotRun(state.runs[0]);
  }

  function renderDeviceSummary() {
    const d = state.device;
    $("device-summary").textContent =
      `${d.n_runs} runs · ${d.n_models} model versions · ` +
      (d.active_version ? `active version ${d.active_version}` : "no active version") +
      ` · first seen ${fmtTime(d.created_at)} · last upload ${fmtTime(d.last_upload_at)}`;
  }

  async function refreshDevice() {
    try {
      state.device = await api(devPath(state.serial));
      renderDeviceSummary();
    } catch (e) {
      showError(e, "Device");
    }
    loadDevices();
  }

  // ------------------------------------------------------------------ runs

  async function loadRuns(reset) {
    if (reset) { state.runs = []; state.runsNext = null; }
    try {
      const page = await api(`${devPath(state.serial)}/runs`, { query: { limit: RUN_PAGE, cursor: state.runsNext } });
      state.runs = state.runs.concat(page.items);
      state.runsNext = page.next_cursor;
    } catch (e) {
      showError(e, "Runs");
    }
    renderRuns();
  }

  function renderRuns() {
    const tb = $("runs-table").tBodies[0];
    tb.textContent = "";
    for (const r of state.runs) {
      const stats = r.axes.map((a) => {
        const s = r.stats[a];
        return h("div", {}, h("code", {}, a), `: ${fmt(s.mean_mg)} / ${fmt(s.std_mg)} / ${fmt(s.max_abs_mg)}`);
      });
      const name = r.label || r.id;
      tb.append(h("tr", { dataset: { run: r.id }, class: state.run && state.run.id === r.id ? "selected" : "" },
        h("td", {}, name, r.label ? h("span", { class: "desc", title: r.id }, `id ${r.id.slice(0, 8)}…`) : null),
        h("td", {}, fmtTime(r.recorded_at || r.created_at)),
        h("td", { class: "num" }, r.n_samples),
        h("td", { class: "num" }, fmt(r.duration_s, 1)),
        h("td", {}, r.axes.join(", "), r.has_temperature ? " + T" : ""),
        h("td", {}, stats),
        h("td", {}, h("button", {
          type: "button", class: "secondary plot-run", "aria-label": `Plot run ${name}`,
          onclick: () => plotRun(r),
        }, "Plot")),
      ));
    }
    $("runs-more").hidden = !state.runsNext;
  }

  async function plotRun(run, axis) {
    state.run = run;
    axis = axis && run.axes.includes(axis) ? axis : run.axes[0];
    for (const tr of $("runs-table").tBodies[0].rows) tr.classList.toggle("selected", tr.dataset.run === run.id);
    $("run-plot-box").hidden = false;
    $("run-plot-name").textContent = run.label || run.id;
    const sel = $("run-axis");
    sel.textContent = "";
    for (const a of run.axes) sel.append(h("option", { value: a, selected: a === axis }, a));
    const note = $("run-plot-note");
    note.textContent = "Loading…";
    const serial = state.serial;
    let s;
    try {
      s = await api(`${devPath(serial)}/runs/${enc(run.id)}/samples`, { query: { axis, max_points: MAX_POINTS } });
    } catch (e) {
      note.textContent = "";
      showError(e, "Samples");
      return;
    }
    if (state.serial !== serial || state.run !== run) return;
    const ref = (run.reference[axis] || 0) * mgPerUnit(run.unit, run.lsb_per_g);
    const t = s.t_s;
    const down = s.downsampled;
    // What is sent to /compensate: the samples themselves, or the envelope's bucket midpoints.
    const x = down ? s.min.map((lo, i) => (lo + s.max[i]) / 2) : s.values;
    const notes = [];
    notes.push(down
      ? `${s.n_samples} samples drawn as a min/max envelope of ${t.length} buckets (${s.bucket_size} samples each).`
      : `All ${s.n_samples} samples.`);
    notes.push(`Drift = measured − reference (${fmt(ref)} mg).`);

    let comp = null, den = null;
    const model = activeModel();
    if (!model) {
      notes.push("No active model version: only the raw drift is drawn.");
    } else if (!scopeAllows("stream")) {
      notes.push("This key lacks the scope 'stream': compensated and denoised series are not available.");
    } else if (!model.axes.includes(axis)) {
      notes.push(`The active model (v${model.version}) has no axis ${axis}.`);
    } else {
      // versions trained before there was an error model have none (and answer 409)
      const hasSigma = !!(model.params.uncertainty_per_axis && model.params.uncertainty_per_axis[axis]);
      const body = (denoise) => ({
        t_s: t, unit: "mg", axes: { [axis]: x }, reference: { [axis]: ref }, denoise,
        anchor_s: model.params && model.params.anchor_s ? model.params.anchor_s : null,
        uncertainty: denoise === "off" && hasSigma,
      });
      try {
        const [off, batch] = await Promise.all([
          api(`${devPath(serial)}/compensate`, { method: "POST", body: body("off") }),
          api(`${devPath(serial)}/compensate`, { method: "POST", body: body("batch") }),
        ]);
        const sig = off.uncertainty ? off.uncertainty[axis] : null;
        const xo = off.axes[axis], xb = batch.axes[axis];
        // compensate(off) = x − ĝ(t) − offset, pointwise; (batch − off) = D(x) − x, where D is the
        // BM wavelet-packet denoise with the model's frozen threshold. So:
        //   compensated drift = off − reference;   denoised drift = (x − reference) + (batch − off).
        const g = x.map((v, i) => v - xo[i]); // the model's drift estimate (incl. offset) at t
        if (down) {
          comp = { lo: s.min.map((v, i) => v - g[i] - ref), hi: s.max.map((v, i) => v - g[i] - ref) };
        } else {
          comp = xo.map((v) => v - ref);
        }
        if (sig) {
          // ±2σ of the drift the compensated output still holds (the error of a 60 s mean)
          const lo = down ? comp.lo : comp, hi = down ? comp.hi : comp;
          comp.band = { lo: lo.map((v, i) => v - 2 * sig[i]), hi: hi.map((v, i) => v + 2 * sig[i]) };
          notes.push("The band is ±2σ of the drift the compensated output still holds (the version's error model: the error of a 60 s mean).");
        }
        den = x.map((v, i) => v - ref + (xb[i] - xo[i]));
        notes.push(`Compensated by active version v${off.model_version} via POST /compensate` +
          (down ? " (envelope minus the model's drift at each bucket's first time; for the plot only)." : "."));
        notes.push("BM-denoised: /compensate with denoise \"batch\" (the model's frozen threshold) plus the model's drift estimate" +
          (down ? ", computed on the bucket midpoints — approximate." : "."));
      } catch (e) {
        notes.push(`Compensation unavailable: ${e.message}`);
      }
    }
    if (state.serial !== serial || state.run !== run) return; // another run was chosen meanwhile
    note.textContent = notes.join(" ");
    drawRunChart(t, s, ref, den, comp);
  }

  function drawRunChart(t, s, ref, den, comp) {
    const down = s.downsampled;
    const data = [t];
    const series = [{ label: "t (s)" }];
    const bands = [];
    const num = (v) => (v === null ? "—" : v.toFixed(3) + " mg");
    if (down) {
      data.push(s.min.map((v) => v - ref), s.max.map((v) => v - ref));
      series.push({ label: "raw drift (min)", stroke: COLORS.raw, value: (u, v) => num(v) },
        { label: "raw drift (max)", stroke: COLORS.raw, value: (u, v) => num(v) });
      bands.push({ series: [2, 1], fill: "rgba(138,148,163,0.25)" });
    } else {
      data.push(s.values.map((v) => v - ref));
      series.push({ label: "raw drift", stroke: COLORS.raw, value: (u, v) => num(v) });
    }
    if (den) {
      data.push(den);
      series.push({ label: down ? "BM-denoised (approx.)" : "BM-denoised", stroke: COLORS.denoised, width: 2, value: (u, v) => num(v) });
    }
    if (comp) {
      if (down) {
        const i = data.length;
        data.push(comp.lo, comp.hi);
        series.push({ label: "compensated (min)", stroke: COLORS.comp, value: (u, v) => num(v) },
          { label: "compensated (max)", stroke: COLORS.comp, value: (u, v) => num(v) });
        bands.push({ series: [i + 1, i], fill: "rgba(31,95,191,0.2)" });
      } else {
        data.push(comp);
        series.push({ label: "compensated", stroke: COLORS.comp, width: 1.5, value: (u, v) => num(v) });
      }
      if (comp.band) {
        const i = data.length;
        data.push(comp.band.lo, comp.band.hi);
        series.push({ label: "−2σ", stroke: COLORS.band, dash: [4, 4], value: (u, v) => num(v) },
          { label: "+2σ", stroke: COLORS.band, dash: [4, 4], value: (u, v) => num(v) });
        bands.push({ series: [i + 1, i], fill: "rgba(31,95,191,0.10)" });
      }
    }
    const box = $("run-chart");
    if (state.charts.run) state.charts.run.destroy();
    box.textContent = "";
    const opts = {
      width: chartWidth(box), height: 320,
      scales: { x: { time: false } },
      axes: [{ label: "t (s since power-on)" }, { label: "drift (mg)", size: 60 }],
      series, bands,
      cursor: { drag: { x: true, y: false, setScale: true } },
    };
    state.charts.run = new uPlot(opts, data, box);
    state.runPlot = { t, nSeries: series.length - 1 };
  }

  function chartWidth(box) {
    return Math.max(280, Math.floor(box.getBoundingClientRect().width || box.parentElement.clientWidth || 600));
  }

  // ------------------------------------------------------------------ models

  async function loadModels() {
    try {
      const page = await api(`${devPath(state.serial)}/models`, { query: { limit: 50 } });
      state.models = page.items;
    } catch (e) {
      state.models = [];
      showError(e, "Models");
    }
    renderModels();
  }

  function paramsSummary(p) {
    const keys = ["method", "wavelet", "level", "level_used", "alpha", "mode", "best_basis", "threshold", "sigma", "features", "anchor_s"];
    return keys.filter((k) => k in p).map((k) => `${k}=${Array.isArray(p[k]) ? p[k].join("+") : p[k]}`).join(", ");
  }

  function renderModels() {
    const tb = $("models-table").tBodies[0];
    tb.textContent = "";
    const canWrite = scopeAllows("models:write");
    if (!state.models.length) {
      tb.append(h("tr", {}, h("td", { colspan: 7, class: "muted" }, "No model versions yet.")));
    }
    for (const m of state.models) {
      const sig = m.params.sigma_per_axis || {};
      const choice = m.params.choice_per_axis || {};
      const held = m.gate && m.gate.passed === false;
      tb.append(h("tr", { dataset: { version: m.version }, class: state.evalVersion === m.version ? "selected" : "" },
        h("th", { scope: "row" }, `v${m.version} `, m.active ? h("span", { class: "badge active" }, "active") : null,
          held ? h("span", { class: "badge held", title: m.gate.reason }, "held back") : null),
        h("td", {}, h("span", { class: "badge" }, m.status)),
        h("td", { class: "models-per-axis" }, Object.keys(sig).length ? Object.keys(sig).map((a) => h("div", {}, h("code", {}, a),
          ` ${LABELS[choice[a]] || choice[a] || "paper"}`, sig[a] != null ? h("span", { class: "desc" }, `σ ${fmtSig(sig[a])}`) : null)) : "—"),
        h("td", { class: "params" }, paramsSummary(m.params)),
        h("td", { title: m.training_runs.map((r) => r.id).join(", ") },
          `${m.training_runs.length} run${m.training_runs.length === 1 ? "" : "s"}`,
          m.validation_run_id ? h("span", { class: "desc" }, `validation ${m.validation_run_id}`) : null),
        h("td", {}, fmtTime(m.created_at)),
        h("td", { class: "actions" },
          h("button", {
            type: "button", class: "secondary show-eval", "aria-label": `Show the evaluation of version ${m.version}`,
            onclick: () => showEvaluation(m.version),
          }, "Evaluation"),
          canWrite && !m.active ? h("button", {
            type: "button", class: "activate", "aria-label": `Activate version ${m.version}`,
            onclick: () => activate(m.version, held ? m.gate.reason : null),
          }, held ? "Activate anyway" : "Activate") : null,
        ),
      ));
    }
  }

  function renderTrainControls() {
    const can = scopeAllows("models:write");
    $("train-form").hidden = !can;
    const denied = $("train-denied");
    denied.hidden = can;
    denied.textContent = can ? "" : "This key has no 'models:write' scope: it can look at versions but not train or activate them.";
  }

  async function activate(version, heldBecause) {
    clearError();
    if (heldBecause && !window.confirm(`Version ${version} was held back by the quality gate (${heldBecause}). Activate it anyway?`)) return;
    try {
      await api(`${devPath(state.serial)}/models/${version}/activate`, { method: "POST", query: heldBecause ? { force: "true" } : undefined });
    } catch (e) {
      showError(e, `Activate v${version}`);
      return;
    }
    $("job-status").textContent = `Version ${version} is now active.`;
    await loadModels();
    await refreshDevice();
    if (state.run) plotRun(state.run, $("run-axis").value);
  }

  async function train(ev) {
    ev.preventDefault();
    clearError();
    const params = {};
    const anchor = $("train-anchor").value.trim();
    if (anchor) params.anchor_s = Number(anchor);
    const body = { activate: $("train-activate").checked, params };
    const btn = $("train");
    const status = $("job-status");
    const serial = state.serial;
    btn.disabled = true;
    status.textContent = "Submitting…";
    try {
      const { status: code, data } = await apiRaw(`${devPath(serial)}/models`, { method: "POST", body });
      let job = code === 201 ? null : data.job;
      let version = code === 201 ? data.version : null;
      const bar = $("job-progress");
      while (job && job.status !== "succeeded" && job.status !== "failed") {
        const p = job.progress;
        status.textContent = `Job ${job.id.slice(0, 8)}: ${job.status}` + (p ? ` — ${p.stage}, ${Math.round(100 * p.fraction)} %` : "…");
        bar.hidden = !p;
        if (p) bar.value = p.fraction;
        await new Promise((r) => setTimeout(r, 500));
        job = await api(`/v1/jobs/${enc(job.id)}`);
        state.job = job;
      }
      bar.hidden = true;
      if (job && job.status === "failed") {
        status.textContent = `Job ${job.id.slice(0, 8)} failed.`;
        showError(new ApiError(0, "Training failed", job.error || "no reason given"));
        return;
      }
      if (job) version = job.model_version;
      const gate = job ? job.gate : data.gate;
      if (gate && gate.passed === false) status.textContent = `Version ${version} is ready but held back: ${gate.reason}`;
      else status.textContent = `Version ${version} is ready` + (body.activate ? " and active." : " (not activated).");
      if (state.serial === serial) {
        await loadModels();
        await refreshDevice();
        showEvaluation(version);
      }
    } catch (e) {
      status.textContent = "";
      showError(e, "Training");
    } finally {
      btn.disabled = false;
    }
  }

  // ------------------------------------------------------------------ evaluation

  function showEvaluation(version) {
    const m = state.models.find((x) => x.version === version);
    if (!m) return;
    state.evalVersion = version;
    for (const tr of $("models-table").tBodies[0].rows) tr.classList.toggle("selected", Number(tr.dataset.version) === version);
    $("eval-panel").hidden = false;
    $("eval-version").textContent = `v${version}`;
    const axes = Object.keys((m.metrics && m.metrics.axes) || {});
    for (const id of ["eval-axis", "sigma-axis"]) {
      const sel = $(id);
      const prev = sel.value;
      sel.textContent = "";
      for (const a of axes) sel.append(h("option", { value: a, selected: a === prev }, a));
    }
    fillEvalViews();
    renderEvaluation();
    renderWhy();
    loadSigmaCurve();
  }

  function evalEntry() {
    const m = state.models.find((x) => x.version === state.evalVersion);
    const axis = $("eval-axis").value;
    return { m, axis, entry: m && m.metrics && m.metrics.axes ? m.metrics.axes[axis] : null };
  }

  /** A run's label (and short id) for an id the evaluation names, when the run is loaded. */
  function runName(id) {
    const r = state.runs.find((x) => x.id === id);
    return r && r.label ? `${r.label} (${id.slice(0, 8)}…)` : id;
  }

  function fillEvalViews() {
    const { entry } = evalEntry();
    const sel = $("eval-view");
    const prev = sel.value;
    sel.textContent = "";
    if (entry && entry.loro) {
      sel.append(h("option", { value: "median" }, `leave-one-run-out: median of ${entry.loro.folds.length} folds`));
      entry.loro.folds.forEach((f, i) => sel.append(h("option", { value: `fold:${i}` }, `fold ${i + 1}: validated on ${runName(f.validation_run)}`)));
    }
    if (entry && entry.validation) sel.append(h("option", { value: "validation" }, `validation run ${runName(entry.validation.validation_run)}`));
    if ([...sel.options].some((o) => o.value === prev)) sel.value = prev;
  }

  /** {rows, meta, notes} of the chosen axis and view. */
  function evalTable() {
    const { m, axis, entry } = evalEntry();
    const view = $("eval-view").value;
    // the axis's own notes: why candidates were left out of its ladder
    const notes = [...((entry && entry.notes) || [])];
    if (!entry) return { rows: [], meta: "No evaluation stored for this axis.", notes };
    if (view === "median" && entry.loro) {
      return {
        rows: entry.loro.median,
        meta: `Axis ${axis}. Median over ${entry.loro.folds.length} leave-one-run-out folds (each run validated once, trained on the others).`,
        notes,
        caption: `Axis ${axis}, leave-one-run-out median`,
      };
    }
    let table = null;
    if (view && view.startsWith("fold:") && entry.loro) table = entry.loro.folds[Number(view.slice(5))];
    if (view === "validation") table = entry.validation;
    if (!table) return { rows: [], meta: "Leave-one-run-out needs at least 2 runs; no validation run given.", notes };
    return {
      rows: table.rows,
      meta: `Axis ${axis}. Validated on ${runName(table.validation_run)} (${table.n_samples} samples, ${fmt(table.duration_s, 0)} s), ` +
        `trained on ${table.training_runs.length} run(s). ` +
        (table.anchor_s == null ? "No anchor window." : `Anchor window W = ${fmt(table.anchor_s, 1)} s.`),
      notes: notes.concat(table.notes || []),
      caption: `Axis ${axis}, validation on ${runName(table.validation_run)}`,
    };
  }

  const LABELS = {
    raw: "raw", wp_denoised: "WP denoised only", grnn_only: "GRNN only", least_squares: "least squares (deg. 3)",
    paper: "paper (BM-WP + GRNN)", paper_no_output_denoise: "paper, no output denoise",
    identity: "identity (none)", constant: "constant offset", offset_only_anchor: "offset-only anchor",
    anchored_constant: "own offset + mean departure", anchored: "anchored GRNN on t (run-relative)", anchored_shape: "anchored GRNN on t (less its window mean)",
    linear_temperature: "line in T (PX4 form)", quadratic_temperature: "quadratic in T (PX4 form)",
    cubic_temperature: "cubic in T (PX4)", anchored_linear_temperature: "line in T + own offset",
    anchored_quadratic_temperature: "quadratic in T + own offset",
    anchored_cubic_temperature: "cubic in T + own offset (ArduPilot)",
    temperature_only: "GRNN on T", temperature: "GRNN on (t, T)", auto: "auto (nested choice)",
  };
  const METRIC_COLS = [
    ["max_abs", 3], ["mean", 3], ["std", 3], ["rms", 3], ["std_reduction_pct", 1], ["rms_reduction_pct", 1],
  ];

  function renderEvaluation() {
    const { rows, meta, notes, caption } = evalTable();
    $("eval-meta").textContent = meta;
    $("eval-caption").textContent = caption || "";
    const tb = $("eval-table").tBodies[0];
    tb.textContent = "";
    for (const r of rows) {
      const adev = r.allan_adev_mg || {};
      tb.append(h("tr", { dataset: { row: r.name }, class: r.name === "auto" ? "row-paper" : "" },
        h("th", { scope: "row", title: r.description || "" }, LABELS[r.name] || r.name,
          h("span", { class: "desc" }, r.name + (r.choice ? ` → ${r.choice}` : "") + (r.sigma ? ` · σ ${fmtSig(r.sigma)}` : ""))),
        ...METRIC_COLS.map(([k, d]) => h("td", { class: "num", dataset: { key: k, value: r[k] ?? "" } }, fmt(r[k], d))),
        ...["1", "10", "100"].map((tau) => h("td", { class: "num", dataset: { key: `adev_${tau}` } }, fmt(adev[tau], 3))),
      ));
    }
    const ul = $("eval-notes");
    ul.textContent = "";
    for (const n of notes) ul.append(h("li", {}, n));
    drawBars($("eval-bars"), rows);
  }

  /** A GRNN rung's σ search: how many σ it scored, by which rule σ (`sigma`) was taken,
   *  and the mean fold error at the flat end (the grid's last, largest σ) against the
   *  error at the σ taken. */
  function sigmaPath(path, sigma) {
    if (!path || !path.sigma || !path.sigma.length) return "—";
    const n = path.sigma.length, errs = path.rms_mg || [];
    const taken = path.sigma.findIndex((v) => JSON.stringify(v) === JSON.stringify(sigma));
    const flat = errs.length ? errs[errs.length - 1] : null;
    return `${path.rule === "min" ? "lowest error" : "one SE"} of ${n} σ; flat ${fmt(flat, 3)} → ${fmt(taken >= 0 ? errs[taken] : null, 3)} mg`;
  }

  /** The "why this model" panel: the choice served on the axis, every candidate's
   *  cross-validated errors, the choice of each fold and the quality gate. */
  function renderWhy() {
    const { entry, axis } = evalEntry();
    const box = $("why");
    box.textContent = "";
    if (!entry || !entry.served) { box.append(h("p", { class: "note" }, "No choice stored for this axis.")); return; }
    const s = entry.served;
    box.append(h("p", { id: "why-choice" }, `Axis ${axis} serves `, h("strong", {}, LABELS[s.choice] || s.choice),
      s.sigma != null ? ` (σ ${fmtSig(s.sigma)})` : "", ` — ${s.reason}.`));
    if (entry.gate) {
      box.append(h("p", { class: entry.gate.passed ? "note" : "note held" },
        `Quality gate: ${entry.gate.passed ? "passed" : "held back"} — ${entry.gate.reason}.`));
    }
    const rows = s.candidates || {};
    if (Object.keys(rows).length) {
      const table = h("table", { id: "why-table", class: "eval" },
        h("caption", {}, `Candidates on axis ${axis}, simplest first: cross-validated error on the training runs ` +
          `(geometric mean over folds, mg); one standard error of the best: ${fmt(100 * Math.expm1(s.standard_error_log), 1)} %`),
        h("thead", {}, h("tr", {},
          h("th", { scope: "col" }, "Candidate"), h("th", { scope: "col", class: "num" }, "error"),
          h("th", { scope: "col", class: "num" }, "excess over best %"),
          h("th", { scope: "col" }, "within 1 SE"), h("th", { scope: "col" }, "σ"),
          h("th", { scope: "col" }, "σ path"))),
        h("tbody", {}, ...Object.entries(rows).map(([name, r]) => h("tr", { dataset: { candidate: name }, class: name === s.choice ? "row-paper" : "" },
          h("th", { scope: "row", title: name }, LABELS[name] || name),
          h("td", { class: "num" }, fmt(r.geometric_mean_error_mg, 3)),
          h("td", { class: "num" }, fmt(100 * Math.expm1(r.excess_over_best_log), 1)),
          h("td", {}, r.within_one_se ? "yes" : "no"),
          h("td", {}, r.sigma == null ? "—" : fmtSig(r.sigma)),
          h("td", { class: "path" }, sigmaPath(r.sigma_path, r.sigma))))));
      box.append(h("div", { class: "table-wrap" }, table));
      const form = (rows[s.choice] || {}).anchored_form;
      if (form) box.append(h("p", { id: "why-form", class: "note" }, `Anchored form: ${form}.`));
    }
    if (entry.loro && entry.loro.choices) {
      box.append(h("p", { class: "note" }, "Chosen inside each leave-one-run-out fold, on that fold's training runs alone: " +
        entry.loro.choices.map((c) => `${runName(c.fold)} → ${LABELS[c.choice] || c.choice}`).join("; ") + "."));
    }
    // why candidates were left out of this axis's ladder (no anchor window, too little
    // temperature, the degree the runs support, …)
    const notes = entry.notes || [];
    if (notes.length) {
      box.append(h("ul", { id: "why-notes", class: "notes" }, ...notes.map((n) => h("li", {}, n))));
    }
  }

  /** Grouped horizontal bars: per method, the max / mean / std reductions (%) against raw. */
  function drawBars(canvas, rows) {
    const keys = [["rms_reduction_pct", "RMS", COLORS.max], ["mean_reduction_pct", "mean", COLORS.mean], ["std_reduction_pct", "std", COLORS.std]];
    const bh = 9, gap = 10, top = 26, bottom = 24;
    const left = Math.min(200, Math.max(120, canvas.parentElement.clientWidth * 0.22));
    const width = Math.max(300, canvas.parentElement.clientWidth - 4);
    const height = top + bottom + rows.length * (keys.length * bh + gap);
    const dpr = window.devicePixelRatio || 1;
    canvas.width = Math.round(width * dpr);
    canvas.height = Math.round(height * dpr);
    canvas.style.height = height + "px";
    const ctx = canvas.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, width, height);
    const vals = rows.flatMap((r) => keys.map(([k]) => r[k])).filter((v) => Number.isFinite(v));
    // Reductions can be very negative (a method worse than raw): the axis stops at −100 %
    // and longer bars are clipped with a ◀ mark; the table has the exact values.
    const lo = Math.max(-100, Math.floor((Math.min(0, ...vals) - 5) / 25) * 25);
    const hi = 100;
    const right = 48;
    const x = (v) => left + ((Math.min(hi, Math.max(lo, v)) - lo) / (hi - lo)) * (width - left - right);
    ctx.font = "12px system-ui, sans-serif";
    ctx.textBaseline = "middle";
    // legend
    let lx = left;
    for (const [, name, color] of keys) {
      ctx.fillStyle = color; ctx.fillRect(lx, 8, 12, 10);
      ctx.fillStyle = "#1b1f24"; ctx.textAlign = "left"; ctx.fillText(name, lx + 16, 13);
      lx += 70;
    }
    // grid
    ctx.strokeStyle = "#d8dde3"; ctx.fillStyle = "#5a6472"; ctx.textAlign = "center";
    for (let g = Math.ceil(lo / 25) * 25; g <= hi; g += 25) {
      ctx.beginPath(); ctx.moveTo(x(g), top - 4); ctx.lineTo(x(g), height - bottom + 2); ctx.stroke();
      ctx.fillText(`${g}%`, x(g), height - bottom + 12);
    }
    ctx.strokeStyle = "#1b1f24";
    ctx.beginPath(); ctx.moveTo(x(0), top - 4); ctx.lineTo(x(0), height - bottom + 2); ctx.stroke();
    rows.forEach((r, i) => {
      const y0 = top + i * (keys.length * bh + gap);
      ctx.fillStyle = "#1b1f24"; ctx.textAlign = "right";
      ctx.font = r.name === "auto" ? "bold 12px system-ui, sans-serif" : "12px system-ui, sans-serif";
      ctx.fillText(LABELS[r.name] || r.name, left - 8, y0 + (keys.length * bh) / 2);
      ctx.font = "9px system-ui, sans-serif";
      keys.forEach(([k, , color], j) => {
        const v = r[k];
        const y = y0 + j * bh;
        if (!Number.isFinite(v)) return;
        const a = x(0), b = x(v);
        ctx.fillStyle = color;
        ctx.fillRect(Math.min(a, b), y, Math.max(1, Math.abs(b - a)), bh - 1);
        if (v < lo) {
          // clipped at the left edge: the value goes inside the bar, in white
          ctx.fillStyle = "#ffffff";
          ctx.textAlign = "left";
          ctx.fillText(`◀ ${v.toFixed(0)}`, b + 3, y + bh / 2);
          return;
        }
        ctx.fillStyle = "#5a6472";
        ctx.textAlign = v >= 0 ? "left" : "right";
        ctx.fillText(v.toFixed(0), v >= 0 ? b + 3 : b - 3, y + bh / 2);
      });
    });
  }

  async function loadSigmaCurve() {
    const version = state.evalVersion;
    const serial = state.serial;
    const box = $("sigma-chart");
    const note = $("sigma-note");
    let data;
    try {
      data = await api(`${devPath(serial)}/models/${version}/sigma-curve`);
    } catch (e) {
      note.textContent = `σ curve unavailable: ${e.message}`;
      return;
    }
    if (state.evalVersion !== version || state.serial !== serial) return;
    state.sigmaCurves = data;
    drawSigma();
  }

  function drawSigma() {
    const data = state.sigmaCurves;
    const box = $("sigma-chart");
    const note = $("sigma-note");
    if (state.charts.sigma) { state.charts.sigma.destroy(); state.charts.sigma = null; }
    box.textContent = "";
    const axis = $("sigma-axis").value;
    const c = data && data.axes[axis];
    if (!c) { note.textContent = "No σ curve for this axis."; return; }
    if (!c.searched) {
      note.textContent = c.sigma_chosen != null && c.features.length === 1
        ? `Axis ${axis} serves ${LABELS[c.choice] || c.choice}; σ was given (${fmtSig(c.sigma_chosen)}), not searched: no curve.`
        : `Axis ${axis} serves ${LABELS[c.choice] || c.choice}: no σ curve over one feature to show.`;
      return;
    }
    note.textContent = `Axis ${axis} serves ${LABELS[c.choice] || c.choice}: σ chosen ${fmtSig(c.sigma_chosen)} (red line, the ` +
      `largest within one standard error of the best), from ${c.sigma.length} evaluated σ (feature ${c.features.join(", ")}; ` +
      `s or °C). Stored in the version's artifact.`;
    const positive = c.rms_mg.every((v) => v > 0);
    const chosen = c.sigma_chosen;
    const opts = {
      width: chartWidth(box), height: 240,
      scales: { x: { time: false, distr: 3 }, y: { distr: positive ? 3 : 1 } },
      axes: [{ label: "σ (log scale)" }, { label: "CV RMS (mg)", size: 70 }],
      series: [
        { label: "σ", value: (u, v) => (v == null ? "—" : fmtSig(v)) },
        { label: "CV error", stroke: COLORS.comp, width: 2, points: { show: true, size: 5 }, value: (u, v) => (v == null ? "—" : fmtSig(v)) },
      ],
      hooks: {
        draw: [(u) => {
          if (!Number.isFinite(chosen)) return;
          const px = u.valToPos(chosen, "x", true);
          const ctx = u.ctx;
          ctx.save();
          ctx.strokeStyle = COLORS.chosen; ctx.lineWidth = 2 * (window.devicePixelRatio || 1);
          ctx.setLineDash([6, 4]);
          ctx.beginPath(); ctx.moveTo(px, u.bbox.top); ctx.lineTo(px, u.bbox.top + u.bbox.height); ctx.stroke();
          ctx.restore();
        }],
      },
    };
    state.charts.sigma = new uPlot(opts, [c.sigma, c.rms_mg], box);
  }

  // ------------------------------------------------------------------ live stream

  /** The hosts that answer the stream, from the open AsyncAPI document: this page's (the
   *  API port) and, when the server runs one, its data plane (same protocol, own port). */
  async function findStreamHosts() {
    state.streamHosts = {};
    try {
      const r = await fetch("/asyncapi.json");
      const doc = r.ok ? await r.json() : {};
      const plane = doc.servers && doc.servers.dataPlane;
      if (plane && plane.host) {
        state.streamHosts.dataPlane = plane.host;
        $("live-via").querySelector("option[value='dataPlane']").disabled = false;
      }
    } catch (_e) {
      // no document: the page's own port answers streams anyway
    }
  }

  /** A simulated 1 Hz device: turn-on drift + white noise + rare spikes (mg). */
  function simulate(t) {
    let u = 0, v = 0;
    while (u === 0) u = Math.random();
    while (v === 0) v = Math.random();
    const noise = Math.sqrt(-2 * Math.log(u)) * Math.cos(2 * Math.PI * v) * 1.5;
    const spike = Math.random() < 0.01 ? (5 + 7 * Math.random()) * (Math.random() < 0.5 ? -1 : 1) : 0;
    return -3 + 6 * (1 - Math.exp(-t / 250)) + noise + spike;
  }

  async function startLive(ev) {
    ev.preventDefault();
    clearError();
    stopLive();
    const serial = state.serial;
    let replay = null;
    if ($("live-source").value === "replay") {
      const ax = $("live-axis").value;
      // the plotted run, else the device's newest run with this axis
      const run = state.run && state.run.axes.includes(ax) ? state.run : state.runs.find((r) => r.axes.includes(ax));
      if (!run) {
        showError(new Error(`this device has no run with axis ${ax} to replay`), "Live stream");
        return;
      }
      if (run.n_samples > 200000) {
        showError(new Error("the run is too long to replay in the browser (over 200 000 samples)"), "Live stream");
        return;
      }
      try {
        // every sample of the run (max_points = its length, so no envelope), in mg
        const s = await api(`${devPath(serial)}/runs/${enc(run.id)}/samples`, { query: { axis: ax, max_points: Math.max(2, run.n_samples) } });
        const ref = (run.reference[ax] || 0) * mgPerUnit(run.unit, run.lsb_per_g);
        replay = { t: s.t_s, x: s.values, i: 0, run: run.label || run.id, ref };
      } catch (e) {
        showError(e, "Live stream");
        return;
      }
    }
    const axis = $("live-axis").value;
    const denoise = $("live-denoise").value;
    const perFrame = Math.max(1, Math.min(500, Number($("live-rate").value) || 25));
    const model = activeModel();
    // ask for σ when the active version has an error model for this axis (older ones have
    // none, and would refuse the stream)
    const withSigma = !!(model && model.params.uncertainty_per_axis && model.params.uncertainty_per_axis[axis]);
    const live = {
      serial, axis, denoise, perFrame, ws: null, timer: null, seq: 0, answered: 0,
      t: [], raw: [], comp: [], sigma: [], compIdx: 0, nextT: 0, sent: 0, received: 0, nonFinite: 0,
      modelVersion: null, lag: 0, closed: null, switches: [], drawPending: false, replay,
      via: "api", kept: null, withSigma,
    };
    state.live = live;
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const via = $("live-via").value;
    const host = (via === "dataPlane" && state.streamHosts.dataPlane) || location.host;
    live.via = via;
    const ws = new WebSocket(`${proto}//${host}${devPath(serial)}/stream`);
    live.ws = ws;
    setLiveButtons(true);
    $("live-stats").textContent = "Connecting…";
    ws.onopen = () => {
      ws.send(JSON.stringify({
        type: "start", axes: [axis], unit: "mg", version: null, denoise,
        anchor_s: model && model.params.anchor_s ? model.params.anchor_s : null,
        format: "json", token: state.token, uncertainty: withSigma,
        temperature: false, // the page sends no temperature: a model that needs it refuses at once
      }));
    };
    ws.onmessage = (msg) => onLiveMessage(live, msg);
    ws.onclose = (e) => {
      if (live.timer) clearInterval(live.timer);
      live.timer = null;
      live.closed = { code: e.code, reason: e.reason };
      if (state.live === live) setLiveButtons(false);
      renderLiveStats(live);
    };
    ws.onerror = () => {};
    drawLive(live, true);
  }

  function onLiveMessage(live, msg) {
    let m;
    try { m = JSON.parse(msg.data); } catch (_e) { return; }
    if (m.type === "ready") {
      live.modelVersion = m.model_version;
      live.lag = m.lag_samples;
      live.timer = setInterval(() => sendFrame(live), 100);
    } else if (m.type === "compensated") {
      live.answered = Math.max(live.answered, m.seq + 1);
      live.modelVersion = m.model_version;
      const vals = m[live.axis] || [];
      const sig = (m.uncertainty && m.uncertainty[live.axis]) || [];
      vals.forEach((v, k) => {
        if (!Number.isFinite(v)) live.nonFinite += 1;
        live.sigma[live.compIdx] = k < sig.length ? sig[k] : null;
        live.comp[live.compIdx++] = v;
      });
      live.received += vals.length;
      scheduleLiveDraw(live);
    } else if (m.type === "model") {
      if (m.detail) {
        live.kept = m.detail; // a newly active version this stream cannot use: it stays
      } else {
        live.switches.push(m.model_version);
        live.modelVersion = m.model_version;
      }
    } else if (m.type === "error") {
      showError(new ApiError(m.status, "Stream error", m.detail || ""), "Live stream");
    }
    renderLiveStats(live);
  }

  function sendFrame(live) {
    const ws = live.ws;
    if (!ws || ws.readyState !== WebSocket.OPEN) return;
    if (live.seq - live.answered > 8 || ws.bufferedAmount > 1 << 20) return; // back-pressure
    const t = [], x = [];
    const rp = live.replay;
    if (rp && rp.i >= rp.t.length) {
      // the whole run was sent: stop (the server flushes what it holds back and closes 1000)
      clearInterval(live.timer);
      live.timer = null;
      ws.send(JSON.stringify({ type: "stop" }));
      return;
    }
    for (let i = 0; i < live.perFrame; i++) {
      if (rp) {
        if (rp.i >= rp.t.length) break;
        t.push(rp.t[rp.i]);
        x.push(rp.x[rp.i]);
        rp.i += 1;
      } else {
        const ti = live.nextT++;
        t.push(ti);
        x.push(simulate(ti));
      }
    }
    ws.send(JSON.stringify({ type: "samples", seq: live.seq++, t_s: t, [live.axis]: x }));
    live.sent += t.length;
    live.t.push(...t);
    live.raw.push(...x);
    // keep a window: drop the oldest samples that are already answered
    const excess = live.t.length - LIVE_WINDOW;
    if (excess > 0 && live.compIdx >= excess) {
      live.t.splice(0, excess);
      live.raw.splice(0, excess);
      live.comp.splice(0, excess);
      live.sigma.splice(0, excess);
      live.compIdx -= excess;
    }
    scheduleLiveDraw(live);
  }

  function renderLiveStats(live) {
    const done = live.comp.slice(0, live.compIdx).filter((v) => Number.isFinite(v));
    const rawDone = live.raw.slice(0, live.compIdx);
    // the drift still in the signal: its RMS about the input (the run's reference; 0 g for
    // the simulated device)
    const ref = live.replay ? live.replay.ref : 0;
    const rms = (a) => (a.length ? Math.sqrt(a.reduce((s, v) => s + (v - ref) * (v - ref), 0) / a.length) : NaN);
    const parts = [
      live.replay ? `Replaying ${live.replay.run} (${live.replay.i}/${live.replay.t.length}).` : "Simulated device.",
      live.closed ? `Closed (${live.closed.code}${live.closed.reason ? " " + live.closed.reason : ""}).` : live.timer ? "Streaming." : "Connecting…",
      `model v${live.modelVersion ?? "?"}`,
      `sent ${live.sent}`,
      `compensated samples received ${live.received}`,
      `RMS error raw ${fmt(rms(rawDone), 2)} mg → compensated ${fmt(rms(done), 2)} mg`,
    ];
    const lastSigma = live.compIdx ? live.sigma[live.compIdx - 1] : null;
    if (live.withSigma && lastSigma != null) parts.push(`σ now ${fmt(lastSigma, 2)} mg (band ±2σ)`);
    if (live.lag) parts.push(`lag ${live.lag} samples`);
    if (live.nonFinite) parts.push(`${live.nonFinite} non-finite values!`);
    if (live.switches.length) parts.push(`switched to v${live.switches[live.switches.length - 1]}`);
    if (live.kept) parts.push(live.kept);
    if (live.via === "dataPlane") parts.push("via the data plane");
    const el = $("live-stats");
    el.textContent = parts.join(" · ");
    el.dataset.received = String(live.received);
  }

  function scheduleLiveDraw(live) {
    if (live.drawPending) return;
    live.drawPending = true;
    requestAnimationFrame(() => {
      live.drawPending = false;
      drawLive(live, false);
    });
  }

  function drawLive(live, create) {
    const box = $("live-chart");
    box.hidden = false;
    const done = (i) => i < live.compIdx && live.comp[i] != null && live.sigma[i] != null;
    const comp = live.t.map((_, i) => (i < live.compIdx ? live.comp[i] : null));
    const data = [live.t.slice(), live.raw.slice(), comp];
    const series = [
      { label: "t (s)" },
      { label: "raw (sent)", stroke: COLORS.raw },
      { label: "compensated (received)", stroke: COLORS.comp, width: 1.5 },
    ];
    const bands = [];
    if (live.withSigma) {
      // ±2σ of the drift the compensated output still holds (the version's error model)
      data.push(live.t.map((_, i) => (done(i) ? live.comp[i] - 2 * live.sigma[i] : null)));
      data.push(live.t.map((_, i) => (done(i) ? live.comp[i] + 2 * live.sigma[i] : null)));
      series.push({ label: "−2σ", stroke: COLORS.band, dash: [4, 4] },
        { label: "+2σ", stroke: COLORS.band, dash: [4, 4] });
      bands.push({ series: [4, 3], fill: "rgba(31,95,191,0.10)" });
    }
    if (create || !state.charts.live) {
      if (state.charts.live) state.charts.live.destroy();
      box.textContent = "";
      state.charts.live = new uPlot({
        width: chartWidth(box), height: 300,
        scales: { x: { time: false } },
        axes: [{ label: "t (s since simulated power-on)" }, { label: "mg", size: 60 }],
        series, bands,
      }, data, box);
    } else {
      state.charts.live.setData(data);
    }
  }

  function setLiveButtons(running) {
    $("live-start").disabled = running;
    $("live-stop").disabled = !running;
  }

  function stopLive() {
    const live = state.live;
    if (!live) return;
    if (live.timer) clearInterval(live.timer);
    live.timer = null;
    if (live.ws && live.ws.readyState === WebSocket.OPEN) {
      try { live.ws.send(JSON.stringify({ type: "stop" })); } catch (_e) { live.ws.close(); }
    } else if (live.ws && live.ws.readyState === WebSocket.CONNECTING) {
      live.ws.close();
    }
    setLiveButtons(false);
  }

  // ------------------------------------------------------------------ wiring

  function resizeCharts() {
    for (const [name, u] of Object.entries(state.charts)) {
      if (!u) continue;
      const box = { run: $("run-chart"), sigma: $("sigma-chart"), live: $("live-chart") }[name];
      const w = chartWidth(box);
      if (Math.abs(w - u.width) > 4) u.setSize({ width: w, height: u.height });
    }
    if (state.evalVersion !== null && !$("eval-panel").hidden) drawBars($("eval-bars"), evalTable().rows);
  }

  function init() {
    $("token-form").addEventListener("submit", (e) => {
      e.preventDefault();
      connect($("token").value.trim());
    });
    $("forget").addEventListener("click", () => {
      sessionStorage.removeItem(TOKEN_KEY);
      $("token").value = "";
      state.serial = null;
      $("device-panel").hidden = true;
      $("placeholder").hidden = false;
      connect(null);
    });
    $("error-close").addEventListener("click", clearError);
    $("device-search").addEventListener("submit", (e) => {
      e.preventDefault();
      state.devices.q = $("device-q").value.trim();
      state.devices.cursors = [null];
      state.devices.page = 0;
      loadDevices();
    });
    $("dev-next").addEventListener("click", () => {
      const d = state.devices;
      if (!d.next) return;
      d.cursors[d.page + 1] = d.next;
      d.page += 1;
      loadDevices();
    });
    $("dev-prev").addEventListener("click", () => {
      const d = state.devices;
      if (d.page === 0) return;
      d.page -= 1;
      loadDevices();
    });
    $("runs-more").addEventListener("click", () => loadRuns(false));
    $("run-axis").addEventListener("change", () => state.run && plotRun(state.run, $("run-axis").value));
    $("run-zoom-reset").addEventListener("click", () => {
      const u = state.charts.run;
      if (u && u.data[0].length) u.setScale("x", { min: u.data[0][0], max: u.data[0][u.data[0].length - 1] });
    });
    $("train-form").addEventListener("submit", train);
    $("eval-axis").addEventListener("change", () => { fillEvalViews(); renderEvaluation(); renderWhy(); });
    $("eval-view").addEventListener("change", renderEvaluation);
    $("sigma-axis").addEventListener("change", drawSigma);
    $("live-form").addEventListener("submit", startLive);
    $("live-stop").addEventListener("click", stopLive);
    findStreamHosts();
    let resizeTimer = null;
    window.addEventListener("resize", () => {
      clearTimeout(resizeTimer);
      resizeTimer = setTimeout(resizeCharts, 150);
    });
    const saved = sessionStorage.getItem(TOKEN_KEY);
    if (saved) {
      $("token").value = saved;
      connect(saved);
    }
  }

  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", init);
  else init();
})();
