// TAWE Lab dashboard: plain ES2020, no build step, no CDN. Talks to the service's REST API with
// the bearer token kept in sessionStorage (this browser tab only, never in a URL), and to
// /ws/runs/{id}/telemetry for live frames. Charts: uPlot 1.6.32 (vendored, web/vendor/).
"use strict";

const S = {
  token: sessionStorage.getItem("tawe.token"),
  role: sessionStorage.getItem("tawe.role"),
  name: sessionStorage.getItem("tawe.name"),
  activeRun: null,     // the engine's active run (from /health), the E-STOP's target
  view: null,          // teardown of the current view
};
const FINAL = ["stopped", "completed", "aborted", "failed"];
const $ = (sel, el = document) => el.querySelector(sel);

function h(tag, attrs = {}, ...kids) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k.startsWith("on")) el.addEventListener(k.slice(2), v);
    else if (k === "testid") el.dataset.testid = v;
    else if (v === true) el.setAttribute(k, "");
    else if (v !== false && v != null) el.setAttribute(k, v);
  }
  for (const c of kids.flat(Infinity)) el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return el;
}

function status(msg, bad = false) {
  const f = $("#status");
  f.textContent = msg;
  f.className = bad ? "error" : "";
}

async function api(method, path, body) {
  const r = await fetch(path, {
    method,
    headers: { "Authorization": `Bearer ${S.token}`, ...(body ? { "Content-Type": "application/json" } : {}) },
    body: body ? JSON.stringify(body) : undefined,
  });
  if (r.status === 401) { logout("your token was refused — sign in again"); throw new Error("unauthorized"); }
  const data = r.headers.get("content-type")?.includes("json") ? await r.json() : await r.text();
  if (!r.ok) throw new Error(detail(data));
  return data;
}

function detail(data) {  // FastAPI errors: {"detail": str | [{loc, msg}]}
  const d = data && data.detail !== undefined ? data.detail : data;
  if (Array.isArray(d)) return d.map(e => `${(e.loc || []).filter(x => x !== "body").join(".")}: ${e.msg}`).join("\n");
  return typeof d === "string" ? d : JSON.stringify(d);
}

const canWrite = () => S.role === "operator" || S.role === "admin";

function logout(msg) {
  sessionStorage.clear();
  S.token = S.role = S.name = null;
  location.hash = "#/login";
  if (msg) status(msg, true);
}

// ------------------------------------------------------------------ E-STOP and keyboard
async function estop(t0) {
  // key press (or click) -> engine safe: the request's round trip less the time the service spent
  // after the engine had acknowledged (X-TAWE-After-Safe-Ms: ending the run, not the e-stop)
  const id = S.activeRun;
  if (!id || !canWrite()) return;
  try {
    const r = await fetch(`/runs/${id}/estop`, {
      method: "POST", headers: { "Authorization": `Bearer ${S.token}`, "Content-Type": "application/json" },
      body: JSON.stringify({ reason: "operator (dashboard E-STOP)" }),
    });
    const total = performance.now() - t0;
    const run = await r.json();
    if (!r.ok) throw new Error(detail(run));
    const after = Number(r.headers.get("X-TAWE-After-Safe-Ms") || 0);
    const safe = Math.max(0, total - after);
    const el = $("#estop-latency") || h("span", { id: "estop-latency", testid: "estop-latency" });
    el.textContent = safe.toFixed(1);
    el.dataset.totalMs = total.toFixed(1);
    status(`E-STOP: run ${id} ${run.state}. Key press to the engine's safe state: `);
    $("#status").append(el, ` ms (the whole request ${total.toFixed(1)} ms)`);
    showState(run.state);
  } catch (e) { status(`E-STOP failed: ${e.message}`, true); }
}

