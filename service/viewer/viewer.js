// The boxgrasp viewer: sends what was dropped to POST /plan (on this host) and draws the
// answer on a canvas: the points, the support plane, the boxes, the pre-grasps as hand models
// (colour by rank, scores on hover) and every rejected hypothesis with its filter and reason.
// No library, no asset from another host.
"use strict";

const $ = (id) => document.getElementById(id);
const state = { plan: null, files: [], azimuth: -0.9, elevation: 0.55, distance: 0.6,
                target: [0, 0, 0], up: [0, 0, 1], hover: -1 };
const RETURN_POINTS = 15000;
// The default hand's palm and fingers (boxgrasp.schema.Hand: a Franka Panda's), as the planner
// models them.
const HAND = { finger_length: 0.05, finger_width: 0.02, palm_depth: 0.06, palm_width: 0.2,
               palm_thickness: 0.065 };

// --- vectors ------------------------------------------------------------------------------
const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
const scale = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const norm = (a) => scale(a, 1 / (Math.hypot(a[0], a[1], a[2]) || 1));
const vector = (text) => text.split(",").map(Number);

function quaternionMatrix([x, y, z, w]) {  // columns: the hand's x, y (closing), z (approach)
  return [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
          [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
          [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]];
}
const column = (m, j) => [m[0][j], m[1][j], m[2][j]];

// --- the request --------------------------------------------------------------------------
const KINDS = { npy: "application/x-npy", pcd: "application/pcd", ply: "application/ply",
                bin: "application/octet-stream", xyz: "application/octet-stream" };

function options() {
  const extra = $("options").value.trim() ? JSON.parse($("options").value) : {};
  const out = { viewpoint: vector($("viewpoint").value), task: $("task").value,
                return_points: RETURN_POINTS, ...extra };
  if ($("up").value.trim()) out.up = vector($("up").value);
  out.hand = { ...(extra.hand || {}), max_opening: Number($("opening").value) };
  return out;
}

function query(object, prefix = "") {  // nested options as a.b=value, vectors as x,y,z
  const parts = [];
  for (const [key, value] of Object.entries(object)) {
    const name = prefix + key;
    if (value && typeof value === "object" && !Array.isArray(value)) parts.push(...query(value, name + "."));
    else parts.push(`${encodeURIComponent(name)}=${encodeURIComponent(Array.isArray(value) ? value.join(",") : value)}`);
  }
  return parts;
}

async function send() {
  const files = state.files;
  if (!files.length) { status("pick a cloud or images first"); return; }
  const ext = (f) => f.name.split(".").pop().toLowerCase();
  const images = files.filter((f) => ["png", "jpg", "jpeg"].includes(ext(f)));
  const calibrationFile = files.find((f) => ext(f) === "json" && /calib/i.test(f.name));
  const cloud = files.find((f) => !images.includes(f) && f !== calibrationFile);
  const request = options();
  let response;
  status("planning …");
  if (images.length) {
    const form = new FormData();
    const named = (pattern) => images.find((f) => pattern.test(f.name));
    if (images.length === 1 || named(/depth/i)) form.append("depth", named(/depth/i) || images[0]);
    else { form.append("left", named(/left/i) || images[0]); form.append("right", named(/right/i) || images[1]); }
    const calibration = calibrationFile ? await calibrationFile.text() : $("calibration").value;
    form.append("calibration", calibration);
    delete request.viewpoint;  // the camera's, from the calibration
    form.append("request", JSON.stringify(request));
    response = await fetch("/plan", { method: "POST", body: form });
  } else if (ext(cloud) === "json") {
    const body = { ...JSON.parse(await cloud.text()), ...request };
    response = await fetch("/plan", { method: "POST", headers: { "content-type": "application/json" },
                                      body: JSON.stringify(body) });
  } else {
    const kind = KINDS[ext(cloud)] || "application/octet-stream";
    response = await fetch("/plan?" + query(request).join("&"),
                           { method: "POST", headers: { "content-type": kind }, body: cloud });
  }
  const answer = await response.json();
  if (!response.ok) { status(`${response.status} ${answer.error.code}: ${answer.error.message}`); return; }
  show(answer);
}

// --- the answer ---------------------------------------------------------------------------
function status(text) { $("status").textContent = text; }

function show(plan) {
  state.plan = plan;
  state.up = $("up").value.trim() ? vector($("up").value) : [0, 0, 1];
  const cloud = (plan.cloud && plan.cloud.object.length) ? plan.cloud.object : [];
  const centres = cloud.length ? cloud : plan.boxes.map((b) => b.center);
  if (centres.length) {
    const mean = centres.reduce((s, p) => add(s, p), [0, 0, 0]);
    state.target = scale(mean, 1 / centres.length);
  }
  const n = plan.pregrasps.length;
  status(`${n} pre-grasp${n === 1 ? "" : "s"}, ${plan.boxes.length} boxes, ${plan.rejected.length} rejected`
         + ` · ${plan.timings.total.toFixed(0)} ms · ${plan.versions.model}`);
  const explanation = $("explanation");
  explanation.style.display = plan.explanation ? "block" : "none";
  explanation.textContent = plan.explanation || "";
  const list = $("pregrasps");
  list.innerHTML = "";
  plan.pregrasps.forEach((g, i) => {
    const item = document.createElement("li");
    item.className = "hand";
    item.dataset.rank = i;
    const s = g.scores;
    item.innerHTML = `<span class="swatch" style="background:${rankColour(i, n)}"></span>`
      + `box ${g.box} ${g.face} ${g.orientation_deg}° ${g.preshape}, width ${(g.width * 100).toFixed(1)} cm`
      + ` · success ${fmt(s.success)} · force closure ${fmt(s.force_closure)} · vol ${fmt(s.vol)}`;
    item.onmouseenter = () => { state.hover = i; draw(); };
    item.onmouseleave = () => { state.hover = -1; draw(); };
    list.appendChild(item);
  });
  $("stages").innerHTML = "<tr><th>stage</th><th>kept</th><th>removed</th></tr>"
    + plan.stages.map((s) => `<tr><td>${s.name}</td><td>${s.kept}</td><td>${s.removed}</td></tr>`).join("");
  const filters = [...new Set(plan.rejected.map((r) => r.filter))];
  $("filter").innerHTML = '<option value="">every filter</option>'
    + filters.map((f) => `<option>${f}</option>`).join("");
  rejections();
  draw();
}

const fmt = (v) => (v === null || v === undefined) ? "–" : Number(v).toFixed(2);

function rejections() {
  const chosen = $("filter").value;
  const rows = state.plan.rejected.filter((r) => !chosen || r.filter === chosen).slice(0, 400);
  $("rejected").querySelector("tbody").innerHTML = rows.map((r) =>
    `<tr class="rejection"><td>${r.hypothesis}</td><td>${r.filter}</td><td>${escape(r.reason)}</td></tr>`).join("");
}
const escape = (text) => text.replace(/[&<>]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;" }[c]));

// --- drawing ------------------------------------------------------------------------------
const canvas = $("canvas");
const context = canvas.getContext("2d");

function camera() {
  const up = norm(state.up);
  const helper = Math.abs(up[2]) < 0.9 ? [0, 0, 1] : [1, 0, 0];
  const east = norm(cross(helper, up)), north = cross(up, east);
  const ce = Math.cos(state.elevation), se = Math.sin(state.elevation);
  const out = add(add(scale(east, Math.cos(state.azimuth) * ce), scale(north, Math.sin(state.azimuth) * ce)),
                  scale(up, se));
  const eye = add(state.target, scale(out, state.distance));
  const forward = norm(sub(state.target, eye));
  const right = norm(cross(forward, up));
  const down = cross(forward, right);
  const focal = 0.9 * Math.min(canvas.width, canvas.height);
  return (p) => {
    const d = sub(p, eye), z = dot(d, forward);
    if (z <= 1e-3) return null;
    return [canvas.width / 2 + focal * dot(d, right) / z, canvas.height / 2 + focal * dot(d, down) / z];
  };
}

function rankColour(rank, count) {
  const share = count > 1 ? rank / (count - 1) : 0;
  return `rgb(255,${Math.round(59 + 170 * share)},${Math.round(48 * (1 - share))})`;
}

function cornersOf(center, rotation, half) {  // rotation: rows of a 3x3, columns the box axes
  const out = [];
  for (let i = 0; i < 8; i++) {
    const s = [(i & 1) ? 1 : -1, (i & 2) ? 1 : -1, (i & 4) ? 1 : -1];
    let p = center.slice();
    for (let k = 0; k < 3; k++) p = add(p, scale(column(rotation, k), s[k] * half[k]));
    out.push(p);
  }
  return out;
}

function wire(project, corners, colour, width = 1, dash = []) {
  context.strokeStyle = colour; context.lineWidth = width; context.setLineDash(dash);
  context.beginPath();
  for (let i = 0; i < 8; i++) for (let k = 0; k < 3; k++) {
    const j = i | (1 << k);
    if (j === i) continue;
    const a = project(corners[i]), b = project(corners[j]);
    if (a && b) { context.moveTo(a[0], a[1]); context.lineTo(b[0], b[1]); }
  }
  context.stroke();
  context.setLineDash([]);
}

function dots(project, points, colour) {
  context.fillStyle = colour;
  for (const p of points) { const q = project(p); if (q) context.fillRect(q[0], q[1], 1.5, 1.5); }
}

function hand(project, grasp, colour, width) {
  const h = HAND;
  const frame = quaternionMatrix(grasp.quaternion);
  const at = (local) => add(grasp.position, add(add(scale(column(frame, 0), local[0]), scale(column(frame, 1), local[1])),
                                                 scale(column(frame, 2), local[2])));
  const box = (centre, half) => {
    const corners = [];
    for (let i = 0; i < 8; i++) corners.push(at([centre[0] + ((i & 1) ? 1 : -1) * half[0],
                                                 centre[1] + ((i & 2) ? 1 : -1) * half[1],
                                                 centre[2] + ((i & 4) ? 1 : -1) * half[2]]));
    wire(project, corners, colour, width);
  };
  const side = grasp.opening / 2 + h.finger_width / 2;
  box([0, 0, -(h.finger_length + h.palm_depth / 2)], [h.palm_thickness / 2, h.palm_width / 2, h.palm_depth / 2]);
  for (const s of [1, -1]) box([0, s * side, -h.finger_length / 2], [h.finger_width / 2, h.finger_width / 2, h.finger_length / 2]);
  const a = project(grasp.standoff), b = project(grasp.position);
  if (a && b) { context.strokeStyle = colour; context.beginPath(); context.moveTo(a[0], a[1]); context.lineTo(b[0], b[1]); context.stroke(); }
}

function draw() {
  canvas.width = canvas.clientWidth; canvas.height = canvas.clientHeight;
  context.clearRect(0, 0, canvas.width, canvas.height);
  const plan = state.plan;
  if (!plan) return;
  const project = camera();
  if (plan.cloud) { dots(project, plan.cloud.scene, "#6b717d"); dots(project, plan.cloud.object, "#4fa3ff"); }
  const scene = plan.scene || {};
  if (scene.support_height !== undefined && scene.support_height !== null) {  // the table, a grid
    const up = norm(state.up), foot = add(state.target, scale(up, scene.support_height - dot(state.target, up)));
    const helper = Math.abs(up[2]) < 0.9 ? [0, 0, 1] : [1, 0, 0];
    const e = norm(cross(helper, up)), n = cross(up, e);
    context.strokeStyle = "rgba(200,200,200,.25)"; context.lineWidth = 1; context.beginPath();
    for (let i = -5; i <= 5; i++) for (const [u, v] of [[e, n], [n, e]]) {
      const a = project(add(foot, add(scale(u, i * 0.05), scale(v, -0.25)))), b = project(add(foot, add(scale(u, i * 0.05), scale(v, 0.25))));
      if (a && b) { context.moveTo(a[0], a[1]); context.lineTo(b[0], b[1]); }
    }
    context.stroke();
  }
  for (const o of scene.obstacles || []) wire(project, cornersOf(o.center, o.rotation, scale(o.extents, 0.5)), "#8a8f99");
  for (const b of plan.boxes) {
    const colour = b.whole ? "#5b7cff" : (b.parent !== null && b.parent !== undefined) ? "#ff9a2e" : "#37c26a";
    wire(project, cornersOf(b.center, b.rotation, scale(b.extents, 0.5)), colour, b.whole ? 2 : 1,
         (b.parent !== null && b.parent !== undefined) ? [4, 3] : []);
  }
  const n = plan.pregrasps.length;
  plan.pregrasps.slice().reverse().forEach((g, k) => {
    const rank = n - 1 - k;
    hand(project, g, rankColour(rank, n), rank === state.hover || rank === 0 ? 2.5 : 1);
  });
  document.querySelectorAll("li.hand").forEach((item) => item.classList.toggle("lit", Number(item.dataset.rank) === state.hover));
}

// --- interaction --------------------------------------------------------------------------
let dragging = null;
canvas.addEventListener("mousedown", (e) => { dragging = [e.clientX, e.clientY]; });
window.addEventListener("mouseup", () => { dragging = null; });
canvas.addEventListener("mousemove", (e) => {
  if (dragging) {
    state.azimuth -= (e.clientX - dragging[0]) * 0.01;
    state.elevation = Math.max(-1.5, Math.min(1.5, state.elevation + (e.clientY - dragging[1]) * 0.01));
    dragging = [e.clientX, e.clientY];
    draw();
    return;
  }
  if (!state.plan) return;
  const project = camera(), rect = canvas.getBoundingClientRect();
  let best = -1, closest = 15;
  state.plan.pregrasps.forEach((g, i) => {
    const q = project(g.position);
    if (!q) return;
    const d = Math.hypot(q[0] - (e.clientX - rect.left), q[1] - (e.clientY - rect.top));
    if (d < closest) { closest = d; best = i; }
  });
  const tip = $("tip");
  if (best !== state.hover) { state.hover = best; draw(); }
  if (best < 0) { tip.style.display = "none"; return; }
  const g = state.plan.pregrasps[best], s = g.scores;
  tip.textContent = `#${best} box ${g.box} ${g.face} ${g.orientation_deg}° ${g.preshape}\n`
    + `success ${fmt(s.success)}  force closure ${fmt(s.force_closure)}\nvol ${fmt(s.vol)}  eps ${fmt(s.eps)}`
    + `\nwidth ${(g.width * 100).toFixed(1)} cm, opening ${(g.opening * 100).toFixed(1)} cm`;
  tip.style.left = `${e.clientX - rect.left + 12}px`; tip.style.top = `${e.clientY - rect.top + 12}px`;
  tip.style.display = "block";
});
canvas.addEventListener("wheel", (e) => { e.preventDefault(); state.distance *= Math.exp(e.deltaY * 0.001); draw(); },
                        { passive: false });
window.addEventListener("resize", draw);
$("filter").addEventListener("change", rejections);
$("plan").addEventListener("click", () => send().catch((error) => status(`failed: ${error}`)));
$("files").addEventListener("change", (e) => { state.files = [...e.target.files]; status(`${state.files.length} file(s): press Plan`); });
const drop = $("drop");
drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
drop.addEventListener("dragleave", () => drop.classList.remove("over"));
drop.addEventListener("drop", (e) => {
  e.preventDefault(); drop.classList.remove("over");
  state.files = [...e.dataTransfer.files];
  send().catch((error) => status(`failed: ${error}`));
});
