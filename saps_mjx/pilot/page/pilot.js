// The participant's page: a start screen and countdown before each episode, the robot drawn here from
// the poses the server sends each control step (or the server's frames, where it renders), the keys
// and gamepad sent to the server, and what is going on in plain words.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const $ = id => document.getElementById(id);
const token = new URLSearchParams(location.search).get("token") || "";
const address = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws?token=" +
  encodeURIComponent(token);
// ms between tries while another page drives: a reload can reach the server before the old page's
// goodbye, and a second tab takes over once the first is closed (a choice: quick, and no load)
const RETRY_MS = 1500;
let ws = null, refused = false;
function connect() {
  refused = false;
  ws = new WebSocket(address);
  ws.binaryType = "blob";
  ws.onmessage = onMessage;
  ws.onclose = onClose;
}

// what a benchmark or a test reads: frames drawn with new poses, their times, key-to-draw latencies
const stats = window.pilotStats = { steps: 0, drawn: 0, drawTimes: [], stepTimes: [], renderMs: [], latencies: [], lastStep: null,
  lastEnd: null, ready: null, scene: false };

// ------------------------------------------------------------------ keys and gamepad
const held = new Set(); let events = [];
const keys = new Set(["KeyW", "KeyS", "KeyA", "KeyD", "KeyQ", "KeyE", "Space",
  "ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight"]);
let running = false, pressedAt = null;
function pad() {
  const pads = navigator.getGamepads ? [...navigator.getGamepads()] : [];
  const p = pads.find(g => g && g.connected);
  return p ? { axes: [...p.axes], buttons: p.buttons.map(b => b.value) } : null;
}
function send(extra) {
  if (ws && ws.readyState === 1) ws.send(JSON.stringify(Object.assign({ held: [...held], events: events, pad: pad() },
    extra || {})));
  events = [];
}
document.addEventListener("keydown", e => {
  if (!keys.has(e.code)) { if (e.code === "Enter" && !$("start").hidden) $("start").click(); return; }
  e.preventDefault();  // arrows would scroll the page and Space press a button
  if (!held.has(e.code)) {
    held.add(e.code); events.push({ code: e.code, down: true });
    if (running && pressedAt === null && e.code !== "Space") pressedAt = performance.now();
    send();
  }
});
document.addEventListener("keyup", e => {
  if (!keys.has(e.code)) return;
  e.preventDefault();
  if (held.delete(e.code)) { events.push({ code: e.code, down: false }); send(); }
});
window.addEventListener("blur", () => { for (const c of held) events.push({ code: c, down: false });
  held.clear(); send(); });
setInterval(send, 50);  // the pad is polled, and a lost message is made good

// ------------------------------------------------------------------ the view
const canvas = $("canvas");
let renderer = null, scene = null, camera = null, controls = null, bodies = [], follow = null, home = null;
let posesToDraw = null, drawPending = false;

function quat(q) { return new THREE.Quaternion(q[1], q[2], q[3], q[0]); }  // MuJoCo's (w, x, y, z)

function geometry(g) {
  const s = g.size;
  switch (g.shape) {
    case "plane": return new THREE.PlaneGeometry(2 * (s[0] || 2), 2 * (s[1] || 2));
    case "sphere": return new THREE.SphereGeometry(s[0], 24, 16);
    case "ellipsoid": return new THREE.SphereGeometry(1, 24, 16).scale(s[0], s[1], s[2]);
    case "capsule": return new THREE.CapsuleGeometry(s[0], 2 * s[1], 8, 16).rotateX(Math.PI / 2);
    case "cylinder": return new THREE.CylinderGeometry(s[0], s[0], 2 * s[1], 24).rotateX(Math.PI / 2);
    case "box": return new THREE.BoxGeometry(2 * s[0], 2 * s[1], 2 * s[2]);
    case "mesh": {
      const geo = new THREE.BufferGeometry();
      geo.setAttribute("position", new THREE.Float32BufferAttribute(g.vertices, 3));
      geo.setIndex(g.faces); geo.computeVertexNormals(); return geo;
    }
  }
  return null;
}

// Pixels drawn at most: 640x480. A browser without a GPU draws in software, where the cost goes with
// the pixels; a larger view is scaled up from these (a choice: 20 frames/s on a 2-core CPU).
const MAX_PIXELS = 640 * 480;
function fitCanvas() {
  const w = canvas.clientWidth, h = canvas.clientHeight, scale = Math.min(1, Math.sqrt(MAX_PIXELS / (w * h)));
  renderer.setSize(Math.round(w * scale), Math.round(h * scale), false);
}

