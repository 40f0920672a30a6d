// rigsync dashboard: the service's own page, no build step, nothing fetched
// from anywhere but the service that served it.
//
// Where the data comes from, and how often:
// - the WebSocket /rigs/{rig}/ws pushes scans and obstacles (every
//   DECIMATION-th pair) and health (once a second): the plots and gauges;
// - the same WebSocket pushes the odometry pose of every tracked pair where
//   the rig runs odometry (GET /rigs/{rig}/odometry, polled with the rig,
//   says whether it does): the trajectory plot;
// - three <img> on /rigs/{rig}/stream/{view}.mjpg (at most IMAGE_FPS a
//   second): the live views; the browser decodes MJPEG itself;
// - GET /rigs and GET /rigs/{rig} every POLL_MS at the fastest, and never
//   faster than the rig's pair rate: the rig list, stage timings and the
//   rectification error; a failed poll is how the page learns the service
//   is unreachable, and the first poll that works again re-subscribes the
//   WebSocket and the images.
// Changing a rig needs the service's token: asked once in a small form and
// kept in sessionStorage (this tab only, gone when it closes), never in a
// cookie or localStorage.

const TOKEN_KEY = "rigsync.token";
const POLL_MS = 2000;
const REQUEST_TIMEOUT_MS = 3000;
const IMAGE_FPS = 10;
const IMAGE_QUALITY = 70;
const DECIMATION = 2; // scans at half the pair rate are plenty for a person
const HISTORY = 60; // sparkline samples (one a second for health)
const WS_RETRY_MS = [500, 1000, 2000, 4000];
const VIEWS = ["left", "right", "disparity"];
const STALE_S = 3; // no pair for this long: the plots are dimmed and the age shown
const JUMP_FRACTION = 0.15; // a range step larger than this starts a new surface in the plot
const TRAJECTORY_POINTS = 20000; // poses kept for the plot (over an hour at 5 tracked pairs/s)
const TRAJECTORY_MIN_SPAN_M = 1; // the plot shows at least this many metres each way
const COLOURS = {
  background: "#0b0e12",
  grid: "#2c3542",
  label: "#8a96a6",
  text: "#dde3ea",
  limit: "#ef5350",
  trace: "#35d0ff", // the tests look for this colour inside the scan plots
  obstacle: "#ff8c42",
  path: "#ff4fd8", // the tests look for this colour inside the trajectory plot
  hint: "#3ccf7a",
  warn: "#f0b429",
};

const base = new URL(".", document.baseURI);
const $ = (id) => document.getElementById(id);

const state = {
  rigs: [],
  rig: null,
  reachable: null,
  generation: 0,
  ws: null,
  wsTries: 0,
  wsClosed: false,
  scans: null,
  scansAt: null,
  scansSeq: null,
  obstacles: null,
  pairRate: null,
  settings: null,
  lastDrops: null,
  odometryOn: null, // whether the selected rig runs odometry (null: not known yet)
  odometryFrame: "optical",
  manualResets: null,
  locked: null, // whether the service refuses this page's reads (null: not known yet)
  originAtPoll: null, // the origin of the newest pose the last status had seen
  path: [], // {seq, position, ok, frame} per pose received
};

function url(path) {
  return new URL(path, base);
}

function rigPath(rest) {
  return `rigs/${encodeURIComponent(state.rig)}/${rest}`;
}

// -- the service: reachability, polling, reconnecting ---------------------------------

async function getJson(path) {
  const resp = await fetch(url(path), {
    headers: { Accept: "application/json" },
    signal: AbortSignal.timeout(REQUEST_TIMEOUT_MS),
    cache: "no-store",
  });
  if (!resp.ok) {
    throw Object.assign(new Error(`GET ${path}: ${resp.status}`), { status: resp.status });
  }
  return resp.json();
}

// A service closed to readers (read_only_open: false) answers 401 to the page's
// reads. Images and the WebSocket cannot carry the token, so the token buys a
// read cookie (POST /session) and the page subscribes again with it.
function setLocked(locked) {
  if (locked === state.locked) {
    return;
  }
  state.locked = locked;
  $("locked").hidden = !locked;
  document.body.dataset.locked = String(locked);
  if (locked) {
    closeWs();
    if (token()) {
      openSession();
    } else {
      $("token").focus();
    }
  }
}

async function openSession() {
  let resp;
  try {
    resp = await fetch(url("session"), {
      method: "POST",
      headers: { Authorization: `Bearer ${token()}` },
      signal: AbortSignal.timeout(REQUEST_TIMEOUT_MS),
    });
  } catch {
    return false; // the poll says when the service is unreachable
  }
  if (resp.status === 401) {
    sessionStorage.removeItem(TOKEN_KEY);
    showToken();
    say("error", "Token refused (401); enter the service's token to see its rigs.");
    return false;
  }
  if (resp.ok) {
    state.locked = null; // the next poll says whether reading is open now
    poll(true);
  }
  return resp.ok;
}

