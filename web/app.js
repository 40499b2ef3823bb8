// The hmsynth page: a bundle, a WAV or the microphone in; a 3-D head, plots and downloads out.
// Scripting hook: window.hmsynth (see README "Try it in your browser").
import * as THREE from "three";
import { Hmsynth, packFiles } from "./hmsynth.js";

const $ = (id) => document.getElementById(id);
const state = {
  synth: null,
  info: null,
  motion: null, // { rate, frames, motion: Float32Array frames x 3 }
  source: null, // what the motion came from: { kind: "wav", name, bytes } or { kind: "samples", samples, rate }
  audio: null, // AudioBuffer for playback
  ctx: null,
  playing: null, // { node, t0 }
  frame: 0,
};

function status(text, error = false) {
  const s = $("status");
  s.textContent = text;
  s.classList.toggle("error", error);
}

function fail(e) {
  status(e instanceof Error ? e.message : String(e), true);
}

// ---- the scene: a stylised head on a neck, facing the viewer -------------------------------
const renderer = new THREE.WebGLRenderer({ canvas: $("scene"), antialias: true, preserveDrawingBuffer: true });
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xfafafa);
const camera = new THREE.PerspectiveCamera(35, 480 / 360, 0.1, 100);
camera.position.set(0, 0.3, 4);
camera.lookAt(0, 0.1, 0);
scene.add(new THREE.HemisphereLight(0xffffff, 0x8888aa, 2.2));
const sun = new THREE.DirectionalLight(0xffffff, 1.5);
sun.position.set(2, 3, 4);
scene.add(sun);
const skin = new THREE.MeshStandardMaterial({ color: 0xe0b89a, roughness: 0.7 });
const dark = new THREE.MeshStandardMaterial({ color: 0x333333 });
const neck = new THREE.Mesh(new THREE.CylinderGeometry(0.28, 0.32, 0.8, 24), skin);
neck.position.y = -0.9;
scene.add(neck);
// The head pivots at the top of the neck (where the skull meets the spine).
const head = new THREE.Group();
head.position.y = -0.5;
head.rotation.order = "YXZ"; // yaw about the vertical, then pitch (nod), then roll (tilt)
scene.add(head);
const skull = new THREE.Mesh(new THREE.SphereGeometry(0.7, 40, 30), skin);
skull.scale.set(0.85, 1.05, 0.95);
skull.position.y = 0.75;
head.add(skull);
const nose = new THREE.Mesh(new THREE.ConeGeometry(0.09, 0.3, 16), skin);
nose.rotation.x = Math.PI / 2;
nose.position.set(0, 0.7, 0.72);
head.add(nose);
for (const x of [-0.22, 0.22]) {
  const eye = new THREE.Mesh(new THREE.SphereGeometry(0.07, 16, 12), dark);
  eye.position.set(x, 0.88, 0.58);
  head.add(eye);
  const ear = new THREE.Mesh(new THREE.SphereGeometry(0.12, 16, 12), skin);
  ear.scale.set(0.5, 1, 0.8);
  ear.position.set(x * 2.75, 0.75, 0);
  head.add(ear);
}
const mouth = new THREE.Mesh(new THREE.BoxGeometry(0.25, 0.04, 0.05), dark);
mouth.position.set(0, 0.45, 0.62);
head.add(mouth);

const DEG = Math.PI / 180;
// The angles as synth writes them (degrees), applied as rotations about the scene's x axis
// (pitch: nodding), y axis (yaw: turning) and z axis (roll: tilting), in that Euler order.
function showFrame(k) {
  if (!state.motion || state.motion.frames === 0) return;
  const f = Math.max(0, Math.min(state.motion.frames - 1, Math.floor(k)));
  const m = state.motion.motion;
  head.rotation.set(m[3 * f] * DEG, m[3 * f + 1] * DEG, m[3 * f + 2] * DEG, "YXZ");
  state.frame = f;
  renderer.render(scene, camera);
  drawPlot(f);
}

// The head's rotation as the scene holds it (its world quaternion), as pitch, yaw, roll.
function headAngles() {
  head.updateMatrixWorld(true);
  const e = new THREE.Euler().setFromQuaternion(head.getWorldQuaternion(new THREE.Quaternion()), "YXZ");
  return [e.x / DEG, e.y / DEG, e.z / DEG];
}

