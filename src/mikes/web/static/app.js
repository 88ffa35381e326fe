// The Mikeš page: pick rooms, send them, watch the state, stop. Plain browser JavaScript.
"use strict";

const $ = (id) => document.getElementById(id);
let doors = [];
let stops = [];

function token() {
  return $("token").value || "";
}

function loadToken() {
  const fromHash = new URLSearchParams(location.hash.slice(1)).get("token");
  if (fromHash) {
    localStorage.setItem("mikes-token", fromHash);
    history.replaceState(null, "", location.pathname);
  }
  $("token").value = localStorage.getItem("mikes-token") || "";
  $("token").addEventListener("change", () => localStorage.setItem("mikes-token", token()));
}

function say(text, isError) {
  const m = $("message");
  m.textContent = text;
  m.className = isError ? "error" : "";
}

// The token header only when there is a token: none is "missing" (401), a wrong one 403.
function authHeaders(extra) {
  const headers = Object.assign({}, extra || {});
  if (token()) headers["X-Mikes-Token"] = token();
  return headers;
}

async function post(path, body) {
  const response = await fetch(path, {
    method: "POST",
    headers: authHeaders({ "Content-Type": "application/json" }),
    body: JSON.stringify(body || {}),
  });
  let data = {};
  try { data = await response.json(); } catch (e) { data = {}; }
  if (!response.ok) {
    if (response.status === 401 || response.status === 403) $("token-box").open = true;
    throw new Error(authMessage(response.status) || data.error || ("error " + response.status));
  }
  return data;
}

function authMessage(status) {
  if (status === 401) return "This needs the robot's access token: enter it below.";
  if (status === 403) return "Wrong access token: check it below.";
  return null;
}

function matchingDoors() {
  const q = $("search").value.trim().toLowerCase();
  return doors.filter((d) => !q || (d.name + " " + d.label).toLowerCase().includes(q));
}

// Enter in the search box adds the room typed (its exact name) or else the first match.
function searchEnter(e) {
  if (e.key !== "Enter") return;
  e.preventDefault();
  const q = $("search").value.trim().toLowerCase();
  const found = matchingDoors();
  const exact = found.find((d) => d.name.toLowerCase() === q || d.label.toLowerCase() === q);
  const pick = exact || found[0];
  if (pick) {
    addStop(pick.name);
    $("search").select();
  } else {
    say("No room matches \u201c" + $("search").value.trim() + "\u201d.", true);
  }
}

function renderDoors() {
  const list = $("doors");
  list.replaceChildren();
  const found = matchingDoors();
  if (found.length === 0 && doors.length > 0) {
    const li = document.createElement("li");
    li.className = "none";
    li.textContent = "No room matches \u201c" + $("search").value.trim() + "\u201d.";
    list.appendChild(li);
  }
  for (const d of found) {
    const li = document.createElement("li");
    li.textContent = d.label === d.name ? d.name : d.name + " (" + d.label + ")";
    li.dataset.name = d.name;
    li.tabIndex = 0;
    li.setAttribute("role", "option");
    li.addEventListener("click", () => addStop(d.name));
    li.addEventListener("keydown", (e) => { if (e.key === "Enter") addStop(d.name); });
    list.appendChild(li);
  }
}

function renderStops() {
  const list = $("stops");
  list.replaceChildren();
  if (stops.length === 0) {
    const li = document.createElement("li");
    li.className = "hint";
    li.textContent = "Pick one or more rooms above.";
    list.appendChild(li);
  }
  stops.forEach((name, i) => {
    const li = document.createElement("li");
    li.textContent = name;
    const remove = document.createElement("button");
    remove.type = "button";
    remove.textContent = "remove";
    remove.addEventListener("click", () => { stops.splice(i, 1); renderStops(); });
    li.appendChild(remove);
    list.appendChild(li);
  });
  $("send-button").disabled = stops.length === 0;
  $("append-button").disabled = stops.length === 0;
}

