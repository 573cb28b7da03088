// visnav teaching console: live view (server-sent events) and the widgets that answer the robot.
"use strict";
(function () {
  const token = document.querySelector('meta[name="visnav-token"]').content;
  const $ = (id) => document.getElementById(id);
  const now = () => performance.timeOrigin + performance.now();
  let state = null;
  let shownQuestion = null; // {id, shownAt}
  let drawing = null; // route being drawn: [[x, y], ...] in the map frame
  let view = { cx: 0, cy: 0, s: 40 }; // map frame -> canvas: px = (x - cx) s + W/2
  let keyboardGuide = false;
  let guideSeen = false;
  let storeSignature = "";
  let frames = 0;

  function showError(message) {
    const el = $("error");
    el.textContent = message;
    el.hidden = !message;
  }

  async function post(path, body) {
    let response;
    try {
      response = await fetch(path, {
        method: "POST",
        headers: { "Content-Type": "application/json", "X-Visnav-Token": token },
        body: JSON.stringify(body),
        credentials: "same-origin",
      });
    } catch (err) {
      showError("the console server does not answer: " + err);
      return null;
    }
    let data = {};
    try { data = await response.json(); } catch (err) { data = {}; }
    if (!response.ok) {
      showError(data.error || ("HTTP " + response.status));
      return null;
    }
    showError("");
    return data;
  }

  function answer(fields) {
    const q = state && state.question;
    if (!q) { showError("no question is waiting"); return Promise.resolve(null); }
    const shownAt = shownQuestion && shownQuestion.id === q.id ? shownQuestion.shownAt : now();
    return post("/api/answer", Object.assign({ id: q.id, shown_at_ms: shownAt, posted_at_ms: now() }, fields));
  }

  // ---- the map ----------------------------------------------------------------------------------
  const map = $("map");
  const mctx = map.getContext("2d");

  function fitView(s) {
    if (drawing) return; // keep the frame still while a route is drawn
    const pts = [];
    (s.seen || []).forEach((p) => pts.push(p));
    if (s.robot) { // the robot and 7 m around it: room to click or draw where it has not looked yet
      const r = s.robot.pose;
      pts.push([r[0] - 7, r[1] - 7], [r[0] + 7, r[1] + 7]);
    }
    ((s.knowledge && s.knowledge.routes) || []).forEach((r) => r.points.forEach((p) => pts.push(p)));
    if (!pts.length) return;
    let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
    pts.forEach((p) => { x0 = Math.min(x0, p[0]); x1 = Math.max(x1, p[0]); y0 = Math.min(y0, p[1]); y1 = Math.max(y1, p[1]); });
    const span = Math.max(x1 - x0, y1 - y0, 6) + 2;
    view = { cx: (x0 + x1) / 2, cy: (y0 + y1) / 2, s: Math.min(map.width, map.height) / span };
  }
  function toPx(x, y) { return [(x - view.cx) * view.s + map.width / 2, map.height / 2 - (y - view.cy) * view.s]; }
  function fromPx(px, py) { return [(px - map.width / 2) / view.s + view.cx, (map.height / 2 - py) / view.s + view.cy]; }

  function drawMap(s) {
    fitView(s);
    mctx.clearRect(0, 0, map.width, map.height);
    mctx.fillStyle = "#9e9e9e";
    (s.seen || []).forEach((p) => { const q = toPx(p[0], p[1]); mctx.fillRect(q[0] - 1, q[1] - 1, 2, 2); });
    mctx.fillStyle = "#e53935";
    (s.scan || []).forEach((p) => { const q = toPx(p[0], p[1]); mctx.fillRect(q[0] - 1, q[1] - 1, 2, 2); });
    const routes = (s.knowledge && s.knowledge.routes) || [];
    routes.forEach((r) => polyline(r.points, "#2e7d32", 2));
    const e = s.knowledge && s.knowledge.elevator;
    if (e) drawElevator(e);
    if (drawing) polyline(drawing, "#ef6c00", 2);
    if (s.person) { const q = toPx(s.person[0], s.person[1]); dot(q, 6, "#3949ab"); dot(q, 2.5, "#ff1744"); }
    if (s.robot) drawRobot(s.robot.pose);
  }
  function polyline(points, colour, width) {
    if (!points.length) return;
    mctx.strokeStyle = colour; mctx.lineWidth = width; mctx.beginPath();
    points.forEach((p, i) => { const q = toPx(p[0], p[1]); if (i) mctx.lineTo(q[0], q[1]); else mctx.moveTo(q[0], q[1]); });
    mctx.stroke();
  }
  function dot(q, r, colour) { mctx.fillStyle = colour; mctx.beginPath(); mctx.arc(q[0], q[1], r, 0, 2 * Math.PI); mctx.fill(); }
  function drawRobot(p) {
    const q = toPx(p[0], p[1]);
    dot(q, Math.max(0.25 * view.s, 4), "#1565c0");
    const h = toPx(p[0] + 0.45 * Math.cos(p[2]), p[1] + 0.45 * Math.sin(p[2]));
    mctx.strokeStyle = "#fff"; mctx.lineWidth = 2; mctx.beginPath(); mctx.moveTo(q[0], q[1]); mctx.lineTo(h[0], h[1]); mctx.stroke();
  }
  function drawElevator(e) {
    const [x, y, th] = e.pose, c = Math.cos(th), sn = Math.sin(th), g = e.gap_width_m / 2, d = e.recess_m;
    const P = (ex, ey) => toPx(x + c * ex - sn * ey, y + sn * ex + c * ey);
    mctx.strokeStyle = "#6a1b9a"; mctx.lineWidth = 3; mctx.beginPath();
    [[0, -g - 0.6], [0, -g], [d, -g], [d, g], [0, g], [0, g + 0.6]].forEach((pt, i) => {
      const q = P(pt[0], pt[1]); if (i) mctx.lineTo(q[0], q[1]); else mctx.moveTo(q[0], q[1]);
    });
    mctx.stroke();
    const o = P(0, 0), ax = P(0.5, 0);
    mctx.strokeStyle = "#6a1b9a"; mctx.lineWidth = 1; mctx.beginPath(); mctx.moveTo(o[0], o[1]); mctx.lineTo(ax[0], ax[1]); mctx.stroke();
  }

  function mapPoint(ev) {
    const r = map.getBoundingClientRect();
    return fromPx((ev.clientX - r.left) * map.width / r.width, (ev.clientY - r.top) * map.height / r.height);
  }
  let downAt = null;
  map.addEventListener("mousedown", (ev) => {
    const q = state && state.question;
    if (!q) return;
    downAt = mapPoint(ev);
    if (q.widget === "guide") drawing = [downAt];
  });
  map.addEventListener("mousemove", (ev) => {
    if (!drawing || ev.buttons !== 1) return;
    const p = mapPoint(ev), last = drawing[drawing.length - 1];
    if (Math.hypot(p[0] - last[0], p[1] - last[1]) > 0.1) drawing.push(p);
    if (state) drawMap(state);
  });
  map.addEventListener("mouseup", (ev) => {
    const q = state && state.question;
    if (!q || !downAt) return;
    const p = mapPoint(ev);
    if (q.widget === "point") {
      answer({ point_xy_m: p, radius_m: 0.6 });
    } else if (q.widget === "guide" && drawing) {
      const last = drawing[drawing.length - 1];
      if (Math.hypot(p[0] - last[0], p[1] - last[1]) > 0.02) drawing.push(p);
      const send = $("send-route");
      if (send) send.disabled = drawing.length < 2;
    }
    downAt = null;
  });

  // ---- cameras ----------------------------------------------------------------------------------
  const overlay = $("front-overlay");
  overlay.addEventListener("click", (ev) => {
    const q = state && state.question;
    if (!q || q.widget !== "point") return;
    const r = overlay.getBoundingClientRect(), size = state.front_size;
    const u = (ev.clientX - r.left) * size[0] / r.width, v = (ev.clientY - r.top) * size[1] / r.height;
    answer({ pixel_uv: [u, v], view_yaw_rad: state.front_yaw });
  });
  $("pan-left").addEventListener("click", () => post("/api/pan", { delta_deg: 15 }));
  $("pan-right").addEventListener("click", () => post("/api/pan", { delta_deg: -15 }));

  // ---- the question -----------------------------------------------------------------------------
  function el(tag, attrs, text) {
    const e = document.createElement(tag);
    Object.entries(attrs || {}).forEach(([k, v]) => e.setAttribute(k, v));
    if (text !== undefined) e.textContent = text;
    return e;
  }
  function button(id, text, onclick) { const b = el("button", { id: id, type: "button" }, text); b.addEventListener("click", onclick); return b; }

  function renderQuestion(q) {
    const box = $("question");
    if (!q) {
      if (shownQuestion) { box.innerHTML = '<p class="muted">The robot needs nothing now.</p>'; shownQuestion = null; }
      return;
    }
    if (shownQuestion && shownQuestion.id === q.id) return;
    shownQuestion = { id: q.id, shownAt: now() };
    drawing = null;
    box.innerHTML = "";
    box.dataset.question = q.id;
    box.dataset.widget = q.widget;
    box.appendChild(el("p", { class: "prompt" }, q.prompt));
    box.appendChild(el("p", { class: "muted" }, "piece: " + q.piece));
    if (q.widget === "point") {
      box.appendChild(el("p", {}, "Click on the camera image where it is (pan the camera with the arrows), " +
        "or click the place on the map."));
    } else if (q.widget === "guide") {
      box.appendChild(el("p", {}, "Draw the route on the map (press, drag, release), then send it; or walk " +
        "the guide with the arrow keys and the robot follows the LED device."));
      const send = button("send-route", "Send the drawn route", () => {
        if (drawing && drawing.length >= 2) { const path = drawing; answer({ mode: "route", path_xy_m: path }).then((r) => { if (r) drawing = null; }); }
      });
      send.disabled = true;
      box.appendChild(send);
      box.appendChild(button("walk-keyboard", "Walk with the keyboard", () => {
        answer({ mode: "keyboard" }).then((r) => { if (r) keyboardGuide = true; });
      }));
    } else if (q.widget === "confirm") {
      const c = el("canvas", { id: "confirm-image", width: q.image_size[0], height: q.image_size[1] });
      box.appendChild(c);
      const img = new Image();
      img.onload = () => {
        const g = c.getContext("2d");
        g.drawImage(img, 0, 0);
        const b = q.payload.box_px;
        g.strokeStyle = "#00e676"; g.lineWidth = 3; g.strokeRect(b[0] - 3, b[1] - 3, b[2] - b[0] + 6, b[3] - b[1] + 6);
      };
      img.src = q.image;
      c.addEventListener("click", (ev) => {
        const r = c.getBoundingClientRect();
        answer({ yes: false, pixel_uv: [(ev.clientX - r.left) * c.width / r.width, (ev.clientY - r.top) * c.height / r.height] });
      });
      box.appendChild(el("p", {}, "The green box is what the robot found. Is it right? If not, click the right one."));
      box.appendChild(button("confirm-yes", "Yes, that is it", () => answer({ yes: true })));
      box.appendChild(button("confirm-no", "No", () => answer({ yes: false })));
    } else if (q.widget === "number") {
      const p = q.payload;
      const input = el("input", { id: "number-input", type: "number", step: "any", min: p.min, max: p.max });
      box.appendChild(input);
      box.appendChild(el("span", {}, " " + (p.unit || "") + " (" + p.min + " to " + p.max + ")"));
      box.appendChild(button("number-send", "Send", () => answer({ number: input.value === "" ? null : Number(input.value) })));
    } else {
      box.appendChild(button("yes", "Yes", () => answer({ yes: true })));
      box.appendChild(button("no", "No", () => answer({ yes: false })));
    }
  }

  document.addEventListener("keydown", (ev) => {
    if (!keyboardGuide || ev.target.tagName === "INPUT") return;
    const keys = { ArrowUp: [0, 1], ArrowDown: [0, -1], ArrowLeft: [-1, 0], ArrowRight: [1, 0] };
    const d = keys[ev.key];
    if (!d) return;
    ev.preventDefault();
    post("/api/walk", { dx: d[0], dy: d[1] });
  });

  // ---- tree, network, transcript, store ----------------------------------------------------------
  function renderTree(tree) {
    const ul = $("tree");
    ul.innerHTML = "";
    tree.forEach((n) => {
      const li = el("li", { class: n.state, "data-path": n.path, "data-state": n.state, title: n.state }, n.label);
      li.style.paddingLeft = (n.depth * 1.1) + "em";
      ul.appendChild(li);
    });
  }
  function renderNetwork(net) {
    const svg = $("network"), W = svg.getAttribute("width"), H = svg.getAttribute("height");
    const pos = {};
    net.nodes.forEach((n) => { pos[n.name] = [40 + n.layer * (W - 120) / Math.max(net.layers - 1, 1), (n.slot + 0.5) * H / n.n]; });
    let html = '<defs><marker id="arrow" viewBox="0 0 10 10" refX="10" refY="5" markerWidth="6" markerHeight="6" orient="auto"><path d="M0,0L10,5L0,10z" fill="#999"/></marker></defs>';
    net.edges.forEach(([a, b]) => {
      const p = pos[a], q = pos[b];
      html += `<line x1="${p[0] + 40}" y1="${p[1]}" x2="${q[0] - 40}" y2="${q[1]}" stroke="#bbb" marker-end="url(#arrow)"/>`;
    });
    net.nodes.forEach((n) => {
      const p = pos[n.name];
      html += `<g class="node ${n.status}" data-piece="${n.name}" data-status="${n.status}"><rect class="${n.status}" x="${p[0] - 40}" y="${p[1] - 9}" width="80" height="18" rx="4"/>` +
        `<text x="${p[0]}" y="${p[1] + 4}" font-size="8" text-anchor="middle">${n.name}</text><title>${n.name} (${n.kind}): ${n.status}</title></g>`;
    });
    svg.innerHTML = html;
    svg.querySelectorAll("rect.given").forEach((r) => r.setAttribute("fill", "#cfd8dc"));
    svg.querySelectorAll("rect.known").forEach((r) => r.setAttribute("fill", "#a5d6a7"));
    svg.querySelectorAll("rect.derived").forEach((r) => r.setAttribute("fill", "#c5e1a5"));
    svg.querySelectorAll("rect.missing").forEach((r) => r.setAttribute("fill", "#ffcdd2"));
    svg.querySelectorAll("rect.asking").forEach((r) => r.setAttribute("fill", "#ffb74d"));
  }
  function renderTranscript(lines) {
    const ol = $("transcript");
    ol.innerHTML = "";
    lines.forEach((l) => ol.appendChild(el("li", { class: l.speaker }, l.speaker + ": " + l.text)));
    ol.scrollTop = ol.scrollHeight;
  }
  async function refreshStore() {
    let data;
    try {
      const r = await fetch("/api/store", { headers: { "X-Visnav-Token": token } });
      data = await r.json();
      if (!r.ok) { showError(data.error || "store: HTTP " + r.status); return; }
    } catch (err) { return; }
    const tbody = $("store").querySelector("tbody");
    tbody.innerHTML = "";
    data.pieces.forEach((p) => {
      const tr = el("tr", { "data-piece": p.name });
      [p.name, p.kind, p.how, p.who, p.when, p.run, p.origin, p.confidence.toFixed(2)].forEach((v) => tr.appendChild(el("td", {}, String(v))));
      const td = el("td", {});
      td.appendChild(button("forget-" + p.name, "forget", () => post("/api/forget", { name: p.name }).then(refreshStore)));
      td.appendChild(button("reteach-" + p.name, "re-teach", () => post("/api/forget", { name: p.name, reteach: true }).then(refreshStore)));
      tr.appendChild(td);
      tbody.appendChild(tr);
    });
  }
  $("export").href = "/api/bundle?token=" + encodeURIComponent(token);
  $("import").addEventListener("change", async (ev) => {
    const file = ev.target.files[0];
    if (!file) return;
    let bundle;
    try { bundle = JSON.parse(await file.text()); } catch (err) { showError(file.name + ": not JSON: " + err.message); return; }
    const r = await post("/api/import", bundle);
    if (r) refreshStore();
    ev.target.value = "";
  });
  $("restart").addEventListener("click", () => post("/api/restart", { strategy: $("strategy").value }));

  // ---- the live stream --------------------------------------------------------------------------
  function render(s) {
    state = s;
    frames += 1;
    renderQuestion(s.question); // first: a new question reaches the person before the rest is redrawn
    const phase = $("phase");
    const shownPhase = s.question ? "asking" : s.phase;
    phase.textContent = shownPhase;
    phase.className = shownPhase;
    document.body.dataset.phase = shownPhase;
    $("simtime").textContent = "t = " + s.t_s.toFixed(1) + " s";
    $("message").textContent = s.message || "";
    if (document.activeElement !== $("strategy")) $("strategy").value = s.strategy;
    if (s.front) $("front").src = s.front;
    if (s.omni) $("omni").src = s.omni;
    $("pan-deg").textContent = " " + (s.front_yaw * 180 / Math.PI).toFixed(0) + " deg ";
    const pose = s.robot.pose;
    $("robot-info").textContent = "robot (estimate): x " + pose[0].toFixed(2) + " m, y " + pose[1].toFixed(2) +
      " m, heading " + (pose[2] * 180 / Math.PI).toFixed(0) + " deg, floor " + s.robot.floor +
      (s.goal ? "; goal: " + (s.goal.reached ? "reached" : "not reached") + " (floor " + s.goal.floor + ")" : "");
    document.body.dataset.floor = s.robot.floor;
    document.body.dataset.goal = s.goal ? (s.goal.reached ? "reached" : "missed") : "";
    drawMap(s);
    renderTree(s.tree);
    renderNetwork(s.network);
    renderTranscript(s.transcript);
    // the arrow keys stay live from this tab's keyboard answer until the guide has walked and left
    if (s.person !== null) guideSeen = true;
    else if (guideSeen) { keyboardGuide = false; guideSeen = false; }
    const sig = s.network.nodes.map((n) => n.name + n.status).join(",");
    if (sig !== storeSignature) { storeSignature = sig; refreshStore(); }
  }
  const source = new EventSource("/api/events?token=" + encodeURIComponent(token));
  source.onmessage = (ev) => render(JSON.parse(ev.data));
  source.onerror = () => { $("phase").textContent = "disconnected"; };

  window.visnav = {
    mapToPx: (x, y) => { const r = map.getBoundingClientRect(), q = toPx(x, y); return [r.left + q[0] * r.width / map.width, r.top + q[1] * r.height / map.height]; },
    camToPx: (u, v) => { const r = overlay.getBoundingClientRect(), size = state.front_size; return [r.left + u * r.width / size[0], r.top + v * r.height / size[1]]; },
    state: () => state,
    frames: () => frames,
    keyboardGuide: () => keyboardGuide,
  };
})();
