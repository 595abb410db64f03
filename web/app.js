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

async function api(method, path, body, structured = false) {
  const r = await fetch(path, {
    method,
    headers: { "Authorization": `Bearer ${S.token}`, ...(body ? { "Content-Type": "application/json" } : {}) },
    body: body ? JSON.stringify(body) : undefined,
  });
  if (r.status === 401) { logout("your token was refused — sign in again"); throw new Error("unauthorized"); }
  const data = r.headers.get("content-type")?.includes("json") ? await r.json() : await r.text();
  if (!r.ok) {
    const err = new Error(detail(data));
    if (structured && data && Array.isArray(data.detail)) err.detail = data.detail;  // a 422: {loc, msg} per field
    throw err;
  }
  return data;
}

function detail(data) {  // FastAPI errors: {"detail": str | [{loc, msg}]}
  const d = data && data.detail !== undefined ? data.detail : data;
  if (Array.isArray(d)) return d.map(e => `${(e.loc || []).filter(x => x !== "body").join(".")}: ${e.msg}`).join("\n");
  return typeof d === "string" ? d : JSON.stringify(d);
}

const canWrite = () => S.role === "operator" || S.role === "admin";

function signedIn(token, who) {  // a session (or a token) accepted: keep it for this tab only
  Object.assign(S, { token, role: who.role, name: who.name });
  sessionStorage.setItem("tawe.token", token);
  sessionStorage.setItem("tawe.role", who.role);
  sessionStorage.setItem("tawe.name", who.name);
  location.hash = "#/subjects";
}

async function signOut() {
  try { await api("POST", "/auth/sign-out"); } catch (e) { if (e.message !== "unauthorized") { status(`sign out: ${e.message}`, true); return; } }
  logout("signed out");
}

async function usersAdmin() {  // admins: the users, their passwords (set or reset: audited)
  const rows = h("tbody", { testid: "users" });
  const err = h("div", { class: "error" });
  const load = async () => {
    const users = await api("GET", "/users");
    rows.replaceChildren(...users.map(u => {
      const pw = h("input", { type: "password", autocomplete: "new-password", placeholder: "new password", testid: `reset-password-${u.name}` });
      const set = h("button", { testid: `set-password-${u.name}`, onclick: async () => {
        try { await api("PUT", `/users/${u.id}/password`, { password: pw.value }); status(`password of ${u.name} set; their sign-ins ended`); await load(); }
        catch (e) { err.textContent = `${u.name}: ${e.message}`; }
      } }, u.has_password ? "Reset password" : "Set password");
      return h("tr", {}, h("td", {}, u.name), h("td", {}, u.role), h("td", {}, u.has_password ? "yes" : "no"),
        h("td", {}, String(u.active_tokens)), h("td", {}, pw, " ", set));
    }));
  };
  const name = h("input", { testid: "new-user-name", placeholder: "user name" });
  const role = h("select", { testid: "new-user-role" }, ...["viewer", "operator", "admin"].map(r => h("option", { value: r }, r)));
  const pw = h("input", { type: "password", testid: "new-user-password", autocomplete: "new-password", placeholder: "password (optional)" });
  const add = h("form", { onsubmit: async ev => {
    ev.preventDefault();
    try {
      await api("POST", "/users", { name: name.value.trim(), role: role.value, password: pw.value || null });
      name.value = pw.value = ""; err.textContent = ""; await load();
    } catch (e) { err.textContent = e.message; }
  } }, name, " ", role, " ", pw, " ", h("button", { testid: "add-user" }, "Add user"));
  await load();
  return h("div", {}, h("h3", {}, "Users"),
    h("table", {}, h("thead", {}, h("tr", {}, ...["name", "role", "password", "live tokens", ""].map(c => h("th", {}, c)))), rows),
    add, err);
}

function logout(msg) {
  if (relay.ws) { const ws = relay.ws; relay.ws = null; ws.close(); }
  sessionStorage.clear();
  S.token = S.role = S.name = null;
  location.hash = "#/login";
  if (msg) status(msg, true);
}

// ------------------------------------------------------------------ E-STOP and keyboard
// The E-STOP goes first to the service's E-STOP relay (a process at real-time priority with a
// WebSocket of its own, server/estop_relay.py), which stops the engine whatever load the service
// is under, then to POST /runs/{id}/estop: the record (the run ended, the latch) and the fallback
// where there is no relay. The socket is opened with a short-lived ticket once signed in.
const relay = { ws: null, waiting: [], retry: null };

async function connectRelay() {
  if (!S.token || !canWrite() || relay.ws || relay.retry) return;
  let info;
  try { info = await api("GET", "/estop-relay"); } catch (e) { return; }
  if (!info.url || relay.ws || !S.token) return;
  const ws = new WebSocket(`${info.url}?ticket=${encodeURIComponent(info.ticket)}`);
  relay.ws = ws;
  ws.onmessage = ev => { const w = relay.waiting.shift(); if (w) w(JSON.parse(ev.data)); };
  ws.onclose = () => {
    if (relay.ws !== ws) return;  // signed out: closed on purpose
    relay.ws = null;
    relay.waiting.splice(0).forEach(w => w(null));
    relay.retry = setTimeout(() => { relay.retry = null; connectRelay(); }, 1000);
  };
}

function relayEstop(id) {  // -> a promise of the relay's answer; null without a relay
  const ws = relay.ws;
  if (!ws || ws.readyState !== WebSocket.OPEN) return Promise.resolve(null);
  const answer = new Promise(res => relay.waiting.push(res));
  ws.send(JSON.stringify({ estop: id, reason: "operator (dashboard E-STOP)" }));
  return Promise.race([answer, new Promise(res => setTimeout(() => res(null), 2000))]);
}

async function estop(t0) {
  // key press (or click; t0 is the event's timestamp) -> engine safe: the wall-clock instant the
  // engine acknowledged (X-TAWE-Safe-At-Epoch-Ms; the service runs on this machine in the lab
  // set-up) less the key press on the same clock. Without that header: the request's round trip
  // less the time the service spent after the acknowledgement (X-TAWE-After-Safe-Ms).
  if (!canWrite()) return;
  const id = S.activeRun;
  const relayed = relayEstop(id);  // first, and whatever run this page knows of: the live engine stops
  const handled = performance.now();  // the key waited this long for the page's thread
  if (!id) {
    const m = await relayed;
    if (m && m.ok) status(`E-STOP: the engine of run ${m.run_id} was stopped by the relay`);
    return;
  }
  const epoch = ms => ms - (performance.timeOrigin + t0);  // a wall-clock instant, from the key press
  try {
    const r = await fetch(`/runs/${id}/estop`, {
      method: "POST", headers: { "Authorization": `Bearer ${S.token}`, "Content-Type": "application/json" },
      body: JSON.stringify({ reason: "operator (dashboard E-STOP)" }),
    });
    const total = performance.now() - t0;
    const run = await r.json();
    const m = await relayed;
    if (!r.ok && !(m && m.ok)) throw new Error(detail(run));
    const after = Number(r.headers.get("X-TAWE-After-Safe-Ms") || 0);
    const safeAt = Number(r.headers.get("X-TAWE-Safe-At-Epoch-Ms") || 0);
    const local = ["localhost", "127.0.0.1", "::1", "[::1]"].includes(location.hostname);
    const safe = safeAt && local ? Math.max(0, epoch(safeAt)) : Math.max(0, total - after);
    const el = $("#estop-latency") || h("span", { id: "estop-latency", testid: "estop-latency" });
    el.textContent = safe.toFixed(1);
    el.dataset.totalMs = total.toFixed(1);
    el.dataset.inputDelayMs = (handled - t0).toFixed(1);
    el.dataset.relay = m && m.ok ? "1" : "0";
    for (const k of ["toServiceMs", "serviceToSafeMs", "serviceToSentMs", "sentToSafeMs", "toRelayMs", "relayToSafeMs"]) delete el.dataset[k];
    const recv = Number(r.headers.get("X-TAWE-Received-At-Epoch-Ms") || 0);
    if (recv && local) el.dataset.toServiceMs = epoch(recv).toFixed(1);
    if (m && m.ok && safeAt && local) {  // where the time went: browser -> relay, relay -> engine safe
      el.dataset.toRelayMs = epoch(m.received_epoch_ms).toFixed(1);
      el.dataset.relayToSafeMs = (safeAt - m.received_epoch_ms).toFixed(1);
    } else if (recv && safeAt && local) {  // no relay: browser -> service, service -> engine safe
      el.dataset.serviceToSafeMs = (safeAt - recv).toFixed(1);
      const sent = Number(r.headers.get("X-TAWE-Sent-At-Epoch-Ms") || 0);
      if (sent) { el.dataset.serviceToSentMs = (sent - recv).toFixed(1); el.dataset.sentToSafeMs = (safeAt - sent).toFixed(1); }
    }
    const state = r.ok ? run.state : "aborted";
    status(`E-STOP: run ${id} ${state}${m && m.ok ? " (through the relay)" : ""}. Key press to the engine's safe state: `);
    $("#status").append(el, ` ms (the whole request ${total.toFixed(1)} ms)`);
    showState(state);
  } catch (e) { status(`E-STOP failed: ${e.message}`, true); }
}

document.addEventListener("keydown", ev => {
  if (ev.key === "Escape") { ev.preventDefault(); estop(ev.timeStamp); return; }
  const typing = ["INPUT", "TEXTAREA", "SELECT"].includes(document.activeElement?.tagName);
  if (typing || ev.ctrlKey || ev.metaKey || ev.altKey) return;
  const btn = { a: "arm", s: "start", x: "stop" }[ev.key];
  if (btn) { const b = document.querySelector(`[data-testid="${btn}"]`); if (b && !b.disabled) b.click(); }
});
$("#estop").addEventListener("click", ev => estop(ev.timeStamp));
$("#sign-out").addEventListener("click", signOut);

function showState(state) {
  const el = $("#run-state");
  el.textContent = state || "no run";
  el.className = `state ${state || ""}`;
}

async function pollHealth() {
  try {
    const hl = await (await fetch("/health")).json();
    S.activeRun = hl.active_run ? hl.active_run.id : null;
    S.latched = hl.estop_latched;  // {run_id, reason} until an admin clears it: no run can be created
    $("#estop").disabled = !S.activeRun || !canWrite();
    const badge = $("#latched");
    badge.hidden = !S.latched;
    if (S.latched) badge.replaceChildren(h("a", { href: `#/run/${S.latched.run_id}` }, `E-STOP latched (run ${S.latched.run_id})`));
  } catch (e) { /* the service restarts: keep the last known state */ }
}
setInterval(pollHealth, 500);