function buildScene(msg) {
  renderer = new THREE.WebGLRenderer({ canvas, antialias: false });
  renderer.setPixelRatio(1);
  fitCanvas();
  scene = new THREE.Scene();
  scene.background = new THREE.Color(0x30343c);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x404040, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6); sun.position.set(1, -1, 3); scene.add(sun);
  bodies = [];
  for (let b = 0; b < msg.nbody; b++) { const group = new THREE.Group(); scene.add(group); bodies.push(group); }
  for (const g of msg.geoms) {
    const geo = geometry(g); if (!geo) continue;
    const color = new THREE.Color(g.rgba[0], g.rgba[1], g.rgba[2]);
    const mat = new THREE.MeshStandardMaterial({ color, roughness: .7, metalness: .05,
      transparent: g.rgba[3] < 1, opacity: g.rgba[3] });
    const mesh = new THREE.Mesh(geo, mat);
    mesh.position.set(...g.pos); mesh.quaternion.copy(quat(g.quat));
    bodies[g.body].add(mesh);
  }
  const c = msg.camera;
  // a wider field than the model camera's (a choice: room around the gripper as it moves); 0.01-30 m
  // spans the table's nearest and farthest points
  camera = new THREE.PerspectiveCamera(c.fovy * WIDER, canvas.clientWidth / canvas.clientHeight, 0.01, 30);
  camera.up.set(0, 0, 1);
  camera.position.set(...c.pos);
  const ahead = new THREE.Vector3(...c.forward);
  camera.lookAt(new THREE.Vector3(...c.pos).add(ahead));
  controls = new OrbitControls(camera, canvas);
  controls.target.copy(new THREE.Vector3(...c.pos).add(ahead));
  controls.addEventListener("change", () => requestDraw());
  home = { pos: camera.position.clone(), target: controls.target.clone(), set: false };
  stats.scene = true;
  $("frame").hidden = true; canvas.hidden = false;
}

// The camera keeps the gripper in view: its target follows the gripper (smoothed), and the camera
// moves with it, so a person's orbit of the view is kept. The first step fixes where it starts:
// looking from the model camera's side at the gripper, pulled back a little.
const WIDER = 1.15;     // the view's field of view over the model camera's
const PULL_BACK = 1.1;  // the start view's distance from the gripper over the model camera's
const FOLLOW = 0.25;    // the share of the way to the gripper the view moves each step (about 4 steps, 0.2 s, to catch up)
function followGripper(tcp) {
  const at = new THREE.Vector3(...tcp);
  if (!home.set) {
    const offset = home.pos.clone().sub(at).multiplyScalar(PULL_BACK);
    home = { pos: at.clone().add(offset), target: at.clone(), set: true };
    camera.position.copy(home.pos); controls.target.copy(at); follow = at.clone();
  }
  const next = follow.clone().lerp(at, FOLLOW);
  const delta = next.clone().sub(follow);
  camera.position.add(delta); controls.target.add(delta); follow = next;
  controls.update();
}
$("reset-view").onclick = e => { e.target.blur(); if (!home || !home.set) return;
  camera.position.copy(home.pos); controls.target.copy(home.target); follow = home.target.clone(); requestDraw(); };

function requestDraw() { if (!drawPending && renderer) { drawPending = true; requestAnimationFrame(draw); } }
function draw() {
  drawPending = false;
  const fresh = posesToDraw; posesToDraw = null;
  if (fresh) {
    const p = fresh.poses;
    for (let b = 0; b < bodies.length; b++) {
      bodies[b].position.set(p[7 * b], p[7 * b + 1], p[7 * b + 2]);
      bodies[b].quaternion.set(p[7 * b + 4], p[7 * b + 5], p[7 * b + 6], p[7 * b + 3]);
    }
    followGripper(fresh.tcp);
  }
  const began = performance.now();
  renderer.render(scene, camera);
  renderer.getContext().finish();  // the frame is drawn when it is done, not when it is queued
  if (fresh) {
    const now = performance.now();
    stats.renderMs.push(now - began);
    stats.drawn += 1; stats.drawTimes.push(now);
    if (fresh.latencyFrom !== undefined) stats.latencies.push(now - fresh.latencyFrom);
  }
}

let frameUrl = null;
function showFrame(blob) {
  if (frameUrl) URL.revokeObjectURL(frameUrl);
  frameUrl = URL.createObjectURL(blob);
  $("frame").src = frameUrl; $("frame").hidden = false; canvas.hidden = true;
  stats.drawn += 1; stats.drawTimes.push(performance.now());
}

// ------------------------------------------------------------------ what the page says
function overlay(title, text, success, button) {
  $("overlay").hidden = false; $("overlay-title").textContent = title; $("overlay-text").textContent = text;
  $("overlay-success").textContent = success || "";
  $("start").hidden = button !== "start"; $("next").hidden = button !== "next";
}
function place(s) { return `Episode ${s.position} of ${s.of}` + (s.practice ? " (practice)" : ""); }