function setReachable(ok, detail) {
  if (ok === state.reachable) {
    return;
  }
  const was = state.reachable;
  state.reachable = ok;
  $("banner").hidden = ok;
  $("banner-detail").textContent = ok || !detail ? "" : ` (${detail})`;
  const badge = $("link-state");
  badge.dataset.state = ok ? "live" : "unreachable";
  badge.textContent = ok ? "live" : "unreachable";
  document.body.dataset.reachable = String(ok);
  if (!ok) {
    closeWs();
    for (const view of VIEWS) {
      $(`view-${view}`).closest("figure").classList.add("stale");
    }
  } else if (was === false) {
    // the service came back (perhaps a new process): everything subscribes again
    connectStreams();
    if (token()) {
      loadSettings(true);
    }
  }
}

async function poll(once = false) {
  let delay = POLL_MS;
  try {
    const rigs = await getJson("rigs");
    setReachable(true);
    const unlocked = state.locked !== false;
    setLocked(false);
    if (unlocked && state.rig) {
      connectStreams(); // the images and the socket were refused before: again, now allowed
    }
    showRigs(rigs);
    if (state.rig) {
      const detail = await getJson(`rigs/${encodeURIComponent(state.rig)}`);
      showDetail(detail);
      showOdometry(await getJson(rigPath("odometry")));
      if (detail.fps) {
        delay = Math.max(POLL_MS, 1000 / detail.fps); // never faster than the pairs
      }
    }
  } catch (err) {
    if (err instanceof TypeError || err.name === "TimeoutError" || err.name === "AbortError") {
      setReachable(false, "no answer");
    } else if (err.status === 401) {
      setReachable(true);
      setLocked(true);
    } else {
      console.warn(String(err)); // an HTTP error: the service answers, so it is reachable
    }
  }
  if (!once) {
    setTimeout(poll, delay);
  }
}

function showRigs(rigs) {
  state.rigs = rigs;
  const names = rigs.map((r) => r.name);
  if (!state.rig || !names.includes(state.rig)) {
    const wanted = new URLSearchParams(location.hash.slice(1)).get("rig");
    select(names.includes(wanted) ? wanted : (names[0] ?? null));
  }
  const list = $("rig-list");
  list.replaceChildren(
    ...rigs.map((r) => {
      const li = document.createElement("li");
      const button = document.createElement("button");
      button.type = "button";
      button.dataset.rig = r.name;
      button.setAttribute("aria-current", String(r.name === state.rig));
      const badge = document.createElement("span");
      badge.className = "badge";
      badge.dataset.state = r.state;
      badge.textContent = r.state;
      button.append(`${r.name} `, badge);
      if (r.reason) {
        const reason = document.createElement("span");
        reason.className = "reason";
        reason.textContent = r.reason;
        button.append(reason);
      }
      button.addEventListener("click", () => select(r.name));
      li.append(button);
      return li;
    }),
  );
  const current = rigs.find((r) => r.name === state.rig);
  if (current) {
    showState(current.state, current.reason);
  }
}

function showState(rigState, reason) {
  const badges = [$("rig-state")];
  const entry = document.querySelector(`#rig-list button[aria-current="true"]`);
  if (entry) {
    badges.push(entry.querySelector(".badge"));
    let line = entry.querySelector(".reason");
    if (reason && !line) {
      line = document.createElement("span");
      line.className = "reason";
      entry.append(line);
    }
    if (line) {
      line.textContent = reason ?? "";
    }
  }
  for (const badge of badges) {
    badge.dataset.state = rigState;
    badge.textContent = rigState;
  }
  $("rig-reason").textContent = reason ?? "";
}

// How old the newest pair is, by this browser's clock (no request: a local tick).
function showAge() {
  const age = state.scansAt === null ? null : (performance.now() - state.scansAt) / 1000;
  const stale = age === null || age > STALE_S;
  if (state.scansSeq === null) {
    return;
  }
  const ago = stale ? `, ${age.toFixed(0)} s ago` : "";
  $("rig-seq").textContent = `pair ${state.scansSeq}${ago}`;
  for (const el of document.querySelectorAll(".scans, .views")) {
    el.classList.toggle("stale", stale);
  }
}

function select(name) {
  if (name === state.rig) {
    return;
  }
  state.rig = name;
  state.scans = state.obstacles = state.lastDrops = state.scansAt = state.scansSeq = null;
  state.odometryOn = state.manualResets = state.originAtPoll = null;
  state.path = [];
  $("odometry-panel").hidden = true;
  for (const g of Object.values(gauges)) {
    g.clear();
  }
  $("rig-name").textContent = name ?? "no rigs";
  if (name) {
    history.replaceState(null, "", `#rig=${encodeURIComponent(name)}`);
  }
  for (const button of document.querySelectorAll("#rig-list button")) {
    button.setAttribute("aria-current", String(button.dataset.rig === name));
  }
  connectStreams();
  if (token()) {
    loadSettings(true);
  }
}

function connectStreams() {
  state.generation += 1;
  connectWs();
  refreshImages();
  state.wsClosed = false; // the images were just renewed: the socket's opening need not
}

function refreshImages() {
  for (const view of VIEWS) {
    const img = $(`view-${view}`);
    if (!state.rig) {
      img.removeAttribute("src");
      continue;
    }
    const q = `fps=${IMAGE_FPS}&quality=${IMAGE_QUALITY}&c=${state.generation}`;
    img.src = url(rigPath(`stream/${view}.mjpg?${q}`)).href;
    img.closest("figure").classList.remove("stale");
  }
}

