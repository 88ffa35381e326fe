// Driving by hand from the page: a motion lasts only while its button or arrow key is held.
// The page repeats the command while it is held (the robot drops a command that is not
// repeated within web.teleop_hold_ms) and sends "stop" when it is let go. Uses post() of app.js.
"use strict";

const TELEOP_KEYS = {
  ArrowUp: "forward", ArrowDown: "backward", ArrowLeft: "left", ArrowRight: "right",
};
const teleop = {
  held: null,        // the command held now, or null
  timer: null,
  inFlight: null,    // the motion request not answered yet
  repeatMs: 150,     // until the first answer says how often to repeat (repeat_ms)
  // Requests go on separate connections: a motion sent before a stop may arrive after it.
  // Numbered, the robot drops a motion older than the newest request of this page.
  client: Math.random().toString(36).slice(2) + Date.now().toString(36),
  seq: 0,
};

function teleopPost(body) {
  teleop.seq += 1;
  return post("/api/teleop", Object.assign({ client: teleop.client, seq: teleop.seq }, body));
}

function teleopSay(text, isError) {
  const m = $("drive-message");
  m.textContent = text;
  m.className = isError ? "error" : "";
}

function teleopMark() {
  for (const b of document.querySelectorAll("#pad button")) {
    b.classList.toggle("held", b.dataset.command === teleop.held);
  }
}

async function teleopRepeat(command) {
  if (teleop.held !== command) return;
  teleop.inFlight = teleopPost({ command: command });
  try {
    const data = await teleop.inFlight;
    if (data.repeat_ms > 0) teleop.repeatMs = data.repeat_ms;
    if (teleop.held === command) teleopSay("Driving " + command + " (autopilot off)");
  } catch (e) {
    if (teleop.held === command) {
      teleopRelease();
      teleopSay(e.message, true);
    }
    return;
  } finally {
    teleop.inFlight = null;
  }
  if (teleop.held === command) {
    teleop.timer = setTimeout(() => teleopRepeat(command), teleop.repeatMs);
  }
}

function teleopPress(command) {
  if (teleop.held === command) return;
  if (teleop.held !== null) teleopRelease();
  teleop.held = command;
  teleopMark();
  teleopRepeat(command);
}

function teleopStop() {
  teleopPost({ command: "stop" })
    .then(() => teleopSay("Stopped (autopilot off)."))
    .catch((e) => teleopSay(e.message, true));
}

function teleopRelease() {
  if (teleop.held === null) return;
  teleop.held = null;
  clearTimeout(teleop.timer);
  teleopMark();
  teleopStop();
  // a motion still on its way may arrive after that stop: stop once more when it is answered
  if (teleop.inFlight) teleop.inFlight.finally(() => { if (teleop.held === null) teleopStop(); });
}

function teleopStart() {
  for (const b of document.querySelectorAll("#pad button")) {
    b.addEventListener("pointerdown", (e) => {
      e.preventDefault();
      b.setPointerCapture(e.pointerId);
      teleopPress(b.dataset.command);
    });
    for (const end of ["pointerup", "pointercancel", "lostpointercapture"]) {
      b.addEventListener(end, teleopRelease);
    }
    b.addEventListener("contextmenu", (e) => e.preventDefault());  // a long touch
    b.addEventListener("keydown", (e) => {
      if ((e.key === " " || e.key === "Enter") && !e.repeat) teleopPress(b.dataset.command);
    });
    b.addEventListener("keyup", (e) => { if (e.key === " " || e.key === "Enter") teleopRelease(); });
  }
  document.addEventListener("keydown", (e) => {
    const command = TELEOP_KEYS[e.key];
    if (!command || e.target.tagName === "INPUT" || e.altKey || e.ctrlKey || e.metaKey) return;
    e.preventDefault();
    if (!e.repeat) teleopPress(command);
  });
  document.addEventListener("keyup", (e) => {
    if (TELEOP_KEYS[e.key] === teleop.held) teleopRelease();
  });
  window.addEventListener("blur", teleopRelease);
  document.addEventListener("visibilitychange", () => { if (document.hidden) teleopRelease(); });
}

teleopStart();
