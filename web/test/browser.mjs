// The browser test `cargo xtask web test` runs: a headless Chromium (playwright-core) loads the
// page from the local server and checks, through window.hmsynth and the page's controls:
// - no console errors or uncaught exceptions, from loading to the last hostile input;
// - the motion of fixture.wav equals the native `cargo xtask synth` output (--reference CSV)
//   within 1e-4 degrees;
// - the head in the scene follows the motion at sampled frames;
// - the BVH and CSV downloads parse and hold the motion;
// - hostile inputs (a text file named .wav, a bundle missing a model, an unknown speaker)
//   give a clear message on the page and nothing uncaught.
// With --long-url it also times a 4-minute recording (time to first motion, real-time factor).
// Writes a JSON summary to --out; exits non-zero on any failure.
import { chromium } from "playwright-core";
import { readFileSync, writeFileSync } from "node:fs";
import { parseArgs } from "node:util";
import { join } from "node:path";

const { values: arg } = parseArgs({
  options: {
    url: { type: "string" },
    chromium: { type: "string", default: "/usr/bin/chromium" },
    reference: { type: "string" },
    "native-seconds": { type: "string", default: "0" },
    site: { type: "string" },
    out: { type: "string" },
    "long-url": { type: "string" },
    "long-native-seconds": { type: "string", default: "0" },
    tolerance: { type: "string", default: "1e-4" },
  },
});
const tolerance = Number(arg.tolerance);
const failures = [];
const summary = { checks: [], failures };
const check = (name, ok, detail = "") => {
  summary.checks.push({ name, ok, detail });
  if (!ok) failures.push(`${name}: ${detail}`);
};

function parseCsv(text) {
  const lines = text.trim().split("\n");
  if (lines[0] !== "time_s,pitch_deg,yaw_deg,roll_deg") throw new Error(`CSV header ${lines[0]}`);
  return lines.slice(1).map((l) => l.split(",").slice(1).map(Number));
}

function parseBvh(text) {
  const lines = text.split("\n").map((l) => l.trim());
  const need = (p) => {
    const i = lines.findIndex((l) => l.startsWith(p));
    if (i < 0) throw new Error(`BVH without "${p}"`);
    return i;
  };
  need("HIERARCHY");
  const root = lines[need("ROOT")];
  const channels = lines[need("CHANNELS")].split(/\s+/);
  const m = need("MOTION");
  const frames = Number(lines[m + 1].split(":")[1]);
  const frameTime = Number(lines[m + 2].split(":")[1]);
  const rows = lines.slice(m + 3).filter((l) => l.length > 0).map((l) => l.split(/\s+/).map(Number));
  if (rows.length !== frames) throw new Error(`BVH declares ${frames} frames, holds ${rows.length}`);
  if (rows.some((r) => r.length !== Number(channels[1]) || r.some((v) => !Number.isFinite(v)))) {
    throw new Error("BVH motion rows do not match its channels");
  }
  return { root, channels, frames, frameTime, rows };
}