function onImageError(event) {
  // a stream that could not start (the rig was away, the service restarting):
  // try again while the service answers; when it does not, poll() reconnects
  event.target.closest("figure").classList.add("stale");
  const generation = state.generation;
  setTimeout(() => {
    if (state.reachable && !state.locked && generation === state.generation) {
      state.generation += 1;
      refreshImages();
    }
  }, POLL_MS);
}

// -- the WebSocket ----------------------------------------------------------------------

function closeWs() {
  if (state.ws) {
    const ws = state.ws;
    state.ws = null;
    ws.onclose = ws.onmessage = ws.onerror = null;
    ws.close();
    state.wsClosed = true;
  }
}

function connectWs() {
  closeWs();
  if (!state.rig) {
    return;
  }
  const wsUrl = url(rigPath("ws"));
  wsUrl.protocol = wsUrl.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(wsUrl);
  const rig = state.rig;
  state.ws = ws;
  ws.onopen = () => {
    ws.send(JSON.stringify({ topics: topics(), decimation: DECIMATION }));
    state.wsTries = 0;
    if (state.wsClosed) {
      refreshImages(); // the socket dropped: the images' streams most likely ended too
      state.wsClosed = false;
    }
  };
  ws.onmessage = (event) => onMessage(JSON.parse(event.data));
  ws.onclose = () => {
    if (state.ws !== ws) {
      return;
    }
    state.ws = null;
    state.wsClosed = true;
    const wait = WS_RETRY_MS[Math.min(state.wsTries, WS_RETRY_MS.length - 1)];
    state.wsTries += 1;
    setTimeout(() => {
      if (state.reachable && state.rig === rig && state.ws === null) {
        connectWs();
      }
    }, wait);
  };
}

function topics() {
  const wanted = ["scans", "health", "obstacles"];
  return state.odometryOn ? [...wanted, "odometry"] : wanted;
}

// A new subscription replaces the socket's first (the service keeps the socket).
function resubscribe() {
  if (state.ws && state.ws.readyState === WebSocket.OPEN) {
    state.ws.send(JSON.stringify({ topics: topics(), decimation: DECIMATION }));
  }
}

function onMessage(msg) {
  if (msg.topic === "scans") {
    state.scans = msg.data;
    state.scansAt = performance.now();
    state.scansSeq = msg.seq;
    $("rig-seq").textContent = `pair ${msg.seq}`;
    document.body.dataset.seq = String(msg.seq);
    scheduleDraw();
  } else if (msg.topic === "obstacles") {
    state.obstacles = msg.data;
    scheduleDraw();
  } else if (msg.topic === "odometry") {
    addPose(msg.data);
  } else if (msg.topic === "health") {
    showHealth(msg.data);
    document.body.dataset.health = String(Number(document.body.dataset.health ?? 0) + 1);
  } else if (msg.topic === "error") {
    console.warn(`stream: ${msg.data.detail}`);
  }
}

// -- gauges and sparklines --------------------------------------------------------------

function gauge(key, label, unit, digits = 1) {
  const el = document.createElement("div");
  el.className = "gauge";
  el.id = `gauge-${key}`;
  const title = document.createElement("h3");
  title.textContent = label;
  const value = document.createElement("div");
  value.className = "value";
  value.textContent = "-";
  const canvas = document.createElement("canvas");
  el.append(title, value, canvas);
  $("gauges").append(el);
  let values = [];
  const draw = () => {
    const ctx = sized(canvas);
    const { width: w, height: h } = canvas;
    ctx.clearRect(0, 0, w, h);
    const finite = values.filter(Number.isFinite);
    if (finite.length < 2) {
      return;
    }
    const lo = Math.min(0, ...finite);
    const hi = Math.max(...finite);
    const span = hi - lo || 1;
    ctx.strokeStyle = COLOURS.trace;
    ctx.lineWidth = 1.5 * devicePixelRatio;
    ctx.beginPath();
    values.forEach((v, i) => {
      if (!Number.isFinite(v)) {
        return;
      }
      const x = (i / Math.max(values.length - 1, 1)) * w; // fills the width as it grows
      const y = h - 2 - ((v - lo) / span) * (h - 4);
      ctx.lineTo(x, y);
    });
    ctx.stroke();
  };
  return {
    push(v, text) {
      values.push(v ?? NaN);
      values = values.slice(-HISTORY);
      value.textContent = text ?? (Number.isFinite(v) ? `${v.toFixed(digits)} ${unit}` : "-");
      draw();
    },
    clear() {
      values = [];
      value.textContent = "-";
      draw();
    },
  };
}

const gauges = {
  pairs: gauge("pairs", "Pair rate", "Hz"),
  drops: gauge("drops", "Drops (new, per second)", "", 0),
  skew50: gauge("skew-p50", "Skew p50", "ms", 2),
  skew99: gauge("skew-p99", "Skew p99", "ms", 2),
  gainLeft: gauge("gain-left", "Gain left (master)", ""),
  gainRight: gauge("gain-right", "Gain right", ""),
  mismatch: gauge("gain-mismatch", "Gain mismatch", "", 2),
  rectification: gauge("rectification", "Rectification error", "px", 3),
};

