//! Streaming resampling: audio pushed in pieces of any size comes out exactly as
//! [`crate::resample`] gives it for the whole signal, so long recordings can be processed in
//! bounded memory.

use crate::error::{Result, SpeechError};
use rubato::{FftFixedIn, Resampler};

/// Input frames per resampler call; the same as [`crate::resample`] uses, which makes the two
/// agree sample for sample.
const CHUNK: usize = 4096;

/// A resampler fed piece by piece (see the module docs).
pub struct StreamResampler {
    from: u32,
    to: u32,
    inner: Option<FftFixedIn<f64>>,
    pending: Vec<f64>,
    buf: Vec<Vec<f64>>,
    /// Output samples still to drop (the resampler's delay).
    skip: usize,
    /// Input samples pushed so far.
    pushed: u64,
    /// Output samples handed out so far.
    emitted: u64,
}

impl std::fmt::Debug for StreamResampler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StreamResampler")
            .field("from", &self.from)
            .field("to", &self.to)
            .field("pushed", &self.pushed)
            .field("emitted", &self.emitted)
            .finish()
    }
}

impl StreamResampler {
    /// A resampler from `from` Hz to `to` Hz (a pass-through when they are equal).
    ///
    /// # Errors
    /// A zero rate, or a resampler that cannot be built.
    pub fn new(from: u32, to: u32) -> Result<Self> {
        let rs_err = |detail: String| SpeechError::Resample { from, to, detail };
        if from == 0 || to == 0 {
            return Err(rs_err("sample rates must be > 0".into()));
        }
        let (inner, buf, skip) = if from == to {
            (None, Vec::new(), 0)
        } else {
            let r = FftFixedIn::<f64>::new(from as usize, to as usize, CHUNK, 2, 1)
                .map_err(|e| rs_err(e.to_string()))?;
            let skip = r.output_delay();
            let buf = r.output_buffer_allocate(true);
            (Some(r), buf, skip)
        };
        Ok(Self {
            from,
            to,
            inner,
            pending: Vec::new(),
            buf,
            skip,
            pushed: 0,
            emitted: 0,
        })
    }

    /// Output samples the whole input pushed so far will give (`round(n * to / from)`).
    fn want(&self) -> u64 {
        let (to, from) = (self.to as u128, self.from as u128);
        ((self.pushed as u128 * to + from / 2) / from) as u64
    }

    fn emit(buf: &[Vec<f64>], skip: &mut usize, written: usize, out: &mut Vec<f64>) {
        let w = &buf[0][..written];
        let drop = (*skip).min(w.len());
        *skip -= drop;
        out.extend_from_slice(&w[drop..]);
    }

    /// Pushes `x` and appends the output samples that are now determined to `out`.
    ///
    /// # Errors
    /// A resampler failure.
    pub fn push(&mut self, x: &[f64], out: &mut Vec<f64>) -> Result<()> {
        self.pushed += x.len() as u64;
        let before = out.len();
        let Some(r) = self.inner.as_mut() else {
            out.extend_from_slice(x);
            self.emitted += x.len() as u64;
            return Ok(());
        };
        let (from, to) = (self.from, self.to);
        self.pending.extend_from_slice(x);
        let mut pos = 0;
        while self.pending.len() - pos >= CHUNK {
            let (_, written) = r
                .process_into_buffer(&[&self.pending[pos..pos + CHUNK]], &mut self.buf, None)
                .map_err(|e| SpeechError::Resample {
                    from,
                    to,
                    detail: e.to_string(),
                })?;
            pos += CHUNK;
            Self::emit(&self.buf, &mut self.skip, written, out);
        }
        self.pending.drain(..pos);
        self.emitted += (out.len() - before) as u64;
        Ok(())
    }

    /// Flushes the rest: appends the remaining output samples to `out`, so that the total is
    /// exactly `round(n * to / from)` for the `n` samples pushed.
    ///
    /// # Errors
    /// A resampler failure.
    pub fn finish(mut self, out: &mut Vec<f64>) -> Result<()> {
        let want = self.want();
        let (from, to) = (self.from, self.to);
        let err = |e: rubato::ResampleError| SpeechError::Resample {
            from,
            to,
            detail: e.to_string(),
        };
        let before = out.len();
        if let Some(mut r) = self.inner.take() {
            if !self.pending.is_empty() {
                let pending = std::mem::take(&mut self.pending);
                let (_, written) = r
                    .process_partial_into_buffer(Some(&[&pending[..]]), &mut self.buf, None)
                    .map_err(err)?;
                Self::emit(&self.buf, &mut self.skip, written, out);
            }
            while self.emitted + ((out.len() - before) as u64) < want {
                let (_, written) = r
                    .process_partial_into_buffer(None::<&[&[f64]]>, &mut self.buf, None)
                    .map_err(err)?;
                if written == 0 {
                    break;
                }
                Self::emit(&self.buf, &mut self.skip, written, out);
            }
        }
        let total = self.emitted + (out.len() - before) as u64;
        if total > want {
            out.truncate(out.len() - (total - want) as usize);
        } else {
            out.resize(out.len() + (want - total) as usize, 0.0);
        }
        Ok(())
    }
}