// A room right after itself is no new stop.
function addStop(name) {
  if (stops.length > 0 && stops[stops.length - 1] === name) {
    say(name + " is already the last stop.", true);
    return;
  }
  stops.push(name);
  renderStops();
  say("");
}

async function send(mode) {
  try {
    const data = await post("/api/goal", { doors: stops, mode: mode });
    say((mode === "append" ? "Added; the route is now: " : "Sent: ") + data.queue.join(" → "));
    stops = [];
    renderStops();
  } catch (e) {
    say(e.message, true);
  }
}

async function stopRobot() {
  try {
    await post("/api/stop", {});
    say("Stopped.");
  } catch (e) {
    say(e.message, true);
  }
  refresh();
}

function fmtPose(p) {
  if (!p) return "–";
  return "x " + Math.round(p.x_mm) + " mm, y " + Math.round(p.y_mm) + " mm, heading "
    + p.heading_deg.toFixed(0) + "°";
}

function fmtEta(s) {
  if (s === null || s === undefined) return "–";
  if (s < 60) return Math.round(s) + " s";
  return Math.floor(s / 60) + " min " + Math.round(s % 60) + " s";
}

async function refresh() {
  try {
    const r = await fetch("/api/status", { headers: authHeaders() });
    const s = await r.json();
    if (!r.ok) throw new Error(s.error || ("error " + r.status));
    $("mode").textContent = s.mode;
    $("mode").dataset.mode = s.mode;
    $("s-mode").textContent = s.mode + (s.autopilot ? "" : " (autopilot off)");
    $("s-reason").textContent = s.reason || "–";
    $("s-localized").textContent = s.localized
      ? "yes (±" + Math.round(s.spread_mm) + " mm)" : "not yet";
    $("s-pose").textContent = fmtPose(s.pose);
    $("s-goal").textContent = s.goal || "none";
    $("s-queue").textContent = s.queue.length > 1 ? s.queue.slice(1).join(" → ") : "–";
    $("s-eta").textContent = fmtEta(s.eta_s);
    $("s-links").textContent = "base " + s.links.base + ", lidar " + s.links.lidar;
    renderProblems(s);
  } catch (e) {
    $("mode").textContent = "no connection";
    $("mode").dataset.mode = "unknown";
  }
}

// What went wrong, newest last: the planner's error, the links' errors, the daemon's errors.
function renderProblems(s) {
  const lines = [];
  if (s.plan_error) lines.push("plan: " + s.plan_error);
  for (const [link, text] of Object.entries(s.link_errors || {})) {
    if (text) lines.push(link + ": " + text);
  }
  for (const text of s.errors || []) lines.push(text);
  const dd = $("s-problems");
  dd.replaceChildren();
  dd.className = lines.length ? "bad" : "";
  if (lines.length === 0) dd.textContent = "none";
  lines.forEach((text, i) => {
    if (i > 0) dd.appendChild(document.createElement("br"));
    dd.appendChild(document.createTextNode(text));
  });
}

function refreshMap() {
  const img = new Image();
  img.onload = () => { $("map").src = img.src; };
  img.src = "/map.png?t=" + Date.now();
}

async function start() {
  loadToken();
  $("search").addEventListener("input", renderDoors);
  $("search").addEventListener("keydown", searchEnter);
  $("send-button").addEventListener("click", () => send("replace"));
  $("append-button").addEventListener("click", () => send("append"));
  $("clear-button").addEventListener("click", () => { stops = []; renderStops(); say(""); });
  $("stop").addEventListener("click", stopRobot);
  try {
    const r = await fetch("/api/doors", { headers: authHeaders() });
    doors = (await r.json()).doors || [];
  } catch (e) {
    say("Cannot load the rooms: " + e.message, true);
  }
  renderDoors();
  renderStops();
  refresh();
  setInterval(refresh, 500);
  setInterval(refreshMap, 1000);
}

start();