const ms = (s) => (s === null || s === undefined ? null : s * 1000);

function showHealth(h) {
  showState(h.state.state, h.state.reason);
  gauges.pairs.push(h.rates.pairs);
  gauges.skew50.push(ms(h.skew.p50_s));
  gauges.skew99.push(ms(h.skew.p99_s));
  gauges.gainLeft.push(h.gain.master);
  gauges.gainRight.push(h.gain.slave);
  gauges.mismatch.push(h.gain.mismatch);
  const rows = new Map();
  const add = (cause, side, n) => {
    const row = rows.get(cause) ?? { left: "", right: "", pair: "" };
    row[side] = (row[side] || 0) + n;
    rows.set(cause, row);
  };
  for (const d of h.frame_drops) {
    add(d.cause, d.side, d.frames);
  }
  for (const [side, n] of Object.entries(h.missing_frames)) {
    add("missing", side, n);
  }
  for (const [cause, n] of Object.entries(h.pair_drops)) {
    add(cause, "pair", n);
  }
  let total = 0;
  for (const d of h.frame_drops) {
    total += d.frames;
  }
  for (const n of Object.values(h.pair_drops)) {
    total += n;
  }
  const now = performance.now();
  if (state.lastDrops) {
    const per = (total - state.lastDrops.total) / ((now - state.lastDrops.at) / 1000);
    gauges.drops.push(per, `${total} in all`);
  }
  state.lastDrops = { total, at: now };
  $("drops")
    .querySelector("tbody")
    .replaceChildren(
      ...[...rows].map(([cause, row]) => {
        const tr = document.createElement("tr");
        for (const text of [cause, row.left, row.right, row.pair]) {
          const td = document.createElement("td");
          td.textContent = String(text);
          tr.append(td);
        }
        return tr;
      }),
    );
}

function showDetail(d) {
  gauges.rectification.push(d.rectification_error_px);
  const stages = Object.entries(d.stage_ms ?? {});
  const longest = Math.max(1e-9, ...stages.map(([, v]) => v));
  $("stages").replaceChildren(
    ...stages.map(([name, v]) => {
      const row = document.createElement("div");
      row.className = "bar";
      const label = document.createElement("span");
      label.textContent = name;
      const bar = document.createElement("i");
      bar.style.width = `${(60 * v) / longest}%`;
      const value = document.createElement("span");
      value.textContent = v.toFixed(1);
      row.append(label, bar, value);
      return row;
    }),
  );
}

// -- the scans as polar plots -------------------------------------------------------------

function sized(canvas) {
  const w = Math.max(1, Math.round(canvas.clientWidth * devicePixelRatio));
  const h = Math.max(1, Math.round(canvas.clientHeight * devicePixelRatio));
  if (canvas.width !== w || canvas.height !== h) {
    canvas.width = w;
    canvas.height = h;
  }
  return canvas.getContext("2d");
}

let drawPending = false;

function scheduleDraw() {
  if (!drawPending) {
    drawPending = true;
    requestAnimationFrame(() => {
      drawPending = false;
      drawScans();
      drawTrajectory();
    });
  }
}

function drawScans() {
  const scans = state.scans;
  if (!scans) {
    return;
  }
  const obstacles = state.obstacles;
  drawPolar($("scan-horizontal"), scans.horizontal, "up", obstacles);
  drawPolar($("scan-vertical"), scans.vertical, "right", null);
  $("hint").textContent = hintText(obstacles?.avoidance, scans.blind);
}

// Range is drawn on a square-root scale, so the near metres that matter to
// avoidance get room and range_max still fits. The geometry is published on
// the canvas (data-*) in CSS pixels, for anyone reading the plot's pixels.
function geometry(canvas, forward, half) {
  const w = canvas.clientWidth;
  const h = canvas.clientHeight;
  const m = 14;
  const spread = Math.max(Math.sin(Math.min(half, Math.PI / 2)), 0.05);
  if (forward === "up") {
    const radius = Math.min(h - 2 * m, (w / 2 - m) / spread);
    return { cx: w / 2, cy: h - m, radius: Math.max(1, radius) };
  }
  return { cx: m, cy: h / 2, radius: Math.max(1, Math.min(w - 2 * m, (h / 2 - m) / spread)) };
}

