// flowavoid ground station: polls /state.json, refreshes /frame.jpg, posts /estop.
// No external resources; plain DOM.
"use strict";

const POLL_MS = 200;
const $ = (id) => document.getElementById(id);
let shownVersion = -1;
let imageLoading = false;
let failures = 0;
// The session's token, embedded in the page: the server refuses an e-stop POST without it.
const TOKEN = (document.querySelector('meta[name="flowavoid-token"]') || {}).content || "";

function fmt(value, digits, unit) {
  if (value === null || value === undefined || Number.isNaN(value)) return "-";
  return Number(value).toFixed(digits) + (unit || "");
}

// The same formats as the annotated video (flowavoid.viz.labels): "TTC 1.8 s" / "TTC -", "+14 deg".
function signed(value, digits) {
  if (value === null || value === undefined || !Number.isFinite(Number(value))) return "-";
  const rounded = Number(Number(value).toFixed(digits));  // -0.001 -> -0 -> "+0.00", as on the video
  return (rounded >= 0 ? "+" : "") + rounded.toFixed(digits);
}

function fmtTTC(seconds) {
  if (seconds === null || seconds === undefined || !Number.isFinite(Number(seconds)) || Number(seconds) <= 0) {
    return "TTC -";
  }
  return "TTC " + Number(seconds).toFixed(1) + " s";
}

function fmtBearing(deg) {
  const text = signed(deg, 0);
  return text === "-" ? "- deg" : text + " deg";
}

function setText(id, text) {
  const el = $(id);
  if (el.textContent !== String(text)) el.textContent = String(text);
}

function render(state) {
  const cmd = state.command || {};
  const sup = state.supervisor || {};
  const flight = state.flight || {};
  const tel = state.telemetry || {};
  const frame = state.frame || {};
  const estop = state.estop || {};

  setText("label", cmd.label || "-");
  setText("reason", cmd.reason || "");
  setText("velocity", `fwd ${signed(cmd.forward_mps, 2)} lat ${signed(cmd.lateral_mps, 2)} ` +
          `vert ${signed(cmd.vertical_mps, 2)} m/s, yaw ${signed(cmd.yaw_rate_dps, 1)} dps`);
  const supEl = $("supervisor-state");
  setText("supervisor-state", sup.state || "-");
  supEl.className = "state " + (sup.state || "");
  setText("supervisor-reason", sup.rule ? `${sup.rule}: ${sup.reason}` : "");
  setText("planner", state.planner ? state.planner.label : "-");
  setText("flight-status", (flight.status || "-") + (flight.end_reason ? ` (${flight.end_reason})` : ""));
  setText("battery", fmt(tel.battery_pct, 0, " %"));
  setText("height", fmt(tel.height_m, 2, " m"));
  setText("frame-index", frame.index === null || frame.index === undefined ? "-" : frame.index);
  setText("frame-age", fmt(frame.age_s, 2));
  setText("step", flight.step === undefined ? "-" : flight.step);
  setText("flight-time", fmt(flight.t_s, 1));
  setText("frame-counter", state.frame_version || 0);

  const mode = $("mode");
  if (flight.vehicle !== undefined) {
    mode.textContent = (flight.armed ? "ARMED " : "DRY RUN ") + flight.vehicle;
    mode.className = "badge " + (flight.armed ? "armed" : "dry");
  }

  const status = $("estop-status");
  if (!estop.triggered && flight.vehicle !== undefined && !status.classList.contains("triggered")) {
    setText("estop-status", flight.armed ? "e-stop ready: press to land now"
                                         : "dry run: motors are off; the e-stop ends the flight");
  }
  if (estop.triggered) {
    status.textContent = `E-STOP triggered (${estop.source}): ${estop.reason}`;
    status.className = "estop-status triggered";
    $("estop").classList.add("sent");
  }

  const near = state.near_field || {};
  const loom = near.looming || {};
  setText("looming", loom.valid ? `${fmtTTC(loom.ttc_s)} ${loom.source || ""}` : "-");
  setText("corridor", near.corridor_occupancy === null || near.corridor_occupancy === undefined
    ? "-" : `${Math.round(100 * near.corridor_occupancy)} %`);

  const threats = state.threats || [];
  setText("threat-count", threats.length);
  const body = $("threats").tBodies[0];
  body.replaceChildren(...threats.map((t) => {
    const tr = document.createElement("tr");
    if (t.in_corridor) tr.className = "corridor";
    const id = t.track_id === undefined || t.track_id < 0 ? "-" : "#" + t.track_id;
    for (const v of [id, fmtBearing(t.bearing_deg), fmtBearing(t.elevation_deg), fmtTTC(t.ttc_s),
                     t.in_corridor ? "yes" : "no", fmt(t.confidence, 2)]) {
      const td = document.createElement("td");
      td.textContent = v;
      tr.appendChild(td);
    }
    return tr;
  }));

  if ((state.frame_version || 0) > shownVersion && !imageLoading && state.frame_version > 0) {
    imageLoading = true;
    const version = state.frame_version;
    const img = $("view");
    img.onload = () => { shownVersion = version; imageLoading = false; };
    img.onerror = () => { imageLoading = false; };
    img.src = "/frame.jpg?v=" + version;
  }
}

async function poll() {
  try {
    const response = await fetch("/state.json", { cache: "no-store" });
    if (!response.ok) throw new Error("HTTP " + response.status);
    render(await response.json());
    failures = 0;
    $("link").textContent = "live";
    $("link").className = "badge dry";
  } catch (err) {
    failures += 1;
    if (failures > 2) {
      $("link").textContent = "ground station link lost";
      $("link").className = "badge lost";
    }
  } finally {
    setTimeout(poll, POLL_MS);
  }
}

async function estop() {
  const button = $("estop");
  button.classList.add("sent");
  $("estop-status").textContent = "E-STOP sent...";
  $("estop-status").className = "estop-status triggered";
  try {
    const response = await fetch("/estop", { method: "POST", body: "", headers: { "X-Flowavoid-Token": TOKEN } });
    const reply = await response.json();
    if (!response.ok || !reply.estop) throw new Error(reply.error || "HTTP " + response.status);
  } catch (err) {
    $("estop-status").textContent = "E-STOP FAILED: " + err.message + " (use Ctrl-C in the terminal)";
  }
}

$("estop").addEventListener("click", estop);
document.addEventListener("keydown", (event) => {
  if (event.code === "Space" || event.code === "Escape") {
    event.preventDefault();
    estop();
  }
});
poll();
