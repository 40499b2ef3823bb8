//! Synthesis: speech in, post-processed pitch, yaw and roll out, either from a whole recording
//! or streamed in chunks (bounded memory for long audio), both through the same pipeline.
//!
//! Streaming: the audio is resampled to 16 kHz as it arrives (exactly as for the whole
//! recording), and every `chunk_frames` frames are computed in three stages, each from the
//! stage before it with its own halo: the front-end (framing, smoothing and deltas), the
//! inversion net if the system estimates EMA (its window or context), and the networks (the
//! speech and bottleneck stacking, for BLSTM systems the recurrent context, and the reach of
//! a linear map under the network). The acoustic and speech features of a frame are computed
//! once and kept as long as a later chunk's halo reads them, so only each stage's own halo is
//! computed twice (the front-end's 9 frames, the inversion net's reach, the networks'); before,
//! every stage recomputed the sum of all halos (a third more wall time for the paper-size
//! systems in 50-s chunks). Only the raw angles (3 numbers per 10 ms) are kept until the end,
//! when the variance rescaling (which needs the statistics of the whole output) and the
//! smoothing run. Feed-forward systems give the same frames as a whole-file run up to float
//! rounding, and so do BLSTM systems run in windows (the windows lie on the recording's grid,
//! `hms_nets::predict_from`); BLSTM systems run on whole sequences differ by the little that
//! context beyond the halo changes (measured in the crate's tests and in docs/RESULTS.md).
//!
//! Alive motion ([`SynthOptions::alive`], [`crate::alive`]) replaces the high band of the
//! post-processed output, which is whole by then: the voicing and energy of every frame are
//! kept as the chunks pass (2 numbers per frame), the pauses found on the whole recording,
//! and the sample, keyed by frame index, is the same whatever the chunk size.

use crate::alive::{pause_mask, voice_columns};
use crate::bundle::SystemBundle;
use crate::config::EmaInput;
use crate::error::{Result, SystemError};
use crate::options::SynthOptions;
use crate::pipeline::SpeakerModel;
use hms_nets::Inference;
use hms_speech::{Frontend, StreamResampler, HOP, RATE};
use hms_track::Track;
use ndarray::{s, Array2};

/// Frames of context the front-end needs on each side of a frame for it to equal the
/// whole-recording result: the 400-sample window reaches 2 frames, the voicing and energy
/// smoother half its window (5 for the default 11 frames) and the deltas 1 more; one frame of
/// margin (9 frames with the default front-end).
fn frontend_halo(cfg: &hms_speech::FrontendConfig) -> usize {
    2usize
        .saturating_add(cfg.smooth_window.div_ceil(2))
        .saturating_add(2)
}
/// Frames the deltas of the estimated EMA (`hms_speech::join_ema`, SPTK's `-0.5 0 0.5`) read
/// on each side, beyond the inversion net's own reach.
const EMA_DELTA_HALO: usize = 1;
impl SystemBundle {
    /// Raw pitch, yaw and roll (degrees, frames x 3) for speech features `speech` (the columns
    /// of [`SystemBundle::speech_columns`], on the 100 Hz grid) of `speaker`: the pipeline and
    /// the speaker's network, no post-processing.
    ///
    /// # Errors
    /// An unknown speaker or features with other columns.
    pub fn predict_raw(&self, speech: &Track, speaker: &str) -> Result<Array2<f64>> {
        // `speech` holds the system's speech columns (with EMA if it uses any).
        let s = self.speaker(speaker)?;
        s.predict(&self.pipeline().inputs(speech)?, speech)
    }

    /// FLOPs of the matrix products per 10 ms frame of synthesis for `speaker`: the inversion
    /// model, the bottleneck net up to its tap (the layers after it are not run) and the
    /// speaker's network (with its linear map), each run once per frame (windowed
    /// BLSTM inference computes overlapping frames more than once on top of this).
    ///
    /// # Errors
    /// An unknown speaker.
    pub fn flops_per_frame(&self, speaker: &str) -> Result<f64> {
        let s = self.speaker(speaker)?;
        Ok(s.net.config().infer_flops_per_frame()
            + s.linear
                .as_ref()
                .map_or(0.0, |l| 2.0 * l.coefficients() as f64)
            + self
                .pipeline()
                .bottleneck()
                .map_or(0.0, |b| b.net.config().infer_flops_per_frame_to(b.tap))
            + self
                .inversion()
                .map_or(0.0, |m| m.network().config().infer_flops_per_frame()))
    }

