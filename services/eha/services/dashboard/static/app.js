// eha dashboard page: one websocket of frames (<= 30 Hz, decimated by the server), uPlot charts.
// No build step: plain browser JavaScript next to the vendored uPlot.
"use strict";

const $ = (id) => document.getElementById(id);
const MAX_KEEP_S = 600;          // longest window; older rows are dropped
const MAX_EVENTS_SHOWN = 200;
// window.__dash: measurements read by the browser test and tools/bench/bench_dashboard.py
const stats = { paints: [], frameMs: [], frames: 0, bytes: 0, connects: 0 };
window.__dash = stats;

const COLS = {
  control: ["t", "reference", "velocity", "u", "sol_y", "sol_z", "w_f", "dof_set"],
  sensor: ["t", "p_a", "p_b", "x"],
  fault: ["t", "dof", "leak_lpm", "bulk_modulus_mpa"],
};
const ident = (v) => v;
const scaled = (k) => (v) => (v === null ? null : v * k);
// Each chart: the group it draws from and its series [column, label, colour, transform, scale].
const CHARTS = [
  { id: "ch-velocity", group: "control", title: "velocity and reference [m/s]",
    series: [["reference", "reference", "#888", ident, "y"], ["velocity", "velocity", "#1f77b4", ident, "y"]] },
  { id: "ch-position", group: "sensor", title: "rod position [mm]",
    series: [["x", "x", "#2ca02c", scaled(1e3), "y"]] },
  { id: "ch-pressure", group: "sensor", title: "chamber pressures [MPa]",
    series: [["p_a", "P_A", "#d62728", scaled(1e-6), "y"], ["p_b", "P_B", "#9467bd", scaled(1e-6), "y"]] },
  { id: "ch-motor", group: "control", title: "motor command u [V], solenoids (right)",
    series: [["u", "u", "#ff7f0e", ident, "y"], ["sol_y", "sol Y", "#17becf", ident, "sol"],
             ["sol_z", "sol Z", "#8c564b", ident, "sol"]] },
  { id: "ch-arbiter", group: "control", title: "arbiter weight w_F and DoF_set",
    series: [["w_f", "w_F", "#e377c2", ident, "y"], ["dof_set", "DoF_set", "#7f7f7f", ident, "y"]] },
  { id: "ch-fault", group: "fault", title: "Degree of Fault (left), leak estimate and threshold [L/min] (right)",
    series: [["dof", "DoF", "#bcbd22", ident, "y"], ["leak_lpm", "leak", "#d62728", ident, "lpm"],
             ["threshold", "threshold", "#000", ident, "lpm"]] },
];

let cfg = null;
let windowS = 10;
let paused = false;
let dirty = false;
let summary = null;
let threshold = null;
let lastPaintedSeq = null;
const charts = [];

function makeChart(spec) {
  const el = $(spec.id);
  const width = Math.max(300, el.clientWidth || 600);
  const scales = { x: { time: false } };
  const axes = [{ label: "t [s]" }, { scale: "y" }];
  if (spec.series.some((s) => s[4] !== "y")) {
    const right = spec.series.find((s) => s[4] !== "y")[4];
    scales[right] = right === "sol" ? { range: [-0.1, 1.1] } : {};
    axes.push({ scale: right, side: 1, grid: { show: false } });
  }
  const opts = {
    title: spec.title, width, height: 150, scales, axes, legend: { live: false },
    cursor: { drag: { x: false, y: false } },
    series: [{ label: "t" }].concat(spec.series.map((s) => ({
      label: s[1], stroke: s[2], scale: s[4], width: 1.25, spanGaps: true,
      dash: s[0] === "threshold" ? [6, 4] : undefined,
    }))),
  };
  const xs = [];
  const ys = spec.series.map(() => []);
  const plot = new uPlot(opts, [xs].concat(ys), el);
  return { spec, plot, xs, ys };
}

function resetGroup(group) {
  for (const c of charts) if (c.spec.group === group) { c.xs.length = 0; c.ys.forEach((y) => (y.length = 0)); }
}

