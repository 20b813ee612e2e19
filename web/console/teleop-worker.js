/* pliant console: the operator session's socket (/ws/teleop?client=console) and the teleop sender,
 * in a worker thread so that the 3D view's rendering (software WebGL can block the page's main
 * thread for most of a second) never delays a target: the flight core's deadman trips 0.5 s after
 * the last one.
 *
 * The page's main thread owns the inputs (keys, gamepad, focus) and posts them here whenever they
 * change and at least every tick. The worker sends targets at a steady rate while the posted input
 * is active and fresh; when the keys are released, the gamepad is idle, the window loses focus, or
 * the page stops posting for `input_stale_ms` (it hangs), it sends nothing and the core holds.
 *
 * After a protection (a hold, the fold retract, a landing, a kill: the flight core's safety
 * contract) the core refuses this stream until it resumes on a fresh operator action: the worker then
 * sends nothing until every key is released, and resumes ({"resume": true}) with the next press. A
 * key that was held when the protection began never moves the robot again by itself.
 */
"use strict";
let cfg = null;
let urls = []; // the teleop gateway first, then the page's own origin
let at = 0;
let ws = null;
let input = null;
let lastInput = 0;
let live = false;
let p = null;
let h = null;
let last = 0;
let id = 0;
let resync = false;
// "": sending; "release": refused by a protection, waiting for every key to be released;
// "press": released, the next press resumes
let gate = "";
const pending = new Map();

const clamp = (x, a, b) => Math.min(b, Math.max(a, x));

onmessage = (ev) => {
  const m = ev.data;
  if (m.type === "connect") {
    cfg = m.cfg;
    urls = m.urls;
    connect();
    setInterval(tick, 1000 / cfg.teleop.rate_hz);
  } else if (m.type === "input") {
    input = m;
    lastInput = performance.now();
  } else if (m.type === "send") {
    if (!send(m.msg, m.kind)) postMessage({ type: "reply", kind: m.kind, d: { ok: false, message: "this console's session is not connected" } });
  }
};

function connect() {
  let opened = false;
  ws = new WebSocket(urls[at]);
  ws.onopen = () => {
    opened = true;
  };
  ws.onmessage = (e) => {
    const d = JSON.parse(e.data);
    if (d.hello || d.notice) {
      postMessage({ type: "server", d });
      return;
    }
    const kind = pending.get(d.id);
    pending.delete(d.id);
    // Refused or clamped at a limit: start again from where the core holds the target. A warning
    // alone (say, "kept the arm's lateral offset") is no reason: the target was applied as sent, and
    // starting again from the page's last snapshot (older than the stream) would undo the last
    // steps on every frame (R/F did nothing in flight, where the arm has a lateral offset).
    if (kind === "teleop" && (!d.ok || (d.applied && d.applied.clamped))) {
      resync = true;
    }
    const r = d.refusal;
    if (kind === "teleop" && r && (r.kind === "resume" || r.kind === "protection" || r.kind === "stale") && !gate) {
      gate = "release"; // the core holds: this stream waits for a fresh action
      postMessage({ type: "gate", gate, protection: r.name || r.kind });
    }
    if (kind === "resume" && d.ok && gate) {
      gate = ""; // resumed: the stream acts again (a key still held moves the robot from here on)
      postMessage({ type: "gate", gate });
    }
    postMessage({ type: "reply", kind, d });
  };
  ws.onclose = (e) => {
    live = false;
    postMessage({ type: "closed", code: e.code, reason: e.reason });
    // Never opened (the gateway's port not reachable from here, or restarting): try the next
    // address; a socket that did open reconnects where it was.
    if (!opened) at = (at + 1) % urls.length;
    setTimeout(connect, opened ? 1500 : 300);
  };
}

function send(msg, kind) {
  if (!ws || ws.readyState !== WebSocket.OPEN) return false;
  id += 1;
  pending.set(id, kind || "teleop");
  if (pending.size > 500) pending.delete(pending.keys().next().value);
  ws.send(JSON.stringify({ ...msg, id }));
  return true;
}

function tick() {
  const now = performance.now();
  const fresh = input !== null && now - lastInput < cfg.teleop.input_stale_ms;
  const active = fresh && input.active && input.base;
  if (!active) {
    if (live) {
      live = false;
      postMessage({ type: "live", live: false, why: fresh || input === null ? "released" : "the page stopped responding" });
    }
    if (gate === "release" && fresh) {
      gate = "press"; // every key released: the next press resumes
      postMessage({ type: "gate", gate });
    }
    return;
  }
  if (gate === "release") return; // still held since the protection: nothing, not even a heartbeat
  const b = input.base;
  if (!live || resync) {
    p = b.p.slice();
    h = b.h;
    resync = false;
    last = now;
  }
  if (!live) {
    live = true;
    postMessage({ type: "live", live: true });
  }
  const dt = Math.min(0.2, (now - last) / 1000);
  last = now;
  const v = input.v;
  const yaw = (b.yaw_deg * Math.PI) / 180; // the heading frame: forward along the heading
  const step = cfg.teleop.speed_m_s * input.scale * dt;
  let sent = false;
  const extra = gate === "press" ? { resume: true } : {};
  if (gate === "press") {
    gate = "";
    postMessage({ type: "gate", gate });
  }
  if (v.fwd || v.right || v.up) {
    p[0] += (Math.cos(yaw) * v.fwd - Math.sin(yaw) * v.right) * step;
    p[1] += (Math.sin(yaw) * v.fwd + Math.cos(yaw) * v.right) * step;
    p[2] -= v.up * step; // NED: up is -z
    sent = send({ p_WE_m: p, mode: input.mode, ...extra }) || sent;
  }
  if (v.dh) {
    h = clamp(h + v.dh * cfg.teleop.height_mm_s * input.scale * dt, cfg.arm.z_mm[0], cfg.arm.z_mm[1]);
    sent = send({ height_mm: h, ...(sent ? {} : extra) }) || sent;
  }
  if (!sent) send({ heartbeat: true, ...extra });
}