// ---- plots ----------------------------------------------------------------------------------
const COLOURS = ["#d62728", "#2c7fb8", "#2ca02c"];
function drawPlot(cursor) {
  const c = $("plot");
  const g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  if (!state.motion) return;
  const { frames, motion } = state.motion;
  let lo = Infinity;
  let hi = -Infinity;
  for (const v of motion) {
    lo = Math.min(lo, v);
    hi = Math.max(hi, v);
  }
  if (!(hi > lo)) {
    hi = lo + 1;
  }
  const pad = 20;
  const x = (t) => pad + ((c.width - 2 * pad) * t) / Math.max(1, frames - 1);
  const y = (v) => c.height - pad - ((c.height - 2 * pad) * (v - lo)) / (hi - lo);
  g.strokeStyle = "#ccc";
  g.beginPath();
  g.moveTo(pad, y(0));
  g.lineTo(c.width - pad, y(0));
  g.stroke();
  const step = Math.max(1, Math.floor(frames / (2 * c.width)));
  for (let j = 0; j < 3; j++) {
    g.strokeStyle = COLOURS[j];
    g.beginPath();
    for (let t = 0; t < frames; t += step) {
      const px = x(t);
      const py = y(motion[3 * t + j]);
      if (t === 0) g.moveTo(px, py);
      else g.lineTo(px, py);
    }
    g.stroke();
  }
  g.fillStyle = "#555";
  g.fillText(`${hi.toFixed(1)}°`, 2, pad - 6);
  g.fillText(`${lo.toFixed(1)}°`, 2, c.height - 4);
  g.fillText(`${(frames / 100).toFixed(1)} s`, c.width - 50, c.height - 4);
  if (cursor !== undefined) {
    g.strokeStyle = "#000";
    g.beginPath();
    g.moveTo(x(cursor), pad);
    g.lineTo(x(cursor), c.height - pad);
    g.stroke();
  }
}

// ---- bundle -----------------------------------------------------------------------------------
function describe(info) {
  const speakers = info.speakers.join(", ");
  const recipe = info.notes.recipe || info.notes.command || "";
  const simulated = /sim/i.test(info.corpus);
  return (
    `Model: ${info.system} trained on the corpus “${info.corpus}”` +
    (simulated ? " (a simulated talker, not recordings of real people: the motion shows the method, not a person's style)" : "") +
    `; speakers ${speakers}; hmsynth ${info.hmsynth}` +
    (recipe ? `; ${recipe}` : "") +
    ` (${(info.bytes / 1e6).toFixed(1)} MB).`
  );
}

function openBundle(name, bytes) {
  const info = state.synth.open(name, bytes);
  state.info = info;
  state.motion = null;
  for (const b of ["play", "download-bvh", "download-csv"]) $(b).disabled = true;
  drawPlot();
  $("bundle-info").textContent = describe(info);
  const sel = $("speaker");
  sel.replaceChildren(
    ...info.speakers.map((s) => {
      const o = document.createElement("option");
      o.value = s;
      o.textContent = s;
      o.selected = s === info.default_speaker;
      return o;
    }),
  );
  return info;
}

// ---- synthesis --------------------------------------------------------------------------------
function options(overrides = {}) {
  const smooth = Number($("smooth").value);
  const o = {
    speaker: $("speaker").value || null,
    scale: Number($("scale").value),
    smooth: smooth < 0 ? null : smooth === 0 ? 0 : 2 * smooth + 1,
  };
  return { ...o, ...overrides };
}

const nextPaint = () => new Promise((r) => setTimeout(r, 0));

async function synthesise(source, overrides) {
  if (!state.synth || !state.info) throw new Error("no bundle is loaded");
  stop();
  status("Synthesising…");
  await nextPaint();
  const t0 = performance.now();
  const opts = options(overrides);
  const result =
    source.kind === "wav"
      ? state.synth.synthesiseWav(source.name, source.bytes, opts)
      : state.synth.synthesiseSamples(source.samples, source.rate, opts);
  const seconds = (performance.now() - t0) / 1000;
  state.motion = result;
  state.source = source;
  for (const b of ["play", "download-bvh", "download-csv"]) $(b).disabled = false;
  showFrame(0);
  const audioSeconds = result.frames / 100;
  status(
    `${result.frames} frames (${audioSeconds.toFixed(1)} s) in ${seconds.toFixed(2)} s` +
      ` (${(audioSeconds / Math.max(seconds, 1e-6)).toFixed(0)}× real time). Press play.`,
  );
  return { ...result, seconds };
}

