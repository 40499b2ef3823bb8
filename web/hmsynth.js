// hmsynth's wasm module (crates/web, see its src/abi.rs) behind a small promise API.
//
// A request is the inbox: a little-endian u32 length, that many bytes of JSON options, then
// the payload. Each export returns 0 (the answer is in the outbox) or 1 (the outbox holds the
// error message). Every call is synchronous inside the module; views of its memory are made
// afresh after each call, since the memory may have grown.

const encoder = new TextEncoder();
const decoder = new TextDecoder();

export class Hmsynth {
  static async load(url) {
    const response = await fetch(url);
    if (!response.ok) {
      throw new Error(`${url}: HTTP ${response.status} (build the site with cargo xtask web build)`);
    }
    const { instance } = await WebAssembly.instantiate(await response.arrayBuffer(), {});
    return new Hmsynth(instance.exports);
  }

  constructor(exports) {
    this.x = exports;
  }

  call(name, options, payload) {
    const json = encoder.encode(JSON.stringify(options));
    const bytes = payload instanceof Uint8Array ? payload : new Uint8Array(payload || 0);
    const len = 4 + json.length + bytes.length;
    const ptr = this.x.hms_inbox(len);
    const inbox = new Uint8Array(this.x.memory.buffer, ptr, len);
    new DataView(inbox.buffer, ptr, 4).setUint32(0, json.length, true);
    inbox.set(json, 4);
    inbox.set(bytes, 4 + json.length);
    const status = this.x[name]();
    const out = new Uint8Array(
      this.x.memory.buffer,
      this.x.hms_outbox_ptr(),
      this.x.hms_outbox_len(),
    ).slice();
    if (status !== 0) {
      throw new Error(decoder.decode(out));
    }
    return out;
  }

  // Opens a bundle (a .hmspack or a zip of a bundle folder); returns its info.
  open(file, bytes) {
    return JSON.parse(decoder.decode(this.call("hms_open", { file }, bytes)));
  }

  // Motion (Float32Array, frames x 3: pitch, yaw, roll in degrees at 100 fps) from a WAV's bytes.
  synthesiseWav(file, bytes, opts = {}) {
    return toMotion(this.call("hms_synthesise", { file, ...opts }, bytes));
  }

  // Motion from Float32 samples at `rate` Hz (the microphone).
  synthesiseSamples(samples, rate, opts = {}) {
    const bytes = new Uint8Array(samples.buffer, samples.byteOffset, samples.byteLength);
    return toMotion(this.call("hms_synthesise", { rate: Math.round(rate), ...opts }, bytes));
  }

  // The last motion as "csv" or "bvh" text, exactly what cargo xtask synth writes.
  exportText(format) {
    return decoder.decode(this.call("hms_export", { format }));
  }
}

function toMotion(bytes) {
  const motion = new Float32Array(bytes.buffer, bytes.byteOffset, bytes.byteLength / 4);
  return { rate: 100, frames: motion.length / 3, motion };
}

// A bundle folder dropped on the page (its files) packed as crates/web's `pack` does.
export function packFiles(entries) {
  const named = entries
    .map(({ name, bytes }) => ({ name: encoder.encode(name), bytes }))
    .sort((a, b) => compareBytes(a.name, b.name));
  let len = 16;
  for (const e of named) len += 4 + e.name.length + 8 + e.bytes.length;
  const out = new Uint8Array(len);
  const view = new DataView(out.buffer);
  out.set(encoder.encode("HMSPACK\0"), 0);
  view.setUint32(8, 1, true);
  view.setUint32(12, named.length, true);
  let at = 16;
  for (const e of named) {
    view.setUint32(at, e.name.length, true);
    out.set(e.name, at + 4);
    at += 4 + e.name.length;
    view.setBigUint64(at, BigInt(e.bytes.length), true);
    out.set(e.bytes, at + 8);
    at += 8 + e.bytes.length;
  }
  return out;
}

function compareBytes(a, b) {
  for (let i = 0; i < Math.min(a.length, b.length); i++) {
    if (a[i] !== b[i]) return a[i] - b[i];
  }
  return a.length - b.length;
}