// ------------------------------------------------------------------ charts
// One table says what the run console plots; the live console and a finished run's plots are
// the same charts fed from WebSocket frames or from the recorded samples.
const deg = v => v == null ? null : v * 57.29578;
const at = (f, k, i) => { const v = f[k]; return Array.isArray(v) ? v[i] : i === undefined ? v : null; };
const rmsDeg = v => v == null ? null : Math.sqrt(v) * 57.29578;
const norm3mm = v => Array.isArray(v) && v.every(x => x != null) ? Math.hypot(...v) * 1e3 : null;
const CHARTS = [
  { id: "angles", fast: true, title: "Wrist angles (deg): measured y, voluntary estimate, reference", y: "deg", height: 240, series: [
    ["WFE", "#1f77b4", f => deg(at(f, "rho_rad", 0))], ["RUD", "#d62728", f => deg(at(f, "rho_rad", 1))],
    ["WFE vol.", "#1f77b4", f => deg(at(f, "y_vol_rad", 0)), [6, 4]], ["RUD vol.", "#d62728", f => deg(at(f, "y_vol_rad", 1)), [6, 4]],
    ["WFE ref", "#7fb3df", f => deg(at(f, "r_rad", 0)), null, 1], ["RUD ref", "#eb9394", f => deg(at(f, "r_rad", 1)), null, 1]] },
  { id: "tremor", title: "Tremor: 3–12 Hz RMS of the wrist angles over 2 s (deg); true angles in simulation", y: "deg RMS", height: 170, series: [
    ["WFE", "#1f77b4", f => rmsDeg(at(f, "tremor_band_power_rad2", 0))], ["RUD", "#d62728", f => rmsDeg(at(f, "tremor_band_power_rad2", 1))],
    ["WFE true", "#1f77b4", f => rmsDeg(at(f, "true_tremor_band_power_rad2", 0)), [2, 3]], ["RUD true", "#d62728", f => rmsDeg(at(f, "true_tremor_band_power_rad2", 1)), [2, 3]]] },
  { id: "torque", fast: true, title: "Servo torques (N·m) against the run's limit", y: "N·m", height: 170, series: [
    ["servo 1", "#2ca02c", f => at(f, "u_out_nm", 0)], ["servo 2", "#9467bd", f => at(f, "u_out_nm", 1)],
    ["+limit", "#c21818", (f, lim) => lim, [4, 4]], ["−limit", "#c21818", (f, lim) => -lim, [4, 4]]] },
  { id: "wki", title: "WKI primary parameters: attachment offsets |d_a1|, |d_a2| (mm) and c_ξ", y: "mm", y2: "c_ξ", height: 170, series: [
    ["|d_a1|", "#8c564b", f => norm3mm(f.wki_d_a1_m)], ["|d_a2|", "#e377c2", f => norm3mm(f.wki_d_a2_m)],
    ["c_ξ", "#17becf", f => at(f, "wki_c_xi"), null, 1.5, "y2"]] },
  { id: "timing", title: "Loop timing (µs, log scale): compute time and |start jitter| of each cycle; the period is 4000 µs", y: "µs", log: true, height: 150, series: [
    ["compute", "#ff7f0e", f => f.compute_s == null ? null : Math.max(1, f.compute_s * 1e6)],
    ["|jitter|", "#7f7f7f", f => f.jitter_s == null ? null : Math.max(1, Math.abs(f.jitter_s) * 1e6), null, 1],
    ["period", "#c21818", () => 4000, [4, 4], 1]] },
];

// a replay's charts: its original's angles, estimate and torques overlaid (grey, dotted)
const withOriginal = charts => charts.map(c => c.id === "angles" ? { ...c, series: [...c.series,
  ["WFE original", "#9aa5b1", f => deg(at(f, "orig_rho_rad", 0)), [2, 3], 1], ["WFE vol. original", "#9aa5b1", f => deg(at(f, "orig_y_vol_rad", 0)), [8, 3], 1]] }
  : c.id === "torque" ? { ...c, series: [...c.series, ["servo 1 original", "#9aa5b1", f => at(f, "orig_u_out_nm", 0), [2, 3], 1]] } : c);

function runCharts(container, limit, keep, charts = CHARTS) {
  const width = Math.min(1100, document.body.clientWidth - 80);
  let marks = [];
  const markLines = u => {  // markers, trips, start/stop as vertical lines (finished runs)
    const { ctx, bbox } = u;
    for (const m of marks) {
      const x = u.valToPos(m.t_s, "x", true);
      if (x < bbox.left || x > bbox.left + bbox.width) continue;
      ctx.save();
      ctx.strokeStyle = m.kind === "trip" ? "#c21818" : m.kind === "marker" ? "#b35900" : "#5b6570";
      ctx.setLineDash([3, 3]);
      ctx.beginPath(); ctx.moveTo(x, bbox.top); ctx.lineTo(x, bbox.top + bbox.height); ctx.stroke();
      ctx.restore();
    }
  };
  const plots = charts.map(c => {
    const el = h("div", { testid: `chart-${c.id}`, class: "chart" }, h("div", { class: "chart-title" }, c.title));
    container.append(el);
    const scales = { x: { time: false } };
    const axes = [{}, { label: c.y }];
    if (c.log) scales.y = { distr: 3 };
    if (c.y2) { scales.y2 = { range: [-1.5, 1.5] }; axes.push({ scale: "y2", side: 1, label: c.y2, grid: { show: false } }); }
    const series = [{}, ...c.series.map(([label, stroke, , dash, w, scale]) =>
      ({ label, stroke, points: { show: false }, ...(dash ? { dash } : {}), ...(w ? { width: w } : {}), ...(scale ? { scale } : {}) }))];
    const u = new uPlot({ width, height: c.height, series, axes, scales, cursor: { show: keep === Infinity }, legend: { live: keep === Infinity }, hooks: { draw: [markLines] } },
      [[], ...c.series.map(() => [])], el);
    return { c, u, data: [[], ...c.series.map(() => [])] };
  });
  let dirty = false, frames = 0, draws = 0;
  container.dataset.frames = "0";
  return {
    push(f) {
      for (const p of plots) {
        p.data[0].push(f.t_s);
        p.c.series.forEach(([, , get], k) => p.data[k + 1].push(get(f, limit) ?? null));
        if (p.data[0].length > keep) for (const a of p.data) a.shift();
      }
      frames += 1;
      dirty = true;
    },
    marks(ev) { marks = ev; dirty = true; },
    draw() {
      // the angles and torques every frame; the slower charts (tremor power, WKI, timing) every
      // third: the page must leave the browser's thread free for the E-STOP key
      if (!dirty) return;
      draws += 1;
      for (const p of plots) if (p.c.fast || keep === Infinity || draws % 3 === 0) p.u.setData(p.data);
      container.dataset.frames = String(frames);
      dirty = false;
    },
  };
}