    /// Post-processes raw angles of `speaker` as the bundle says (see [`crate::post_process`]).
    ///
    /// # Errors
    /// As [`crate::post_process`].
    pub fn post_process(
        &self,
        raw: &Array2<f64>,
        speaker: &str,
        opts: &SynthOptions,
    ) -> Result<Array2<f64>> {
        let s = self.speaker(speaker)?;
        let mut post = *self.post();
        if let Some(w) = opts.smooth_window {
            post.smooth_window = w;
        }
        if let Some(r) = opts.rescale {
            post.rescale = r;
        }
        s.post_process(raw, &post, opts.scale)
    }

    /// Head motion for `samples` (one channel, any rate) spoken by `speaker`: pitch, yaw and
    /// roll in degrees at 100 Hz, one frame per 10 ms of 16 kHz audio (`ceil(n / 160)` frames
    /// for `n` samples after resampling), post-processed, streamed in chunks with the default
    /// [`SynthOptions`].
    ///
    /// # Errors
    /// As [`Synthesiser::push`] and [`Synthesiser::finish`].
    pub fn synthesise(&self, samples: &[f64], rate: u32, speaker: &str) -> Result<Track> {
        self.synthesise_with(samples, rate, speaker, &SynthOptions::default())
    }

    /// As [`SystemBundle::synthesise`] with options.
    ///
    /// # Errors
    /// As [`Synthesiser::push`] and [`Synthesiser::finish`].
    pub fn synthesise_with(
        &self,
        samples: &[f64],
        rate: u32,
        speaker: &str,
        opts: &SynthOptions,
    ) -> Result<Track> {
        let mut s = self.synthesiser(rate, speaker, *opts)?;
        s.push(samples)?;
        s.finish()
    }

    /// A streaming synthesiser for audio at `rate` Hz spoken by `speaker`.
    ///
    /// # Errors
    /// A system that cannot take audio (trained on measured EMA), an unknown speaker, a bad
    /// rate or option.
    pub fn synthesiser(
        &self,
        rate: u32,
        speaker: &str,
        opts: SynthOptions,
    ) -> Result<Synthesiser<'_>> {
        opts.check()?;
        if !self.takes_audio() {
            // The reason, from the one place that knows it.
            let probe = Track::new(Array2::zeros((1, 1)), 100.0, vec!["x"])?;
            self.speech_features(&probe)?;
        }
        if !(4_000..=768_000).contains(&rate) {
            return Err(SystemError::Input(format!(
                "sample rate {rate} Hz is outside 4000..=768000 Hz"
            )));
        }
        let model = self.speaker(speaker)?;
        // Alive motion needs the speaker's alive model and the voicing and energy columns.
        let voice = if opts.alive > 0.0 {
            self.alive_model(speaker)?;
            Some(voice_columns(self.speech_columns())?)
        } else {
            None
        };
        let recurrent_halo = if self.system().is_recurrent() {
            match model.inference {
                Inference::Whole => opts.blstm_halo,
                Inference::Windows { window, .. } => window,
            }
        } else {
            0
        };
        // Each stage has its own halo (saturating: the parts are validated when loaded, but a
        // sum must not wrap). The networks read the speech features this far on each side of
        // a frame; the linear map under the network reads them directly, beside the network's
        // inputs, so the larger of the two reaches counts.
        let net_halo = self
            .pipeline()
            .reach()
            .saturating_add(recurrent_halo)
            .max(model.linear_reach());
        // A speech frame's EMA columns read the inversion net's output this far, and the
        // delta of the EMA one frame further on each side.
        let inversion_halo = self
            .inversion()
            .filter(|_| self.config().ema == EmaInput::Inversion)
            .map_or(0, |m| {
                m.reach()
                    .unwrap_or(opts.blstm_halo)
                    .saturating_add(EMA_DELTA_HALO)
            });
        let frontend_halo = frontend_halo(&self.config().frontend);
        let halo = frontend_halo
            .saturating_add(net_halo)
            .saturating_add(inversion_halo);
        // The sample buffer never holds more than a chunk, its lookahead and the piece last
        // pushed: reserved once at that size (2 s of margin for the piece), instead of growing
        // by doubling to twice as much.
        let mut buf = Vec::new();
        if opts.chunk_frames != usize::MAX {
            // At most 30 minutes ahead; if even that cannot be had, the buffer grows as needed.
            let frames = opts
                .chunk_frames
                .saturating_add(halo.saturating_mul(2))
                .saturating_add(200)
                .min(180_000);
            let _ = buf.try_reserve_exact(frames * HOP);
        }
        Ok(Synthesiser {
            bundle: self,
            model,
            frontend: Frontend::new(self.config().frontend)?,
            resampler: StreamResampler::new(rate, RATE)?,
            opts,
            halo,
            frontend_halo,
            net_halo,
            inversion_halo,
            buf,
            buf_start: 0,
            features: Features::default(),
            done: 0,
            raw: Vec::new(),
            pending: None,
            speaker: speaker.to_string(),
            voice,
            voicing: Vec::new(),
            energy: Vec::new(),
            live: if self.system().is_causal() {
                Some((Box::new(self.live(rate, speaker, &opts)?), Vec::new()))
            } else {
                None
            },
        })
    }
}