function audioContext() {
  if (!state.ctx) state.ctx = new AudioContext();
  return state.ctx;
}

async function useWav(name, bytes, overrides) {
  const result = await synthesise({ kind: "wav", name, bytes }, overrides);
  try {
    state.audio = await audioContext().decodeAudioData(bytes.slice().buffer);
  } catch (e) {
    state.audio = null;
    status(`${$("status").textContent} (this browser cannot play it: ${e.message})`);
  }
  return result;
}

function stop() {
  if (state.playing) {
    state.playing.node.onended = null;
    state.playing.node.stop();
    state.playing = null;
    $("play").textContent = "▶ Play";
  }
}

function play() {
  if (state.playing) return stop();
  if (!state.audio) throw new Error("no audio to play");
  const ctx = audioContext();
  const node = ctx.createBufferSource();
  node.buffer = state.audio;
  node.connect(ctx.destination);
  node.onended = () => stop();
  node.start();
  state.playing = { node, t0: ctx.currentTime };
  $("play").textContent = "■ Stop";
}

function tick() {
  if (state.playing && state.motion) {
    showFrame((state.ctx.currentTime - state.playing.t0) * state.motion.rate);
  }
  requestAnimationFrame(tick);
}

// ---- microphone -------------------------------------------------------------------------------
let recorder = null;
async function toggleRecord() {
  if (recorder) {
    const { stream, node, source, chunks, ctx } = recorder;
    recorder = null;
    node.disconnect();
    source.disconnect();
    stream.getTracks().forEach((t) => t.stop());
    $("record").textContent = "● Record from the microphone";
    const n = chunks.reduce((a, c) => a + c.length, 0);
    const samples = new Float32Array(n);
    let at = 0;
    for (const c of chunks) {
      samples.set(c, at);
      at += c.length;
    }
    if (n < ctx.sampleRate) throw new Error("less than a second recorded: speak a little longer");
    await synthesise({ kind: "samples", samples, rate: ctx.sampleRate });
    state.audio = ctx.createBuffer(1, n, ctx.sampleRate);
    state.audio.copyToChannel(samples, 0);
    return;
  }
  if (!navigator.mediaDevices?.getUserMedia) throw new Error("this browser gives no microphone access here (it needs https or localhost)");
  const ctx = audioContext();
  const stream = await navigator.mediaDevices.getUserMedia({ audio: { channelCount: 1, echoCancellation: false, noiseSuppression: false } });
  const source = ctx.createMediaStreamSource(stream);
  const node = ctx.createScriptProcessor(4096, 1, 1);
  const chunks = [];
  node.onaudioprocess = (e) => chunks.push(new Float32Array(e.inputBuffer.getChannelData(0)));
  source.connect(node);
  node.connect(ctx.destination);
  recorder = { stream, node, source, chunks, ctx };
  $("record").textContent = "■ Stop recording";
  status(`Recording at ${ctx.sampleRate} Hz… press again to stop.`);
}

// ---- downloads --------------------------------------------------------------------------------
function download(format) {
  if (!state.motion) throw new Error("synthesise something first");
  const text = state.synth.exportText(format);
  const a = document.createElement("a");
  a.href = URL.createObjectURL(new Blob([text], { type: "text/plain" }));
  a.download = `hmsynth-motion.${format}`;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 10000);
  return text;
}

// ---- inputs -----------------------------------------------------------------------------------
const isWav = (name) => /\.wave?$/i.test(name);

async function useFile(file) {
  const bytes = new Uint8Array(await file.arrayBuffer());
  if (isWav(file.name)) return useWav(file.name, bytes);
  if (/\.(zip|hmspack)$/i.test(file.name)) return openBundle(file.name, bytes);
  throw new Error(`${file.name}: neither a WAV file (.wav) nor a bundle (.zip, .hmspack, or its folder)`);
}

async function readEntries(dir) {
  const reader = dir.createReader();
  const all = [];
  for (;;) {
    const batch = await new Promise((ok, err) => reader.readEntries(ok, err));
    if (batch.length === 0) return all;
    all.push(...batch);
  }
}

async function useFolder(name, files) {
  const entries = await Promise.all(
    files.map(async (f) => ({ name: f.name, bytes: new Uint8Array(await f.arrayBuffer()) })),
  );
  if (!entries.some((e) => e.name === "manifest.json")) {
    throw new Error(`${name}: no manifest.json in the folder: not a system bundle`);
  }
  return openBundle(name, packFiles(entries));
}

