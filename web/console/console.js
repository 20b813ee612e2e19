/* pliant operator console: status bar, alerts, controls, teleop, missions and plots around the
 * viser 3D view. Plain JavaScript, no libraries, nothing fetched from outside this server.
 *
 * Data in:  /ws/state (snapshots, ~20 Hz), /console/alerts (the flight core's alerts, mirrored by
 *           the front, polled; every level and severity shown comes from the core, verbatim),
 *           /api/missions/{id} (a running mission), /ws/teleop (this page's operator session).
 * Commands: POST /console/command with this page's session key (the page's clicks act as its
 *           session: refused unless it holds control), POST /api/vehicle/kill and /reset (confirm).
 * Teleop:   /ws/teleop?client=console: targets only while a key or the gamepad is active and the
 *           window has focus; silence is the deadman (the flight core holds the robot).
 */
"use strict";
(function () {
  const CFG = JSON.parse(document.getElementById("pliant-config").textContent);
  const OP = CFG.role === "operator";
  const REPLAY = CFG.replay || null; // `pliant replay`: the recorded robot, nothing to command
  const $ = (id) => document.getElementById(id);
  const WS = location.origin.replace(/^http/, "ws"); // from the browser's own location, never a header
  // The operator session's socket goes to the teleop gateway (its own process and port: teleop
  // never waits behind this page's HTTP, 3D view and state streams) when the server has one.
  const TWS = CFG.teleop_port
    ? `${location.protocol === "https:" ? "wss" : "ws"}://${location.hostname}:${CFG.teleop_port}`
    : WS;
  const num = (x) => typeof x === "number" && isFinite(x);
  const fmt = (x, d = 2) => (num(x) ? Number(x).toFixed(d) : "–");
  const clamp = (x, a, b) => Math.min(b, Math.max(a, x));
  const hhmmss = (t) => new Date(t * 1000).toLocaleTimeString([], { hour12: false });

  const st = {
    snap: null,
    rx: 0,
    freshAt: 0,
    down: false,
    askedToken: false,
    session: 0,
    key: "",
    teleop: null,
    teleopUp: false,
    view: "",
    alertSeq: 0,
    alerts: new Map(),
    localN: 0,
    gate: "",
    mission: null,
    missionDoc: null,
    hist: [],
    prevHolder: null,
  };

  // --- small UI helpers ------------------------------------------------------------------------

  function toast(kind, text, ms = 6000) {
    const el = document.createElement("div");
    el.className = `toast ${kind}`;
    el.textContent = text;
    $("toasts").appendChild(el);
    setTimeout(() => el.remove(), ms);
    while ($("toasts").children.length > 5) $("toasts").firstChild.remove();
  }

  /** The one confirmation for every action that moves or stops the robot: a dialog that says what
   * will happen, Cancel focused (Escape or a tap cancels), and the action's button confirms only
   * when held down for `holdMs` (a pointer, a gloved finger, or Space/Enter held): a stray tap or a
   * key bounce never moves the robot. Resolves true once held, false when cancelled. */
  function confirmDialog(title, body, yes, danger, holdMs = 800) {
    return new Promise((resolve) => {
      const d = $("confirm");
      const btn = $("confirm-yes");
      $("confirm-title").textContent = title;
      $("confirm-body").textContent = body;
      $("confirm-body").style.whiteSpace = "pre-line";
      $("confirm-yes-label").textContent = `Hold: ${yes || "OK"}`;
      $("confirm-hint").textContent = `Hold the button ${(holdMs / 1000).toFixed(1)} s to confirm; release early to think again.`;
      d.classList.toggle("danger", !!danger);
      d.returnValue = "";
      let timer = null, start = 0, raf = 0;
      const fill = $("confirm-fill");
      const stop = () => {
        if (timer) clearTimeout(timer);
        timer = null;
        cancelAnimationFrame(raf);
        fill.style.width = "0%";
      };
      const grow = () => {
        fill.style.width = `${clamp((performance.now() - start) / holdMs, 0, 1) * 100}%`;
        if (timer) raf = requestAnimationFrame(grow);
      };
      const begin = (ev) => {
        if (ev) ev.preventDefault();
        if (timer) return;
        start = performance.now();
        timer = setTimeout(() => {
          timer = null;
          d.close("ok");
        }, holdMs);
        raf = requestAnimationFrame(grow);
      };
      btn.onpointerdown = (ev) => {
        btn.setPointerCapture && ev.pointerId !== undefined && btn.setPointerCapture(ev.pointerId);
        begin(ev);
      };
      btn.onpointerup = btn.onpointercancel = btn.onpointerleave = stop;
      btn.onkeydown = (ev) => {
        if (ev.key === " " || ev.key === "Enter") begin(ev);
      };
      btn.onkeyup = (ev) => {
        if (ev.key === " " || ev.key === "Enter") stop();
      };
      btn.onclick = (ev) => ev.preventDefault(); // a click alone does not confirm
      d.onclose = () => {
        stop();
        resolve(d.returnValue === "ok");
      };
      d.showModal();
      $("confirm-no").focus();
    });
  }

  /** A notice of this page only, in the alert list. The same notice again (say, "teleop stopped: the
   * page stopped responding" on a starved phone) folds into its row: a count and the latest time. */
  function localAlert(severity, source, text) {
    const t = Date.now() / 1000;
    for (const a of st.alerts.values()) {
      if (a.key.startsWith("local-") && a.severity === severity && a.source === source && a.text === text) {
        a.count += 1;
        a.t_wall = t;
        renderAlerts();
        return;
      }
    }
    st.localN += 1;
    st.alerts.set(`local-${st.localN}`, { key: `local-${st.localN}`, t_wall: t, severity, source, text, count: 1 });
    renderAlerts();
  }

  /** A refusal: a toast; in the alert list only when this page refused it itself (the flight core
   * logs every refusal it makes, with the true time, for every screen and after a reload). */
  function refuse(what, why, byServer) {
    toast("error", `${what} refused: ${why}`);
    if (!byServer) localAlert("info", "this page", `${what} not sent: ${why}`);
  }

  async function post(path, body) {
    const headers = { "Content-Type": "application/json" };
    if (st.key) headers["X-Pliant-Session-Key"] = st.key; // this page's principal (who killed, who reset)
    let r;
    try {
      r = await fetch(path, {
        method: "POST",
        headers,
        body: JSON.stringify(body),
        credentials: "same-origin",
      });
    } catch (e) {
      st.down = true;
      throw new Error("no answer from the server (no link): not delivered");
    }
    st.down = false;
    if (r.status === 401) askToken("the server did not accept this browser's sign-in (it may have restarted with a new token)");
    let d = null;
    try {
      d = await r.json();
    } catch (e) {
      d = null;
    }
    if (!r.ok) {
      const det = d && d.detail !== undefined ? d.detail : `${r.status} ${r.statusText}`;
      const e = new Error(typeof det === "string" ? det : JSON.stringify(det));
      e.status = r.status;
      throw e;
    }
    return d;
  }

  async function getJSON(path) {
    let r;
    try {
      r = await fetch(path, { credentials: "same-origin", cache: "no-store" });
    } catch (e) {
      st.down = true; // no answer at all: the server (or the network to it) is down
      throw e;
    }
    st.down = false;
    if (r.status === 401) askToken("the server did not accept this browser's sign-in (it may have restarted with a new token)");
    if (!r.ok) {
      const e = new Error(`${r.status}`);
      e.status = r.status;
      throw e;
    }
    return r.json();
  }

  /** A click: sent with this page's session key; the server says why when it refuses. */
  async function command(name, args, what) {
    if (!st.key) {
      refuse(what, "this console has no operator session yet (connecting)");
      return null;
    }
    try {
      const d = await post("/console/command", { key: st.key, name, args: args || {} });
      for (const w of (d && d.warnings) || []) toast("warning", `${what}: ${w}`);
      return d;
    } catch (e) {
      refuse(what, e.message, !!e.status);
      return null;
    }
  }

  // --- the state stream ------------------------------------------------------------------------

  // Freshness: the data's age is the time since a snapshot with a new seq arrived (a front that
  // repeats the core's last snapshot, or a socket that stays open to a stalled server, is not fresh).
  const STALE_S = 0.75;
  let stateDelay = 1000;
  function connectState() {
    const ws = new WebSocket(`${WS}/ws/state?rate_hz=20`);
    ws.onopen = () => {
      stateDelay = 1000;
      st.stateOpen = true;
    };
    ws.onmessage = (ev) => {
      const s = JSON.parse(ev.data);
      st.rx = performance.now();
      if (!st.snap || s.seq !== st.snap.seq || s.t_s !== st.snap.t_s) st.freshAt = st.rx;
      st.snap = s;
      onSnapshot(st.snap);
    };
    ws.onclose = (ev) => {
      st.stateOpen = false;
      if (ev.code === 4401) askToken("the server no longer accepts this browser's sign-in");
      setTimeout(connectState, stateDelay);
      stateDelay = Math.min(stateDelay * 2, 8000); // back off while the server is down
    };
  }

  /** The data's age in seconds (Infinity: none yet). */
  function dataAge() {
    const at = REPLAY ? st.rx : st.freshAt; // a paused replay repeats its snapshot: fresh while it comes
    return at ? (performance.now() - at) / 1000 : Infinity;
  }

  function ageText(age) {
    if (!isFinite(age)) return "no data";
    return age < 1 ? `${Math.round(age * 1000)} ms` : age < 120 ? `${age.toFixed(age < 10 ? 1 : 0)} s` : `${Math.round(age / 60)} min`;
  }

  /** The whole page says when its data is old: a banner, greyed values, what KILL can and cannot do. */
  function renderFreshness() {
    const age = dataAge();
    // stale past STALE_S; fresh again only after a second of fresh data (no flicker on a busy link)
    const now = performance.now();
    if (age > STALE_S) st.staleAt = now;
    // A replay has no link to lose: no banner before its first snapshot, none while it settles, none
    // while a busy replay server is slow to send; only when the replay server itself has gone (its
    // state socket closed, or no answer at all).
    const gone = !st.stateOpen || st.down;
    const stale = REPLAY ? !!st.snap && gone && age > STALE_S : age > STALE_S || now - (st.staleAt || -1e9) < 1000;
    const top = `${Math.round($("banners").getBoundingClientRect().bottom)}px`;
    if (st.ovTop !== top) $("overlays").style.setProperty("--ov-top", (st.ovTop = top));
    document.body.classList.toggle("stale", stale);
    const b = $("nolink");
    b.hidden = !stale;
    if (!stale) return;
    const down = st.down ? " · the server does not answer" : "";
    // fresh data again, within the second the page waits before it trusts the link: never "0 ms old"
    $("nolink-title").textContent = REPLAY
      ? `REPLAY STOPPED · the replay server does not answer (data ${ageText(age)} old)`
      : !st.snap
      ? `NO LINK · no data yet${down}`
      : age <= STALE_S
        ? "LINK BACK · fresh data again, checking that it stays fresh"
        : `NO LINK · data ${ageText(age)} old${down}`;
    $("nolink-body").textContent = OP
      ? `Every value on this page is the last one received, not the robot now. KILL here is sent only through this link: while it is down a press cannot reach the robot (the page says so if it fails). ` +
        `Without this link the flight core acts by itself: teleop stops within ${CFG.deadman_s} s (the deadman holds the robot), and with the web server gone it holds, then lands.`
      : "Every value on this page is the last one received, not the robot now.";
  }

  // --- signing in again (a server restarted with a new token) ----------------------------------

  function askToken(why) {
    if (st.askedToken) return;
    st.askedToken = true;
    $("signin-why").textContent = why;
    $("signin").hidden = false;
    $("signin-token").focus();
  }

  /** Polling that backs off while the server is away (0.5 s, doubling to 15 s; reset by an answer). */
  function poll(fn, baseMs) {
    let delay = baseMs;
    const run = async () => {
      let ok = true;
      try {
        ok = (await fn()) !== false;
      } catch (e) {
        ok = false;
      }
      delay = ok ? baseMs : Math.min(delay * 2, 15000);
      setTimeout(run, delay);
    };
    setTimeout(run, baseMs);
  }

  // --- the operator session: its socket and the teleop sender live in a worker -----------------

  const tp = { keys: new Set(), live: false, active: false, src: "", lastErr: 0, worker: null };

  function startSession() {
    const w = new Worker("/console/teleop-worker.js");
    tp.worker = w;
    w.onmessage = (ev) => {
      const m = ev.data;
      if (m.type === "server" && m.d.hello) {
        st.session = m.d.hello.session;
        st.key = m.d.hello.key;
        st.teleopUp = true;
        loadView();
        renderFooter();
      } else if (m.type === "server" && m.d.notice) {
        const n = m.d.notice;
        toast(n.severity === "critical" ? "critical" : "warning", n.text);
        localAlert(n.severity || "warning", n.source || "console", n.text);
      } else if (m.type === "reply") {
        onTeleopReply(m.kind, m.d);
      } else if (m.type === "gate") {
        st.gate = m.gate;
        if (m.gate === "release") toast("warning", `Teleop holds (${m.protection}): release the keys, then press again to resume`);
        renderTeleop();
      } else if (m.type === "live") {
        tp.live = m.live;
        tp.liveAt = performance.now();
        if (!m.live && m.why !== "released") localAlert("warning", "this page", `teleop stopped: ${m.why}`);
        renderTeleop();
      } else if (m.type === "closed") {
        const had = st.teleopUp;
        st.teleopUp = false;
        if (st.session) document.cookie = `pliant_view_${st.session}=; path=/viser; max-age=0`; // a closed session's key
        st.key = "";
        st.session = 0;
        tp.live = false;
        if (had) localAlert("warning", "console", `operator session closed (${m.code}${m.reason ? ": " + m.reason : ""}); reconnecting`);
      }
    };
    const urls = [`${TWS}/ws/teleop?client=console`];
    if (TWS !== WS) urls.push(`${WS}/ws/teleop?client=console`); // if the gateway's port is not reachable
    w.postMessage({ type: "connect", urls, cfg: CFG });
  }

  function sendTeleop(msg, kind) {
    if (!tp.worker || !st.teleopUp) return false;
    tp.worker.postMessage({ type: "send", msg, kind });
    return true;
  }

  // --- KILL, Land and Disarm ride the connection this page keeps -------------------------------
  // They go on this page's operator socket (/ws/teleop, open since sign-in and kept alive by the
  // worker, to the teleop gateway's own process when the server has one): never on a new
  // connection, which a crowded server may not accept. KILL is also POSTed at the same moment (the
  // socket may be down, or its process starved): a kill is idempotent and the flight core records
  // the first copy. Land and Disarm are POSTed only when the socket is not connected or has not
  // answered within SAFETY_SOCKET_MS (a second land would be refused and logged).
  const SAFETY_SOCKET_MS = 1000;
  const safetyWaits = new Map(); // "kill" | "land" | "disarm" -> [{resolve, reject}], oldest first

  function viaSession(name, ms) {
    return new Promise((resolve, reject) => {
      if (!sendTeleop({ [name]: true }, name)) {
        reject(new Error("this console's session is not connected"));
        return;
      }
      const w = { resolve, reject };
      const list = safetyWaits.get(name) || [];
      list.push(w);
      safetyWaits.set(name, list);
      setTimeout(() => {
        const l = safetyWaits.get(name) || [];
        const i = l.indexOf(w);
        if (i >= 0) l.splice(i, 1);
        reject(new Error(`no answer on the operator session within ${ms} ms`));
      }, ms);
    });
  }

  function onSafetyReply(kind, d) {
    const w = (safetyWaits.get(kind) || []).shift();
    if (!w) return;
    if (d.ok) {
      w.resolve({ ...d, via: "session" });
    } else {
      const e = new Error(d.error || d.message || `status ${d.status}`);
      e.status = d.status; // refused by the core (an answer), or undefined: not delivered
      w.reject(e);
    }
  }

  /** KILL: on the kept socket and as a POST, at once; the first success is the answer. */
  async function sendKill() {
    const http = post("/api/vehicle/kill", { confirm: true }).then((d) => ({ ...d, via: "http" }));
    try {
      return await Promise.any([viaSession("kill", 5000), http]);
    } catch (agg) {
      const errs = agg.errors || [agg];
      throw errs.find((e) => e.status) || errs[errs.length - 1];
    }
  }

  /** Land or Disarm: on the kept socket; POSTed only if that socket is down or silent. */
  async function sendSafety(name, what) {
    try {
      const d = await viaSession(name, SAFETY_SOCKET_MS);
      for (const w of d.warnings || []) toast("warning", `${what}: ${w}`);
      return d;
    } catch (e) {
      if (e.status) {
        refuse(what, e.message, true); // the core's answer: it refused, nothing to send again
        return null;
      }
    }
    return command(name, {}, what);
  }

  function onTeleopReply(kind, d) {
    if (kind === "kill" || kind === "land" || kind === "disarm") {
      onSafetyReply(kind, d);
      return;
    }
    if (kind === "resume") {
      if (d.ok) toast("info", "teleop resumed");
      else refuse("Resume", d.error || d.message || `status ${d.status}`, d.status !== undefined);
      return;
    }
    if (kind === "takeover") {
      if (d.ok) toast("info", d.message || "you hold control");
      else refuse("Take control", d.message || d.error || "refused");
      return;
    }
    const now = performance.now();
    if (!d.ok) {
      if (now - tp.lastErr > 2000) {
        tp.lastErr = now;
        refuse("Teleop", d.error || d.message || `status ${d.status}`, true);
      }
    } else if (d.applied && d.applied.clamped && d.warnings && d.warnings.length && now - tp.lastErr > 2000) {
      tp.lastErr = now; // at the workspace's edge: said (the lateral-offset note is not news in a stream)
      toast("warning", `Teleop: ${d.warnings[0]}`);
    }
  }

  function loadView() {
    if (REPLAY) {
      $("viser").src = `/ui?websocket=${encodeURIComponent(REPLAY.viser_ws)}`;
      return;
    }
    let ws = `${WS}/viser`;
    if (OP) {
      if (!st.key || !st.session) return;
      // The key in a cookie named for this session (path /viser), the URL naming only the session:
      // viser's own panel shows its websocket URL on screen, and a key is a credential.
      const secure = location.protocol === "https:" ? "; secure" : "";
      document.cookie = `pliant_view_${st.session}=${encodeURIComponent(st.key)}; path=/viser; samesite=strict${secure}`;
      ws += `?session=${st.session}`;
    }
    if (st.view === ws) return;
    st.view = ws;
    $("viser").src = `/ui?websocket=${encodeURIComponent(ws)}`;
  }

  // --- teleop: keyboard and gamepad ------------------------------------------------------------

  const KEYMAP = {
    KeyW: ["fwd", 1], KeyS: ["fwd", -1], KeyD: ["right", 1], KeyA: ["right", -1],
    KeyE: ["up", 1], KeyQ: ["up", -1], KeyR: ["dh", 1], KeyF: ["dh", -1],
  };

  function typing(t) {
    if (!t || !t.tagName) return false;
    if (t.tagName === "TEXTAREA" || t.tagName === "SELECT" || t.isContentEditable) return true;
    return t.tagName === "INPUT" && !["checkbox", "range", "button", "radio"].includes(t.type);
  }

  function onKey(ev, down) {
    if (!OP || !KEYMAP[ev.code] || ev.ctrlKey || ev.metaKey || ev.altKey) return;
    if (down && typing(ev.target)) return;
    if (!$("tp-enable").checked) return;
    ev.preventDefault();
    ev.stopImmediatePropagation(); // the 3D view's camera keys do not also move the camera
    if (down) {
      tp.keys.add(ev.code);
      tp.lastKey = ev.code;
    } else tp.keys.delete(ev.code);
    postInput();
  }

  function attachKeys(win) {
    win.addEventListener("keydown", (e) => onKey(e, true), true);
    win.addEventListener("keyup", (e) => onKey(e, false), true);
    win.addEventListener("blur", () => {
      tp.keys.clear();
      postInput();
    });
  }

  function gamepad() {
    const pads = navigator.getGamepads ? Array.from(navigator.getGamepads() || []) : [];
    for (const p of pads) {
      if (!p || p.connected === false) continue;
      const dz = CFG.teleop.deadzone;
      const ax = (i) => {
        const x = Number((p.axes || [])[i] || 0);
        return Math.abs(x) < dz ? 0 : (x - Math.sign(x) * dz) / (1 - dz);
      };
      const btn = (i) => {
        const b = (p.buttons || [])[i];
        const v = b === undefined ? 0 : typeof b === "object" ? Number(b.value || (b.pressed ? 1 : 0)) : Number(b);
        return v < dz ? 0 : v;
      };
      const g = { fwd: -ax(1), right: ax(0), up: -ax(3), dh: btn(7) - btn(6), id: p.id || "gamepad" };
      g.active = !!(g.fwd || g.right || g.up || g.dh);
      return g;
    }
    return null;
  }

  function teleopInputs() {
    const v = { fwd: 0, right: 0, up: 0, dh: 0 };
    const src = [];
    for (const k of tp.keys) {
      const [a, s] = KEYMAP[k];
      v[a] += s;
    }
    if (tp.keys.size) src.push("keyboard");
    const g = OP && $("tp-enable").checked ? gamepad() : null;
    if (g) {
      $("gamepad").textContent = `gamepad: ${g.id.slice(0, 40)} (left stick: move, right stick: up/down, triggers: arm)`;
      if (g.active) {
        v.fwd += g.fwd; v.right += g.right; v.up += g.up; v.dh += g.dh;
        src.push("gamepad");
      }
    }
    for (const k of Object.keys(v)) v[k] = clamp(v[k], -1, 1);
    return [v, src.join(" + ")];
  }

  /** The inputs, to the worker: whenever a key changes and every tick (a page that stops posting
   * them stops the teleop: the worker treats its last input as stale). */
  function postInput() {
    if (!OP || !tp.worker) return;
    const focused = document.hasFocus();
    if (!focused) tp.keys.clear(); // the window lost focus: the keys are released
    const [v, src] = teleopInputs();
    const s = st.snap;
    const moving = !!(v.fwd || v.right || v.up || v.dh);
    tp.active = moving && focused && $("tp-enable").checked && st.teleopUp && !!s;
    tp.src = src;
    tp.worker.postMessage({
      type: "input",
      v,
      active: tp.active,
      scale: Number($("tp-speed").value) / 100,
      mode: $("tp-mode").value,
      base: s ? { p: s.ee_ref_W, h: s.p_DE_ref[2] * 1000, yaw_deg: s.yaw_ref_deg } : null,
    });
    renderTeleop();
  }

  function renderTeleop() {
    const s = st.snap;
    const mine = s && st.session && s.control.holder === st.session;
    const hold = mine && s.teleop && s.teleop.deadman_tripped;
    const cell = $("sb-teleop-cell");
    let text = "idle", cls = "";
    if (st.gate === "release") {
      text = "HOLD · release the keys";
      cls = "s-hold";
    } else if (st.gate === "press") {
      text = "HOLD · press to resume";
      cls = "s-hold";
    } else if (tp.live) {
      text = `LIVE · ${tp.src || "…"}`;
      cls = "s-live";
    } else if (hold) {
      text = "HOLD · press to resume";
      cls = "s-hold";
    } else if (OP && !$("tp-enable").checked) text = "off";
    $("sb-teleop").textContent = OP ? text : s && s.teleop && s.teleop.active ? (s.teleop.deadman_tripped ? "hold" : "live") : "–";
    cell.className = `sb-cell ${cls}`;
    // the Resume button: only while this page's stream waits for a fresh action (a protection, a hold)
    if ($("tp-resume-row")) {
      // (never while the stream is live: the snapshot can still say "held" for a moment after a press)
      const gated = OP && mine && !tp.live && (st.gate === "release" || st.gate === "press" || hold);
      $("tp-resume-row").hidden = !gated;
    }
    if ($("teleop-chip")) {
      $("teleop-chip").textContent = tp.live ? "live" : hold ? "hold" : "idle";
      $("teleop-chip").className = `chip ${tp.live ? "live" : hold ? "hold" : ""}`;
    }
  }

  // --- rendering the snapshot ------------------------------------------------------------------

  function setCell(id, text, level, title) {
    const cell = $(`${id}-cell`);
    $(id).textContent = text;
    if (title !== undefined) cell.title = title;
    cell.className = `sb-cell${level ? " s-" + level : ""}`;
  }

  // Levels are the flight core's, shown verbatim (its severity "info" is the bar's "ok").
  const shown = (sev) => (sev === "info" ? "ok" : sev || "ok");

  function renderLink() {
    renderFreshness();
    const s = st.snap;
    if (!s) {
      setCell("sb-link", "no state", "critical");
      return;
    }
    const age = dataAge();
    const rate = s.loop ? s.loop.rate_hz : NaN;
    const stale = age > STALE_S && (!REPLAY || !st.stateOpen || st.down); // a replay: only when its server has gone
    const lvl = stale || s.link !== "ok" ? "critical" : age > 0.3 || (num(rate) && rate < 0.8 * CFG.control_rate_hz) ? "warning" : "ok";
    const at = ageText(age);
    // the data's age first: a link that is "ok" with old data is no link
    setCell("sb-link", stale ? `NO LINK · ${at} old` : `${s.link} · ${at} · ${fmt(rate, 0)} Hz`, lvl,
      `flight link ${s.link}; the data on screen is ${at} old; control loop ${fmt(rate, 0)} Hz (jitter p99 ${fmt(s.loop.jitter_p99_ms)} ms)`);
  }

  function stiffnessOf(z_m) {
    const [c0, c1, c2] = CFG.arm.c;
    const [k0, k1] = CFG.arm.k_N_per_m;
    const [z0, z1] = CFG.arm.z_mm;
    const z = clamp(z_m, z0 / 1000, z1 / 1000);
    return clamp(c0 + (c1 + c2 * z) * z, k0, k1);
  }

  function heightFor(k) {
    const [c0, c1, c2] = CFG.arm.c;
    const disc = c1 * c1 - 4 * c2 * (c0 - k);
    return ((-c1 + Math.sqrt(Math.max(disc, 0))) / (2 * c2)) * 1000;
  }

  const touched = new Map();
  function touch(el) {
    touched.set(el.id, performance.now() + 1500);
  }
  function follow(el, value, digits) {
    if (!el) return;
    if (el.dataset.drag || document.activeElement === el && el.type !== "range" && el.type !== "checkbox") return;
    if ((touched.get(el.id) || 0) > performance.now()) return;
    if (el.type === "checkbox") el.checked = !!value;
    else el.value = Number(value).toFixed(digits);
  }

  let lastPanels = 0;
  function onSnapshot(s) {
    // status bar: every snapshot
    const b = $("sb-armed");
    if (s.killed) {
      b.textContent = "KILLED";
      b.className = "armed-banner killed";
    } else if (s.armed) {
      b.textContent = "ARMED";
      b.className = "armed-banner armed";
    } else {
      b.textContent = "DISARMED";
      b.className = "armed-banner disarmed";
    }
    $("sb-phase").textContent = s.landed && s.phase !== "landed" ? `${s.phase} · landed` : s.phase;
    $("sb-mode").textContent = backendText(s);
    renderLink();
    const bt = s.battery;
    setCell("sb-batt", `${fmt(100 * bt.remaining, 0)} % · ${fmt(bt.voltage_V, 1)} V · ${fmt(bt.flight_time_remaining_s / 60, 1)} min`,
      shown(s.alerts && s.alerts.battery), "battery: remaining, voltage, flight time left");
    setCell("sb-safety", s.safety.state, shown(s.safety.severity), s.safety.reason || "nominal");
    renderStiffness(s);
    renderControl(s);
    renderTeleop();
    // history for the plots
    const err = s.ee_W ? Math.hypot(s.ee_W[0] - s.ee_ref_W[0], s.ee_W[1] - s.ee_ref_W[1], s.ee_W[2] - s.ee_ref_W[2]) * 1000 : NaN;
    recordPlots(s, err);
    const now = performance.now();
    if (now - lastPanels > 100) {
      lastPanels = now;
      renderPanels(s);
    }
  }

  // --- the arm's stiffness: a move that changes it says so where the operator looks -------------

  /** This page set the stiffness or the height itself: the next values are the operator's choice. */
  function ownStiffness() {
    st.kOwnUntil = performance.now() + 2500;
  }

  function renderStiffness(s) {
    const k = s.stiffness_target_N_per_m, km = s.stiffness_N_per_m;
    const notice = $("stiff-notice");
    if (!num(k)) return;
    if (st.kBase === undefined || (st.kOwnUntil || 0) > performance.now()) {
      st.kBase = k;
      st.kWhy = "";
      notice.hidden = true;
    }
    const changed = Math.abs(k - st.kBase) > 8;
    if (!changed) st.kWhy = "";
    setCell("sb-stiff", `${fmt(k, 0)} N/m${num(km) ? ` (${fmt(km, 0)})` : ""}${changed ? ` · was ${fmt(st.kBase, 0)}` : ""}`,
      changed ? "warning" : "", "the arm's stiffness: commanded (measured at its configuration)");
    if (!changed) {
      notice.hidden = true;
      return;
    }
    // the cause: what the core says last changed the arm's reference (a command and its path, a
    // protection such as the fold retract, a landing's reset), updated if a later change follows
    const ch = s.arm_ref_change;
    if (ch && ch.text && (!st.kWhy || st.kWhySeq !== ch.seq)) {
      st.kWhy = ch.text;
      st.kWhySeq = ch.seq;
    } else if (!st.kWhy) {
      st.kWhy = "the arm's reference changed (the core did not say why)";
    }
    const why = st.kWhy;
    notice.hidden = false;
    if (!notice.firstChild) {
      notice.append(document.createElement("span"), document.createTextNode(" "));
      const ok = document.createElement("button");
      ok.className = "btn small";
      ok.textContent = "OK, keep it";
      ok.onclick = () => {
        st.kBase = st.snap ? st.snap.stiffness_target_N_per_m : st.kBase;
        st.kWhy = "";
        notice.hidden = true;
      };
      notice.appendChild(ok);
    }
    notice.firstChild.textContent = `Arm stiffness now ${fmt(k, 0)} N/m (was ${fmt(st.kBase, 0)} N/m): ${why}.`;
  }

  /** What flies the robot: the simulator, or the drivers (MAVLink with its command mode, the arm bus). */
  function backendText(s) {
    const d = s.devices;
    if (!d || (d.flight !== "MavlinkFlight" && d.arm !== "DynamixelArm")) return CFG.backend === "sim" ? "simulator" : CFG.backend;
    const parts = [];
    parts.push(d.flight === "MavlinkFlight" ? `MAVLink ${d.flight_mode || CFG.fc_mode}` : "sim flight");
    if (d.arm === "DynamixelArm") parts.push(`arm bus ${fmt(d.arm_bus_hz, 0)} Hz`);
    return parts.join(" · ");
  }

  function renderControl(s) {
    const c = s.control;
    const mine = st.session && c.holder === st.session;
    let text = c.holder ? `${c.label} #${c.holder}` : "nobody";
    if (mine) text = `YOU · ${c.label} #${c.holder}`;
    else if (OP && c.holder) text = `${text} (not you)`;
    const cell = $("sb-control-cell");
    $("sb-control").textContent = text;
    cell.className = `sb-cell${mine ? " me" : c.holder ? "" : " s-warning"}`;
    cell.title = c.since ? `since ${hhmmss(c.since)}; ${c.sessions} session(s) open` : "";
    if (OP) $("takeover").hidden = !!mine || !st.teleopUp;
    if (st.prevHolder !== null && st.prevHolder === st.session && c.holder !== st.session && st.session) {
      toast("warning", `${text}: this console no longer holds control`);
    }
    st.prevHolder = c.holder;
  }

  function renderPanels(s) {
    const p = s.p_WB;
    $("vehicle-summary").innerHTML = "";
    addKV($("vehicle-summary"), [
      ["body", `${fmt(p[0])}, ${fmt(p[1])}, ${fmt(p[2])} m (alt ${fmt(-p[2])} m)`],
      ["attitude", `roll ${fmt(s.euler_deg[0], 1)}° pitch ${fmt(s.euler_deg[1], 1)}° yaw ${fmt(s.euler_deg[2], 1)}°`],
      ["target", `${fmt(s.p_WB_target[0])}, ${fmt(s.p_WB_target[1])}, ${fmt(s.p_WB_target[2])} m`],
      ...(s.safety.state !== "nominal" ? [["safety", `${s.safety.state}: ${s.safety.reason}`]] : []),
    ]);
    if (OP) {
      $("row-reset").hidden = !s.killed;
      const ok = s.landed && !s.armed;
      $("reset-hint").textContent = ok ? "landed and disarmed: arming can be allowed again" : "once landed and disarmed";
      $("row-torque").hidden = s.arm_torque_enabled;
    }
    const t = s.ee_ref_W, a = s.ee_W;
    const e = a ? Math.hypot(a[0] - t[0], a[1] - t[1], a[2] - t[2]) * 1000 : NaN;
    $("ee-summary").innerHTML = "";
    addKV($("ee-summary"), [
      ["target", `${fmt(t[0], 3)}, ${fmt(t[1], 3)}, ${fmt(t[2], 3)} m`],
      ["achieved", a ? `${fmt(a[0], 3)}, ${fmt(a[1], 3)}, ${fmt(a[2], 3)} m (error ${fmt(e, 1)} mm)` : "–"],
    ]);
    const zr = s.p_DE_ref[2], zm = s.p_DE_meas ? s.p_DE_meas[2] : NaN;
    $("arm-summary").innerHTML = "";
    addKV($("arm-summary"), [
      ["reference", `${fmt(zr * 1000, 1)} mm · ${fmt(stiffnessOf(zr), 0)} N/m${s.arm_clamped ? " (clamped)" : ""}`],
      ["measured", `${fmt(zm * 1000, 1)} mm · ${fmt(s.stiffness_N_per_m, 0)} N/m · compensation ${s.compensate ? "on" : "off"}${s.arm_torque_enabled ? "" : " · TORQUE OFF"}`],
    ]);
    $("att-summary").innerHTML = "";
    addKV($("att-summary"), [["reference", `pitch ${fmt(s.pitch_ref_deg, 1)}° · yaw ${fmt(s.yaw_ref_deg, 1)}°`]]);
    if (OP) {
      follow($("height"), zr * 1000, 1);
      follow($("height-n"), zr * 1000, 1);
      follow($("stiff"), stiffnessOf(zr), 0);
      follow($("stiff-n"), stiffnessOf(zr), 0);
      follow($("comp"), s.compensate);
      follow($("pitch"), s.pitch_ref_deg, 1);
      follow($("pitch-n"), s.pitch_ref_deg, 1);
      follow($("yaw"), s.yaw_ref_deg, 0);
      follow($("yaw-n"), s.yaw_ref_deg, 0);
      for (const [i, id] of ["ee-x", "ee-y", "ee-z"].entries()) follow($(id), t[i], 3);
    }
    renderFolding(s);
  }

  function addKV(el, rows) {
    for (const [k, v] of rows) {
      const d = document.createElement("div");
      const b = document.createElement("b");
      b.textContent = `${k} `;
      d.appendChild(b);
      d.appendChild(document.createTextNode(v));
      el.appendChild(d);
    }
  }

  function setBar(id, frac, level, text) {
    const el = $(id);
    el.style.width = `${clamp(frac, 0, 1) * 100}%`;
    el.className = level;
    $(`${id}-v`).textContent = text;
  }

  function renderFolding(s) {
    const f = s.folding;
    const d = (s.alerts && s.alerts.folding) || {}; // the level every screen shows: the core's
    $("fold-last").textContent = d.last_critical ? `last CRITICAL at ${hhmmss(d.last_critical_t)}: ${d.last_critical}` : "";
    if (!f) {
      $("fold-chip").textContent = "no data";
      $("fold-chip").className = "chip";
      $("fold-reason").textContent = s.killed ? "motors killed: no folding estimate" : "no folding estimate";
      for (const id of ["bar-knee", "bar-ankle", "bar-ws"]) setBar(id, 0, "", "–");
      return;
    }
    const lk = d.knee_level || f.knee_level, la = d.ankle_level || f.ankle_level;
    const ws = !!d.workspace; // a joint-limit or workspace caution, debounced by the core
    const lvl = d.level || f.level; // the worst of the three bars (the core's): their colours agree
    setBar("bar-knee", f.knee_margin, lk, `${fmt(100 * f.knee_margin, 0)} %`);
    setBar("bar-ankle", f.ankle_margin, la, `${fmt(100 * f.ankle_margin, 0)} %`);
    setBar("bar-ws", ws ? 0.5 : 1, ws ? "caution" : "ok", ws ? "near" : "clear");
    $("fold-chip").textContent = lvl;
    $("fold-chip").className = `chip ${lvl}`;
    $("fold-reason").textContent = `${f.unmeasured ? "UNMEASURED configuration · " : ""}${f.mode} nearer · ${fmt(f.load_N, 2)} N load · ${f.reason}`;
  }

  // --- alerts ----------------------------------------------------------------------------------

  async function pollAlerts() {
    try {
      let d = await getJSON(`/console/alerts?after=${st.alertSeq}`);
      if (d.seq < st.alertSeq) {
        // a new flight core (the server restarted): its list, from the start
        for (const k of Array.from(st.alerts.keys())) if (k.startsWith("core-")) st.alerts.delete(k);
        st.alertSeq = 0;
        d = await getJSON("/console/alerts?after=0");
        renderAlerts();
      }
      for (const a of d.alerts) {
        if (a.replaces) st.alerts.delete(`core-${a.replaces}`);
        st.alerts.set(`core-${a.seq}`, { ...a, key: `core-${a.seq}` });
        st.alertSeq = Math.max(st.alertSeq, a.seq);
      }
      if (d.alerts.length) renderAlerts();
      return true;
    } catch (e) {
      return false; // the banner says when the server is away; the poll backs off
    }
  }

  /** Acknowledge a latched critical alert: the core's acknowledgement, for every screen. */
  async function ack(a) {
    if (a.seq) {
      if (await command("ack_alert", { seq: a.seq }, "Acknowledge")) pollAlerts();
    } else {
      st.alerts.delete(a.key); // a notice of this page only
      renderAlerts();
    }
  }

  function renderAlerts() {
    const all = Array.from(st.alerts.values()).sort((a, b) => b.t_wall - a.t_wall);
    while (st.alerts.size > 400) st.alerts.delete(all.pop().key);
    const ol = $("alerts");
    ol.textContent = "";
    let nc = 0, nw = 0;
    const crit = [];
    for (const a of all.slice(0, 200)) {
      const li = document.createElement("li");
      const acked = a.severity === "critical" && !a.latched && (a.acked_by || !a.seq);
      li.className = `sev-${a.severity}${acked ? " acked" : ""}`;
      const cells = [
        ["t", hhmmss(a.t_wall)],
        [`sev ${a.severity}`, a.severity],
        ["src", a.source],
        ["txt", a.text + (a.count > 1 ? ` (×${a.count})` : "") + (a.acked_by ? ` · acknowledged by ${a.acked_by}` : "")],
      ];
      for (const [c, v] of cells) {
        const sp = document.createElement("span");
        sp.className = c;
        sp.textContent = v;
        li.appendChild(sp);
      }
      if (a.severity === "critical" && a.latched) {
        crit.push(a); // on every screen until an operator acknowledges it
      }
      if (a.severity === "critical" && a.latched && OP) {
        const btn = document.createElement("button");
        btn.className = "btn small";
        btn.textContent = "Acknowledge";
        btn.onclick = () => ack(a);
        li.appendChild(btn);
      } else li.appendChild(document.createElement("span"));
      ol.appendChild(li);
    }
    for (const a of all) {
      if (a.severity === "critical") nc += 1;
      if (a.severity === "warning") nw += 1;
    }
    $("alert-counts").textContent = `${nc} critical · ${nw} warning · ${all.length} in all`;
    $("tab-alerts-n").textContent = crit.length ? `(${crit.length} critical)` : "";
    const banner = $("critical");
    banner.textContent = "";
    for (const a of crit.slice(0, 3)) {
      const div = document.createElement("div");
      div.className = "crit";
      const t = document.createElement("span");
      t.textContent = `CRITICAL ${hhmmss(a.t_wall)} · ${a.source} · ${a.text}`;
      const g = document.createElement("span");
      g.className = "grow";
      const btn = document.createElement("button");
      btn.className = "btn small";
      btn.textContent = "Acknowledge";
      btn.onclick = () => ack(a);
      btn.hidden = !OP;
      div.append(t, g, btn);
      banner.appendChild(div);
    }
    if (crit.length > 3) {
      const div = document.createElement("div");
      div.className = "crit";
      div.textContent = `+${crit.length - 3} more critical alerts (list below the 3D view)`;
      banner.appendChild(div);
    }
  }

  // --- plots: 20 minutes of history at 10 Hz, wall-clock or flight time, pause and scroll ------

  const PLOT_KEEP_S = 20 * 60;
  const PLOTS = {
    "plot-force": { unit: "N", digits: 2, series: [{ col: 2, label: "contact force (estimate)", color: "#2563eb" }] },
    "plot-stiff": {
      unit: "N/m", digits: 0,
      series: [
        { col: 3, label: "commanded", color: "#dc2626" },
        { col: 4, label: "measured", color: "#7c3aed", dash: [4, 3] },
      ],
    },
    "plot-err": { unit: "mm", digits: 1, series: [{ col: 5, label: "end-effector error", color: "#16a34a" }] },
  };
  const pl = { paused: false, flightT0: null, lastT: -Infinity, wasLanded: true };

  /** One row: [wall time s, core time s, force N, k commanded, k measured, error mm]. */
  function recordPlots(s, err) {
    if (REPLAY) return; // the record's whole history is loaded once (replayHistory)
    if (s.phase === "takeoff" && (pl.flightT0 === null || pl.wasLanded)) pl.flightT0 = s.t_s;
    pl.wasLanded = s.landed;
    if (s.t_s - pl.lastT < 0.1 && s.t_s >= pl.lastT) return;
    pl.lastT = s.t_s;
    st.hist.push([s.wall_time, s.t_s, s.contact ? s.contact.estimate_N : NaN, s.stiffness_target_N_per_m, s.stiffness_N_per_m, err]);
    const keep = s.wall_time - PLOT_KEEP_S;
    let n = 0;
    while (n < st.hist.length && st.hist[n][0] < keep) n += 1;
    if (n) st.hist.splice(0, n);
  }

  function niceStep(span, n) {
    const raw = span / n;
    const p = Math.pow(10, Math.floor(Math.log10(raw)));
    for (const m of [1, 2, 5, 10]) if (raw <= m * p) return m * p;
    return 10 * p;
  }

  /** The time axis: wall clock (the core's clock), or seconds since the last take-off. */
  function timeLabel(row, step) {
    if ($("plot-time").value === "flight") {
      if (pl.flightT0 === null) return "–";
      const t = row[1] - pl.flightT0;
      return `${t.toFixed(step < 1 ? 1 : 0)} s`;
    }
    return new Date(row[0] * 1000).toLocaleTimeString([], { hour12: false });
  }

  function plotWindow() {
    const H = st.hist;
    if (!H.length) return [0, 0];
    const span = Number($("plot-span").value);
    const first = H[0][0];
    const last = REPLAY && st.snap ? st.snap.wall_time : H[H.length - 1][0];
    const back = pl.paused ? -Number($("plot-scroll").value) : 0; // seconds back from the newest
    const end = clamp(last - back, first + Math.min(span, last - first), last);
    return [end - span, end];
  }

  function drawPlot(cv, spec, t0, t1) {
    const dpr = window.devicePixelRatio || 1;
    const w = cv.clientWidth || 380, h = 130;
    if (cv.width !== Math.round(w * dpr)) {
      cv.width = Math.round(w * dpr);
      cv.height = Math.round(h * dpr);
    }
    const g = cv.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const L = 50, R = 8, T = 22, B = 30;
    g.font = "11px system-ui, sans-serif";
    const H = st.hist.filter((r) => r[0] >= t0 && r[0] <= t1);
    // the legend: each series with its value at the window's end
    let x = L;
    for (const se of spec.series) {
      const vals = H.filter((r) => num(r[se.col]));
      const last = vals.length ? vals[vals.length - 1][se.col] : NaN;
      g.fillStyle = se.color;
      g.fillRect(x, 6, 14, 3);
      g.fillStyle = "#111827";
      const txt = `${se.label}: ${fmt(last, spec.digits)} ${spec.unit}`;
      g.fillText(txt, x + 18, 12);
      x += 26 + g.measureText(txt).width;
    }
    // the y axis's unit, always
    g.fillStyle = "#374151";
    g.fillText(spec.unit, 4, 12);
    let y0 = Infinity, y1 = -Infinity;
    for (const r of H) for (const se of spec.series) if (num(r[se.col])) {
      y0 = Math.min(y0, r[se.col]);
      y1 = Math.max(y1, r[se.col]);
    }
    if (!isFinite(y0)) {
      g.fillStyle = "#6b7280";
      g.fillText("no data in this window", L, h / 2);
      return;
    }
    if (y1 - y0 < 1e-6) {
      y0 -= 1;
      y1 += 1;
    }
    const pad = 0.08 * (y1 - y0);
    y0 -= pad;
    y1 += pad;
    const X = (t) => L + ((t - t0) / Math.max(t1 - t0, 1e-6)) * (w - L - R);
    const Y = (y) => T + (1 - (y - y0) / (y1 - y0)) * (h - T - B);
    g.strokeStyle = "#e5e7eb";
    g.fillStyle = "#6b7280";
    g.lineWidth = 1;
    const ys = niceStep(y1 - y0, 3);
    for (let y = Math.ceil(y0 / ys) * ys; y <= y1; y += ys) {
      g.beginPath();
      g.moveTo(L, Y(y));
      g.lineTo(w - R, Y(y));
      g.stroke();
      g.fillText(`${y.toFixed(ys < 1 ? (ys < 0.1 ? 2 : 1) : 0)}`, 4, Y(y) + 4);
    }
    const ts = niceStep(Math.max(t1 - t0, 1), Math.max(2, Math.floor((w - L) / 90)));
    for (let t = Math.ceil(t0 / ts) * ts; t <= t1; t += ts) {
      g.beginPath();
      g.moveTo(X(t), T);
      g.lineTo(X(t), h - B);
      g.stroke();
      // the label of the nearest row (wall clock or flight time)
      let near = H[0];
      for (const r of H) if (Math.abs(r[0] - t) < Math.abs(near[0] - t)) near = r;
      const lab = near ? timeLabel([t, near[1] + (t - near[0])], ts) : "";
      g.fillText(lab, X(t) - g.measureText(lab).width / 2, h - B + 13);
    }
    g.fillStyle = "#374151";
    const axis = $("plot-time").value === "flight" ? "flight time (s since take-off)" : "wall clock (the robot's)";
    g.fillText(axis, w - R - g.measureText(axis).width, h - 3);
    for (const se of spec.series) {
      g.strokeStyle = se.color;
      g.lineWidth = 1.6;
      g.setLineDash(se.dash || []);
      g.beginPath();
      let pen = false;
      // at most ~2 points a pixel: a 20-minute window stays cheap to draw
      const stride = Math.max(1, Math.floor(H.length / ((w - L - R) * 2)));
      for (let i = 0; i < H.length; i += stride) {
        const r = H[i];
        if (!num(r[se.col])) {
          pen = false;
          continue;
        }
        if (pen) g.lineTo(X(r[0]), Y(r[se.col]));
        else g.moveTo(X(r[0]), Y(r[se.col]));
        pen = true;
      }
      g.stroke();
      g.setLineDash([]);
    }
  }

  let plotsSeen = true;
  if (window.IntersectionObserver) {
    new IntersectionObserver((es) => (plotsSeen = es.some((e) => e.isIntersecting))).observe($("plots"));
  }
  function drawPlots() {
    if (!plotsSeen) return; // scrolled away, or another tab: nothing to draw
    if (document.body.dataset.tab !== "panel" && window.matchMedia("(max-width: 1100px)").matches) return;
    const H = st.hist;
    const sc = $("plot-scroll");
    const have = H.length ? H[H.length - 1][0] - H[0][0] : 0;
    sc.min = String(-Math.max(0, Math.floor(have)));
    sc.max = "0";
    sc.disabled = !pl.paused;
    const [t0, t1] = plotWindow();
    for (const [id, spec] of Object.entries(PLOTS)) drawPlot($(id), spec, t0, t1);
    $("plot-where").textContent = pl.paused
      ? `paused · showing to ${timeLabel([t1, H.length ? H[H.length - 1][1] - (H[H.length - 1][0] - t1) : 0], 1)} · ${Math.round(have / 60)} min kept`
      : `live · ${Math.floor(have / 60)} min ${Math.round(have % 60)} s kept (up to ${PLOT_KEEP_S / 60} min)`;
  }

  function wirePlots() {
    $("plot-pause").onclick = () => {
      pl.paused = !pl.paused;
      $("plot-pause").textContent = pl.paused ? "Resume" : "Pause";
      $("plot-pause").setAttribute("aria-pressed", String(pl.paused));
      if (!pl.paused) $("plot-scroll").value = "0";
      drawPlots();
    };
    $("plot-scroll").addEventListener("input", drawPlots);
    $("plot-span").addEventListener("change", drawPlots);
    $("plot-time").addEventListener("change", drawPlots);
    // the wheel over a paused plot scrolls it back and forth in time
    for (const id of Object.keys(PLOTS)) {
      $(id).addEventListener("wheel", (ev) => {
        if (!pl.paused) return;
        ev.preventDefault();
        const sc = $("plot-scroll");
        const step = Number($("plot-span").value) / 10;
        sc.value = String(clamp(Number(sc.value) + (ev.deltaY > 0 ? step : -step), Number(sc.min), 0));
        drawPlots();
      }, { passive: false });
    }
  }

  // --- replay: the timeline, playback, the record's history ------------------------------------

  const rp = { events: [], status: null, t0Wall: 0 };

  async function replayHistory() {
    const d = await getJSON("/replay/history");
    st.hist = d.rows.map((r) => r.map((x) => (x === null ? NaN : x)));
  }

  async function replayControl(body) {
    try {
      rp.status = await post("/replay/control", body);
      renderReplay();
    } catch (e) {
      toast("error", `Replay: ${e.message}`);
    }
  }

  function eventRow(e) {
    const li = document.createElement("li");
    li.className = `sev-${e.severity} ev-${e.kind}`;
    li.textContent = `${hhmmss(e.t_wall)} · +${e.t_s.toFixed(1)} s · ${e.severity.toUpperCase()} · ${e.source}: ${e.text}${e.count > 1 ? ` (×${e.count})` : ""}`;
    li.title = "go there";
    li.onclick = () => replayControl({ seek_s: Math.max(0, e.t_s + 0.02) }); // just after it began
    return li;
  }

  function renderTimeline() {
    const show = { safety: $("rp-f-safety").checked, alert: $("rp-f-alert").checked, command: $("rp-f-command").checked };
    const saf = $("rp-safety"), all = $("rp-all");
    saf.textContent = "";
    all.textContent = "";
    // safety events first: the criticals, then what acted on the robot (the safety state's own
    // warnings: a fold retract, a failsafe landing), then the levels that only warned (folding
    // cautions, the battery), then the rest; in time within each
    const rank = (e) => ({ critical: 0, warning: 1, info: 3 })[e.severity] + (e.severity === "warning" && e.source !== "safety" ? 1 : 0);
    const safety = rp.events.filter((e) => e.kind === "safety" && show.safety)
      .sort((a, b) => rank(a) - rank(b) || a.t_s - b.t_s);
    for (const e of safety) saf.appendChild(eventRow(e));
    if (!safety.length) saf.textContent = show.safety ? "no safety events in this record" : "";
    for (const e of rp.events.filter((x) => show[x.kind]).slice(0, 2000)) all.appendChild(eventRow(e));
  }

  function renderReplay() {
    const s = rp.status;
    if (!s) return;
    $("rp-play").textContent = s.playing ? "Pause" : "Play";
    $("rp-chip").textContent = s.playing ? `playing ${s.speed}×` : "paused";
    $("rp-time").textContent = `${hhmmss(s.t_wall)} · t = ${s.t_s.toFixed(1)} of ${s.duration_s.toFixed(1)} s`;
    const sk = $("rp-seek");
    sk.max = String(s.duration_s);
    if (!sk.dataset.drag) sk.value = String(s.t_s);
  }

  async function pollReplay() {
    rp.status = await getJSON("/replay/status");
    renderReplay();
  }

  function wireReplay() {
    $("card-replay").hidden = false;
    $("viewonly").textContent = "REPLAY";
    $("rp-play").onclick = () => replayControl({ playing: !(rp.status && rp.status.playing) });
    $("rp-speed").onchange = () => replayControl({ speed: Number($("rp-speed").value) });
    const sk = $("rp-seek");
    sk.addEventListener("pointerdown", () => (sk.dataset.drag = "1"));
    sk.addEventListener("change", () => {
      delete sk.dataset.drag;
      replayControl({ seek_s: Number(sk.value) });
    });
    for (const id of ["rp-f-safety", "rp-f-alert", "rp-f-command"]) $(id).addEventListener("change", renderTimeline);
    getJSON("/replay/timeline").then((d) => {
      rp.events = d.events;
      renderTimeline();
    });
    replayHistory();
    poll(pollReplay, 250);
  }

  // --- missions --------------------------------------------------------------------------------

  function missionText() {
    let doc;
    try {
      doc = JSON.parse($("mission-doc").value);
    } catch (e) {
      throw new Error(`the mission is not valid JSON: ${e.message}`);
    }
    return doc;
  }

  async function checkMission(doc) {
    const d = await post("/console/missions/check", doc);
    const out = $("mission-check-out");
    out.textContent = d.ok ? `valid: “${d.name}”, ${d.steps.length} steps: ${d.steps.join(", ")}` : `invalid: ${d.errors.join("; ")}`;
    out.style.color = d.ok ? "#166534" : "#991b1b";
    return d;
  }

  async function runMission() {
    let doc;
    try {
      doc = missionText();
    } catch (e) {
      refuse("Mission", e.message);
      return;
    }
    let chk;
    try {
      chk = await checkMission(doc);
    } catch (e) {
      refuse("Mission", e.message);
      return;
    }
    if (!chk.ok) {
      refuse("Mission", chk.errors.join("; "));
      return;
    }
    const s = st.snap || {};
    const to = (doc.steps || []).find((x) => x.type === "takeoff");
    const onGround = !s.armed || s.landed;
    let body = `Steps: ${chk.steps.join(" → ")}.`;
    let title = `Run mission “${chk.name}”?`;
    if (to && onGround) {
      title = `Run “${chk.name}”: it ARMS the motors and TAKES OFF?`;
      body = `The robot is on the ground. This mission arms the motors and takes off to ${to.altitude_m ?? 1} m, then: ${chk.steps.filter((x) => x !== "takeoff").join(" → ")}.\nStand clear of the robot.`;
    } else if (to) {
      body = `The robot is flying; the mission has a take-off step. Steps: ${chk.steps.join(" → ")}.`;
    }
    if (!(await confirmDialog(title, body, to && onGround ? "Arm, take off and run" : "Run", !!(to && onGround)))) return;
    const d = await command("mission_start", { spec: doc }, "Mission");
    if (d && d.mission) {
      st.mission = d.mission.id;
      st.missionDoc = doc;
      renderMission(d.mission);
    }
  }

  async function pollMission() {
    if (!st.mission) return;
    try {
      renderMission(await getJSON(`/api/missions/${encodeURIComponent(st.mission)}`));
    } catch (e) {
      if (e.status === 404) st.mission = null; // gone (the server restarted)
      return !!e.status;
    }
    return true;
  }

  function renderResult(r) {
    if (r === undefined || r === null) return "";
    if (typeof r !== "object") return String(r);
    const lines = [];
    for (const k of ["summary", "text", "outcome", "message"]) if (typeof r[k] === "string") lines.push(r[k]);
    for (const [k, v] of Object.entries(r)) {
      if (["summary", "text", "outcome", "message"].includes(k) && typeof v === "string") continue;
      lines.push(`${k}: ${typeof v === "number" ? (Number.isInteger(v) ? v : v.toFixed(3)) : typeof v === "object" ? JSON.stringify(v) : v}`);
    }
    return lines.join("\n");
  }

  function renderMission(m) {
    if (!m || typeof m !== "object") return;
    const state = String(m.state || "?");
    $("mission-chip").textContent = state;
    $("mission-chip").className = `chip ${state}`;
    const n = st.missionDoc && st.missionDoc.steps ? st.missionDoc.steps.length : null;
    const step = num(m.step_index) && m.step_index >= 0 ? `step ${m.step_index + 1}${n ? "/" + n : ""} ${m.step_type || ""}` : "";
    $("mission-status").textContent = `${m.name || m.id} (${m.id}) · ${state}${step ? " · " + step : ""}${m.message ? " · " + m.message : ""}`;
    const prog = state === "done" ? 1 : num(m.progress) ? m.progress : 0;
    const pb = $("mission-progress");
    pb.style.width = `${clamp(prog, 0, 1) * 100}%`;
    pb.className = state === "failed" || state === "aborted" ? "critical" : "";
    const res = $("mission-result");
    const txt = renderResult(m.result);
    res.hidden = !txt;
    res.textContent = txt ? `result: ${txt}` : "";
    const log = $("mission-log");
    log.textContent = "";
    for (const line of (Array.isArray(m.log) ? m.log : []).slice(-12)) {
      const li = document.createElement("li");
      li.textContent = String(line);
      log.appendChild(li);
    }
    // (how it ended is in the core's alert list, at the time it ended: not added here)
  }

  async function latestMission() {
    try {
      const all = await getJSON("/api/missions");
      if (Array.isArray(all) && all.length) {
        const m = all[all.length - 1];
        st.mission = m.id;
        renderMission(m);
      }
    } catch (e) {
      /* none */
    }
  }

  // --- wiring ----------------------------------------------------------------------------------

  function wireSlider(rangeId, numId, lo, hi, onSet) {
    const r = $(rangeId), n = $(numId);
    r.min = n.min = lo;
    r.max = n.max = hi;
    r.addEventListener("pointerdown", () => (r.dataset.drag = "1"));
    r.addEventListener("input", () => {
      n.value = r.value;
      touch(r);
      touch(n);
    });
    r.addEventListener("change", () => {
      delete r.dataset.drag;
      touch(r);
      touch(n);
      onSet(Number(r.value));
    });
    n.addEventListener("change", () => {
      const v = Number(n.value);
      if (!num(v)) return refuse("Value", `${n.value} is not a number`);
      r.value = v;
      touch(r);
      touch(n);
      onSet(v);
    });
  }

  function wireOperator() {
    $("kill").onclick = async () => {
      const age = dataAge();
      const warn = age > STALE_S ? `\nNO LINK: this page's data is ${ageText(age)} old; the kill is sent through this link and may not arrive (the page says if it does not).` : "";
      const yes = await confirmDialog("Kill the motors?", `The motors stop NOW and the robot falls.\nUse only in an emergency.${warn}`, "KILL now", true, 500);
      if (!yes) return;
      try {
        const d = await sendKill();
        st.lastKillVia = d.via; // which way arrived first (the tests look)
        toast("critical", "KILLED: the motors are off");
      } catch (e) {
        refuse("KILL", e.message);
      }
    };
    $("reset").onclick = async () => {
      const s = st.snap || {};
      const body = s.landed && !s.armed
        ? "The robot is on the ground with the motors disarmed. Reset the kill so that it can be armed again?"
        : "The robot must be landed and disarmed first; the flight core will refuse otherwise.";
      if (!(await confirmDialog("Reset after the kill?", body, "Reset", true))) return;
      try {
        await post("/api/vehicle/reset", { confirm: true });
        toast("info", "kill reset: arming is allowed again");
      } catch (e) {
        refuse("Reset", e.message);
      }
    };
    // Resume: a fresh operator action on this page's operator socket (as a release and a new press)
    $("tp-resume").onclick = () => {
      if (!sendTeleop({ resume: true }, "resume")) refuse("Resume", "this console's session is not connected");
    };
    $("takeover").onclick = () => {
      if (!sendTeleop({ takeover: true }, "takeover")) refuse("Take control", "this console's session is not connected");
    };
    $("arm").onclick = async () => {
      if (await confirmDialog("Arm the motors?", "The motors are armed: the propellers may spin. Stand clear of the robot.", "Arm", true)) command("arm", {}, "Arm");
    };
    $("disarm").onclick = async () => {
      if (await confirmDialog("Disarm the motors?", "The motors stop (only on the ground: the flight core refuses in the air).", "Disarm")) sendSafety("disarm", "Disarm");
    };
    $("land").onclick = async () => {
      if (await confirmDialog("Land now?", "The robot descends where it is and lands; the arm is centred.", "Land", false, 500)) sendSafety("land", "Land");
    };
    $("torque").onclick = async () => {
      if (await confirmDialog("Arm torque on?", "The arm's servos hold again: the arm moves to its reference.", "Torque on")) command("set_arm_torque", { enabled: true }, "Arm torque");
    };
    $("takeoff").onclick = async () => {
      const alt = Number($("alt").value);
      if (!num(alt)) return refuse("Take off", "the altitude is not a number");
      if (!(await confirmDialog(`Take off to ${alt} m?`, `The robot climbs to ${alt} m above the ground and holds there.`, "Take off"))) return;
      command("takeoff", { altitude_m: alt }, "Take off");
    };
    const z = CFG.arm.z_mm, k = CFG.arm.k_N_per_m;
    // In flight the core keeps the end effector where it is and moves the body instead (the kinematic
    // coupling); where it cannot (on the ground, a force-regulated push) its warning says how far the
    // end effector moves. Either way the operator is told what moved.
    const keptEe = (d) => {
      const a = d && d.applied;
      if (a && a.body_moved_mm > 1) {
        toast("info", `the body moves ${fmt(a.body_moved_mm, 0)} mm to keep the end effector where it is`);
      }
    };
    wireSlider("height", "height-n", z[0], z[1], (v) => {
      ownStiffness();
      command("set_arm_height", { height_mm: v }, "Arm height").then((d) => {
        ownStiffness();
        keptEe(d);
      });
    });
    wireSlider("stiff", "stiff-n", k[0], k[1], (v) => {
      $("height").value = heightFor(v);
      ownStiffness();
      command("set_stiffness", { k_N_per_m: v }, "Stiffness").then((d) => {
        ownStiffness();
        keptEe(d);
        if (!d) {
          // refused: the boxes show the robot's value again, not the refused one
          touched.delete("stiff");
          touched.delete("stiff-n");
          touched.delete("height");
          touched.delete("height-n");
          if (document.activeElement === $("stiff-n")) $("stiff-n").blur();
        }
      });
    });
    const modeHint = () => {
      $("tp-mode-hint").textContent = {
        auto: "auto: the arm reaches for the target while it can, so its height and its stiffness change; beyond its reach the body flies. R/F set the arm's height (and stiffness).",
        arm: "arm only: the arm moves, the body holds; the stiffness follows the arm's height.",
        body: "body: the body flies and the arm keeps its height and stiffness (R/F still set the height).",
      }[$("tp-mode").value];
    };
    $("tp-mode").addEventListener("change", modeHint);
    modeHint();
    wireSlider("pitch", "pitch-n", -CFG.pitch_max_deg, CFG.pitch_max_deg, (v) => command("set_attitude", { pitch_deg: v }, "Pitch"));
    wireSlider("yaw", "yaw-n", -180, 180, (v) => command("set_attitude", { yaw_deg: v }, "Yaw"));
    $("comp").addEventListener("change", () => {
      touch($("comp"));
      command("set_compensation", { enabled: $("comp").checked }, "Compensation");
    });
    for (const id of ["ee-x", "ee-y", "ee-z"]) $(id).addEventListener("input", () => touched.set(id, performance.now() + 60000));
    $("ee-here").onclick = () => {
      for (const id of ["ee-x", "ee-y", "ee-z"]) touched.delete(id);
      if (st.snap) for (const [i, id] of ["ee-x", "ee-y", "ee-z"].entries()) $(id).value = st.snap.ee_ref_W[i].toFixed(3);
    };
    $("ee-go").onclick = async () => {
      const p = ["ee-x", "ee-y", "ee-z"].map((id) => Number($(id).value));
      if (!p.every(num)) return refuse("End-effector target", "x, y and z must be numbers (m)");
      const t = st.snap ? st.snap.ee_ref_W : p;
      const step = Math.hypot(p[0] - t[0], p[1] - t[1], p[2] - t[2]);
      if (step > CFG.max_step_m) {
        const ok = await confirmDialog(`Move the target ${step.toFixed(2)} m?`,
          `That is more than one step (${CFG.max_step_m} m) from the current target.`, "Move there", true);
        if (!ok) return;
      }
      const d = await command("set_ee_target", { p_WE_m: p, mode: $("ee-mode").value }, "End-effector target");
      if (d) for (const id of ["ee-x", "ee-y", "ee-z"]) touched.delete(id);
    };
    $("tp-speed").addEventListener("input", () => ($("tp-speed-v").textContent = `${$("tp-speed").value} %`));
    // missions
    const sel = $("mission-preset");
    for (const name of Object.keys(CFG.missions)) {
      const o = document.createElement("option");
      o.value = o.textContent = name;
      sel.appendChild(o);
    }
    const loadPreset = () => ($("mission-doc").value = JSON.stringify(CFG.missions[sel.value], null, 2));
    $("mission-load").onclick = loadPreset;
    loadPreset();
    $("mission-file").addEventListener("change", (ev) => {
      const f = ev.target.files[0];
      if (!f) return;
      const rd = new FileReader();
      rd.onload = () => {
        $("mission-doc").value = String(rd.result);
        $("mission-check").click();
      };
      rd.readAsText(f);
    });
    $("mission-check").onclick = async () => {
      try {
        await checkMission(missionText());
      } catch (e) {
        $("mission-check-out").textContent = e.message;
        $("mission-check-out").style.color = "#991b1b";
      }
    };
    $("mission-run").onclick = runMission;
    $("mission-abort").onclick = () => {
      if (!st.mission) return refuse("Abort", "no mission has been started from here");
      confirmDialog("Abort the mission?", "The mission stops and the robot goes to its safe state (the arm retracts; the mission's abort action).", "Abort", false, 500)
        .then((ok) => ok && command("mission_abort", { id: st.mission }, "Abort mission"));
    };
  }

  function renderFooter() {
    $("footer").textContent = `pliant ${CFG.version} · ${OP ? `operator console, session #${st.session || "…"}` : "viewer"}`;
  }

  $("ack-all").onclick = async () => {
    if (OP && (await command("ack_alert", { seq: 0 }, "Acknowledge all"))) pollAlerts();
  };
  $("viser").addEventListener("load", () => {
    try {
      attachKeys($("viser").contentWindow); // same origin: keys pressed in the 3D view drive teleop too
    } catch (e) {
      /* not same-origin: keys work with the page focused */
    }
  });

  // small screens: the 3D view, the controls and the alerts in tabs (the CSS shows the tab bar)
  document.body.dataset.tab = "view";
  for (const b of document.querySelectorAll("#tabs .tab")) {
    b.onclick = () => {
      document.body.dataset.tab = b.dataset.tab;
      for (const o of document.querySelectorAll("#tabs .tab")) o.setAttribute("aria-pressed", String(o === b));
    };
  }
  $("viewonly").hidden = OP;
  $("ack-all").hidden = !OP; // acknowledging is an operator's
  if (REPLAY) wireReplay();
  wirePlots();
  renderFooter();
  connectState();
  if (OP) {
    wireOperator();
    attachKeys(window);
    startSession();
    setInterval(postInput, 1000 / CFG.teleop.rate_hz);
  } else {
    loadView();
  }
  setInterval(renderLink, 200);
  setInterval(drawPlots, 250);
  poll(pollAlerts, 500);
  poll(pollMission, 500);
  pollAlerts();
  latestMission();
  window.pliantConsole = { state: st, teleop: tp }; // for tests and the curious
})();