function drawPolar(canvas, scan, forward, obstacles) {
  const ctx = sized(canvas);
  const k = canvas.width / Math.max(1, canvas.clientWidth);
  const half = Math.max(Math.abs(scan.angle_min), Math.abs(scan.angle_max));
  const g = geometry(canvas, forward, half);
  Object.assign(canvas.dataset, {
    cx: g.cx,
    cy: g.cy,
    radius: g.radius,
    rangeMax: scan.range_max,
    scale: "sqrt",
    forward,
  });
  const rpx = (r) => g.radius * Math.sqrt(Math.min(r, scan.range_max) / scan.range_max);
  // angle: positive to the left (horizontal, REP 103) or up (vertical)
  const at = (r, a) =>
    forward === "up"
      ? [k * (g.cx - rpx(r) * Math.sin(a)), k * (g.cy - rpx(r) * Math.cos(a))]
      : [k * (g.cx + rpx(r) * Math.cos(a)), k * (g.cy - rpx(r) * Math.sin(a))];
  const screenAngle = (a) => (forward === "up" ? -Math.PI / 2 - a : -a);
  const lo = Math.min(scan.angle_min, scan.angle_max);
  const hi = Math.max(scan.angle_min, scan.angle_max);
  const [ox, oy] = at(0, 0);

  ctx.fillStyle = COLOURS.background;
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  ctx.font = `${11 * k}px system-ui, sans-serif`;
  // the field of view, with range rings
  ctx.strokeStyle = COLOURS.grid;
  ctx.fillStyle = COLOURS.label;
  ctx.lineWidth = k;
  const rings = [5, 10, 20].filter((r) => r < scan.range_max);
  for (const r of rings) {
    ctx.beginPath();
    ctx.arc(ox, oy, k * rpx(r), screenAngle(hi), screenAngle(lo));
    ctx.stroke();
    const [lx, ly] = at(r, hi);
    ctx.fillText(`${r} m`, lx + 2 * k, ly);
  }
  for (const a of [lo, 0, hi]) {
    const [x, y] = at(scan.range_max, a);
    ctx.beginPath();
    ctx.moveTo(ox, oy);
    ctx.lineTo(x, y);
    ctx.stroke();
  }
  // the range limits: nothing is measured nearer than range_min or beyond range_max
  ctx.strokeStyle = COLOURS.limit;
  ctx.setLineDash([4 * k, 4 * k]);
  for (const r of [scan.range_min, scan.range_max]) {
    ctx.beginPath();
    ctx.arc(ox, oy, k * rpx(r), screenAngle(hi), screenAngle(lo));
    ctx.stroke();
  }
  ctx.setLineDash([]);
  ctx.fillStyle = COLOURS.limit;
  const [mx, my] = at(scan.range_max, lo);
  ctx.fillText(`${scan.range_min}..${scan.range_max} m`, mx - 60 * k, my - 4 * k);
  // the returns
  ctx.strokeStyle = COLOURS.trace;
  ctx.fillStyle = COLOURS.trace;
  ctx.lineWidth = 2.5 * k;
  ctx.beginPath();
  let pen = false;
  let last = null;
  scan.ranges.forEach((r, i) => {
    if (r === null || !Number.isFinite(r)) {
      pen = false;
      return;
    }
    const [x, y] = at(r, scan.angle_min + i * scan.angle_increment);
    // neighbours far apart in range are two surfaces, not one: no line between them
    const jump = last !== null && Math.abs(r - last) > JUMP_FRACTION * Math.min(r, last);
    last = r;
    if (pen && !jump) {
      ctx.lineTo(x, y);
    } else {
      ctx.moveTo(x, y);
      pen = true;
    }
  });
  ctx.stroke();
  if (!obstacles) {
    return;
  }
  for (const o of obstacles.obstacles ?? []) {
    if (o.range_m === null || o.bearing_deg === null) {
      continue;
    }
    const [x, y] = at(o.range_m, (o.bearing_deg * Math.PI) / 180);
    ctx.fillStyle = COLOURS.obstacle;
    ctx.beginPath();
    ctx.arc(x, y, 5 * k, 0, 2 * Math.PI);
    ctx.fill();
    ctx.fillText(`${o.range_m.toFixed(1)} m`, x + 7 * k, y + 4 * k);
  }
  drawHint(ctx, obstacles.avoidance, at, k, ox, oy);
}

function drawHint(ctx, hint, at, k, ox, oy) {
  if (!hint) {
    return;
  }
  ctx.lineWidth = 3 * k;
  if (hint.action === "steer" && hint.bearing_deg !== undefined) {
    const a = (hint.bearing_deg * Math.PI) / 180;
    const [x, y] = at(8, a);
    ctx.strokeStyle = COLOURS.hint;
    ctx.beginPath();
    ctx.moveTo(ox, oy);
    ctx.lineTo(x, y);
    ctx.stroke();
    ctx.beginPath();
    ctx.arc(x, y, 4 * k, 0, 2 * Math.PI);
    ctx.stroke();
  } else {
    ctx.fillStyle = hint.action === "unknown" ? COLOURS.warn : COLOURS.limit;
    ctx.font = `bold ${14 * k}px system-ui, sans-serif`;
    ctx.fillText(hint.action.replaceAll("_", " ").toUpperCase(), 8 * k, 18 * k);
  }
}

function hintText(hint, blind) {
  if (!hint) {
    return blind ? `blind: ${blind}` : "";
  }
  const near = hint.nearest_m ? `, nearest ${hint.nearest_m.toFixed(1)} m` : "";
  switch (hint.action) {
    case "steer":
      return `steer ${hint.bearing_deg.toFixed(0)}° (free ${hint.sector_deg.toFixed(0)}°)${near}`;
    case "reverse_and_turn":
      return `reverse and turn ${hint.turn}${near}`;
    case "unknown":
      return `unknown: ${hint.reason ?? ""}`;
    default:
      return `${hint.action.replaceAll("_", " ")}${near}`;
  }
}

// -- the odometry's trajectory, from above --------------------------------------------------