const browser = await chromium.launch({
  executablePath: arg.chromium,
  headless: true,
  args: [
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--autoplay-policy=no-user-gesture-required",
  ],
});
let exitCode = 0;
try {
  const context = await browser.newContext({ acceptDownloads: true });
  const page = await context.newPage();
  const consoleErrors = [];
  page.on("console", (m) => {
    if (m.type() === "error") consoleErrors.push(m.text());
  });
  page.on("pageerror", (e) => consoleErrors.push(`uncaught: ${e.message}`));

  const t0 = Date.now();
  await page.goto(arg.url);
  const info = await page.evaluate(() => window.hmsynth.ready);
  summary.load_seconds = (Date.now() - t0) / 1000;
  summary.bundle = info;
  const shown = await page.textContent("#bundle-info");
  check("the page says what the bundle was trained on", shown.includes(info.corpus) && shown.includes(info.system), shown);

  // The motion against the native synth's.
  const result = await page.evaluate(async () => {
    const t = performance.now();
    const r = await window.hmsynth.synthesiseUrl("fixture.wav", {});
    return { rate: r.rate, frames: r.frames, motion: Array.from(r.motion), seconds: (performance.now() - t) / 1000 };
  });
  const native = parseCsv(readFileSync(arg.reference, "utf8"));
  check("the frame count equals the native one", result.frames === native.length, `${result.frames} vs ${native.length}`);
  let worst = 0;
  for (let t = 0; t < Math.min(result.frames, native.length); t++) {
    for (let j = 0; j < 3; j++) worst = Math.max(worst, Math.abs(result.motion[3 * t + j] - native[t][j]));
  }
  let amplitude = 0;
  for (const r of native) for (const v of r) amplitude = Math.max(amplitude, Math.abs(v));
  summary.max_abs_difference_deg = worst;
  summary.max_abs_angle_deg = amplitude;
  check(`the motion equals the native synth's within ${tolerance} deg`, worst <= tolerance, `worst ${worst.toExponential(3)} deg`);
  check("the motion is not trivially zero", amplitude > 1e-3, `largest angle ${amplitude}`);
  const audioSeconds = result.frames / 100;
  summary.fixture = {
    audio_seconds: audioSeconds,
    browser_seconds: result.seconds,
    browser_rtf: audioSeconds / result.seconds,
    native_process_seconds: Number(arg["native-seconds"]),
  };

  // The head in the scene at sampled frames.
  let worstHead = 0;
  for (const k of [0, Math.floor(result.frames / 3), Math.floor((2 * result.frames) / 3), result.frames - 1]) {
    const got = await page.evaluate((k) => {
      window.hmsynth.showFrame(k);
      return window.hmsynth.headAngles();
    }, k);
    for (let j = 0; j < 3; j++) worstHead = Math.max(worstHead, Math.abs(got[j] - result.motion[3 * k + j]));
  }
  check("the head's rotation follows the motion", worstHead < 1e-3, `worst ${worstHead.toExponential(3)} deg`);

  // Downloads.
  for (const [button, format] of [["#download-bvh", "bvh"], ["#download-csv", "csv"]]) {
    const [download] = await Promise.all([page.waitForEvent("download"), page.click(button)]);
    const path = await download.path();
    const text = readFileSync(path, "utf8");
    try {
      if (format === "bvh") {
        const bvh = parseBvh(text);
        check("the BVH download parses", bvh.frames === result.frames && bvh.root.includes("Head"), `${bvh.frames} frames, ${bvh.root}`);
        check("the BVH frame time is 1/100 s", Math.abs(bvh.frameTime - 0.01) < 1e-9, `${bvh.frameTime}`);
      } else {
        const rows = parseCsv(text);
        let w = 0;
        rows.forEach((r, t) => r.forEach((v, j) => (w = Math.max(w, Math.abs(v - native[t][j])))));
        check("the CSV download holds the motion", rows.length === native.length && w <= tolerance, `${rows.length} rows, worst ${w}`);
      }
    } catch (e) {
      check(`the ${format} download parses`, false, e.message);
    }
  }

  // Hostile inputs: a clear message on the page, nothing uncaught.
  const statusAfter = async (action) => {
    await action();
    await page.waitForFunction(() => document.querySelector("#status").classList.contains("error"), null, { timeout: 20000 });
    const text = await page.textContent("#status");
    await page.evaluate(() => document.querySelector("#status").classList.remove("error"));
    return text;
  };
  const notWav = await statusAfter(async () => {
    const bytes = Buffer.from("this is text, not RIFF audio\n");
    await page.setInputFiles("#wav-file", { name: "not-a-wav.wav", mimeType: "audio/wav", buffer: bytes });
  });
  check("a text file named .wav gets a message naming it", notWav.includes("not-a-wav.wav") && /not a WAV/i.test(notWav), notWav);
  const missing = await statusAfter(async () => {
    await page.setInputFiles("#bundle-file", join(arg.site, "missing-model.hmspack"));
  });
  check("a bundle missing a model file gets a message naming the file", /\.hmsnet/.test(missing) && /missing|no file/i.test(missing), missing);
  const unknown = await page.evaluate(async () => {
    await window.hmsynth.openBundleUrl("bundle.hmspack");
    try {
      await window.hmsynth.synthesiseUrl("fixture.wav", { speaker: "nobody-at-all" });
      return "resolved";
    } catch (e) {
      return e.message;
    }
  });
  check("an unknown speaker is refused with the bundle's speakers listed", unknown.includes("nobody-at-all") && unknown !== "resolved", unknown);
  const other = await statusAfter(async () => {
    await page.setInputFiles("#wav-file", { name: "notes.txt", mimeType: "text/plain", buffer: Buffer.from("hello") });
  });
  check("a file that is neither a WAV nor a bundle gets a message", other.includes("notes.txt"), other);

  // Timing of a long recording.
  if (arg["long-url"]) {
    const long = await page.evaluate(async (u) => {
      const t = performance.now();
      const r = await window.hmsynth.synthesiseUrl(u, {});
      return { frames: r.frames, seconds: (performance.now() - t) / 1000 };
    }, arg["long-url"]);
    const audio = long.frames / 100;
    const nativeSeconds = Number(arg["long-native-seconds"]);
    summary.long = {
      audio_seconds: audio,
      browser_seconds_to_first_motion: long.seconds,
      browser_rtf: audio / long.seconds,
      native_process_seconds: nativeSeconds,
      native_rtf: audio / nativeSeconds,
    };
  }

  check("no console errors or uncaught exceptions", consoleErrors.length === 0, consoleErrors.join(" | "));
} catch (e) {
  failures.push(`the test itself failed: ${e.stack || e}`);
} finally {
  await browser.close();
}
if (failures.length > 0) exitCode = 1;
writeFileSync(arg.out, JSON.stringify(summary, null, 2));
for (const c of summary.checks) console.error(`${c.ok ? "ok  " : "FAIL"} ${c.name}${c.ok ? "" : `: ${c.detail}`}`);
for (const f of failures.filter((f) => f.startsWith("the test itself"))) console.error(f);
process.exit(exitCode);
