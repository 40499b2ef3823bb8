//! The module's exports for `web/hmsynth.js`: numbers in and out, bytes through two buffers.
//!
//! The page writes a request into the inbox ([`hms_inbox`] sizes it and returns its address
//! in the module's memory): a little-endian u32 length, that many bytes of JSON options, then
//! the payload. Each call returns 0 on success or 1 on failure and leaves its answer in the
//! outbox ([`hms_outbox_ptr`], [`hms_outbox_len`]): JSON, the motion as f32 values, text, or
//! on failure the error message. The module is single-threaded and keeps its state (the
//! open bundle, the last motion) in thread-locals.
//!
//! Exporting a function by its plain name needs `#[no_mangle]`, which the workspace's
//! `unsafe_code` lint counts as unsafe (names could clash at link time); this module is the
//! only place allowed it, and holds no `unsafe` block. The page writes into the inbox only
//! between calls, when no Rust reference to it is alive.
#![allow(unsafe_code)]

use crate::{decode_wav, motion_bvh, motion_csv, unpack, Session, WebError, WebOptions};
use hms_system::Track;
use std::cell::RefCell;

#[derive(Default)]
struct State {
    inbox: Vec<u8>,
    outbox: Vec<u8>,
    session: Option<Session>,
    motion: Option<Track>,
}

/// Synthesis seeds every random generator it uses; nothing may draw on OS entropy, which a
/// plain wasm module does not have.
fn no_entropy(_buf: &mut [u8]) -> Result<(), getrandom::Error> {
    Err(getrandom::Error::UNSUPPORTED)
}
getrandom::register_custom_getrandom!(no_entropy);

thread_local! {
    static STATE: RefCell<State> = RefCell::new(State::default());
}

/// Sizes the inbox to `len` bytes (zeroed) and returns its address.
#[no_mangle]
pub extern "C" fn hms_inbox(len: usize) -> *mut u8 {
    STATE.with_borrow_mut(|s| {
        s.inbox.clear();
        s.inbox.resize(len, 0);
        s.inbox.as_mut_ptr()
    })
}

/// The outbox's address.
#[no_mangle]
pub extern "C" fn hms_outbox_ptr() -> *const u8 {
    STATE.with_borrow(|s| s.outbox.as_ptr())
}

/// The outbox's length in bytes.
#[no_mangle]
pub extern "C" fn hms_outbox_len() -> usize {
    STATE.with_borrow(|s| s.outbox.len())
}

/// The request's JSON options and payload.
fn split(inbox: &[u8]) -> Result<(&[u8], &[u8]), WebError> {
    let bad = || WebError::Input("malformed request from the page".into());
    let head = inbox.get(..4).ok_or_else(bad)?;
    let n = u32::from_le_bytes([head[0], head[1], head[2], head[3]]) as usize;
    let json = inbox.get(4..4 + n).ok_or_else(bad)?;
    Ok((json, &inbox[4 + n..]))
}

fn options<T: serde::de::DeserializeOwned>(json: &[u8]) -> Result<T, WebError> {
    serde_json::from_slice(json).map_err(|e| WebError::Input(format!("bad options: {e}")))
}

/// Runs `f` on the state and the request, putting its answer or error in the outbox.
fn answer(f: impl FnOnce(&mut State, &[u8], &[u8]) -> Result<Vec<u8>, WebError>) -> i32 {
    STATE.with_borrow_mut(|s| {
        let inbox = std::mem::take(&mut s.inbox);
        let out = split(&inbox).and_then(|(json, payload)| f(s, json, payload));
        s.inbox = inbox;
        match out {
            Ok(bytes) => {
                s.outbox = bytes;
                0
            }
            Err(e) => {
                s.outbox = e.to_string().into_bytes();
                1
            }
        }
    })
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct OpenOptions {
    file: String,
}

/// Opens the bundle in the payload (a pack or a zip; options `{"file": NAME}`); answers the
/// bundle's [`crate::BundleInfo`] as JSON.
#[no_mangle]
pub extern "C" fn hms_open() -> i32 {
    answer(|s, json, payload| {
        let o: OpenOptions = options(json)?;
        s.session = None;
        s.motion = None;
        let session = Session::open(&o.file, unpack(&o.file, payload)?)?;
        let info = serde_json::to_vec(session.info())
            .map_err(|e| WebError::Input(format!("encoding the bundle's info: {e}")))?;
        s.session = Some(session);
        Ok(info)
    })
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct SynthRequest {
    /// The WAV's name (payload: the WAV file) or absent (payload: f32 samples at `rate`).
    #[serde(default)]
    file: Option<String>,
    #[serde(default)]
    rate: Option<u32>,
    #[serde(flatten)]
    opts: WebOptions,
}

/// Synthesises from the payload: a WAV file (options `{"file": NAME, ...}`) or f32
/// little-endian samples (`{"rate": HZ, ...}`), with [`WebOptions`]' `speaker`, `scale` and
/// `smooth`; answers the motion as f32 little-endian values, frames x 3.
#[no_mangle]
pub extern "C" fn hms_synthesise() -> i32 {
    answer(|s, json, payload| {
        let r: SynthRequest = options(json)?;
        let (samples, rate) = match (&r.file, r.rate) {
            (Some(f), _) => decode_wav(f, payload, 0)?,
            (None, Some(rate)) => (
                payload
                    .chunks_exact(4)
                    .map(|b| f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])))
                    .collect(),
                rate,
            ),
            (None, None) => {
                return Err(WebError::Input(
                    "a request needs a WAV file or a sample rate".into(),
                ))
            }
        };
        let session = s
            .session
            .as_mut()
            .ok_or_else(|| WebError::Input("no bundle is loaded".into()))?;
        let motion = session.synthesise(&samples, rate, &r.opts)?;
        let mut out = Vec::with_capacity(motion.data().len() * 4);
        for &v in motion.data() {
            out.extend_from_slice(&(v as f32).to_le_bytes());
        }
        s.motion = Some(motion);
        Ok(out)
    })
}

/// Answers the last motion as CSV text (`{"format": "csv"}`) or BVH (`{"format": "bvh"}`).
#[no_mangle]
pub extern "C" fn hms_export() -> i32 {
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Export {
        format: String,
    }
    answer(|s, json, _| {
        let e: Export = options(json)?;
        let motion = s
            .motion
            .as_ref()
            .ok_or_else(|| WebError::Input("no motion synthesised yet".into()))?;
        match e.format.as_str() {
            "csv" => Ok(motion_csv(motion).into_bytes()),
            "bvh" => Ok(motion_bvh(motion)?.into_bytes()),
            other => Err(WebError::Input(format!(
                "export format {other:?}: use \"csv\" or \"bvh\""
            ))),
        }
    })
}