function showOdometry(status) {
  const on = Boolean(status?.enabled);
  $("odometry-panel").hidden = !on;
  document.body.dataset.odometry = String(on);
  if (on !== state.odometryOn) {
    state.odometryOn = on;
    state.path = [];
    resubscribe();
  }
  if (!on) {
    return;
  }
  if (state.manualResets !== null && status.manual_resets !== state.manualResets) {
    // reset: the next pose is the new origin. Poses of that origin may have come
    // over the WebSocket before this answer did; they stay (clearing them would
    // start the path a few poses away from its origin)
    const before = state.originAtPoll ?? -1;
    state.path = state.path.filter((p) => p.origin > before);
  }
  state.manualResets = status.manual_resets;
  document.body.dataset.manualResets = String(status.manual_resets); // for the tests
  // the origin of the newest pose this answer had seen: poses that came over the
  // WebSocket while it was on its way may be of an origin it does not know of yet
  // (an answer from before a reset, landing after the new origin's first poses)
  if (status.last_seq !== null) {
    const seen = state.path.findLast((p) => p.seq <= status.last_seq);
    if (seen) {
      state.originAtPoll = seen.origin;
    }
  }
  state.odometryFrame = status.frame;
  const last = status.last_ms === null ? "" : `, ${status.last_ms.toFixed(0)} ms a pair`;
  const waiting = status.waiting_for ? `; waiting for ${status.waiting_for}` : "";
  $("odometry-text").textContent =
    `(${status.estimator}, ${status.frame} frame: ${status.processed} pairs tracked, ` +
    `${status.skipped} skipped, ${status.resets} resets${last}${waiting})`;
  scheduleDraw();
}

function addPose(pose) {
  const last = state.path.at(-1);
  const again = last && (pose.seq <= last.seq || pose.origin_seq !== last.origin);
  if (again || (last && pose.frame !== last.frame)) {
    state.path = []; // a new origin (a reset, the rig restarted) or frame: a new trajectory
  }
  const { seq, position, ok, frame } = pose;
  state.path.push({ seq, position, ok, frame, origin: pose.origin_seq });
  if (state.path.length > TRAJECTORY_POINTS) {
    state.path = state.path.slice(-TRAJECTORY_POINTS);
  }
  document.body.dataset.poses = String(Number(document.body.dataset.poses ?? 0) + 1);
  scheduleDraw();
}

// The plane seen from above, as [right, up] on the screen in metres: the
// optical frame's x (right) and z (forward), or the body frame's -y (y is to
// the left) and x (forward).
function topView(p, frame) {
  return frame === "body" ? [-p[1], p[0]] : [p[0], p[2]];
}

const AXES = {
  optical: { h: "x (m), right", v: "z (m), forward", hv: (x) => x },
  body: { h: "y (m), left", v: "x (m), forward", hv: (x) => -x },
};

function niceStep(span) {
  const raw = span / 5;
  const p = 10 ** Math.floor(Math.log10(raw));
  return [1, 2, 5, 10].map((f) => f * p).find((s) => s >= raw) ?? 10 * p;
}

