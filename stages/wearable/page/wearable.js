"use strict";
// The web wearable. The view (WearableState::view_json) comes by
// server-sent events from /events; a tap on a button posts the choice to
// /choice, which checks it and answers with the text to show or why not.

const $ = (id) => document.getElementById(id);
const NS = "http://www.w3.org/2000/svg";
const TEAM = {
  following: "Following you",
  alerted: "Alert",
  awaiting_choice: "Waiting for your choice",
  executing_wait: "Wait: the team comes to you",
  executing_redirect: "Redirect: the team goes to the goal",
  executing_role_reversal: "Role reversal: follow the robots",
  unknown: "Unknown state",
};
const BUTTONS = { wait: "wait", redirect: "redirect", role: "role_reversal" };

let view = null;
let goal = null;
let cues = 0;
let audio = null;
// World coordinates (metres, y up) inside the SVG, and the layer redrawn
// on every view; `dot` is a robot's drawn radius.
let world = null;
let dynamic = null;
let dot = 0.35;

function el(name, attrs, parent) {
  const e = document.createElementNS(NS, name);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

function shape(s, cls, parent) {
  if (s.shape === "disc") {
    return el("circle", { cx: s.center[0], cy: s.center[1], r: s.radius, class: cls }, parent);
  }
  if (s.shape === "box") {
    const [hx, hy] = s.half_extents;
    const deg = ((s.angle || 0) * 180) / Math.PI;
    return el("rect", {
      x: -hx, y: -hy, width: 2 * hx, height: 2 * hy, class: cls,
      transform: `translate(${s.center[0]} ${s.center[1]}) rotate(${deg})`,
    }, parent);
  }
  return el("polygon", { points: s.vertices.map((v) => v.join(",")).join(" "), class: cls }, parent);
}

function drawMap(map) {
  const svg = $("map");
  const [x0, y0] = map.min;
  const [x1, y1] = map.max;
  const pad = 0.5;
  const w = x1 - x0 + 2 * pad;
  const h = y1 - y0 + 2 * pad;
  svg.setAttribute("viewBox", `${x0 - pad} ${-y1 - pad} ${w} ${h}`);
  svg.style.aspectRatio = `${w} / ${h}`;
  dot = Math.max(0.35, w / 90);
  world = el("g", { transform: "scale(1 -1)" }, svg);
  el("rect", { x: x0, y: y0, width: x1 - x0, height: y1 - y0, class: "bounds" }, world);
  for (const s of map.obstacles) shape(s, "obstacle", world);
  dynamic = el("g", {}, world);
}

// Screen pixels to metres and back (the test taps through clientPoint).
function worldPoint(clientX, clientY) {
  const p = new DOMPoint(clientX, clientY).matrixTransform(world.getScreenCTM().inverse());
  return [p.x, p.y];
}
function clientPoint(x, y) {
  const p = new DOMPoint(x, y).matrixTransform(world.getScreenCTM());
  return { x: p.x, y: p.y };
}

function drawDynamic() {
  if (!dynamic || !view) return;
  dynamic.replaceChildren();
  for (const s of view.sensed) shape(s, "sensed", dynamic);
  // The guide: the path the team has driven (solid), then the route ahead
  // (dashed), joined at the last driven point.
  const line = (pts, cls) => {
    if (pts.length > 1) el("polyline", { points: pts.map((p) => p.join(",")).join(" "), class: cls }, dynamic);
  };
  const k = Math.max(view.guide_driven, 1);
  line(view.guide.slice(0, k), "driven");
  line(view.guide.slice(k - 1), "guide");
  for (const r of view.robots) el("circle", { cx: r[0], cy: r[1], r: dot, class: "robot" }, dynamic);
  if (view.person) {
    el("circle", { cx: view.person[0], cy: view.person[1], r: dot * 1.2, class: "person" }, dynamic);
  }
  if (goal) {
    const [gx, gy] = goal;
    el("circle", { cx: gx, cy: gy, r: dot * 1.8, class: "goal" }, dynamic);
    el("path", { d: `M${gx - dot * 2.6} ${gy}H${gx + dot * 2.6}M${gx} ${gy - dot * 2.6}V${gy + dot * 2.6}`, class: "goal" }, dynamic);
  }
}

// A new alert: a vibration and a short beep, where the browser allows
// them (a beep needs a tap on the page first).
function cue() {
  cues += 1;
  if (navigator.vibrate) navigator.vibrate([200, 100, 200]);
  try {
    audio = audio || new AudioContext();
    const osc = audio.createOscillator();
    const gain = audio.createGain();
    osc.frequency.value = 880;
    gain.gain.value = 0.2;
    osc.connect(gain).connect(audio.destination);
    osc.start();
    osc.stop(audio.currentTime + 0.3);
  } catch (e) {
    // No audio on this device.
  }
}

function showAlert(v) {
  const box = $("alert");
  if (!v.alert) {
    box.className = "idle";
    $("alert-text").textContent = "Following. No alert.";
    $("alert-meta").textContent = "";
    return;
  }
  box.className = v.answer ? "answered" : "open";
  $("alert-text").textContent = v.alert.text;
  $("alert-meta").textContent =
    `alert ${v.alert.id} · ${v.alert.trigger} · t = ${v.alert.t_s.toFixed(1)} s`;
}

function showAnswer(v) {
  let text = "";
  if (v.answer) text = v.answer.text;
  else if (v.alert && v.state === "executing_wait") {
    text = "No answer yet: the team waits (the safe default). You may still choose.";
  }
  $("answer").textContent = text;
  for (const [id, choice] of Object.entries(BUTTONS)) {
    $(id).disabled = !v.can_answer || !v.alert.choices.includes(choice);
  }
  $("redirect").textContent = goal
    ? `Redirect to (${goal[0].toFixed(1)}, ${goal[1].toFixed(1)})`
    : "Redirect";
}

function show(v) {
  const before = view && view.alert ? view.alert.id : null;
  view = v;
  const fresh = v.alert && v.alert.id !== before;
  if (fresh) {
    goal = null;
    $("error").textContent = "";
    if (!v.answer) cue();
  }
  $("team").textContent = v.state ? TEAM[v.state] || v.state : "Waiting for the team…";
  $("clock").textContent = `t = ${v.t_sim.toFixed(1)} s`;
  showAlert(v);
  showAnswer(v);
  drawDynamic();
}

function showError(text) {
  $("error").textContent = text;
}

async function choose(choice) {
  if (!view || !view.alert) return;
  const body = { alert_id: view.alert.id, choice };
  if (choice === "redirect") {
    if (!goal) {
      showError("Tap the map where the team should go, then Redirect.");
      return;
    }
    body.goal = goal;
  }
  try {
    const r = await fetch("/choice", {
      method: "POST",
      headers: { "content-type": "application/json" },
      body: JSON.stringify(body),
    });
    const j = await r.json();
    if (r.ok) {
      showError("");
      $("answer").textContent = j.message;
    } else {
      showError(`Not sent (${r.status}): ${j.message}`);
    }
  } catch (e) {
    showError(`Not sent: ${e}`);
  }
}

function tap(e) {
  if (!world) return;
  const [x, y] = worldPoint(e.clientX, e.clientY);
  goal = [Math.round(x * 100) / 100, Math.round(y * 100) / 100];
  if (view) showAnswer(view);
  drawDynamic();
}

async function start() {
  $("map").addEventListener("click", tap);
  for (const [id, choice] of Object.entries(BUTTONS)) {
    $(id).addEventListener("click", () => choose(choice));
  }
  document.addEventListener("pointerdown", () => {
    try {
      audio = audio || new AudioContext();
      audio.resume();
    } catch (e) {
      // No audio on this device.
    }
  }, { once: true });
  try {
    drawMap(await (await fetch("/map")).json());
  } catch (e) {
    showError(`No map: ${e}`);
  }
  const events = new EventSource("/events");
  events.addEventListener("view", (e) => show(JSON.parse(e.data)));
  events.onopen = () => { $("link").className = "on"; };
  events.onerror = () => { $("link").className = "off"; };
}

// For tests and the curious: where a point of the map is on the screen,
// the goal set, how many alerts were cued.
window.wearable = {
  clientPoint,
  worldPoint,
  get goal() { return goal; },
  get cues() { return cues; },
  get view() { return view; },
};

start();
