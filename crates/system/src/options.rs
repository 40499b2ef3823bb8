//! The options of a synthesis run ([`SynthOptions`]), read by the chunked synthesiser and
//! the live one alike.

use crate::error::{Result, SystemError};
use crate::limits;

/// Largest BLSTM halo accepted, in frames at 100 Hz ([`limits::BLSTM_HALO_SECONDS`]).
pub(crate) const MAX_BLSTM_HALO: usize = (limits::BLSTM_HALO_SECONDS.max * 100.0) as usize;
/// Default extra context of a BLSTM net run as one sequence per chunk (2 s). Measured on the
/// paper-size and `best` nets over 4 minutes in 1-minute chunks: with 0.5 to 10 s of halo the
/// streamed output stays within 1e-5 degrees of the whole-file output (the recurrent state
/// forgets within a fraction of a second), so 2 s leaves a fourfold margin.
pub const BLSTM_WHOLE_HALO: usize = 200;

/// Options of a synthesis run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SynthOptions {
    /// Frames computed per chunk besides its halo (`usize::MAX`: the whole recording at once).
    pub chunk_frames: usize,
    /// Extra context frames on each side of a chunk for a BLSTM net run as one sequence
    /// (windowed BLSTM inference and feed-forward nets need none beyond their own reach).
    pub blstm_halo: usize,
    /// Motion amplitude multiplier around the mean (1 = as synthesised).
    pub scale: f64,
    /// Savitzky-Golay window in frames (`None`: the bundle's; `Some(0)`: no smoothing).
    pub smooth_window: Option<usize>,
    /// Variance rescaling (`None`: the bundle's setting).
    pub rescale: Option<bool>,
    /// Multiplier of the alive motion that replaces the high band of the post-processed
    /// output ([`crate::alive`]): 0 (the default) is the paper's deterministic output, 1 the
    /// original's amplitude, above 1 livelier ([`limits::ALIVE`]). Needs a bundle with an
    /// alive model for the speaker.
    pub alive: f64,
    /// Seed of the alive motion (the same seed gives the same motion).
    pub alive_seed: u64,
}

impl Default for SynthOptions {
    /// Chunks of 50 s, a 2 s BLSTM halo, the bundle's post-processing.
    fn default() -> Self {
        Self {
            chunk_frames: 5_000,
            blstm_halo: BLSTM_WHOLE_HALO,
            scale: 1.0,
            smooth_window: None,
            rescale: None,
            alive: 0.0,
            alive_seed: 0,
        }
    }
}

impl SynthOptions {
    /// All at once: the whole recording as one chunk.
    pub fn whole() -> Self {
        Self {
            chunk_frames: usize::MAX,
            ..Self::default()
        }
    }

    pub(crate) fn check(&self) -> Result<()> {
        if self.chunk_frames == 0 {
            return Err(SystemError::config("chunk_frames", 0, "must be >= 1"));
        }
        if self.blstm_halo > MAX_BLSTM_HALO {
            return Err(SystemError::config(
                "blstm_halo",
                self.blstm_halo,
                format!("must be at most {MAX_BLSTM_HALO} frames (an hour)"),
            ));
        }
        let refused = |e: limits::OutOfLimit| SystemError::config(e.name, e.value, e.allowed);
        limits::SCALE.check_f64(self.scale).map_err(refused)?;
        limits::ALIVE.check_f64(self.alive).map_err(refused)?;
        if let Some(w) = self.smooth_window {
            limits::SMOOTH_WINDOW.check_count(w).map_err(refused)?;
        }
        Ok(())
    }
}