// Equal scale on both axes, the whole path and the origin in view. The
// geometry is published on the canvas (data-*) in CSS pixels, as the scans'.
function drawTrajectory() {
  const canvas = $("trajectory");
  if ($("odometry-panel").hidden) {
    return;
  }
  const ctx = sized(canvas);
  const k = canvas.width / Math.max(1, canvas.clientWidth);
  const w = canvas.clientWidth;
  const h = canvas.clientHeight;
  const m = 30;
  const frame = state.path.at(-1)?.frame ?? state.odometryFrame;
  const axes = AXES[frame] ?? AXES.optical;
  const pts = state.path.map((e) => topView(e.position, frame));
  let [x0, x1, y0, y1] = [0, 0, 0, 0];
  for (const [x, y] of pts) {
    [x0, x1, y0, y1] = [Math.min(x0, x), Math.max(x1, x), Math.min(y0, y), Math.max(y1, y)];
  }
  const spanX = Math.max(TRAJECTORY_MIN_SPAN_M, x1 - x0) * 1.1;
  const spanY = Math.max(TRAJECTORY_MIN_SPAN_M, y1 - y0) * 1.1;
  const scale = Math.max(1e-6, Math.min((w - 2 * m) / spanX, (h - 2 * m) / spanY));
  const [mx, my] = [(x0 + x1) / 2, (y0 + y1) / 2];
  const sx = (x) => w / 2 + (x - mx) * scale;
  const sy = (y) => h / 2 - (y - my) * scale;
  Object.assign(canvas.dataset, { originX: sx(0), originY: sy(0), scale, points: pts.length, frame });

  ctx.fillStyle = COLOURS.background;
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  ctx.font = `${11 * k}px system-ui, sans-serif`;
  ctx.lineWidth = k;
  ctx.strokeStyle = COLOURS.grid;
  ctx.fillStyle = COLOURS.label;
  const step = niceStep(Math.max((w - 2 * m) / scale, (h - 2 * m) / scale));
  const digits = step < 1 ? Math.ceil(-Math.log10(step)) : 0;
  const left = mx - (w / 2) / scale;
  const bottom = my - (h / 2) / scale;
  for (let x = Math.ceil(left / step) * step; sx(x) < w; x += step) {
    ctx.beginPath();
    ctx.moveTo(k * sx(x), 0);
    ctx.lineTo(k * sx(x), k * h);
    ctx.stroke();
    ctx.fillText(axes.hv(x).toFixed(digits), k * (sx(x) + 2), k * (h - 4));
  }
  for (let y = Math.ceil(bottom / step) * step; sy(y) > 0; y += step) {
    ctx.beginPath();
    ctx.moveTo(0, k * sy(y));
    ctx.lineTo(k * w, k * sy(y));
    ctx.stroke();
    ctx.fillText(y.toFixed(digits), 2 * k, k * (sy(y) - 2));
  }
  ctx.fillStyle = COLOURS.text;
  ctx.textAlign = "right";
  ctx.fillText(axes.h, k * (w - 4), k * (h - 16));
  ctx.textAlign = "left";
  ctx.fillText(axes.v, 40 * k, 14 * k);
  // the origin: the first tracked pose, or the last reset
  ctx.strokeStyle = COLOURS.label;
  ctx.beginPath();
  ctx.moveTo(k * (sx(0) - 6), k * sy(0));
  ctx.lineTo(k * (sx(0) + 6), k * sy(0));
  ctx.moveTo(k * sx(0), k * (sy(0) - 6));
  ctx.lineTo(k * sx(0), k * (sy(0) + 6));
  ctx.stroke();
  if (!pts.length) {
    return;
  }
  ctx.strokeStyle = COLOURS.path;
  ctx.fillStyle = COLOURS.path;
  ctx.lineWidth = 2.5 * k;
  ctx.lineJoin = "round";
  ctx.beginPath();
  pts.forEach(([x, y], i) => (i ? ctx.lineTo(k * sx(x), k * sy(y)) : ctx.moveTo(k * sx(x), k * sy(y))));
  ctx.stroke();
  const [cx, cy] = pts.at(-1);
  const head = state.path.at(-1);
  Object.assign(canvas.dataset, { headX: sx(cx), headY: sy(cy), headSeq: head.seq, originSeq: head.origin });
  ctx.beginPath();
  ctx.arc(k * sx(cx), k * sy(cy), 4 * k, 0, 2 * Math.PI);
  ctx.fill();
  if (!head.ok) {
    ctx.fillStyle = COLOURS.warn;
    ctx.fillText("tracking lost", k * (sx(cx) + 7), k * (sy(cy) + 4));
  }
}

// -- controls -----------------------------------------------------------------------------

function token() {
  return sessionStorage.getItem(TOKEN_KEY);
}

function showToken() {
  const set = Boolean(token());
  $("token-form").hidden = set;
  $("token-set").hidden = !set;
}

function say(kind, text) {
  const error = $("control-error");
  const ok = $("control-ok");
  error.hidden = kind !== "error";
  ok.hidden = kind !== "ok";
  (kind === "error" ? error : ok).textContent = text;
}

function detailText(body) {
  const d = body?.detail;
  if (Array.isArray(d)) {
    return d.map((p) => (p.field ? `${p.field}: ${p.message}` : JSON.stringify(p))).join("; ");
  }
  return d ?? JSON.stringify(body);
}

// One change to the rig: null when refused (the reason shown), else the answer.
async function manage(method, path, body, quiet = false) {
  const t = token();
  if (!t) {
    say("error", "Changing a rig needs the service's token: enter it above first.");
    $("token").focus();
    return null;
  }
  $("control-error").hidden = $("control-ok").hidden = true; // one answer shown at a time
  let resp;
  try {
    resp = await fetch(url(path), {
      method,
      headers: { Authorization: `Bearer ${t}`, "Content-Type": "application/json" },
      body: body === undefined ? undefined : JSON.stringify(body),
      signal: AbortSignal.timeout(3 * REQUEST_TIMEOUT_MS),
    });
  } catch (err) {
    say("error", `${method} /${path}: no answer from the service (${err.name})`);
    return null;
  }
  const answer = await resp.json().catch(() => null);
  if (resp.status === 401) {
    sessionStorage.removeItem(TOKEN_KEY);
    showToken();
    say("error", `Token refused (401: ${detailText(answer)}); nothing was changed. Enter the right token.`);
    return null;
  }
  if (!resp.ok) {
    if (!quiet) {
      say("error", `${method} /${path} refused (${resp.status}): ${detailText(answer)}`);
    }
    return null;
  }
  return answer;
}

// The current settings, asked with an empty change (which changes nothing).
async function loadSettings(quiet = false) {
  if (!state.rig) {
    return;
  }
  const camera = await manage("PATCH", rigPath("camera"), {}, quiet);
  if (!camera) {
    return;
  }
  const trigger = await manage("PATCH", rigPath("trigger"), {}, true);
  const matcher = await manage("PATCH", rigPath("matcher"), {}, quiet);
  state.settings = { camera, trigger, matcher };
  fillCamera(camera);
  $("trigger-form").querySelector("fieldset").disabled = !trigger;
  if (trigger) {
    $("trigger-rate").value = trigger.rate_hz ?? "";
  }
  if (matcher) {
    $("min-disparity").value = matcher.settings.min_disparity;
    $("num-disparities").value = matcher.settings.num_disparities;
    $("block-size").value = matcher.settings.block_size;
  }
  document.body.dataset.settings = "loaded";
}