/// Synthesis of one recording fed in pieces; see the module docs.
pub struct Synthesiser<'a> {
    bundle: &'a SystemBundle,
    model: &'a SpeakerModel,
    frontend: Frontend,
    resampler: StreamResampler,
    opts: SynthOptions,
    /// Frames of audio beyond a chunk's end needed before it is computed (all halos).
    halo: usize,
    /// Frames of samples the front-end reads on each side of a frame.
    frontend_halo: usize,
    /// Frames of speech features the networks read on each side of a frame.
    net_halo: usize,
    /// Frames of acoustic features the inversion net reads on each side of a frame.
    inversion_halo: usize,
    /// 16 kHz samples from global sample `buf_start` on.
    buf: Vec<f64>,
    buf_start: usize,
    /// The acoustic and speech features computed so far that later chunks still read.
    features: Features,
    /// Frames whose networks have run or wait in `pending`.
    done: usize,
    /// Raw angles of the frames the networks have run on, flat frames x 3.
    raw: Vec<f64>,
    /// The last chunk's speech features, waiting for the networks: they run while the next
    /// chunk's front-end does (see `compute`).
    pending: Option<Pending>,
    speaker: String,
    /// With alive motion: the speech features' voicing and energy columns.
    voice: Option<(usize, usize)>,
    /// Voicing and energy of the frames done so far (with alive motion).
    voicing: Vec<f64>,
    energy: Vec<f64>,
    /// A causal bundle's synthesis: the live synthesiser, and the frames it handed out.
    live: Option<(
        Box<crate::live::LiveSynthesiser<'a>>,
        Vec<crate::live::LiveFrame>,
    )>,
}

/// A chunk's speech features and the frames of it to keep.
#[derive(Debug)]
struct Pending {
    speech: Track,
    first: usize,
    keep: std::ops::Range<usize>,
}

/// Rows of global frames `start..start + rows`, flat (frames x `cols`).
#[derive(Debug, Default)]
struct Frames {
    start: usize,
    cols: usize,
    data: Vec<f64>,
    names: Vec<String>,
}

impl Frames {
    fn end(&self) -> usize {
        self.start + self.data.len() / self.cols.max(1)
    }

    /// Appends the rows `keep` of `t`, whose row 0 is global frame `first`; they must
    /// continue the frames held.
    fn append(&mut self, t: &Track, first: usize, keep: std::ops::Range<usize>) -> Result<()> {
        if self.cols == 0 {
            // The first rows.
            self.start = first + keep.start;
            self.cols = t.n_dims();
            self.names = t.names().to_vec();
        }
        if first + keep.start != self.end() || keep.end > t.n_frames() || t.n_dims() != self.cols {
            return Err(internal(format!(
                "frames {}..{} of {} do not continue {}..{}",
                first + keep.start,
                first + keep.end,
                t.n_frames(),
                self.start,
                self.end()
            )));
        }
        let d = t.data().slice(s![keep, ..]);
        self.data.extend(d.iter().copied());
        Ok(())
    }