async function onDrop(ev) {
  ev.preventDefault();
  $("drop").classList.remove("over");
  const item = [...ev.dataTransfer.items].find((i) => i.kind === "file");
  const entry = item?.webkitGetAsEntry?.();
  if (entry?.isDirectory) {
    const files = await Promise.all(
      (await readEntries(entry)).filter((e) => e.isFile).map((e) => new Promise((ok, err) => e.file(ok, err))),
    );
    return useFolder(entry.name, files);
  }
  const file = ev.dataTransfer.files[0];
  if (!file) throw new Error("nothing to use in what was dropped");
  return useFile(file);
}

const guarded = (f) => (...args) => Promise.resolve().then(() => f(...args)).catch(fail);

function wire() {
  const drop = $("drop");
  drop.addEventListener("dragover", (e) => {
    e.preventDefault();
    drop.classList.add("over");
  });
  drop.addEventListener("dragleave", () => drop.classList.remove("over"));
  drop.addEventListener("drop", guarded(onDrop));
  $("wav-file").addEventListener("change", guarded((e) => e.target.files[0] && useFile(e.target.files[0])));
  $("bundle-file").addEventListener("change", guarded((e) => e.target.files[0] && useFile(e.target.files[0])));
  $("bundle-folder").addEventListener(
    "change",
    guarded((e) => {
      const files = [...e.target.files].filter((f) => f.webkitRelativePath.split("/").length === 2);
      const name = files[0]?.webkitRelativePath.split("/")[0] || "folder";
      return useFolder(name, files);
    }),
  );
  $("record").addEventListener("click", guarded(toggleRecord));
  $("play").addEventListener("click", guarded(play));
  $("download-bvh").addEventListener("click", guarded(() => download("bvh")));
  $("download-csv").addEventListener("click", guarded(() => download("csv")));
  let pending = null;
  const resynth = () => {
    $("scale-value").textContent = Number($("scale").value).toFixed(2);
    const s = Number($("smooth").value);
    $("smooth-value").textContent = s < 0 ? "bundle's" : s === 0 ? "off" : `${2 * s + 1} frames`;
    clearTimeout(pending);
    if (state.source) {
      pending = setTimeout(guarded(() => synthesise(state.source)), 250);
    }
  };
  $("scale").addEventListener("input", resynth);
  $("smooth").addEventListener("input", resynth);
  $("speaker").addEventListener("change", resynth);
}

// ---- start and the scripting hook ----------------------------------------------------------
async function start() {
  state.synth = await Hmsynth.load("hms_web.wasm");
  const response = await fetch("bundle.hmspack");
  if (!response.ok) throw new Error(`bundle.hmspack: HTTP ${response.status}; drop a bundle instead`);
  openBundle("bundle.hmspack", new Uint8Array(await response.arrayBuffer()));
  status("Ready: drop a WAV file or record from the microphone.");
  renderer.render(scene, camera);
  requestAnimationFrame(tick);
}

wire();
drawPlot();
renderer.render(scene, camera);
const ready = start().then(() => state.info);
ready.catch(fail);

window.hmsynth = {
  // Resolves with the bundle's info when the module and the default bundle are loaded.
  ready,
  // Fetches a WAV and synthesises it as a dropped file would be: {speaker, scale, smooth}
  // override the page's controls. Resolves with {rate, frames, motion} (motion: Float32Array
  // frames x 3, pitch/yaw/roll in degrees).
  async synthesiseUrl(wavUrl, opts = {}) {
    await ready;
    const response = await fetch(wavUrl);
    if (!response.ok) throw new Error(`${wavUrl}: HTTP ${response.status}`);
    const name = new URL(wavUrl, location.href).pathname.split("/").pop() || "audio.wav";
    const { rate, frames, motion } = await useWav(name, new Uint8Array(await response.arrayBuffer()), opts);
    return { rate, frames, motion };
  },
  // Opens a bundle (.hmspack or .zip) from a URL; resolves with its info.
  async openBundleUrl(url) {
    await ready;
    const response = await fetch(url);
    if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
    return openBundle(url.split("/").pop(), new Uint8Array(await response.arrayBuffer()));
  },
  // Poses the head at frame k of the last motion; headAngles() reads the scene back.
  showFrame,
  headAngles,
  get info() {
    return state.info;
  },
};