function fillCamera(camera) {
  const left = camera.cameras.left ?? Object.values(camera.cameras)[0] ?? {};
  $("exposure").value = left.exposure_ms ?? "";
  $("gain").value = left.gain ?? "";
  $("auto-gain").checked = Boolean(left.auto_gain);
}

function changed(values, before) {
  const out = {};
  for (const [key, value] of Object.entries(values)) {
    if (value !== null && (!before || before[key] !== value)) {
      out[key] = value;
    }
  }
  return out;
}

const number = (id) => ($(id).value === "" ? null : Number($(id).value));

async function applyCamera(event) {
  event.preventDefault();
  const before = state.settings?.camera?.cameras?.left;
  const body = changed(
    { exposure_ms: number("exposure"), gain: number("gain"), auto_gain: $("auto-gain").checked },
    before,
  );
  if (!Object.keys(body).length) {
    say("ok", "Nothing to change.");
    return;
  }
  const answer = await manage("PATCH", rigPath("camera"), body);
  if (answer) {
    state.settings = { ...state.settings, camera: answer };
    fillCamera(answer);
    say("ok", `Cameras: ${JSON.stringify(body)} applied.`);
  }
}

async function applyTrigger(event) {
  event.preventDefault();
  const change = changed({ rate_hz: number("trigger-rate") }, state.settings?.trigger);
  if (!Object.keys(change).length) {
    say("ok", "Nothing to change.");
    return;
  }
  const answer = await manage("PATCH", rigPath("trigger"), change);
  if (answer) {
    state.settings = { ...state.settings, trigger: answer };
    say("ok", `Trigger: ${answer.rate_hz} Hz.`);
  }
}

async function applyMatcher(event) {
  event.preventDefault();
  const body = {
    min_disparity: number("min-disparity"),
    num_disparities: number("num-disparities"),
    block_size: number("block-size"),
  };
  const change = changed(body, state.settings?.matcher?.settings);
  if (!Object.keys(change).length) {
    say("ok", "Nothing to change.");
    return;
  }
  const answer = await manage("PATCH", rigPath("matcher"), change);
  if (answer) {
    state.settings = { ...state.settings, matcher: answer };
    const m = answer.settings;
    const range = `disparities ${m.min_disparity}..${m.min_disparity + m.num_disparities - 1}`;
    say("ok", `Matcher: ${range}, block ${m.block_size}.`);
  }
}

async function startStop(action) {
  const answer = await manage("POST", rigPath(action), undefined);
  if (answer) {
    showState(answer.state, answer.reason);
    say("ok", `${answer.name}: ${answer.state}.`);
  }
}

async function useToken(event) {
  event.preventDefault();
  const value = $("token").value.trim();
  if (!value) {
    return;
  }
  sessionStorage.setItem(TOKEN_KEY, value);
  $("token").value = "";
  showToken();
  say("ok", "Token set for this tab.");
  if (state.locked && !(await openSession())) {
    return;
  }
  await loadSettings(); // a wrong token is refused here, before anything changes
}

// -- start ----------------------------------------------------------------------------------

// The service's Foxglove live view, where it runs one: its WebSocket on the host this
// page came from (the server binds it as the service is bound), opened in Foxglove's app.
// the index gives both the live view's WebSocket and the Foxglove page that opens
// one (the page's address comes from the service: this file names no other site)
function showFoxglove(wsUrl, appUrl) {
  const link = $("foxglove");
  if (!wsUrl || !appUrl) {
    link.hidden = true;
    return;
  }
  const port = new URL(wsUrl.replace(/^ws/, "http")).port;
  const host = location.hostname.includes(":") ? `[${location.hostname}]` : location.hostname;
  const ws = `ws://${host}:${port}`;
  link.href = appUrl + encodeURIComponent(ws);
  link.title = ws;
  link.hidden = false;
}

async function showVersion() {
  try {
    const index = await getJson("");
    $("version").textContent = `${index.service} ${index.version}`;
    showFoxglove(index.links && index.links.foxglove, index.links && index.links.foxglove_app);
  } catch {
    // the poll reports an unreachable service
  }
}

function main() {
  for (const view of VIEWS) {
    $(`view-${view}`).addEventListener("error", onImageError);
  }
  $("token-form").addEventListener("submit", useToken);
  $("forget").addEventListener("click", () => {
    sessionStorage.removeItem(TOKEN_KEY);
    fetch(url("session"), { method: "DELETE" }).catch(() => null); // and the read cookie
    showToken();
    say("ok", "Token forgotten.");
  });
  $("camera-form").addEventListener("submit", applyCamera);
  $("trigger-form").addEventListener("submit", applyTrigger);
  $("matcher-form").addEventListener("submit", applyMatcher);
  $("start").addEventListener("click", () => startStop("start"));
  $("stop").addEventListener("click", () => startStop("stop"));
  window.addEventListener("resize", scheduleDraw);
  showToken();
  showVersion();
  setInterval(showAge, 1000);
  poll();
}

main();