    /// The global frames `range` as a track whose row 0 is frame `range.start`.
    fn track(&self, range: std::ops::Range<usize>) -> Result<Track> {
        if range.start < self.start || range.end > self.end() || range.is_empty() {
            return Err(internal(format!(
                "frames {}..{} asked of {}..{}",
                range.start,
                range.end,
                self.start,
                self.end()
            )));
        }
        let (a, b) = (range.start - self.start, range.end - self.start);
        let data = Array2::from_shape_vec(
            (b - a, self.cols),
            self.data[a * self.cols..b * self.cols].to_vec(),
        )
        .map_err(|e| internal(e.to_string()))?;
        Ok(Track::with_start(
            data,
            100.0,
            range.start as f64 / 100.0,
            self.names.clone(),
        )?)
    }

    /// Column `col` of the global frames `range`.
    fn column(&self, range: std::ops::Range<usize>, col: usize) -> Result<Vec<f64>> {
        if range.start < self.start || range.end > self.end() || col >= self.cols {
            return Err(internal(format!(
                "column {col} of frames {}..{} asked of {}..{}",
                range.start,
                range.end,
                self.start,
                self.end()
            )));
        }
        Ok(range
            .map(|t| self.data[(t - self.start) * self.cols + col])
            .collect())
    }

    /// Forgets the frames before global frame `frame`.
    fn drop_before(&mut self, frame: usize) {
        let n = frame.clamp(self.start, self.end()) - self.start;
        self.data.drain(..n * self.cols);
        self.start += n;
    }
}

fn internal(what: String) -> SystemError {
    SystemError::Input(format!("internal framing: {what}"))
}

/// The acoustic features (front-end) and the speech features (acoustic, with the inversion
/// net's EMA if the system uses it) computed so far, each computed once per frame: a chunk
/// computes only the frames past the previous chunk's, from the halo of the stage before.
#[derive(Debug, Default)]
struct Features {
    acoustic: Frames,
    speech: Frames,
}

/// What [`Features::advance`] reads: the bundle, the front-end, the sample buffer and the
/// halos.
struct FeatureInputs<'b> {
    bundle: &'b SystemBundle,
    frontend: &'b Frontend,
    samples: &'b [f64],
    samples_start: usize,
    /// Frames of the recording if the buffer ends where it does.
    total: Option<usize>,
    frontend_halo: usize,
    inversion_halo: usize,
}

impl Features {
    /// Computes the speech features up to global frame `target` (the acoustic ones as far as
    /// the inversion net needs past it).
    fn advance(&mut self, inp: &FeatureInputs<'_>, target: usize) -> Result<()> {
        let clamp = |f: usize| inp.total.map_or(f, |t| f.min(t));
        let target = clamp(target);
        let from = self.speech.end();
        if target <= from {
            return Ok(());
        }
        let inverting = inp.bundle.config().ema == EmaInput::Inversion;
        let ih = if inverting { inp.inversion_halo } else { 0 };
        // The front-end, for the frames not computed yet.
        let ac_target = clamp(target.saturating_add(ih));
        let ac_from = self.acoustic.end();
        if ac_target > ac_from {
            let first = ac_from.saturating_sub(inp.frontend_halo);
            let s0 = first * HOP;
            let buf_end = inp.samples_start + inp.samples.len();
            let s1 = if inp.total == Some(ac_target) {
                buf_end
            } else {
                (ac_target.saturating_add(inp.frontend_halo))
                    .saturating_mul(HOP)
                    .saturating_add(200)
                    .min(buf_end)
            };
            if s0 < inp.samples_start || s1 <= s0 {
                return Err(internal(format!(
                    "samples {s0}..{s1} asked of {}..{buf_end}",
                    inp.samples_start
                )));
            }
            let piece = &inp.samples[s0 - inp.samples_start..s1 - inp.samples_start];
            let feats = inp.frontend.extract(piece, RATE)?;
            let names = feats.names().to_vec();
            let t = Track::with_start(feats.into_data(), 100.0, first as f64 / 100.0, names)?;
            if t.n_frames() < ac_target - first {
                return Err(internal(format!(
                    "{} acoustic frames from frame {first}, {} needed",
                    t.n_frames(),
                    ac_target - first
                )));
            }
            self.acoustic
                .append(&t, first, ac_from - first..ac_target - first)?;
        }
        // The speech features of frames from..target.
        let lo = from.saturating_sub(ih).max(self.acoustic.start);
        let hi = ac_target;
        let acoustic = self.acoustic.track(lo..hi)?;
        let speech = inp.bundle.speech_features_from(&acoustic, lo)?;
        self.speech.append(&speech, lo, from - lo..target - lo)?;
        // The next call reads the acoustic frames from target - ih on.
        self.acoustic.drop_before(target.saturating_sub(ih));
        Ok(())
    }
}