document.addEventListener("keydown", ev => {
  if (ev.key === "Escape") { ev.preventDefault(); estop(performance.now()); return; }
  const typing = ["INPUT", "TEXTAREA", "SELECT"].includes(document.activeElement?.tagName);
  if (typing || ev.ctrlKey || ev.metaKey || ev.altKey) return;
  const btn = { a: "arm", s: "start", x: "stop" }[ev.key];
  if (btn) { const b = document.querySelector(`[data-testid="${btn}"]`); if (b && !b.disabled) b.click(); }
});
$("#estop").addEventListener("click", () => estop(performance.now()));

function showState(state) {
  const el = $("#run-state");
  el.textContent = state || "no run";
  el.className = `state ${state || ""}`;
}

async function pollHealth() {
  try {
    const hl = await (await fetch("/health")).json();
    S.activeRun = hl.active_run ? hl.active_run.id : null;
    $("#estop").disabled = !S.activeRun || !canWrite();
  } catch (e) { /* the service restarts: keep the last known state */ }
}
setInterval(pollHealth, 500);

// ------------------------------------------------------------------ views
const views = {
  login() {
    const tok = h("input", { type: "password", testid: "token", autocomplete: "off", placeholder: "API token" });
    const err = h("div", { class: "error" });
    const form = h("form", {
      onsubmit: async ev => {
        ev.preventDefault();
        S.token = tok.value.trim();
        try {
          const me = await api("GET", "/me");
          Object.assign(S, { role: me.role, name: me.name });
          sessionStorage.setItem("tawe.token", S.token);
          sessionStorage.setItem("tawe.role", me.role);
          sessionStorage.setItem("tawe.name", me.name);
          location.hash = "#/subjects";
        } catch (e) { err.textContent = `Sign-in failed: ${e.message}`; }
      },
    }, h("label", {}, "API token"), tok, " ", h("button", { testid: "login" }, "Sign in"), err);
    return h("section", {}, h("h2", {}, "Sign in"), form);
  },

  async subjects() {
    const list = h("tbody");
    const err = h("div", { class: "error" });
    const code = h("input", { testid: "subject-code", placeholder: "pseudonymous code, e.g. P-014" });
    const load = async () => {
      const rows = await api("GET", "/subjects");
      list.replaceChildren(...rows.map(s => h("tr", {}, h("td", {}, s.code), h("td", {}, s.id),
        h("td", {}, h("a", { href: `#/new?subject=${s.id}` }, "new run")))));
    };
    const form = h("form", {
      onsubmit: async ev => {
        ev.preventDefault();
        try { await api("POST", "/subjects", { code: code.value.trim() }); code.value = ""; err.textContent = ""; await load(); }
        catch (e) { err.textContent = e.message; }
      },
    }, h("label", {}, "New subject"), code, " ", h("button", { testid: "add-subject", disabled: !canWrite() }, "Add"), err);
    await load();
    return h("div", {}, h("section", {}, h("h2", {}, "Subjects"),
      h("table", {}, h("thead", {}, h("tr", {}, h("th", {}, "code"), h("th", {}, "id"), h("th", {}, ""))), list)), h("section", {}, form));
  },

  async new(params) {
    const [subjects, examples, schema] = await Promise.all([api("GET", "/subjects"), api("GET", "/scenarios/examples"), api("GET", "/scenarios/schema")]);
    const subj = h("select", { testid: "run-subject" }, subjects.map(s => h("option", { value: s.id, selected: String(s.id) === params.get("subject") }, s.code)));
    const ex = h("select", { testid: "run-example" }, examples.map(e => h("option", { value: e.name }, `${e.name} — ${e.description.slice(0, 80)}`)));
    const text = h("textarea", { testid: "scenario-json", spellcheck: "false" });
    const err = h("div", { class: "error", testid: "run-error" });
    // a few fields generated from the scenario schema (enums and bounds come from the API)
    const defs = schema.$defs || {};
    const fields = [
      ["run", "duration_s", defs.RunSection], ["run", "seed", defs.RunSection],
      ["controller", "kind", defs.ControllerSection], ["controller", "active", defs.ControllerSection],
    ];
    const inputs = fields.map(([sec, key, def]) => {
      const prop = (def && def.properties && def.properties[key]) || {};
      let el;
      if (prop.enum) el = h("select", {}, prop.enum.map(v => h("option", { value: v }, v)));
      else if (prop.type === "boolean") el = h("input", { type: "checkbox" });
      else el = h("input", { type: "number", step: "any", min: prop.exclusiveMinimum ?? prop.minimum, max: prop.maximum });
      el.dataset.testid = `field-${sec}-${key}`;
      el.addEventListener("change", () => {
        const sc = JSON.parse(text.value);
        sc[sec] = sc[sec] || {};
        sc[sec][key] = el.type === "checkbox" ? el.checked : el.tagName === "SELECT" ? el.value : Number(el.value);
        text.value = JSON.stringify(sc, null, 2);
      });
      return [sec, key, el, h("label", {}, `${sec}.${key}`, prop.description ? ` — ${prop.description}` : "")];
    });
    const fill = () => {
      const sc = structuredClone(examples.find(e => e.name === ex.value).scenario);
      text.value = JSON.stringify(sc, null, 2);
      for (const [sec, key, el] of inputs) {
        const v = (sc[sec] || {})[key] ?? ((defs[sec === "run" ? "RunSection" : "ControllerSection"] || {}).properties || {})[key]?.default;
        if (el.type === "checkbox") el.checked = !!v; else if (v !== undefined) el.value = v;
      }
    };
    ex.addEventListener("change", fill);
    fill();
    const create = async ev => {
      ev.preventDefault();
      err.textContent = "";
      let scenario;
      try { scenario = JSON.parse(text.value); } catch (e) { err.textContent = `scenario: not valid JSON (${e.message})`; return; }
      try {
        const ses = await api("POST", "/sessions", { subject_id: Number(subj.value) });
        const run = await api("POST", "/runs", { session_id: ses.id, scenario });
        location.hash = `#/run/${run.id}`;
      } catch (e) { err.textContent = e.message; }
    };
    return h("section", {}, h("h2", {}, "New run"),
      h("form", { onsubmit: create },
        h("label", {}, "Subject"), subj, h("label", {}, "Scenario"), ex,
        inputs.map(([, , el, lab]) => [lab, el]),
        h("label", {}, "Scenario (JSON; the same format as the TOML files, validated by the service)"), text,
        h("p", {}, h("button", { testid: "create-run", disabled: !canWrite() }, "Create run")), err));
  },

  async run(params, id) {
    const run = await api("GET", `/runs/${id}`);
    const tmax = ((run.scenario.safety || {}).torque_max_nm) ?? 2.0;
    const btn = (name, label) => h("button", {
      testid: name, disabled: !canWrite(), title: `${label} (${{ arm: "a", start: "s", stop: "x" }[name]})`,
      onclick: async () => { try { showState((await api("POST", `/runs/${id}/${name}`)).state); } catch (e) { status(`${label}: ${e.message}`, true); } },
    }, label);
    const marker = h("input", { placeholder: "marker label", testid: "marker-label" });
    const charts = h("div", { class: "charts", testid: "live-chart" });
    const timing = h("span", { testid: "timing" });
    const events = h("div", { id: "events", testid: "events" });
    const hl = await (await fetch("/health")).json();
    // the 3D view is loaded on request: without a GPU its software WebGL costs a core or more,
    // which on a small lab PC is time the engine's loop may need
    const viewer = h("div", {});
    if (hl.viewer_port) {
      const open = h("button", { testid: "show-viewer", onclick: () => {
        viewer.replaceChildren(h("iframe", { testid: "viewer", src: `${location.protocol}//${location.hostname}:${hl.viewer_port}/`,
          title: "3D view", style: "width:100%;height:480px;border:1px solid #d5dae0;border-radius:.3rem" }));
      } }, "Show the 3D view");
      viewer.append(open);
    } else viewer.append(h("p", { testid: "viewer-off" }, "The 3D view is off (tawe serve --viewer-port 0)."));
    const exportBtn = fmt => h("button", { onclick: () => download(`/runs/${id}/export?format=${fmt}`, `run-${id}.${fmt}`) }, `Export ${fmt.toUpperCase()}`);
    const root = h("div", {},
      h("section", { class: "controls" }, h("h2", {}, `Run ${id}`),
        btn("arm", "Arm"), btn("start", "Start"), btn("stop", "Stop"),
        h("span", {}, " keys: ", h("kbd", {}, "a"), " ", h("kbd", {}, "s"), " ", h("kbd", {}, "x"), " · E-STOP ", h("kbd", {}, "Esc")),
        h("form", { style: "display:inline;margin-left:1rem", onsubmit: async ev => {
          ev.preventDefault();
          try { await api("POST", `/runs/${id}/markers`, { label: marker.value || "marker" }); marker.value = ""; } catch (e) { status(e.message, true); }
        } }, marker, h("button", { disabled: !canWrite() }, "Mark")),
        h("p", {}, timing), exportBtn("csv"), " ", exportBtn("parquet")),
      h("section", {}, h("h3", {}, "Wrist angles (deg): measured, voluntary estimate, reference · servo torques (N·m) against the limit"), charts),
      h("section", {}, h("h3", {}, "3D view: forearm, hand and the exoskeleton at the live state (viser)"), viewer),
      h("section", {}, h("h3", {}, "Events"), events));

    // charts: a 10 s window at 30 Hz, redrawn on animation frames
    const N = 300;
    const series = { t: [], wfe: [], rud: [], vwfe: [], vrud: [], rwfe: [], rrud: [], u1: [], u2: [], lim: [], nlim: [] };
    const width = Math.min(1100, document.body.clientWidth - 80);
    const deg = v => v == null ? null : v * 57.29578;
    const angle = new uPlot({ width, height: 260, series: [{}, { label: "WFE", stroke: "#1f77b4", points: { show: false } }, { label: "RUD", stroke: "#d62728", points: { show: false } },
      { label: "WFE vol.", stroke: "#1f77b4", points: { show: false }, dash: [6, 4] }, { label: "RUD vol.", stroke: "#d62728", points: { show: false }, dash: [6, 4] },
      { label: "WFE ref", stroke: "#7fb3df", points: { show: false }, width: 1 }, { label: "RUD ref", stroke: "#eb9394", points: { show: false }, width: 1 }],
      axes: [{}, { label: "deg" }], scales: { x: { time: false } }, cursor: { show: false } }, [[], [], [], [], [], [], []], charts);
    const torque = new uPlot({ width, height: 180, series: [{}, { label: "servo 1", stroke: "#2ca02c", points: { show: false } }, { label: "servo 2", stroke: "#9467bd", points: { show: false } },
      { label: "+limit", stroke: "#c21818", points: { show: false }, dash: [4, 4] }, { label: "−limit", stroke: "#c21818", points: { show: false }, dash: [4, 4] }],
      axes: [{}, { label: "N·m" }], scales: { x: { time: false } }, cursor: { show: false } }, [[], [], [], [], []], charts);
    let dirty = false, frames = 0;
    charts.dataset.frames = "0";
    const push = f => {
      const v = (k, i) => (Array.isArray(f[k]) ? f[k][i] : f[k]);
      const row = { t: f.t_s, wfe: deg(v("rho_rad", 0)), rud: deg(v("rho_rad", 1)), vwfe: deg(v("y_vol_rad", 0)), vrud: deg(v("y_vol_rad", 1)),
        rwfe: deg(v("r_rad", 0)), rrud: deg(v("r_rad", 1)), u1: v("u_out_nm", 0), u2: v("u_out_nm", 1), lim: tmax, nlim: -tmax };
      for (const k in series) { series[k].push(row[k]); if (series[k].length > N) series[k].shift(); }
      frames += 1;
      dirty = true;
      if (f.compute_s != null) timing.textContent = `cycle ${f.cycle} · compute ${(f.compute_s * 1e6).toFixed(0)} µs · period ${(f.period_s * 1e3).toFixed(2)} ms`;
    };
    let raf = 0;
    const draw = () => {
      if (dirty) {
        angle.setData([series.t, series.wfe, series.rud, series.vwfe, series.vrud, series.rwfe, series.rrud]);
        torque.setData([series.t, series.u1, series.u2, series.lim, series.nlim]);
        charts.dataset.frames = String(frames);
        dirty = false;
      }
      raf = requestAnimationFrame(draw);
    };
    raf = requestAnimationFrame(draw);

    let ws = null;
    const connect = () => {
      ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws/runs/${id}/telemetry?hz=30`);
      ws.onopen = () => ws.send(JSON.stringify({ token: S.token }));
      ws.onmessage = m => { const d = JSON.parse(m.data); if (d.frame) push(d.frame); };
    };
    if (!FINAL.includes(run.state)) connect();
    else {  // a finished run: its recorded samples, decimated
      const s = await api("GET", `/runs/${id}/samples?every=8`);
      const idx = Object.fromEntries(s.columns.map((c, i) => [c, i]));
      for (const r of s.rows.slice(-N)) {
        const f = {};
        for (const [c, i] of Object.entries(idx)) { const m = c.match(/^(.*)\[(\d)\]$/); if (m) (f[m[1]] = f[m[1]] || [])[+m[2]] = r[i]; else f[c] = r[i]; }
        push(f);
      }
    }
    const poll = async () => {
      try {
        const r = await api("GET", `/runs/${id}`);
        showState(r.state);
        const ev = await api("GET", `/runs/${id}/events`);
        events.replaceChildren(...ev.slice(-200).reverse().map(e => h("div", {}, `${(e.t_s ?? 0).toFixed(3)} s  ${e.kind}  ${e.cause}  ${JSON.stringify(e.values || {})}`)));
        if (FINAL.includes(r.state) && ws) { ws.close(); ws = null; }
      } catch (e) { /* shown by api() */ }
    };
    await poll();
    const timer = setInterval(poll, 1000);
    S.view = () => { clearInterval(timer); cancelAnimationFrame(raf); if (ws) ws.close(); };
    return root;
  },

  async history() {
    const runs = await api("GET", "/runs");
    return h("section", {}, h("h2", {}, "Runs"), h("table", {},
      h("thead", {}, h("tr", {}, ["id", "state", "samples", "created", "reason", ""].map(c => h("th", {}, c)))),
      h("tbody", {}, runs.slice().reverse().map(r => h("tr", {},
        h("td", {}, r.id), h("td", {}, r.state), h("td", {}, r.sample_count), h("td", {}, r.created_at.replace("T", " ").slice(0, 19)),
        h("td", {}, r.reason), h("td", {}, h("a", { href: `#/run/${r.id}` }, "open")))))));
  },
};

async function download(path, name) {  // with the Authorization header: the token never goes in a URL
  const r = await fetch(path, { headers: { "Authorization": `Bearer ${S.token}` } });
  if (!r.ok) { status(`export failed: ${detail(await r.json())}`, true); return; }
  const a = h("a", { href: URL.createObjectURL(await r.blob()), download: name });
  a.click();
  URL.revokeObjectURL(a.href);
}

async function route() {
  if (S.view) { S.view(); S.view = null; }
  const [path, query] = location.hash.slice(1).split("?");
  const parts = (path || "/").split("/").filter(Boolean);
  const params = new URLSearchParams(query || "");
  if (!S.token && parts[0] !== "login") { location.hash = "#/login"; return; }
  $("#nav").hidden = !S.token;
  $("#who").textContent = S.token ? `${S.name} (${S.role})${canWrite() ? "" : " — read only"}` : "";
  const name = parts[0] || "subjects";
  const view = views[name] || views.subjects;
  try {
    $("#view").replaceChildren(await view(params, parts[1]));
  } catch (e) { if (e.message !== "unauthorized") status(e.message, true); }
}
window.addEventListener("hashchange", route);
pollHealth();
route();