// ------------------------------------------------------------------ views
const views = {
  async login() {
    // clinicians sign in with a user name and password (a session of a few hours); scripts and
    // the first start use an API token
    const name = h("input", { testid: "user-name", autocomplete: "username", placeholder: "user name", required: true });
    const pw = h("input", { type: "password", testid: "password", autocomplete: "current-password", placeholder: "password", required: true });
    const err = h("div", { class: "error", testid: "sign-in-error" });
    const form = h("form", {
      onsubmit: async ev => {
        ev.preventDefault();
        err.textContent = "";
        const r = await fetch("/auth/sign-in", {
          method: "POST", headers: { "Content-Type": "application/json" },
          body: JSON.stringify({ name: name.value.trim(), password: pw.value }),
        });
        const data = await r.json();
        pw.value = "";
        if (!r.ok) { err.textContent = `Sign-in failed: ${detail(data)}`; return; }
        signedIn(data.token, data);
      },
    }, h("label", {}, "User name"), name, " ", h("label", {}, "Password"), pw, " ",
      h("button", { testid: "sign-in" }, "Sign in"), err);
    const tok = h("input", { type: "password", testid: "token", autocomplete: "off", placeholder: "API token" });
    const terr = h("div", { class: "error" });
    const tokenForm = h("form", {
      onsubmit: async ev => {
        ev.preventDefault();
        S.token = tok.value.trim();
        try { signedIn(S.token, await api("GET", "/me")); } catch (e) { terr.textContent = `Sign-in failed: ${e.message}`; }
      },
    }, h("label", {}, "API token"), tok, " ", h("button", { testid: "login" }, "Sign in with a token"), terr);
    const st = await (await fetch("/auth/status")).json();
    const setup = st.setup_required
      ? h("p", { testid: "setup-note" }, "First start: no admin has a password yet. Open the set-up link that ",
          h("code", {}, "tawe serve"), " printed, or ", h("a", { href: "#/setup" }, "set up the first admin"), " with its code.")
      : "";
    return h("section", {}, h("h2", {}, "Sign in"), setup, form,
      h("p", { class: "muted" }, `A sign-in lasts ${st.session_hours} h.`),
      h("h3", {}, "Or, with an API token (scripts)"), tokenForm);
  },

  setup(params) {
    // the first admin, once: the code printed at the first start (in the link after '#', never
    // sent to the service except as the bearer token of this one request)
    const code = h("input", { type: "password", testid: "setup-code", autocomplete: "off", value: params.get("code") || "" });
    const name = h("input", { testid: "setup-name", autocomplete: "username", placeholder: "e.g. a.clinician", required: true });
    const pw = h("input", { type: "password", testid: "setup-password", autocomplete: "new-password", required: true });
    const pw2 = h("input", { type: "password", testid: "setup-password2", autocomplete: "new-password", required: true });
    const err = h("div", { class: "error", testid: "setup-error" });
    if (params.get("code")) history.replaceState(null, "", "#/setup");  // the code leaves the address bar
    const form = h("form", {
      onsubmit: async ev => {
        ev.preventDefault();
        if (pw.value !== pw2.value) { err.textContent = "the two passwords differ"; return; }
        const r = await fetch("/auth/setup", {
          method: "POST", headers: { "Authorization": `Bearer ${code.value.trim()}`, "Content-Type": "application/json" },
          body: JSON.stringify({ name: name.value.trim(), password: pw.value }),
        });
        const data = await r.json();
        if (!r.ok) { err.textContent = `Set-up failed: ${detail(data)}`; return; }
        signedIn(data.token, data);
      },
    }, h("label", {}, "Set-up code"), code, h("label", {}, "Admin user name"), name,
      h("label", {}, "Password (12 characters or more; a pass phrase is fine)"), pw, h("label", {}, "Password again"), pw2,
      h("button", { testid: "setup-submit" }, "Set up the first admin"), err);
    return h("section", { class: "narrow" }, h("h2", {}, "First start: the first admin"), form);
  },

  async account() {
    const cur = h("input", { type: "password", testid: "current-password", autocomplete: "current-password" });
    const pw = h("input", { type: "password", testid: "new-password", autocomplete: "new-password" });
    const pw2 = h("input", { type: "password", testid: "new-password2", autocomplete: "new-password" });
    const msg = h("div", { testid: "password-result" });
    const change = h("form", {
      onsubmit: async ev => {
        ev.preventDefault();
        msg.className = "error";
        if (pw.value !== pw2.value) { msg.textContent = "the two passwords differ"; return; }
        try {
          await api("PUT", "/me/password", { current_password: cur.value, new_password: pw.value });
          msg.className = ""; msg.textContent = "Password changed; your other sign-ins have ended.";
          cur.value = pw.value = pw2.value = "";
        } catch (e) { msg.textContent = e.message; }
      },
    }, h("label", {}, "Current password"), cur, h("label", {}, "New password"), pw, h("label", {}, "New password again"), pw2,
      h("button", { testid: "change-password" }, "Change my password"), msg);
    const parts = [h("h2", {}, `Account: ${S.name} (${S.role})`), h("h3", {}, "My password"), change];
    if (S.role === "admin") parts.push(await usersAdmin());
    return h("section", { class: "narrow" }, ...parts);
  },

  async subjects() {
    // pseudonymous subjects (a code, never a name) with their clinical profile and consent
    const list = h("tbody");
    const err = h("div", { class: "error" });
    const code = h("input", { testid: "subject-code", placeholder: "pseudonymous code, e.g. P-014" });
    const choice = (testid, options) => h("select", { testid }, options.map(([v, label]) => h("option", { value: v }, label)));
    const yob = h("input", { testid: "subject-yob", type: "number", min: 1900, max: new Date().getFullYear(), placeholder: "e.g. 1951" });
    const sex = choice("subject-sex", [["undisclosed", "undisclosed"], ["female", "female"], ["male", "male"], ["other", "other"]]);
    const hand = choice("subject-handedness", [["unknown", "unknown"], ["right", "right"], ["left", "left"], ["ambidextrous", "ambidextrous"]]);
    const dx = choice("subject-diagnosis", [["unknown", "unknown"], ["essential_tremor", "essential tremor"], ["parkinsons", "Parkinson's disease"], ["other", "other"]]);
    const side = choice("subject-side", [["unknown", "unknown"], ["right", "right"], ["left", "left"], ["both", "both"]]);
    const kind = choice("subject-kind", [["person", "a person"], ["bench", "bench (simulated subject or test stand; no consent)"]]);
    const form = consentInputs();
    const consentText = s => s.kind === "bench" ? "bench: not needed" : s.consent ? `${s.consent.form_version}, signed ${s.consent.consented_on}` : "none on file";
    const load = async () => {
      const rows = await api("GET", "/subjects");
      list.replaceChildren(...rows.map(s => h("tr", {}, h("td", {}, h("a", { href: `#/subject/${s.id}`, testid: `subject-${s.code}` }, s.code)), h("td", {}, s.id),
        h("td", {}, s.diagnosis.replace("_", " ")), h("td", { testid: `consent-${s.code}`, class: s.kind === "person" && !s.consent ? "error" : "" }, consentText(s)),
        h("td", {}, h("a", { href: `#/new?subject=${s.id}` }, "new run")))));
    };
    const add = h("form", {
      onsubmit: async ev => {
        ev.preventDefault();
        const body = { code: code.value.trim(), kind: kind.value, sex: sex.value, handedness: hand.value, diagnosis: dx.value, affected_side: side.value };
        if (yob.value) body.year_of_birth = Number(yob.value);
        const consent = form.value();
        if (consent) body.consent = consent;
        try { await api("POST", "/subjects", body); code.value = yob.value = ""; form.clear(); err.textContent = ""; await load(); }
        catch (e) { err.textContent = e.message; }
      },
    }, h("h3", {}, "New subject"), h("p", { class: "muted" }, "A code only: no name, no date of birth."),
      h("div", { class: "grid" }, h("label", {}, "Code"), code, h("label", {}, "Year of birth"), yob, h("label", {}, "Sex"), sex,
        h("label", {}, "Handedness"), hand, h("label", {}, "Diagnosis"), dx, h("label", {}, "Affected side"), side,
        ...(S.role === "admin" ? [h("label", {}, "Kind"), kind] : [])),
      h("h4", {}, "Signed consent (required before any run)"), form.node,
      h("p", {}, h("button", { testid: "add-subject", disabled: !canWrite() }, "Add")), err);
    await load();
    return h("div", {}, h("section", {}, h("h2", {}, "Subjects"),
      h("table", {}, h("thead", {}, h("tr", {}, h("th", {}, "code"), h("th", {}, "id"), h("th", {}, "diagnosis"), h("th", {}, "consent"), h("th", {}, ""))), list)),
      h("section", {}, add));
  },

  async new(params) {
    const [subjects, examples, schema, psets] = await Promise.all([api("GET", "/subjects"), api("GET", "/scenarios/examples"),
      api("GET", "/scenarios/schema"), api("GET", "/parameter-sets")]);
    const subj = h("select", { testid: "run-subject" }, subjects.map(s => h("option", { value: s.id, selected: String(s.id) === params.get("subject") }, s.code)));
    const pset = h("select", { testid: "run-parameter-set" }, h("option", { value: "" }, "none (the scenario as it is)"),
      psets.slice().reverse().map(p => h("option", { value: p.id }, `${p.name} v${p.version} — ${Object.keys(p.values).join(", ")}`)));
    const limits = h("select", { testid: "run-safety-limits" });
    const loadLimits = async () => {
      const rows = subj.value ? await api("GET", `/safety-limits?subject_id=${subj.value}`) : [];
      limits.replaceChildren(h("option", { value: "" }, "the scenario's [safety] (defaults)"),
        ...rows.slice().reverse().map(r => h("option", { value: r.id }, `v${r.version} — torque ≤ ${r.limits.torque_max_nm} N·m`)));
    };
    const session = h("select", { testid: "run-session" });
    const loadSessions = async () => {
      const rows = subj.value ? await api("GET", `/sessions?subject_id=${subj.value}`) : [];
      session.replaceChildren(h("option", { value: "" }, "a new session"),
        ...rows.slice().reverse().map(x => h("option", { value: x.id, selected: String(x.id) === params.get("session") }, `session ${x.id} · ${x.created_at.replace("T", " ").slice(0, 16)}${x.notes ? " · " + x.notes : ""}`)));
    };
    subj.addEventListener("change", () => { loadLimits(); loadSessions(); });
    await Promise.all([loadLimits(), loadSessions()]);
    const sessionId = async notes => session.value ? Number(session.value) : (await api("POST", "/sessions", { subject_id: Number(subj.value), notes })).id;
    const setIds = () => ({ parameter_set_id: pset.value ? Number(pset.value) : null, safety_limits_id: limits.value ? Number(limits.value) : null });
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
        const run = await api("POST", "/runs", { session_id: await sessionId(""), scenario, ...setIds() });
        location.hash = `#/run/${run.id}`;
      } catch (e) { err.textContent = e.message; }
    };
    // a protocol instead of one run: a plan the service runs (server/protocols.py) — this page
    // only creates and starts it; it goes on if the page is closed
    const blockS = h("input", { type: "number", min: 5, max: 600, step: 1, value: 20, testid: "protocol-block-s", size: 5 });
    const pairs = h("input", { type: "number", min: 1, max: 5, step: 1, value: 2, testid: "protocol-pairs", size: 3 });
    const sham = h("input", { type: "checkbox", testid: "protocol-sham" });
    const rest = h("input", { type: "number", min: 0, max: 600, step: 1, value: 10, testid: "protocol-rest-s", size: 4 });
    const seed = h("input", { type: "number", min: 0, step: 1, placeholder: "none: as listed", testid: "protocol-seed", size: 8 });
    const blind = h("input", { type: "checkbox", testid: "protocol-blind" });
    const prompt = h("input", { testid: "protocol-prompt", size: 40, value: "Ask the subject to rest the arm and hold still" });
    const perr = h("div", { class: "error" });
    const startProtocol = async ev => {
      ev.preventDefault();
      perr.textContent = "";
      const kinds = ["off", ...Array(Number(pairs.value)).fill(["passive", "active"]).flat(), ...(sham.checked ? ["sham"] : [])];
      const blocks = kinds.map(condition => ({ condition, duration_s: Number(blockS.value) }));
      try {
        const p = await api("POST", "/protocols", {
          session_id: await sessionId("protocol"), blocks, rest_s: Number(rest.value), blind: blind.checked, start_prompt: prompt.value || null,
          randomize: seed.value === "" ? null : { seed: Number(seed.value) }, safety_limits_id: limits.value ? Number(limits.value) : null,
        });
        await api("POST", `/protocols/${p.id}/start`);
        location.hash = `#/protocol/${p.id}`;
      } catch (e) { perr.textContent = e.message; }
    };
    return h("section", {}, h("h2", {}, "New run"),
      h("form", { onsubmit: create },
        h("label", {}, "Subject"), subj, h("label", {}, "Scenario"), ex,
        h("label", {}, "Parameter set (applied before arming; ", h("a", { href: "#/sets" }, "manage"), ")"), pset,
        h("label", {}, "Safety limits of the subject (", h("a", { href: `#/sets?subject=${subj.value}` }, "manage"), ")"), limits,
        inputs.map(([, , el, lab]) => [lab, el]),
        h("label", {}, "Scenario (JSON; the same format as the TOML files, validated by the service)"), text,
        h("label", {}, "Session"), session,
        h("p", {}, h("button", { testid: "create-run", disabled: !canWrite() }, "Create run")), err),
      h("h3", {}, "Or run a protocol"),
      h("form", { onsubmit: startProtocol },
        h("p", {}, "Block design: exoskeleton off, then passive and active suppression, one run per block, for the subject, ",
          "session and safety limits chosen above. The service runs it (closing this page does not stop it); an E-STOP or a ",
          "trip ends it. With a seed the order is randomized (balanced); blinded, the conditions are hidden until the end."),
        h("label", {}, "Block length (s)"), blockS, " ", h("label", {}, "Passive-active pairs after the off block"), pairs, " ",
        h("label", {}, sham, " and a sham block (powered, transparent)"), h("label", {}, "Rest between blocks (s)"), rest,
        h("label", {}, "Randomize with seed"), seed, h("label", {}, blind, " blinded"),
        h("label", {}, "Prompt before the first block"), prompt, " ",
        h("button", { testid: "start-protocol", disabled: !canWrite() }, "Start the protocol"), perr));
  },

  async protocol(params, id, onLeave) {
    // a protocol the service runs: this page only watches and commands it (reload or close it
    // at will); conditions read "blinded" while they are hidden from this user
    if (!id) {
      const list = await api("GET", "/protocols");
      return h("section", {}, h("h2", {}, "Protocols"), list.length ? h("ul", {}, list.slice().reverse().map(p => h("li", {},
        h("a", { href: `#/protocol/${p.id}`, testid: `protocol-link-${p.id}` }, `protocol ${p.id}`), ` — ${p.state}, ${p.blocks.length} blocks`,
        p.blind ? " (blinded)" : ""))) : h("p", {}, "No protocol yet. ", h("a", { href: "#/new" }, "Start one")));
    }
    const pct = v => v == null ? "—" : `${(100 * v).toFixed(1)} %`;
    const deg = v => v == null ? "—" : v.toFixed(3);
    const head = h("p", { testid: "protocol-state" });
    const ask = h("div", { testid: "protocol-prompt-box", class: "prompt", hidden: true });
    const body = h("tbody");
    const summary = h("div", { testid: "protocol-reduction" });
    const cmd = name => h("button", { testid: `protocol-${name}`, disabled: !canWrite(), onclick: async () => {
      try { await api("POST", `/protocols/${id}/${name}`); await render(); } catch (e) { status(`${name}: ${e.message}`, true); }
    } }, { pause: "Pause", resume: "Resume", abort: "Abort" }[name]);
    const buttons = h("p", {}, cmd("pause"), " ", cmd("resume"), " ", cmd("abort"));
    let timer = null;
    const render = async () => {
      const p = await api("GET", `/protocols/${id}`);
      const ended = p.state === "complete" || p.state === "aborted";
      const rest = p.rest_until_epoch ? Math.max(0, Math.ceil(p.rest_until_epoch - Date.now() / 1000)) : null;
      head.textContent = `${p.state}${p.blinded ? " — conditions blinded" : ""}` + (p.state === "running" && p.next_block < p.blocks.length
        ? ` — block ${p.next_block + 1} of ${p.blocks.length}${rest ? `, rest: ${rest} s` : ""}` : "") + (p.reason ? ` — ${p.reason}` : "");
      ask.hidden = !p.prompt;
      ask.replaceChildren(...(p.prompt ? [h("strong", {}, p.prompt), " ", h("button", { testid: "protocol-continue", disabled: !canWrite(),
        onclick: async () => { await api("POST", `/protocols/${id}/resume`); await render(); } }, "Done: continue")] : []));
      body.replaceChildren(...p.blocks.map(b => h("tr", {}, h("td", {}, b.index + 1), h("td", { testid: `protocol-condition-${b.index + 1}` }, b.condition),
        h("td", {}, b.run_id ? h("a", { href: `#/run/${b.run_id}` }, `run ${b.run_id}`) : ""), h("td", { testid: `protocol-block-${b.index + 1}` }, b.state),
        h("td", {}, b.metrics ? b.metrics.tremor_rms_deg.map(deg).join(" / ") : ""),
        h("td", {}, b.metrics ? b.metrics.peak_hz.map(f => f == null ? "—" : f.toFixed(1)).join(" / ") : ""))));
      const red = (p.summary || {}).reduction_by_condition;
      summary.replaceChildren(...(red ? [h("table", { testid: "protocol-summary" },
        h("thead", {}, h("tr", {}, ["condition", "tremor power reduction vs off (wfe / rud)"].map(c => h("th", {}, c)))),
        h("tbody", {}, Object.entries(red).map(([c, r]) => h("tr", {}, h("td", {}, c), h("td", { testid: `reduction-${c}` }, `${pct(r.wfe)} / ${pct(r.rud)}`)))))]
        : [h("p", {}, p.blinded ? "The summary is shown when the protocol ends." : "No block with metrics yet.")]));
      buttons.hidden = ended;
      if (ended && timer) { clearInterval(timer); timer = null; }
    };
    await render();
    timer = setInterval(() => render().catch(() => {}), 1000);
    onLeave(() => { if (timer) clearInterval(timer); });
    return h("section", {}, h("h2", {}, `Protocol ${id}`), head, ask, buttons,
      h("table", {}, h("thead", {}, h("tr", {}, ["block", "condition", "run", "state", "tremor RMS (deg, wfe / rud)", "peak (Hz)"].map(c => h("th", {}, c)))), body),
      h("h3", {}, "Summary"), summary);
  },

  async run(params, id, onLeave) {
    const run = await api("GET", `/runs/${id}`);
    // the torque limit in force: the run's safety limits / parameter set, else its scenario's
    const tmax = ((run.snapshot || {}).parameters || {})["safety.torque_max_nm"] ?? ((run.scenario.safety || {}).torque_max_nm) ?? 2.0;
    const live = !run.final;  // the service says when a run has ended (RunPublic.final)
    const btn = (name, label) => h("button", {
      testid: name, disabled: !canWrite(), title: `${label} (${{ arm: "a", start: "s", stop: "x" }[name]})`,
      onclick: async () => { try { showState((await api("POST", `/runs/${id}/${name}`)).state); } catch (e) { status(`${label}: ${e.message}`, true); } },
    }, label);
    const marker = h("input", { placeholder: "marker label", testid: "marker-label" });
    const charts = h("div", { class: "charts", testid: "live-chart", "data-mode": live ? "live" : "history" });
    const timing = h("span", { testid: "timing" });
    // the tremor as numbers (issue #24): live, the last 2 s of each frame (the supervisor's
    // band power and peak, server/live_view.py); a finished run, GET /runs/{id}/metrics; both
    // against the subject's exo-off recording when there is one (a blinded block: no reduction)
    const tremorNow = h("p", { testid: "tremor-now", class: "tremor-now" }, "Tremor: —");
    const spectrumBox = h("div", {});
    let metricsDoc = null;
    try { metricsDoc = await api("GET", `/runs/${id}/metrics`); } catch (e) { metricsDoc = null; }
    const pct = v => `${(-100 * v).toFixed(0)} %`;
    const offPower = metricsDoc && metricsDoc.off_metrics ? metricsDoc.off_metrics.tremor_band_power_rad2 : null;
    const against = p => offPower && p.every(v => v != null) ? ` · power against the exo-off recording (run ${metricsDoc.off_run_id}): WFE ${pct(1 - p[0] / offPower[0])}, RUD ${pct(1 - p[1] / offPower[1])}` : "";
    const tremorText = (what, p, peak) => p.every(v => v != null)
      ? `${what}: WFE ${rmsDeg(p[0]).toFixed(2)}° RMS, peak ${peak[0] == null ? "—" : peak[0].toFixed(1)} Hz · RUD ${rmsDeg(p[1]).toFixed(2)}° RMS, peak ${peak[1] == null ? "—" : peak[1].toFixed(1)} Hz${against(p)}`
      : `${what}: —`;
    const showTremor = f => {
      const sim = f.true_tremor_band_power_rad2 && f.true_tremor_band_power_rad2[0] != null;
      const p = sim ? f.true_tremor_band_power_rad2 : f.tremor_band_power_rad2;
      if (p) tremorNow.textContent = tremorText(`Tremor now (3-12 Hz, the last 2 s${sim ? ", true angle" : ""})`, p, (sim ? f.true_tremor_peak_hz : f.tremor_peak_hz) || [null, null]);
    };
    if (!live && metricsDoc) {
      const m = metricsDoc.metrics;
      tremorNow.textContent = tremorText(`The whole run (3-12 Hz over ${m.analysed_s.toFixed(0)} s)`, m.tremor_band_power_rad2, m.peak_hz);
    }
    const events = h("div", { id: "events", testid: "events" });
    const hl = await (await fetch("/health")).json();
    // the 3D view is loaded on request: without a GPU its software WebGL costs a core or more,
    // which on a small lab PC is time the engine's loop may need
    const viewer = h("div", {});
    if (hl.viewer) {
      // the view is served by the service at /viewer/<ticket>/: a short-lived ticket for this
      // sign-in (the iframe cannot carry the bearer token); its controls are this browser's own
      const open = h("button", { testid: "show-viewer", onclick: async () => {
        try {
          const t = await api("GET", "/viewer-ticket");
          viewer.replaceChildren(h("iframe", { testid: "viewer", src: t.url, title: "3D view", class: "viewer-frame" }));
        } catch (e) { status(`3D view: ${e.message}`, true); }
      } }, "Show the 3D view");
      viewer.append(open);
    } else viewer.append(h("p", { testid: "viewer-off" }, "The 3D view is off (tawe serve --no-viewer)."));
    const isAdmin = S.role === "admin";
    const clearBtn = h("button", {
      testid: "clear-estop", class: "clear-estop", disabled: !isAdmin,
      title: isAdmin ? "release the E-STOP latch: runs can be created again" : "admins only",
      onclick: async () => {
        try { await api("POST", `/runs/${id}/clear-estop`); status("E-STOP cleared: runs can be created again"); await pollHealth(); clearBox.hidden = true; }
        catch (e) { status(`clear E-STOP: ${e.message}`, true); }
      },
    }, "Clear E-STOP");
    const clearBox = h("p", { class: "latched-box", hidden: true }, "This run latched the E-STOP: no run can be created until an admin clears it. ", clearBtn);
    const exportBtn = fmt => h("button", { testid: `export-${fmt}`, onclick: () => download(`/runs/${id}/export?format=${fmt}`, `run-${id}.${fmt}`) }, `Export ${fmt.toUpperCase()}`);
    const sets = [run.parameter_set_id ? `parameter set ${run.parameter_set_id}` : "no parameter set",
      run.safety_limits_id ? `safety limits ${run.safety_limits_id}` : "default safety limits"].join(" · ");
    // replay: this run's recorded inputs through the pipeline again (with another parameter set,
    // or its own), into a new run shown with this one overlaid (server/replays.py)
    const replaySet = h("select", { testid: "replay-set" }, h("option", { value: "" }, "its own parameters"),
      (await api("GET", "/parameter-sets")).slice().reverse().map(p => h("option", { value: p.id }, `${p.name} v${p.version}`)));
    const replayBox = h("span", {},
      run.replay_of ? h("span", { testid: "replay-of" }, "Replay of ", h("a", { href: `#/run/${run.replay_of}` }, `run ${run.replay_of}`),
        run.timing && run.timing.max_abs_diff ? ` — largest difference from it: ${Math.max(...Object.values(run.timing.max_abs_diff)).toExponential(2)}` : "", " · ") : "",
      h("span", { hidden: live }, replaySet, " ", h("button", { testid: "replay", disabled: !canWrite(), onclick: async () => {
        try {
          const r = await api("POST", `/runs/${id}/replay`, replaySet.value ? { parameter_set_id: Number(replaySet.value) } : {});
          location.hash = `#/run/${r.id}`;
        } catch (e) { status(`replay: ${e.message}`, true); }
      } }, "Replay")));
    const root = h("div", {},
      h("section", { class: "controls" }, h("h2", {}, `Run ${id}`),
        btn("arm", "Arm"), btn("start", "Start"), btn("stop", "Stop"),
        h("span", {}, " keys: ", h("kbd", {}, "a"), " ", h("kbd", {}, "s"), " ", h("kbd", {}, "x"), " · E-STOP ", h("kbd", {}, "Esc")),
        h("form", { class: "inline-form", onsubmit: async ev => {
          ev.preventDefault();
          try { await api("POST", `/runs/${id}/markers`, { label: marker.value || "marker" }); marker.value = ""; } catch (e) { status(e.message, true); }
        } }, marker, h("button", { disabled: !canWrite() }, "Mark")),
        h("p", { class: "muted" }, sets, " · ", timing), exportBtn("csv"), " ", exportBtn("parquet"), " ", exportBtn("mat"), clearBox,
        replayBox),
      h("section", {}, h("h3", {}, live ? "Live (the last 10 s, 30 frames a second)" : "The whole run (recorded samples; markers and trips as vertical lines)"), tremorNow, spectrumBox, charts),
      h("section", {}, h("h3", {}, "3D view: forearm, hand and the exoskeleton at the live state (viser)"), viewer),
      h("section", {}, h("h3", {}, "Events"), events));

    const plots = runCharts(charts, tmax, live ? 300 : Infinity, run.replay_of ? withOriginal(CHARTS) : CHARTS);
    let raf = 0;
    const draw = () => { plots.draw(); raf = requestAnimationFrame(draw); };
    raf = requestAnimationFrame(draw);
    const showTiming = f => {
      if (f.compute_s != null) timing.textContent = `cycle ${f.cycle} · compute ${(f.compute_s * 1e6).toFixed(0)} µs · period ${(f.period_s * 1e3).toFixed(2)} ms`;
    };

    let ws = null;
    if (live) {
      ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws/runs/${id}/telemetry?hz=30`);
      ws.onopen = () => ws.send(JSON.stringify({ token: S.token }));
      ws.onmessage = m => { const d = JSON.parse(m.data); if (d.frame) { plots.push(d.frame); showTiming(d.frame); showTremor(d.frame); } };
    } else {  // a finished run: all of it, decimated to ≤ 3000 points, with its tremor power and events
      const every = Math.max(1, Math.ceil(run.sample_count / 3000));
      const [s, tp, ev, orig] = await Promise.all([api("GET", `/runs/${id}/samples?every=${every}`),
        api("GET", `/runs/${id}/tremor?window_s=2`), api("GET", `/runs/${id}/events`),
        run.replay_of ? api("GET", `/runs/${run.replay_of}/samples?every=${every}`) : null]);
      const idx = Object.fromEntries(s.columns.map((c, i) => [c, i]));
      const frameOf = (cols, r) => {
        const f = {};
        for (const [c, i] of Object.entries(cols)) { const m = c.match(/^(.*)\[(\d)\]$/); if (m) (f[m[1]] = f[m[1]] || [])[+m[2]] = r[i]; else f[c] = r[i]; }
        return f;
      };
      const oidx = orig ? Object.fromEntries(orig.columns.map((c, i) => [c, i])) : null;
      let w = 0;
      for (const [n, r] of s.rows.entries()) {
        const f = frameOf(idx, r);
        if (orig && orig.rows[n]) {  // the same cycles, the same decimation: row n is the original's row n
          const o = frameOf(oidx, orig.rows[n]);
          Object.assign(f, { orig_rho_rad: o.rho_rad, orig_y_vol_rad: o.y_vol_rad, orig_u_out_nm: o.u_out_nm });
        }
        while (w + 1 < tp.t_s.length && Math.abs(tp.t_s[w + 1] - f.t_s) < Math.abs(tp.t_s[w] - f.t_s)) w += 1;
        if (tp.t_s.length && Math.abs(tp.t_s[w] - f.t_s) <= tp.window_s / 2) {
          f.tremor_band_power_rad2 = tp.measured_rad2[w];
          f.true_tremor_band_power_rad2 = tp.true_rad2 ? tp.true_rad2[w] : [null, null];
        }
        plots.push(f);
      }
      plots.marks(ev.filter(e => e.kind === "marker" || e.kind === "trip" || (e.kind === "command" && ["start", "stop"].includes(e.cause))));
      // the tremor spectrum the metrics judge, against the subject's exo-off recording
      try {
        const sp = await api("GET", `/runs/${id}/spectrum`);
        const el = h("div", { testid: "spectrum-chart", class: "chart" }, h("div", { class: "chart-title" },
          `Spectrum of the wrist angles over the analysed rows (deg²/Hz, log scale)${sp.off_run_id ? `, dashed: the exo-off recording (run ${sp.off_run_id})` : ""}; the tremor band is 3-12 Hz`));
        spectrumBox.replaceChildren(el);
        const adv = sp.feedback_advice;
        if (adv) {
          const pct = d => `${Math.round(100 * adv.high_fraction[d])} %`;
          const why = adv.recommended === "shaped"
            ? "the quiet tremor-band-shaped feedback suits (examples/shaped_*.toml)"
            : "the shaped feedback would amplify it; the BMFLC over 3-12 Hz (wide_band) suits";
          const saved = h("span", { testid: "advice-saved" });
          const save = h("button", { testid: "advice-save", disabled: !canWrite(), onclick: async () => {
            // the advice's [controller] keys as a parameter set, to choose when creating the next run
            const values = Object.fromEntries(Object.entries(adv.controller).map(([k, v]) => [`controller.${k}`, v]));
            try {
              const ps = await api("POST", "/parameter-sets", { name: `feedback-${adv.recommended}`, values });
              saved.textContent = ` saved as parameter set ${ps.name} v${ps.version}`;
            } catch (e) { saved.textContent = ` not saved: ${e.message}`; }
          } }, "Save as a parameter set");
          spectrumBox.append(h("p", { testid: "feedback-advice", class: "muted" },
            `Exo-off recording (run ${adv.off_run_id}): ${pct("wfe")} WFE / ${pct("rud")} RUD of the 3-12 Hz power above 6.5 Hz`
            + ` (peaks ${adv.peak_hz.wfe.toFixed(1)} / ${adv.peak_hz.rud.toFixed(1)} Hz): ${why}. Keys: ${JSON.stringify(adv.controller)} `,
            save, saved));
        }
        const f0 = sp.f_hz.map((f, i) => i).filter(i => sp.f_hz[i] > 0);
        const pick = a => f0.map(i => Math.max(a[i], 1e-12));
        const series = [{}, { label: "WFE", stroke: "#1f77b4" }, { label: "RUD", stroke: "#d62728" }];
        const data = [f0.map(i => sp.f_hz[i]), pick(sp.psd_deg2_hz[0]), pick(sp.psd_deg2_hz[1])];
        if (sp.off_psd_deg2_hz) {
          series.push({ label: "WFE off", stroke: "#1f77b4", dash: [4, 4], width: 1 }, { label: "RUD off", stroke: "#d62728", dash: [4, 4], width: 1 });
          data.push(pick(sp.off_psd_deg2_hz[0]), pick(sp.off_psd_deg2_hz[1]));
        }
        new uPlot({ width: Math.min(1100, document.body.clientWidth - 80), height: 220, scales: { x: { time: false }, y: { distr: 3 } },
          axes: [{ label: "Hz" }, { label: "deg²/Hz" }], series }, data, el);
      } catch (e) { spectrumBox.replaceChildren(h("p", { class: "muted" }, `No spectrum: ${e.message}`)); }
      if (s.rows.length) showTiming(Object.fromEntries(s.columns.map((c, i) => [c, s.rows[s.rows.length - 1][i]])));
    }
    const poll = async () => {
      try {
        const r = await api("GET", `/runs/${id}`);
        if (live && r.final && r.mode === "replay") { route(); return; }  // the replay is done: show it whole, overlaid
        showState(r.state);
        clearBox.hidden = !(S.latched && S.latched.run_id === Number(id));
        const ev = await api("GET", `/runs/${id}/events`);
        events.replaceChildren(...ev.slice(-200).reverse().map(e => h("div", { class: `ev ${e.kind}` }, `${(e.t_s ?? 0).toFixed(3)} s  ${e.kind}  ${e.cause}  ${JSON.stringify(e.values || {})}`)));
        if (r.final && ws) { ws.close(); ws = null; }
      } catch (e) { /* shown by api() */ }
    };
    await poll();
    const timer = setInterval(poll, 1000);
    onLeave(() => { clearInterval(timer); cancelAnimationFrame(raf); if (ws) ws.close(); });
    return root;
  },

  async subject(params, id) {
    // one subject: profile, consent on file, export and withdrawal (admins), sessions and runs
    const [subj, sessions, runs, consents] = await Promise.all([api("GET", `/subjects/${id}`), api("GET", `/sessions?subject_id=${id}`),
      api("GET", "/runs"), api("GET", `/subjects/${id}/consent`)]);
    const bySession = {};
    for (const r of runs) (bySession[r.session_id] = bySession[r.session_id] || []).push(r);
    const err = h("div", { class: "error" });
    const form = consentInputs();
    const record = h("form", {
      onsubmit: async ev => {
        ev.preventDefault();
        const body = form.value();
        if (!body) { err.textContent = "give the form's version and the day it was signed"; return; }
        try { await api("POST", `/subjects/${id}/consent`, body); await route(); } catch (e) { err.textContent = e.message; }
      },
    }, h("h4", {}, "Record a signed consent"), form.node, h("button", { testid: "record-consent", disabled: !canWrite() }, "Record consent"), err);
    // a visit: its medication state, then its page (checklist, runs, report)
    const med = h("select", { testid: "session-medication" }, [["unknown", "medication: unknown"], ["on", "on tremor medication"],
      ["off", "off tremor medication"], ["none", "takes none"]].map(([v, l]) => h("option", { value: v }, l)));
    const sesNotes = h("input", { testid: "session-notes", placeholder: "notes (optional)", size: 30 });
    const newSession = h("form", { class: "inline-form", onsubmit: async ev => {
      ev.preventDefault();
      try {
        const ses = await api("POST", "/sessions", { subject_id: subj.id, medication_state: med.value, notes: sesNotes.value });
        location.hash = `#/session/${ses.id}`;
      } catch (e) { err.textContent = e.message; }
    } }, h("button", { testid: "new-session", disabled: !canWrite() }, "New session"), " ", med, " ", sesNotes);
    const profile = h("p", { testid: "subject-profile" }, [subj.kind === "bench" ? "bench subject (not a person)" : "person",
      subj.year_of_birth ? `born ${subj.year_of_birth}` : "", subj.sex, `${subj.handedness}-handed`.replace("unknown-handed", "handedness unknown"),
      subj.diagnosis.replace("_", " "), `affected side: ${subj.affected_side}`].filter(Boolean).join(" · "));
    const consentList = consents.length
      ? h("ul", { testid: "consent-list" }, consents.map(c => h("li", {}, `${c.form_version}, signed ${c.consented_on}, recorded by ${c.recorded_by} ${c.recorded_at.replace("T", " ").slice(0, 16)}`)))
      : h("p", { testid: "consent-list", class: subj.kind === "person" ? "error" : "muted" }, subj.kind === "person" ? "No consent on file: no run can start." : "A bench subject needs no consent.");
    const admin = S.role !== "admin" ? "" : h("div", { class: "danger" }, h("h3", {}, "The subject's data"),
      h("button", { testid: "export-subject", onclick: () => download(`/subjects/${id}/export`, `subject-${subj.code}.zip`) }, "Export everything (ZIP)"), " ",
      h("button", { testid: "withdraw-subject", onclick: async () => {
        const typed = prompt(`Withdrawal deletes every session, run and sample of ${subj.code} for good (export first if it is to be handed over). Type the code to confirm:`);
        if (typed !== subj.code) return;
        try { const r = await api("POST", `/subjects/${id}/withdraw`, { reason: "withdrawn at the subject's request" }); status(`${r.code} withdrawn: ${r.deleted.runs} runs deleted`); location.hash = "#/subjects"; }
        catch (e) { err.textContent = e.message; }
      } }, "Withdraw…"));
    return h("section", {}, h("h2", {}, `Subject ${subj.code}`), profile, subj.notes ? h("p", {}, subj.notes) : "",
      h("h3", {}, "Consent"), consentList, subj.kind === "person" ? record : "",
      h("p", {}, h("a", { href: `#/new?subject=${subj.id}` }, "New run"), " · ", h("a", { href: `#/sets?subject=${subj.id}` }, "safety limits")),
      newSession,
      sessions.length ? "" : h("p", { class: "muted" }, "No sessions yet."),
      sessions.slice().reverse().map(ses => h("div", { class: "session", testid: `session-${ses.id}` },
        h("h3", {}, h("a", { href: `#/session/${ses.id}`, testid: `session-link-${ses.id}` }, `Session ${ses.id}`),
          ` · ${ses.created_at.replace("T", " ").slice(0, 16)}`, ` · medication ${ses.medication_state}`, ses.notes ? ` · ${ses.notes}` : ""),
        h("table", {}, h("tbody", {}, (bySession[ses.id] || []).map(r => h("tr", {},
          h("td", {}, h("a", { href: `#/run/${r.id}` }, `run ${r.id}`)), h("td", {}, r.state), h("td", {}, `${r.sample_count} samples`),
          h("td", {}, (r.scenario.controller || {}).kind || ""), h("td", {}, r.reason))))))), admin);
  },

  async session(params, id, onLeave) {
    // one visit: the pre-session checklist (the arm gate of a person's runs), the device
    // self-test run from here, an admin's override, and the session's runs
    const ses = await api("GET", `/sessions/${id}`);
    const [subj, runs] = await Promise.all([api("GET", `/subjects/${ses.subject_id}`), api("GET", `/runs?session_id=${id}`)]);
    const err = h("div", { class: "error", testid: "checklist-error" });
    const box = h("div", { testid: "checklist" });
    const when = t => t ? t.replace("T", " ").slice(0, 16) : "";
    let timer = 0;
    const drafts = {};  // notes typed and not yet saved: a re-render (another item ticked) keeps them
    const show = async () => {
      const [cl, tests] = await Promise.all([api("GET", `/sessions/${id}/checklist`), api("GET", `/sessions/${id}/selftests`)]);
      const running = tests.length > 0 && tests[tests.length - 1].state === "running";
      const rows = cl.items.map(it => {
        const note = h("input", { placeholder: "note (optional)", size: 28, value: drafts[it.item] ?? it.note, testid: `note-${it.item}`,
          oninput: () => { drafts[it.item] = note.value; } });
        const act = it.item === "selftest"
          ? h("button", { testid: "run-selftest", disabled: !canWrite() || running, onclick: async () => {
              try { await api("POST", `/sessions/${id}/selftests`); await show(); } catch (e) { err.textContent = e.message; }
            } }, running ? "Self-test running…" : "Run the self-test")
          : h("button", { testid: `tick-${it.item}`, disabled: !canWrite(), onclick: async () => {
              try { await api("PUT", `/sessions/${id}/checklist/${it.item}`, { done: !it.done, note: note.value }); delete drafts[it.item]; err.textContent = ""; await show(); }
              catch (e) { err.textContent = e.message; }
            } }, it.done ? "Take back" : "Done");
        return h("tr", { testid: `item-${it.item}`, class: it.done ? "ok" : "" },
          h("td", { class: "mark" }, it.done ? "✓" : "✗"), h("td", {}, it.label),
          h("td", { class: "muted" }, it.by ? `${it.by} ${when(it.at)}` : ""), h("td", {}, it.item === "selftest" ? it.note : note), h("td", {}, act));
      });
      const verdict = !cl.required ? "A bench subject: runs need no checklist."
        : cl.complete ? "Complete: runs of this session can be armed."
        : cl.override ? `Incomplete, overridden by ${cl.override.by} (${when(cl.override.at)}): ${cl.override.note}`
        : `Incomplete: arming is refused until ${cl.missing.join(", ")}.`;
      const reason = h("input", { testid: "override-reason", size: 50, placeholder: "why the session may go on (kept in the audit log)" });
      const admin = S.role !== "admin" || !cl.required || cl.complete ? "" : cl.override
        ? h("p", {}, h("button", { testid: "withdraw-override", onclick: async () => {
            try { await api("DELETE", `/sessions/${id}/checklist/override`); await show(); } catch (e) { err.textContent = e.message; }
          } }, "Withdraw the override"))
        : h("form", { class: "inline-form danger", onsubmit: async ev => {
            ev.preventDefault();
            try { await api("POST", `/sessions/${id}/checklist/override`, { reason: reason.value }); await show(); } catch (e) { err.textContent = e.message; }
          } }, "Admin: ", reason, " ", h("button", { testid: "override-checklist" }, "Override"));
      const last = tests[tests.length - 1];
      const detailBox = last && last.state !== "running" ? h("details", { testid: "selftest-result" },
        h("summary", {}, `Self-test ${last.id}: ${last.state}`, last.problems.length ? ` — ${last.problems.join("; ")}` : "", last.error ? ` — ${last.error}` : ""),
        h("p", { class: "muted" }, last.emulated ? "Against the emulated servos and sensor board: every injected fault must be detected." : "On the device: timing and a clean sensor stream."),
        last.result.dxl_cycle_us_p99 != null ? h("p", {}, `servo bus cycle p99 ${last.result.dxl_cycle_us_p99.toFixed(0)} µs over ${last.result.dxl_cycles} cycles,`,
          ` ${last.result.dxl_failures} failed; sensor frames ${last.result.sensor_frames} of ${last.result.sensor_frames_expected}`,
          last.result.faults ? `; faults detected ${last.result.faults.filter(f => f.detected).length} of ${last.result.faults.length}` : "") : "") : "";
      box.replaceChildren(h("p", { testid: "checklist-verdict", class: cl.armable ? "" : "error" }, verdict),
        h("table", { class: "checklist" }, h("tbody", {}, rows)), detailBox, admin);
      clearTimeout(timer);
      if (running) timer = setTimeout(() => show().catch(() => {}), 1000);
    };
    await show();
    onLeave(() => clearTimeout(timer));
    // the clinical scales (server/scales.py): per scale, one column per time point, an item left
    // at "—" is not rated (the subject could not do it), not a 0; saving a column enters that form
    const [defs, scaleDoc] = await Promise.all([api("GET", "/scales"), api("GET", `/sessions/${id}/scales`)]);
    const scalesBox = h("div", { testid: "scales" });
    const showScales = doc => {
      const rated = Object.fromEntries(doc.ratings.map(r => [`${r.scale}/${r.timepoint}`, r]));
      scalesBox.replaceChildren(...defs.map(d => {
        const serr = h("div", { class: "error", testid: `scale-error-${d.scale}` });
        const cells = {};
        const rows = d.items.map(it => h("tr", {}, h("td", {}, it.number), h("td", {}, it.label), h("td", { class: "muted" }, it.side),
          d.timepoints.map(tp => {
            const r = rated[`${d.scale}/${tp}`];
            const sel = h("select", { testid: `score-${d.scale}-${tp}-${it.key}`, disabled: !canWrite() },
              h("option", { value: "" }, "—"), d.scores.map(v => h("option", { value: v, selected: r && r.scores[it.key] === v }, String(v))));
            (cells[tp] = cells[tp] || {})[it.key] = sel;
            return h("td", {}, sel);
          })));
        const save = tp => async () => {
          serr.textContent = "";
          const scores = Object.fromEntries(Object.entries(cells[tp]).filter(([, el]) => el.value !== "").map(([k, el]) => [k, Number(el.value)]));
          try { await api("POST", `/sessions/${id}/scales`, { scale: d.scale, timepoint: tp, scores }, true); showScales(await api("GET", `/sessions/${id}/scales`)); }
          catch (e) { serr.textContent = e.detail ? e.detail.map(x => `${(x.loc || []).slice(2).join(".") || "the form"}: ${x.msg}`).join("; ") : e.message; }
        };
        const total = tp => { const r = rated[`${d.scale}/${tp}`]; return r ? `${r.total} / ${r.max_total}${r.complete ? "" : ` (${r.rated} of ${r.items} items)`} · ${r.rated_by} ${when(r.rated_at)}` : "not entered"; };
        const ch = doc.changes.find(c => c.scale === d.scale);
        return h("details", { class: "scale", open: true, testid: `scale-${d.scale}` }, h("summary", {}, d.name),
          h("table", { class: "scale-form" },
            h("thead", {}, h("tr", {}, h("th", {}, "item"), h("th", {}, ""), h("th", {}, "side"), d.timepoints.map(tp => h("th", {}, tp)))),
            h("tbody", {}, rows),
            h("tfoot", {},
              h("tr", {}, h("td", { colspan: 3 }, "total"), d.timepoints.map(tp => h("td", { testid: `scale-total-${d.scale}-${tp}` }, total(tp)))),
              h("tr", {}, h("td", { colspan: 3 }, ""), d.timepoints.map(tp => h("td", {},
                h("button", { testid: `save-${d.scale}-${tp}`, disabled: !canWrite(), onclick: save(tp) }, `Save ${tp}`)))))),
          h("p", { testid: `scale-change-${d.scale}` }, ch ? `Change after − before: ${ch.change > 0 ? "+" : ""}${ch.change} (${ch.before} → ${ch.after}, over the ${ch.items} items rated at both)` : ""),
          h("p", { class: "muted" }, d.reference), serr);
      }), doc.superseded ? h("p", { class: "muted" }, `${doc.superseded} earlier form(s) superseded, kept in the record.`) : "");
    };
    showScales(scaleDoc);
    // the range-of-motion test (server/rom.py): a run with the exoskeleton transparent, its
    // proposal on a plot, adjusted in degrees and accepted as the subject's next limits version
    const kindOf = r => (r.scenario.controller || {}).kind || "off";
    const ended = runs.filter(r => r.final && r.sample_count > 0);
    const romBox = h("div", { testid: "rom" });
    const romRuns = ended.filter(r => ["transparent", "off"].includes(kindOf(r)));
    const romPick = h("select", { testid: "rom-run" }, romRuns.slice().reverse().map(r => h("option", { value: r.id }, `run ${r.id} (${kindOf(r)}, ${r.sample_count} samples)`)));
    const margin = h("input", { type: "number", min: 0, max: 20, step: 0.5, value: 5, size: 4, testid: "rom-margin" });
    const romErr = h("div", { class: "error", testid: "rom-error" });
    const propose = async () => {
      romErr.textContent = "";
      let p;
      try { p = await api("GET", `/runs/${romPick.value}/rom?margin_deg=${margin.value}`); } catch (e) { romErr.textContent = e.message; return; }
      const names = [["soft", 0, 0], ["soft", 0, 1], ["hard", 0, 0], ["hard", 0, 1], ["soft", 1, 0], ["soft", 1, 1], ["hard", 1, 0], ["hard", 1, 1]];
      const inputs = names.map(([kind, j, k]) => h("input", { type: "number", step: 0.5, size: 6, value: p[`${kind}_deg`][j][k], testid: `rom-${kind}-${j ? "rud" : "wfe"}-${k ? "hi" : "lo"}` }));
      const value = (kind, j, k) => Number(inputs[names.findIndex(n => n[0] === kind && n[1] === j && n[2] === k)].value);
      const plotEl = h("div", { class: "chart", testid: "rom-plot" });
      const line = (kind, j, k) => p.plot.t_s.map(() => value(kind, j, k));
      const draw = () => {
        plotEl.replaceChildren();
        const lines = [];
        for (const j of [0, 1]) for (const kind of ["soft", "hard"]) for (const k of [0, 1]) lines.push([`${["WFE", "RUD"][j]} ${kind}`, ["#1f77b4", "#ff7f0e"][j], kind === "soft" ? [6, 3] : [2, 2], line(kind, j, k)]);
        new uPlot({ width: Math.min(1000, document.body.clientWidth - 80), height: 260, scales: { x: { time: false } }, axes: [{ label: "s" }, { label: "deg" }],
          series: [{}, { label: "WFE y", stroke: "#1f77b4" }, { label: "RUD y", stroke: "#ff7f0e" }, ...lines.map(([label, stroke, dash]) => ({ label, stroke, dash, width: 1, points: { show: false } }))] },
        [p.plot.t_s, p.plot.wfe_deg, p.plot.rud_deg, ...lines.map(l => l[3])], plotEl);
      };
      inputs.forEach(el => el.addEventListener("change", draw));
      const accErr = h("div", { class: "error", testid: "rom-accept-error" });
      const accept = async () => {
        accErr.textContent = "";
        const rad = v => v * Math.PI / 180;
        const pair = (kind, j) => [rad(value(kind, j, 0)), rad(value(kind, j, 1))];
        const limits = { ...((p.current || {}).limits || {}), rom_soft_rad: [pair("soft", 0), pair("soft", 1)], rom_hard_rad: [pair("hard", 0), pair("hard", 1)] };
        try {
          const v = await api("POST", "/safety-limits", { subject_id: p.subject_id, limits }, true);
          romBox.replaceChildren(h("p", { testid: "rom-accepted" }, `Accepted as ${subj.code}'s safety limits v${v.version}: soft WFE ${value("soft", 0, 0)}…${value("soft", 0, 1)}°, RUD ${value("soft", 1, 0)}…${value("soft", 1, 1)}°; hard WFE ${value("hard", 0, 0)}…${value("hard", 0, 1)}°, RUD ${value("hard", 1, 0)}…${value("hard", 1, 1)}°.`));
        } catch (e) { accErr.textContent = e.detail ? e.detail.map(x => `${(x.loc || []).slice(2).join(".")}: ${x.msg}`).join("; ") : e.message; }
      };
      const cell = (kind, j) => [inputs[names.findIndex(n => n[0] === kind && n[1] === j && n[2] === 0)], " … ", inputs[names.findIndex(n => n[0] === kind && n[1] === j && n[2] === 1)]];
      romBox.replaceChildren(
        h("p", {}, `Observed over ${p.analysed_s.toFixed(0)} s: WFE ${p.observed_deg[0][0]}…${p.observed_deg[0][1]}°, RUD ${p.observed_deg[1][0]}…${p.observed_deg[1][1]}°.`,
          p.current ? ` In force now: v${p.current.version}.` : " In force now: the defaults."),
        plotEl,
        h("table", { class: "scale-form" }, h("thead", {}, h("tr", {}, h("th", {}, "degrees"), h("th", {}, "soft (output beyond is removed)"), h("th", {}, "hard (torque off beyond)"))),
          h("tbody", {}, [0, 1].map(j => h("tr", {}, h("td", {}, ["WFE", "RUD"][j]), h("td", {}, cell("soft", j)), h("td", {}, cell("hard", j)))))),
        h("p", {}, h("button", { testid: "rom-accept", disabled: !canWrite(), onclick: accept }, "Accept as the subject's new safety limits")), accErr);
      draw();
    };
    const romForm = romRuns.length
      ? h("p", {}, "From ", romPick, ", hard limits ", margin, "° outside the observed range: ", h("button", { testid: "rom-propose", onclick: propose }, "Propose limits"))
      : h("p", { class: "muted" }, "No ended run with the exoskeleton transparent yet: start one from \"New run\" with the rom_test example while the subject moves slowly through their comfortable range.");
    // the actuator check (server/actuator_check.py): exo on at rest against the exo-off recording
    const checks = await api("GET", `/sessions/${id}/actuator-checks`);
    const onRuns = ended.filter(r => kindOf(r) !== "off" && !(r.scenario.controller || {}).active);
    const acPick = h("select", { testid: "ac-run" }, onRuns.slice().reverse().map(r => h("option", { value: r.id }, `run ${r.id} (${kindOf(r)})`)));
    const acMax = h("input", { type: "number", min: 0.1, max: 10, step: 0.05, value: 1, size: 4, testid: "ac-max-ratio" });
    const acErr = h("div", { class: "error", testid: "ac-error" });
    const acList = h("ul", { testid: "ac-list" }, checks.map(a => h("li", { class: a.passed ? "" : "error" }, `check ${a.id} (run ${a.run_id} against off run ${a.off_run_id}, ${a.by} ${when(a.at)}): ${a.passed ? "passed" : "FAILED"} — ${a.message}`)));
    const acForm = onRuns.length ? h("p", {}, "Check ", acPick, " at most ", acMax, "× the exo-off 3-12 Hz power: ",
      h("button", { testid: "ac-check", disabled: !canWrite(), onclick: async () => {
        acErr.textContent = "";
        try { await api("POST", `/sessions/${id}/actuator-checks`, { run_id: Number(acPick.value), max_ratio: Number(acMax.value) }); location.reload(); }
        catch (e) { acErr.textContent = e.message; }
      } }, "Check"))
      : h("p", { class: "muted" }, "No ended run at rest with the exoskeleton on (passive) yet: record one, and an exo-off one, in this session.");
    return h("section", {}, h("h2", {}, `Session ${ses.id}`),
      h("p", { testid: "session-head" }, "Subject ", h("a", { href: `#/subject/${subj.id}` }, subj.code), ` · ${when(ses.created_at)} · medication ${ses.medication_state}`,
        ses.notes ? ` · ${ses.notes}` : ""),
      h("h3", {}, "Before the session"), box, err,
      h("h3", {}, "Runs"), h("p", {}, h("a", { href: `#/new?subject=${subj.id}&session=${ses.id}`, testid: "session-new-run" }, "New run or protocol in this session")),
      runs.length ? h("table", {}, h("tbody", {}, runs.map(r => h("tr", {},
        h("td", {}, h("a", { href: `#/run/${r.id}` }, `run ${r.id}`)), h("td", {}, r.state), h("td", {}, `${r.sample_count} samples`),
        h("td", {}, (r.scenario.controller || {}).kind || ""), h("td", {}, r.reason))))) : h("p", { class: "muted" }, "No runs yet."),
      h("h3", {}, "Range of motion"), romForm, romErr, romBox,
      h("h3", {}, "Actuator check"), h("p", { class: "muted" }, "At rest, the exoskeleton on must not add oscillation: until a check has passed, runs with the active term are not armed."),
      acForm, acErr, acList,
      h("h3", {}, "Clinical scales"), scalesBox,
      h("h3", {}, "Report"),
      h("p", {}, "Everything of this session, one section to a page, as it is filed (blinded blocks stay blinded): ",
        h("button", { testid: "report-pdf", onclick: () => download(`/sessions/${id}/report?format=pdf`, `session-${id}-${subj.code}.pdf`) }, "Download the report (PDF)"), " ",
        h("button", { testid: "report-html", onclick: () => download(`/sessions/${id}/report?format=html`, `session-${id}-${subj.code}.html`) }, "HTML")));
  },

  async sets(params) {
    // parameter sets and per-subject safety limits; the forms come from the API (the engine's
    // parameter catalogue) and every 422 is shown next to the field it names
    const [catalogue, psets, subjects] = await Promise.all([api("GET", "/parameter-sets/catalogue"), api("GET", "/parameter-sets"), api("GET", "/subjects")]);
    const fmt = v => JSON.stringify(v);
    const fieldErrors = (e, prefix) => {  // {key: message} from a 422's loc, for the fields under `prefix`
      const out = {};
      for (const d of (e.detail || [])) {
        const loc = (d.loc || []).filter(x => x !== "body");
        if (loc[0] === prefix) out[loc.slice(1).join(".") || "_"] = d.msg;
      }
      return out;
    };
    // ---- parameter sets
    const psList = h("tbody", {}, psets.slice().reverse().map(p => h("tr", {},
      h("td", {}, p.id), h("td", {}, `${p.name} v${p.version}`), h("td", {}, p.locked ? "locked (used by a run)" : ""),
      h("td", { class: "mono" }, Object.entries(p.values).map(([k, v]) => `${k} = ${fmt(v)}`).join("\n")))));
    const keys = h("datalist", { id: "param-keys" }, catalogue.map(c => h("option", { value: c.key }, c.live ? "may change while running" : "")));
    const rows = h("div", { testid: "ps-rows" });
    const psErr = h("div", { class: "error", testid: "ps-error" });
    const addRow = (key = "", value = "") => {
      const k = h("input", { list: "param-keys", placeholder: "section.field", value: key, class: "ps-key", size: 30 });
      const v = h("input", { placeholder: "value (JSON)", value, class: "ps-value mono", size: 40 });
      const err = h("div", { class: "error field-error" });
      const hint = h("span", { class: "muted ps-hint" });
      const describe = () => {  // the engine's default and whether it may change while running
        const c = catalogue.find(c => c.key === k.value.trim());
        v.placeholder = c ? `default ${fmt(c.value)}` : "value (JSON)";
        hint.textContent = c ? (c.live ? " may change while running" : " only while disarmed") : k.value.trim() ? " not a known parameter" : "";
      };
      k.addEventListener("input", describe);
      const row = h("div", { class: "ps-row" }, k, " = ", v, hint, " ", h("button", { type: "button", onclick: () => row.remove() }, "remove"), err);
      row.dataset.key = key;
      rows.append(row);
      return row;
    };
    const psName = h("input", { testid: "ps-name", placeholder: "name, e.g. soft-gains" });
    const psForm = h("form", {
      onsubmit: async ev => {
        ev.preventDefault();
        psErr.textContent = "";
        const values = {};
        for (const row of rows.children) {
          const k = row.querySelector(".ps-key"), v = row.querySelector(".ps-value"), err = row.querySelector(".field-error");
          err.textContent = "";
          row.dataset.key = k.value.trim();
          if (!k.value.trim()) continue;
          if (!v.value.trim()) { err.textContent = `enter a value (${v.placeholder})`; return; }
          try { values[k.value.trim()] = JSON.parse(v.value); } catch (e) { err.textContent = "not valid JSON (a number, true/false, a list like [0.2, 0.2] or a quoted string)"; return; }
        }
        try {
          await api("POST", "/parameter-sets", { name: psName.value.trim(), values }, true);
          location.hash = "#/sets?saved=" + Date.now();
        } catch (e) {
          const errs = fieldErrors(e, "values");
          let shown = false;
          for (const row of rows.children) if (errs[row.dataset.key]) { row.querySelector(".field-error").textContent = errs[row.dataset.key]; shown = true; }
          const rest = Object.entries(fieldErrors(e, "name")).map(([, m]) => `name: ${m}`);
          psErr.textContent = rest.join("\n") || (shown ? "" : e.message);
        }
      },
    }, h("label", {}, "Name"), psName, h("label", {}, "Parameters (keys from the engine's catalogue; the engine validates them)"), rows,
      h("p", {}, h("button", { type: "button", testid: "ps-add-row", onclick: () => addRow() }, "Add a parameter"), " ",
        h("button", { testid: "ps-save", disabled: !canWrite() }, "Save as a new version")), psErr, keys);
    addRow();
    // ---- safety limits of one subject
    const subj = h("select", { testid: "limits-subject" }, subjects.map(x => h("option", { value: x.id, selected: String(x.id) === params.get("subject") }, x.code)));
    const limList = h("tbody");
    // one input per declared limit: bounds, step, unit and doc come from its declaration
    const limitSpecs = catalogue.filter(c => c.key.startsWith("safety."));
    const defaults = Object.fromEntries(limitSpecs.map(c => [c.key.slice(7), c.value]));
    const limInputs = {};
    const DEG = 57.29578;
    const limFields = limitSpecs.map(c => {
      const name = c.key.slice(7), v = c.value;
      const err = h("div", { class: "error field-error", testid: `limit-error-${name}` });
      const safer = { lower: "while armed only lower", higher: "while armed only higher", inside: "while armed only narrower" }[c.tighter] || "";
      const title = `${c.doc}${c.unit ? ` [${c.unit}]` : ""}${safer ? `; ${safer}` : ""}`;
      let inputs;
      if (Array.isArray(v)) {  // range of motion: [[lo, hi] WFE, [lo, hi] RUD] in rad, edited in degrees
        inputs = v.flat().map((x, k) => h("input", { type: "number", step: "0.5", value: (x * DEG).toFixed(1), size: 6,
          min: c.minimum == null ? null : (c.minimum * DEG).toFixed(1), max: c.maximum == null ? null : (c.maximum * DEG).toFixed(1),
          testid: `limit-${name}-${k}`, title: ["WFE lower", "WFE upper", "RUD lower", "RUD upper"][k] + ` (deg): ${title}` }));
      } else {
        inputs = [h("input", { type: "number", step: c.kind === "int" ? "1" : "any", value: v, testid: `limit-${name}`, title,
          min: c.minimum, max: c.maximum })];
      }
      limInputs[name] = inputs;
      const unit = Array.isArray(v) ? " (deg: WFE lower, upper; RUD lower, upper)" : c.unit ? ` (${c.unit})` : "";
      return h("div", { class: "limit" }, h("label", { title }, name.replaceAll("_", " ") + unit), inputs, err);
    });
    const limErr = h("div", { class: "error", testid: "limits-error" });
    const loadLimits = async () => {
      if (!subj.value) return;
      const rows = await api("GET", `/safety-limits?subject_id=${subj.value}`);
      limList.replaceChildren(...rows.slice().reverse().map(r => h("tr", {}, h("td", {}, r.id), h("td", {}, `v${r.version}`),
        h("td", { class: "mono" }, Object.entries(r.limits).map(([k, v]) => `${k} = ${fmt(v)}`).join("  ")))));
    };
    subj.addEventListener("change", loadLimits);
    const limForm = h("form", {
      novalidate: true,  // min/max are hints; the service judges and its 422 is shown at the field
      onsubmit: async ev => {
        ev.preventDefault();
        limErr.textContent = "";
        for (const el of limForm.querySelectorAll(".field-error")) el.textContent = "";
        const limits = {};
        for (const [name, inputs] of Object.entries(limInputs)) {
          const nums = inputs.map(i => Number(i.value));
          limits[name] = Array.isArray(defaults[name]) ? [[nums[0] / 57.29578, nums[1] / 57.29578], [nums[2] / 57.29578, nums[3] / 57.29578]] : nums[0];
        }
        try {
          await api("POST", "/safety-limits", { subject_id: Number(subj.value), limits }, true);
          limErr.textContent = "";
          status("safety limits saved as a new version");
          await loadLimits();
        } catch (e) {
          const errs = fieldErrors(e, "limits");
          for (const [name, msg] of Object.entries(errs)) { const el = $(`[data-testid="limit-error-${name}"]`, limForm); if (el) el.textContent = msg; else limErr.textContent += `${name}: ${msg}\n`; }
          if (!Object.keys(errs).length) limErr.textContent = e.message;
        }
      },
    }, h("label", {}, "Subject"), subj, h("div", { class: "limits" }, limFields),
      h("p", {}, h("button", { testid: "limits-save", disabled: !canWrite() || !subjects.length }, "Save as a new version")), limErr);
    await loadLimits();
    return h("div", {},
      h("section", {}, h("h2", {}, "Parameter sets"), h("table", {}, h("thead", {}, h("tr", {}, ["id", "name", "", "values"].map(c => h("th", {}, c)))), psList)),
      h("section", {}, h("h3", {}, "New parameter set"), psForm),
      h("section", {}, h("h2", {}, "Safety limits (per subject, versioned)"), limForm,
        h("table", {}, h("thead", {}, h("tr", {}, ["id", "version", "limits (SI)"].map(c => h("th", {}, c)))), limList)));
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

function consentInputs() {
  // a signed consent form: its version and the day it was signed (both, or neither)
  const version = h("input", { testid: "consent-version", placeholder: "form version, e.g. ICF-2.1" });
  const day = h("input", { testid: "consent-date", type: "date", max: new Date().toISOString().slice(0, 10) });
  return {
    node: h("div", { class: "grid" }, h("label", {}, "Form version"), version, h("label", {}, "Signed on"), day),
    value: () => (version.value.trim() && day.value ? { form_version: version.value.trim(), consented_on: day.value } : null),
    clear: () => { version.value = day.value = ""; },
  };
}

async function download(path, name) {  // with the Authorization header: the token never goes in a URL
  const r = await fetch(path, { headers: { "Authorization": `Bearer ${S.token}` } });
  if (!r.ok) { status(`${name}: ${detail(await r.json())}`, true); return; }
  const a = h("a", { href: URL.createObjectURL(await r.blob()), download: name });
  a.click();
  URL.revokeObjectURL(a.href);
}

let routeSeq = 0;  // the newest route() owns the page: a slower, older view must not replace it

async function route() {
  const seq = ++routeSeq;
  if (S.view) { S.view(); S.view = null; }
  if ($("#status").className === "error") status("");  // an error belongs to the page it happened on
  const [path, query] = location.hash.slice(1).split("?");
  const parts = (path || "/").split("/").filter(Boolean);
  const params = new URLSearchParams(query || "");
  if (!S.token && parts[0] !== "login" && parts[0] !== "setup") { location.hash = "#/login"; return; }
  $("#nav").hidden = !S.token;
  $("#sign-out").hidden = !S.token;
  connectRelay();
  $("#who").textContent = S.token ? `${S.name} (${S.role})${canWrite() ? "" : " — read only"}` : "";
  const name = parts[0] || "subjects";
  const view = views[name] || views.subjects;
  // a view's teardown (timers, sockets) runs when the page leaves it, or at once if a newer
  // route began while it was still loading (e.g. the landing page after sign-in, then a link)
  const teardown = [];
  const onLeave = f => { if (seq === routeSeq) teardown.push(f); else f(); };
  try {
    const node = await view(params, parts[1], onLeave);
    if (seq !== routeSeq) { teardown.forEach(f => f()); return; }
    S.view = () => teardown.forEach(f => f());
    $("#view").replaceChildren(node);
  } catch (e) { if (seq === routeSeq && e.message !== "unauthorized") status(e.message, true); }
}
window.addEventListener("hashchange", route);
pollHealth();
route();