/// The raw angles of the frames `p.keep` of a chunk (the peak memory of a chunk is this
/// forward pass: its inputs exist only in f32).
fn chunk_angles(bundle: &SystemBundle, model: &SpeakerModel, p: &Pending) -> Result<Vec<f64>> {
    let raw = model.predict_speech(bundle.pipeline(), &p.speech, p.first)?;
    if p.keep.end > raw.nrows() {
        return Err(internal(format!(
            "{} frames computed, {} needed",
            raw.nrows(),
            p.keep.end
        )));
    }
    Ok(raw.slice(s![p.keep.clone(), ..]).iter().copied().collect())
}

impl std::fmt::Debug for Synthesiser<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Synthesiser")
            .field("system", &self.bundle.system())
            .field("speaker", &self.speaker)
            .field("frames_done", &self.done)
            .finish()
    }
}

impl Synthesiser<'_> {
    /// Frames taken in so far: their speech features are computed, and the networks have run
    /// on all but the last chunk of them (which runs with the next chunk, or in
    /// [`Synthesiser::finish`]).
    pub fn frames_done(&self) -> usize {
        self.done
    }

    /// Frames of audio past a chunk's end that must have arrived before the chunk is
    /// computed: the halos of the front-end, the inversion net and the networks together.
    pub fn halo(&self) -> usize {
        self.halo
    }

    /// Feeds more samples (at the synthesiser's rate); computes every chunk they complete.
    ///
    /// # Errors
    /// Non-finite samples, or a failure of the front-end or the networks.
    pub fn push(&mut self, samples: &[f64]) -> Result<()> {
        if let Some(i) = samples.iter().position(|v| !v.is_finite()) {
            return Err(SystemError::Input(format!(
                "sample {i} of this piece is {}, not a finite number",
                samples[i]
            )));
        }
        if let Some((live, frames)) = &mut self.live {
            live.push(samples, frames)?;
            self.done = frames.len();
            return Ok(());
        }
        self.resampler.push(samples, &mut self.buf)?;
        // A frame t is complete when samples up to 160 t + 200 have arrived.
        let complete = (self.buf_start + self.buf.len()).saturating_sub(200) / HOP;
        let c = self.opts.chunk_frames;
        while c != usize::MAX && self.done.saturating_add(c).saturating_add(self.halo) <= complete {
            let end = self.done + c;
            self.compute(end, None)?;
        }
        Ok(())
    }

    /// Brings the speech features to `end` plus the networks' halo (the front-end and the
    /// inversion net computing only frames no earlier chunk computed) while the networks run
    /// on the previous chunk's: the two halves share the cores, so that the serial parts of
    /// one (stacking, normalising, the recurrent steps' tail) leave the other core to the
    /// other. `total`: the recording's frames, when the buffer ends where it does.
    fn compute(&mut self, end: usize, total: Option<usize>) -> Result<()> {
        let nh = self.net_halo;
        let target = end.saturating_add(nh);
        let inp = FeatureInputs {
            bundle: self.bundle,
            frontend: &self.frontend,
            samples: &self.buf,
            samples_start: self.buf_start,
            total,
            frontend_halo: self.frontend_halo,
            inversion_halo: self.inversion_halo,
        };
        let (bundle, model, features) = (self.bundle, self.model, &mut self.features);
        let prev = self.pending.take();
        let (angles, advanced) = rayon::join(
            || {
                prev.as_ref()
                    .map(|p| chunk_angles(bundle, model, p))
                    .transpose()
            },
            || features.advance(&inp, target),
        );
        if let Some(a) = angles? {
            self.raw.extend(a);
        }
        advanced?;
        let sp = &self.features.speech;
        let first = self.done.saturating_sub(nh).max(sp.start);
        let last = sp.end().min(target);
        self.pending = Some(Pending {
            speech: sp.track(first..last)?,
            first,
            keep: self.done - first..end - first,
        });
        if let Some((v, e)) = self.voice {
            self.voicing.extend(sp.column(self.done..end, v)?);
            self.energy.extend(sp.column(self.done..end, e)?);
        }
        self.done = end;
        // Keep the speech features the next chunk's networks read, and the samples of the
        // acoustic frames the front-end computes next (with its own halo).
        self.features.speech.drop_before(end.saturating_sub(nh));
        let keep_from = (self
            .features
            .acoustic
            .end()
            .saturating_sub(self.frontend_halo)
            * HOP)
            .clamp(self.buf_start, self.buf_start + self.buf.len());
        self.buf.drain(..keep_from - self.buf_start);
        self.buf_start = keep_from;
        Ok(())
    }

    /// Runs the networks on the chunk still waiting for them.
    fn flush(&mut self) -> Result<()> {
        if let Some(p) = self.pending.take() {
            let a = chunk_angles(self.bundle, self.model, &p)?;
            self.raw.extend(a);
        }
        Ok(())
    }

    /// Flushes the resampler, computes the remaining frames and post-processes the whole
    /// output: pitch, yaw and roll in degrees at 100 Hz.
    ///
    /// # Errors
    /// Audio too short for the front-end (25 ms) or the smoothing window, or a failure of
    /// the front-end, networks or post-processing.
    pub fn finish(mut self) -> Result<Track> {
        if let Some((mut live, mut frames)) = self.live.take() {
            live.finish(&mut frames)?;
            return crate::live::frames_track(&frames);
        }
        let mut tail = Vec::new();
        let resampler = std::mem::replace(&mut self.resampler, StreamResampler::new(RATE, RATE)?);
        resampler.finish(&mut tail)?;
        self.buf.extend(tail);
        let total_samples = self.buf_start + self.buf.len();
        if total_samples < hms_speech::FRAME_LEN {
            return Err(SystemError::Input(format!(
                "{total_samples} samples at 16 kHz ({:.1} ms) are too short: synthesis needs at least {} samples (25 ms)",
                total_samples as f64 / 16.0,
                hms_speech::FRAME_LEN
            )));
        }
        let frames = total_samples.div_ceil(HOP);
        if self.done < frames {
            self.compute(frames, Some(frames))?;
        }
        self.flush()?;
        let raw = Array2::from_shape_vec((frames, 3), std::mem::take(&mut self.raw))
            .map_err(|e| SystemError::Input(format!("internal: {e}")))?;
        let mut y = self.bundle.post_process(&raw, &self.speaker, &self.opts)?;
        if self.voice.is_some() {
            self.add_alive(&mut y)?;
        }
        Ok(Track::new(y, 100.0, vec!["pitch", "yaw", "roll"])?)
    }

    /// Makes the post-processed output `y` alive ([`crate::alive::AliveModel::apply`]).
    fn add_alive(&self, y: &mut Array2<f64>) -> Result<()> {
        let model = self.bundle.alive_model(&self.speaker)?;
        let n = y.nrows();
        if self.voicing.len() != n {
            return Err(internal(format!(
                "voicing of {} frames for {n} frames of motion",
                self.voicing.len()
            )));
        }
        let pause = pause_mask(&self.voicing, &self.energy);
        model.apply(y, &pause, self.opts.alive, self.opts.alive_seed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_smoothing_window_is_checked_against_the_smoothers_limit() {
        let with = |w| SynthOptions {
            smooth_window: Some(w),
            ..SynthOptions::default()
        };
        for ok in [0, 5, 11, 1001] {
            assert!(with(ok).check().is_ok(), "{ok}");
        }
        // 2999 used to pass this check and fail only in the smoother, after synthesis.
        for bad in [4, 12, 1003, 2999] {
            let e = with(bad).check().unwrap_err().to_string();
            assert!(e.contains("smooth_window") && e.contains("5..=1001"), "{e}");
        }
        let nan = SynthOptions {
            scale: f64::NAN,
            ..SynthOptions::default()
        };
        assert!(nan.check().unwrap_err().to_string().contains("scale"));
    }
}