function appendSeries(group, cols) {
  const idx = {};
  COLS[group].forEach((name, i) => (idx[name] = i));
  const t = cols[0];
  for (const c of charts) {
    if (c.spec.group !== group) continue;
    for (let r = 0; r < t.length; r++) c.xs.push(t[r]);
    c.spec.series.forEach((s, j) => {
      const y = c.ys[j];
      if (s[0] === "threshold") { for (let r = 0; r < t.length; r++) y.push(threshold); return; }
      const col = cols[idx[s[0]]];
      for (let r = 0; r < t.length; r++) y.push(s[3](col[r]));
    });
    // Drop what is older than the longest window, in batches (splice is O(n)).
    const last = c.xs[c.xs.length - 1];
    if (c.xs.length && c.xs[0] < last - MAX_KEEP_S - 10) {
      let k = 0;
      while (k < c.xs.length && c.xs[k] < last - MAX_KEEP_S) k++;
      c.xs.splice(0, k);
      c.ys.forEach((y) => y.splice(0, k));
    }
  }
}

function newestT() {
  let t = -Infinity;
  for (const c of charts) if (c.xs.length) t = Math.max(t, c.xs[c.xs.length - 1]);
  return t;
}

function redraw() {
  if (paused || !dirty) return;
  dirty = false;
  const t0 = performance.now();
  const tmax = newestT();
  for (const c of charts) {
    c.plot.batch(() => {
      c.plot.setData([c.xs].concat(c.ys), false);
      if (isFinite(tmax)) c.plot.setScale("x", { min: tmax - windowS, max: tmax });
    });
  }
  const seq = summary && summary.control ? summary.control.seq : null;
  stats.frameMs.push(performance.now() - t0);
  if (stats.frameMs.length > 5000) stats.frameMs.splice(0, 1000);
  if (seq !== null && seq !== lastPaintedSeq) {
    lastPaintedSeq = seq;
    // The next animation frame starts after this one has been rendered: its time is the pixel's.
    requestAnimationFrame(() => {
      stats.paints.push([seq, performance.timeOrigin + performance.now()]);
      if (stats.paints.length > 20000) stats.paints.splice(0, 5000);
    });
  }
}

let socket = null;
let ackDue = false;
let frameWorkMs = 0;   // time spent on the last frame: decoding and appending it, then drawing it
let nextAckAt = 0;
// At most this share of the page's main thread goes to frames. On a machine short of CPU a frame takes
// longer, so the page asks for the next one later and stays responsive (to its user, and to scripts).
const MAX_BUSY_SHARE = 0.25;
const MAX_ACK_DELAY_MS = 500;  // the wait never makes the view staler than this beyond the frame's own time
function loop() {
  const t0 = performance.now();
  redraw();
  frameWorkMs += performance.now() - t0;
  // Acknowledge the frame once it is drawn (or the view is paused): the server sends the next one only then.
  if (ackDue && socket && socket.readyState === WebSocket.OPEN) {
    if (nextAckAt === 0) {
      nextAckAt = performance.now() + Math.min(MAX_ACK_DELAY_MS, frameWorkMs * (1 / MAX_BUSY_SHARE - 1));
    }
    if (performance.now() >= nextAckAt) {
      socket.send("drawn");
      ackDue = false;
      nextAckAt = 0;
      frameWorkMs = 0;
    }
  }
  requestAnimationFrame(loop);
}

// -- values panel -----------------------------------------------------------------------------
const sign = (v, d) => (v >= 0 ? "+" : "") + v.toFixed(d);
function setVal(id, text, src, cls) {
  const el = $(id);
  el.textContent = text;
  if (src) { el.dataset.t = src.t; el.dataset.seq = src.seq; el.classList.toggle("stale", !!src.stale); }
  if (cls !== undefined) el.className = cls + (src && src.stale ? " stale" : "");
}