function onReady(s) {
  stats.ready = s; running = false; stats.steps = 0; stats.lastStep = null;
  if (s.poses && renderer) { posesToDraw = { poses: s.poses, tcp: s.tcp }; requestDraw(); }
  $("task").textContent = s.watch ? "Watch the robot: " + s.instruction : s.instruction;
  $("progress").textContent = place(s);
  $("drive-help").hidden = s.watch; $("watch-help").hidden = !s.watch; $("blend-box").hidden = s.watch;
  $("stop").disabled = true;
  $("time").textContent = `${s.time_limit_s.toFixed(1)} s`;
  setStages(0, s.stages);
  const how = s.watch ? "The robot does the task on its own. Hold Space (or the gamepad's A) while you would " +
      "step in; let go when you would let it carry on." :
    s.helped ? "You drive the robot with the keys; a policy helps, and may move it too. When you let go of " +
      "the keys, the policy drives." : "You drive the robot with the keys, on your own: nothing helps.";
  overlay((s.practice ? "Practice: " : "") + s.instruction, how, s.watch ? "" : s.success, "start");
  $("start").textContent = s.practice ? "Start the practice" : "Start";
  who("Press Start when you are ready", "");
}
function setStages(done, of) {
  $("stages").style.width = `${100 * Math.min(done, of) / Math.max(of, 1)}%`;
  $("stages-text").textContent = `${Math.min(done, of)} of ${of}`;
}
function who(text, cls) { $("who").textContent = text; $("who").className = "who " + cls; }

function onStep(s) {
  stats.steps += 1; stats.lastStep = s; stats.stepTimes.push(performance.now());
  if (s.poses && renderer) {
    const waiting = posesToDraw && posesToDraw.latencyFrom;  // a step not yet drawn keeps its key's time
    posesToDraw = { poses: s.poses, tcp: s.tcp, latencyFrom: waiting || undefined };
    if (pressedAt !== null && s.active) { posesToDraw.latencyFrom = pressedAt; pressedAt = null; }
    requestDraw();
  }
  $("time").textContent = `${s.time_left_s.toFixed(1)} s`;
  if (stats.ready) setStages(s.stage, stats.ready.stages);
  if (s.watch) {
    who("The robot is working on its own", "policy");
    $("flag").textContent = s.flag ? "you would step in" : "not stepping in";
    $("flag").className = "flag" + (s.flag ? " on" : "");
  } else {
    $("blend").style.width = `${(100 * s.alpha).toFixed(0)}%`;
    if (s.alpha >= 0.999) who("The policy is driving", "policy");
    else if (s.active && s.alpha <= 0.001) who("The robot is following you", "you");
    else if (s.active) who("You and the policy drive together", "you");
    else who("Nobody is driving: press a key", "");
  }
}

function onEnd(s) {
  running = false; stats.lastEnd = s; $("stop").disabled = true;
  const title = s.watch ? "Episode watched" : s.success ? "Well done: the task is done" :
    s.outcome === "stopped" ? "Episode ended" : "Time is up: the task was not done";
  const last = s.position === s.of;
  overlay(title, `${place(s)} is over and saved.` + (last ? "" : " Take a breath; the next one starts when " +
    "you are ready."), "", "next");
  $("next").textContent = last ? "Finish" : "Next episode";
  who("Episode over", "");
}

function startCountdown(seconds) {
  $("overlay").hidden = true; $("start").blur();
  let left = seconds;
  const tick = () => {
    if (left <= 0) { $("countdown").hidden = true; running = true; $("stop").disabled = false;
      send({ start: true }); return; }
    $("countdown").hidden = false; $("countdown-number").textContent = String(left); left -= 1;
    setTimeout(tick, 1000);
  };
  tick();
}
$("start").onclick = () => startCountdown(stats.ready ? stats.ready.countdown_s : 3);
$("next").onclick = () => { $("next").blur(); overlay("Getting the next episode ready...", "This takes a few " +
  "seconds.", "", null); send({ next: true }); };
$("stop").onclick = () => { $("stop").blur(); send({ stop: true }); };

function onMessage(m) {
  if (m.data instanceof Blob) { showFrame(m.data); return; }
  const s = JSON.parse(m.data);
  if (s.type === "scene") buildScene(s);
  else if (s.type === "ready") onReady(s);
  else if (s.type === "step") onStep(s);
  else if (s.type === "end") onEnd(s);
  else if (s.type === "done") {
    overlay("The session is complete", `All ${s.of} episodes are done. Thank you! You can close this page.`, "", null);
    who("Session complete", "");
  } else if (s.type === "refused") {
    refused = true; stats.refused = s.message;
    overlay("This page cannot drive", s.message + " (this page keeps trying)", "", null);
  } else if (s.type === "error") overlay("Paused", s.message, "", null);
}
function onClose() {
  running = false;
  if (refused) { setTimeout(connect, RETRY_MS); return; }
  $("status").textContent = "disconnected from the server: reload the page"; stats.closed = true;
}
connect();
window.addEventListener("resize", () => { if (!renderer) return;
  fitCanvas();
  camera.aspect = canvas.clientWidth / canvas.clientHeight; camera.updateProjectionMatrix(); requestDraw(); });