function showSummary(s) {
  summary = s;
  const banner = $("norig");
  if (!s.running) {
    banner.hidden = false;
    banner.textContent = `No rig is running: no service of rig '${cfg.rig}' is alive and no sample has arrived ` +
      `(hub ${cfg.hub.join(", ")}). Start the rig, e.g. with \`eha up\`; this page follows by itself.`;
  } else banner.hidden = true;
  const c = s.control;
  if (c) {
    setVal("val-t", c.t.toFixed(3), c);
    setVal("val-velocity", sign(c.velocity, 4), c);
    setVal("val-reference", sign(c.reference, 4), c);
    setVal("val-u", sign(c.u, 2), c);
    setVal("val-sol", `${c.sol_y ? "Y on" : "Y off"} / ${c.sol_z ? "Z on" : "Z off"}`, c);
    setVal("val-latch", c.latched ? `closed, DoF_set ${c.dof_set.toFixed(3)}` : "open", c, c.latched ? "warn" : "");
    setVal("val-wf", c.w_f.toFixed(3), c);
    $("mode").textContent = `mode ${c.mode}${c.profile ? " (" + c.profile + ")" : ""}`;
  }
  const p = s.sensor;
  if (p) {
    setVal("val-x", (p.x * 1e3).toFixed(2), p);
    setVal("val-p_a", (p.p_a / 1e6).toFixed(3), p);
    setVal("val-p_b", (p.p_b / 1e6).toFixed(3), p);
  }
  threshold = s.threshold_lpm;
  setVal("val-threshold", threshold === null ? "unknown" : threshold.toFixed(2));
  const f = s.fault;
  if (f) {
    setVal("val-dof", f.dof.toFixed(3), f, f.detected ? "warn" : "");
    // A detector that cannot decide says why (valve closed, too little motion, warming up): never silent.
    setVal("val-undecidable", f.decidable ? "" : `undecidable: ${f.reason}`, f, f.decidable ? "" : "warn");
    setVal("val-decidable-fraction", (100 * f.decidable_fraction).toFixed(1) + " %", f);
    setVal("val-leak", f.leak_lpm === null ? "–" : f.leak_lpm.toFixed(2), f,
      f.leak_lpm !== null && threshold !== null && f.leak_lpm > threshold ? "warn" : "");
    setVal("val-beta", f.bulk_modulus_mpa === null ? "–" : f.bulk_modulus_mpa.toFixed(0), f);
    setVal("val-fault", `${f.detected ? "DETECTED " : ""}${f.fault_type}${f.dormant ? " (detector dormant)" : ""}` +
      ` [${f.method}]`, f, f.detected ? "warn" : "");
  }
  const g = s.guard;
  if (g) {
    setVal("val-guard", g.tripped ? `TRIPPED: ${g.reason}` : g.armed ? "armed" : `disarmed${g.reason ? ": " + g.reason : ""}`,
      g, g.tripped ? "bad" : g.armed ? "ok" : "");
  }
  setVal("val-late", s.late_rate === null ? "–" : (100 * s.late_rate).toFixed(3) + " % of accepted");
  showServices(s.services);
  $("ingest").textContent = "dashboard ingest: " + Object.entries(s.ingest)
    .filter(([k]) => !k.startsWith("received")).map(([k, v]) => `${k.replace(/eha\/[^/]+\//, "")}=${v}`)
    .join("  ");
}

let servicesShownAt = 0;
function showServices(services) {
  const now = performance.now();
  const table = $("services");
  for (const [name, v] of Object.entries(services)) {
    let row = document.getElementById("svc-" + name);
    if (!row) {
      row = table.insertRow();
      row.id = "svc-" + name;
      row.innerHTML = `<th>${name}</th><td class="alive"></td><td class="uptime"></td>` +
        `<td><details><summary>counters</summary><pre></pre></details></td>`;
    }
    if (row.dataset.alive !== String(v.alive)) {
      row.dataset.alive = String(v.alive);
      row.dataset.changedWallMs = String(performance.timeOrigin + performance.now());  // read by the browser test
      row.querySelector(".alive").textContent = v.alive ? "alive" : "GONE";
      row.querySelector(".alive").className = "alive " + (v.alive ? "ok" : "bad");
    }
    if (now - servicesShownAt > 500) {
      row.querySelector(".uptime").textContent = v.uptime_s === null ? "" : `up ${v.uptime_s.toFixed(0)} s`;
      row.querySelector("pre").textContent = Object.entries(v.counters).sort()
        .map(([k, n]) => `${k} ${n}`).join("\n");
    }
  }
  if (now - servicesShownAt > 500) servicesShownAt = now;
}

function addEvents(events) {
  const list = $("events");
  for (const e of events) {
    const li = document.createElement("li");
    li.dataset.kind = e.kind;
    const clock = new Date(e.wall * 1000).toLocaleTimeString();
    li.textContent = `${clock}${e.t === null ? "" : "  t=" + e.t.toFixed(2) + " s"}  ${e.text}`;
    li.className = "ev-" + e.kind;
    list.prepend(li);
  }
  while (list.children.length > MAX_EVENTS_SHOWN) list.lastChild.remove();
}

// -- operator actions --------------------------------------------------------------------------
const FORMS = [
  ["inject_leakage", [["lpm", "L/min", 7]]],
  ["inject_bulk_modulus", [["value", "Pa", 3e8]]],
  ["clear_fault", []],
  ["set_load", [["mass", "kg", 163]]],
  ["maintenance_done", []],
  ["arm", []],
  ["disarm", []],
  ["record_start", [["path", "directory", null]]],
  ["record_stop", []],
];

function buildActions() {
  $("actions").hidden = false;
  const box = $("action-forms");
  for (const [name, fields] of FORMS) {
    const row = document.createElement("div");
    row.className = "action";
    const inputs = fields.map(([arg, unit, def]) => {
      const input = document.createElement("input");
      input.name = arg;
      input.value = def === null ? cfg.record_dir : def;
      input.size = arg === "path" ? 16 : 7;
      const label = document.createElement("label");
      label.append(input, " " + unit);
      row.append(label);
      return input;
    });
    const button = document.createElement("button");
    button.textContent = cfg.actions[name];
    button.dataset.action = name;
    button.onclick = () => {
      const args = {};
      for (const i of inputs) args[i.name] = i.name === "path" ? i.value : Number(i.value);
      const detail = Object.entries(args).map(([k, v]) => `${k} = ${v}`).join(", ");
      confirmThen(`On rig '${cfg.rig}': ${cfg.actions[name]}${detail ? " (" + detail + ")" : ""}?`,
        () => send(name, args));
    };
    row.prepend(button);
    box.append(row);
  }
}

function confirmThen(text, then) {
  const dlg = $("confirm");
  $("confirm-text").textContent = text;
  $("confirm-yes").onclick = () => { dlg.close(); then(); };
  $("confirm-no").onclick = () => dlg.close();
  dlg.showModal();
}

async function send(name, args) {
  const ack = $("ack");
  ack.hidden = false;
  ack.className = "ack";
  ack.textContent = `${cfg.actions[name]}: waiting for the acknowledgement …`;
  let out;
  try {
    const r = await fetch("/api/action", { method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ action: name, args }) });
    out = await r.json();
  } catch (err) {
    out = { ok: false, service: "", message: `dashboard unreachable: ${err}` };
  }
  ack.dataset.ok = String(out.ok);
  ack.className = "ack " + (out.ok ? "ok" : "refused");
  ack.textContent = (out.ok ? "acknowledged by " : "REFUSED" + (out.service ? " by " : "")) +
    `${out.service}: ${out.message}`;
}

// -- connection ---------------------------------------------------------------------------------
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  socket = ws;
  ws.onopen = () => {
    stats.connects += 1;
    $("conn").textContent = "live";
    $("conn").className = "badge ok";
    for (const g of Object.keys(COLS)) resetGroup(g);  // the server starts this socket from its history
  };
  ws.onmessage = (msg) => {
    const t0 = performance.now();
    const frame = JSON.parse(msg.data);
    stats.frames += 1;
    stats.bytes += msg.data.length;
    for (const g of frame.reset) resetGroup(g);
    showSummary(frame.summary);
    for (const [g, cols] of Object.entries(frame.series)) appendSeries(g, cols);
    if (frame.events.length) addEvents(frame.events);
    dirty = true;
    frameWorkMs += performance.now() - t0;
    // A hidden tab draws nothing (no animation frames): it acknowledges on a slow timer instead.
    if (document.hidden) {
      frameWorkMs = 0;
      setTimeout(() => ws.readyState === WebSocket.OPEN && ws.send("hidden"), 500);
    }
    else ackDue = true;
  };
  ws.onclose = () => {
    $("conn").textContent = "dashboard server unreachable, retrying";
    $("conn").className = "badge bad";
    setTimeout(connect, 1000);
  };
}

function setWindow(s) {
  windowS = s;
  for (const b of document.querySelectorAll("button.win")) b.classList.toggle("on", Number(b.dataset.window) === s);
  dirty = true;
}

async function main() {
  cfg = await (await fetch("/api/config")).json();
  $("rig").textContent = `rig ${cfg.rig}`;
  document.title = `eha ${cfg.rig}`;
  $("role").textContent = cfg.operator ? "operator" : "read-only";
  $("role").className = "badge " + (cfg.operator ? "warn" : "");
  for (const spec of CHARTS) charts.push(makeChart(spec));
  for (const b of document.querySelectorAll("button.win")) b.onclick = () => setWindow(Number(b.dataset.window));
  $("pause").onclick = () => {
    paused = !paused;
    $("pause").textContent = paused ? "resume view" : "pause view";
    $("pause").classList.toggle("on", paused);
    dirty = true;
  };
  setWindow(10);
  if (cfg.operator) buildActions();
  window.addEventListener("resize", () => {
    for (const c of charts) c.plot.setSize({ width: $(c.spec.id).clientWidth, height: 150 });
  });
  connect();
  requestAnimationFrame(loop);
}

main();
