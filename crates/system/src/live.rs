//! Live synthesis with a causal system: audio pushed in pieces of any size, each head-motion
//! frame handed out as soon as the audio it depends on has arrived, in bounded memory and
//! without allocating per frame once running.
//!
//! The stages run frame by frame, each from the one before it: the streaming front-end
//! ([`hms_speech::FrontendStream`]: a speech-feature frame is final 72.5 ms of audio after its
//! centre), the delay of the causal inputs ([`crate::causal`]: the inputs at frame `t` are
//! the paper pipeline's at `t - d`, the features before the first frame being the first
//! frame's), the bottleneck net up to its tap, the stacking, the speaker network (a
//! unidirectional LSTM keeps its state from frame to frame), the causal post-processing and,
//! when asked, alive motion ([`crate::alive::LiveAlive`], from the frame's own voicing and
//! energy).
//! A frame exists once its centre's audio sample has arrived, so with a look-ahead below the
//! front-end's it is handed out then.
//!
//! The same arithmetic runs for a whole recording ([`crate::Synthesiser`] of a causal bundle
//! runs this synthesiser), so live and offline motion are the same bits
//! whatever the pieces. Training and scoring run the networks on whole recordings as
//! matrices ([`crate::InputPipeline`], [`crate::SpeakerModel::predict`]); their products sum
//! in another order than one frame's, which moves the angles by float32 rounding only (the
//! crate's tests bound it).

use crate::alive::{voice_columns, LiveAlive};
use crate::bundle::SystemBundle;
use crate::causal::CausalPost;
use crate::error::{Result, SystemError};
use crate::options::SynthOptions;
use crate::pipeline::{Bottleneck, SpeakerModel};
use hms_nets::Stepper;
use hms_speech::{FrontendStream, HOP, RATE};
use hms_track::Track;
use ndarray::Array2;

/// One synthesised frame: its index on the 100 Hz grid (frame `t` is centred at `t * 10 ms`)
/// and pitch, yaw, roll in degrees, post-processed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveFrame {
    /// Frame index.
    pub frame: usize,
    /// Pitch, yaw, roll (degrees).
    pub angles: [f64; 3],
}

/// The last rows of a stream of fixed-width rows, by absolute index, with the first row kept
/// for the edge replication before it.
#[derive(Debug, Clone)]
struct Ring {
    width: usize,
    cap: usize,
    data: Vec<f64>,
    first: Vec<f64>,
    /// Rows pushed so far.
    len: usize,
}

impl Ring {
    fn new(width: usize, cap: usize) -> Self {
        let cap = cap.max(1);
        Ring {
            width,
            cap,
            data: vec![0.0; width * cap],
            first: vec![0.0; width],
            len: 0,
        }
    }

    fn push(&mut self, row: &[f64]) {
        let k = self.len % self.cap;
        self.data[k * self.width..(k + 1) * self.width].copy_from_slice(&row[..self.width]);
        if self.len == 0 {
            self.first.copy_from_slice(&row[..self.width]);
        }
        self.len += 1;
    }

    /// Row `i`, clamped to the rows pushed (before the first: the first; past the last: the
    /// last). The ring holds the row: callers never look back further than its capacity.
    fn get(&self, i: i64) -> &[f64] {
        if i <= 0 || self.len <= 1 {
            return &self.first;
        }
        let i = usize::try_from(i).unwrap_or(0).min(self.len - 1);
        let k = i % self.cap;
        &self.data[k * self.width..(k + 1) * self.width]
    }
}

/// Live synthesis of one speaker's head motion (see the module docs), from
/// [`SystemBundle::live`].
pub struct LiveSynthesiser<'a> {
    model: &'a SpeakerModel,
    bottleneck: Option<&'a Bottleneck>,
    frontend: FrontendStream,
    /// Input frames read late (the causal delay).
    delay: usize,
    /// Speech context of a `dnn` input (0 otherwise).
    speech_context: usize,
    /// Frames the speaker network's inputs reach past their row in its own input stream
    /// (`dnn`'s context in the speech rows, or the bottleneck stacking's in the bottleneck
    /// rows).
    input_reach: usize,
    /// Frames of speech features the inputs at a row reach past it in all
    /// ([`crate::InputPipeline::reach`]).
    reach: usize,
    /// The delayed speech rows (`P` in [`crate::causal`]).
    speech: Ring,
    /// Bottleneck features of the delayed rows.
    bn: Ring,
    bn_stepper: Option<Stepper<f32>>,
    net: Stepper<f32>,
    post: CausalPost,
    /// Alive motion, with the voicing and energy columns of the speech features.
    alive: Option<(LiveAlive<'a>, usize, usize)>,
    // Scratch, sized once.
    feat: Vec<f64>,
    bn_in: Vec<f32>,
    bn_out: Vec<f32>,
    bn_row: Vec<f64>,
    inputs: Vec<f64>,
    x: Vec<f32>,
    y: Vec<f32>,
    /// Speech-feature frames final so far.
    speech_frames: usize,
    /// Bottleneck rows and speaker-network rows computed so far.
    bn_done: usize,
    net_done: usize,
    /// Frames handed out so far.
    emitted: usize,
    /// Post-processed frames computed but not yet handed out (their centre's audio has not
    /// arrived: a look-ahead below the front-end's).
    ready: std::collections::VecDeque<LiveFrame>,
    /// Input samples received so far.
    samples: u64,
    rate: u32,
    finished: bool,
}

impl std::fmt::Debug for LiveSynthesiser<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveSynthesiser")
            .field("delay", &self.delay)
            .field("emitted", &self.emitted)
            .finish()
    }
}

impl SystemBundle {
    /// A live synthesiser for audio at `rate` Hz spoken by `speaker`, with the amplitude
    /// `scale`, post-processing overrides and alive motion of `opts` (its chunking does not
    /// apply). Alive motion takes the causal high band and pauses of
    /// [`crate::alive::LiveAlive`].
    ///
    /// # Errors
    /// A bundle that is not causal (naming its system), an unknown speaker, a bad rate or
    /// option.
    pub fn live(
        &self,
        rate: u32,
        speaker: &str,
        opts: &SynthOptions,
    ) -> Result<LiveSynthesiser<'_>> {
        let system = self.system();
        if !system.is_causal() {
            return Err(SystemError::Input(format!(
                "{system} is not causal: it reads the whole utterance, so it cannot animate live; train a causal system (causal-dnn, causal-dnn-bn, causal-lstm-bn: `cargo xtask experiment causal`)"
            )));
        }
        opts.check()?;
        if !(4_000..=768_000).contains(&rate) {
            return Err(SystemError::Input(format!(
                "sample rate {rate} Hz is outside 4000..=768000 Hz"
            )));
        }
        let model = self.speaker(speaker)?;
        // Alive motion needs the speaker's alive model and the voicing and energy columns.
        let alive = if opts.alive > 0.0 {
            let (v, e) = voice_columns(self.speech_columns())?;
            let m = self.alive_model(speaker)?;
            Some((LiveAlive::new(m, opts.alive, opts.alive_seed), v, e))
        } else {
            None
        };
        let mut post = *self.post();
        if let Some(w) = opts.smooth_window {
            post.smooth_window = w;
        }
        if let Some(r) = opts.rescale {
            post.rescale = r;
        }
        let frontend =
            FrontendStream::new(&hms_speech::Frontend::new(self.config().frontend)?, rate)?;
        let pipeline = self.pipeline();
        let bottleneck = pipeline.bottleneck();
        let speech_cols = self.speech_columns().len();
        let (speech_context, input_reach) = match bottleneck {
            Some(b) => (0, b.reach()),
            None if system.stacks_speech() => (pipeline.context(), pipeline.context()),
            None => (0, 0),
        };
        let bn_context = bottleneck.map_or(0, |b| b.context);
        let units = bottleneck.map_or(0, Bottleneck::units);
        let width = pipeline.width(speech_cols);
        let outputs = model.net.config().output();
        let bn_stepper = bottleneck.map(|b| b.net.stepper()).transpose()?;
        Ok(LiveSynthesiser {
            model,
            bottleneck,
            frontend,
            delay: pipeline.delay(),
            speech_context,
            input_reach,
            reach: pipeline.reach(),
            // Rows looked back at: the bottleneck net's context (or `dnn`'s), the stacking's
            // reach, and the rows between the newest and the one being computed.
            speech: Ring::new(
                speech_cols,
                2 * (bn_context + input_reach + speech_context) + 4,
            ),
            bn: Ring::new(units.max(1), 2 * input_reach + 4),
            bn_stepper,
            net: model.net.stepper()?,
            post: CausalPost::new(&post, model.causal.as_ref(), opts.scale)?,
            alive,
            feat: vec![0.0; speech_cols],
            bn_in: vec![0.0; bottleneck.map_or(0, |b| b.net.config().input())],
            bn_out: vec![0.0; units],
            bn_row: vec![0.0; units.max(1)],
            inputs: vec![0.0; width],
            x: vec![0.0; width],
            y: vec![0.0; outputs],
            speech_frames: 0,
            bn_done: 0,
            net_done: 0,
            emitted: 0,
            ready: std::collections::VecDeque::with_capacity(input_reach + bn_context + 64),
            samples: 0,
            rate,
            finished: false,
        })
    }
}

impl LiveSynthesiser<'_> {
    /// Audio past a frame's centre (in samples at the input rate) that must have arrived for
    /// the frame to be handed out: the look-ahead the delayed inputs read (the front-end's,
    /// its resampler included, plus the frames the inputs reach past the frame), and at least
    /// the frame's centre itself.
    pub fn lookahead_samples(&self) -> usize {
        let frames = self.reach as i64 - self.delay as i64;
        let per_frame = f64::from(self.rate) / 100.0;
        let s = self.frontend.lookahead_samples() as f64 + frames as f64 * per_frame;
        s.ceil().max(1.0) as usize
    }

    /// The input sample rate.
    pub fn rate(&self) -> u32 {
        self.rate
    }

    /// Frames handed out so far.
    pub fn frames_emitted(&self) -> usize {
        self.emitted
    }

    /// Feeds mono samples at the input rate; appends every frame that became final to `out`
    /// (which the caller clears and reuses: nothing is allocated per call once running).
    ///
    /// # Errors
    /// Non-finite samples (named by their index in the stream), pushing after
    /// [`LiveSynthesiser::finish`], or a failing network.
    pub fn push(&mut self, samples: &[f64], out: &mut Vec<LiveFrame>) -> Result<()> {
        if self.finished {
            return Err(SystemError::Input(
                "audio pushed after the end of the stream".into(),
            ));
        }
        self.frontend.push(samples)?;
        self.samples = self.frontend.samples_pushed() as u64;
        self.drain(out)
    }

    /// The end of the audio: appends the remaining frames (the last ones computed with the
    /// edge rules of a whole recording).
    ///
    /// # Errors
    /// Audio shorter than one analysis frame, or a failing network.
    pub fn finish(&mut self, out: &mut Vec<LiveFrame>) -> Result<()> {
        if self.finished {
            return Ok(());
        }
        self.frontend.finish()?;
        self.finished = true;
        self.drain(out)
    }

    /// Frames that exist: one per 10 ms of audio whose centre has arrived (`ceil(n / 160)`
    /// for `n` samples at 16 kHz, as the offline front-end frames them; scaled from the input
    /// rate, which only decides when a frame is handed out, never its values).
    fn frames_existing(&self) -> usize {
        let n16 = self.samples.saturating_mul(u64::from(RATE)) / u64::from(self.rate.max(1));
        usize::try_from(n16.div_ceil(HOP as u64)).unwrap_or(usize::MAX)
    }

    /// Moves every final stage row on and hands out the frames that exist.
    fn drain(&mut self, out: &mut Vec<LiveFrame>) -> Result<()> {
        while self.frontend.pop(&mut self.feat)?.is_some() {
            // The delayed rows before the first frame are the first frame.
            let copies = if self.speech_frames == 0 {
                self.delay + 1
            } else {
                1
            };
            for _ in 0..copies {
                self.speech.push(&self.feat);
                self.advance()?;
            }
            self.speech_frames += 1;
            self.release(out);
        }
        if self.finished {
            self.advance()?;
        }
        self.release(out);
        Ok(())
    }

    /// Computes the bottleneck and network rows whose inputs are final.
    fn advance(&mut self) -> Result<()> {
        let rows = self.speech.len;
        if let Some(b) = self.bottleneck {
            let c = b.context;
            while self.bn_done < rows && (self.finished || self.bn_done + c < rows) {
                self.bottleneck_row(b)?;
            }
        }
        // A frame the stream has is one of the recording's frames; the delayed rows past the
        // recording's last frame are not.
        let frames = if self.finished {
            self.speech_frames
        } else {
            usize::MAX
        };
        let avail = if self.bottleneck.is_some() {
            self.bn_done
        } else {
            rows
        };
        while self.net_done < frames.min(avail)
            && (self.finished || self.net_done + self.input_reach < avail)
        {
            self.network_row()?;
        }
        Ok(())
    }

    /// The bottleneck features of the next delayed row.
    fn bottleneck_row(&mut self, b: &Bottleneck) -> Result<()> {
        let i = self.bn_done as i64;
        let c = b.context as i64;
        let w = self.feat.len();
        for (k, off) in (-c..=c).enumerate() {
            let row = self.speech.get(i + off);
            b.input_norm
                .apply_row_f32(row, &mut self.bn_in[k * w..(k + 1) * w])?;
        }
        let stepper = self
            .bn_stepper
            .as_mut()
            .ok_or_else(|| SystemError::Input("bottleneck stepper missing".into()))?;
        stepper.step_to(&b.net, &self.bn_in, &mut self.bn_out, b.tap)?;
        for (o, &v) in self.bn_row.iter_mut().zip(&self.bn_out) {
            *o = f64::from(v);
        }
        self.bn.push(&self.bn_row);
        self.bn_done += 1;
        Ok(())
    }

    /// The speaker network's next row, post-processed into the queue of frames.
    fn network_row(&mut self) -> Result<()> {
        let i = self.net_done as i64;
        let w = self.feat.len();
        match self.bottleneck {
            Some(b) => {
                // The speech row, then the bottleneck rows stacked offset-major.
                self.inputs[..w].copy_from_slice(self.speech.get(i));
                let u = b.units();
                let step = b.stack_step as i64;
                let st = b.stack as i64;
                for (k, off) in (-st..=st).enumerate() {
                    let row = self.bn.get(i + off * step);
                    self.inputs[w + k * u..w + (k + 1) * u].copy_from_slice(&row[..u]);
                }
            }
            None if self.speech_context > 0 => {
                let c = self.speech_context as i64;
                for (k, off) in (-c..=c).enumerate() {
                    self.inputs[k * w..(k + 1) * w].copy_from_slice(self.speech.get(i + off));
                }
            }
            None => self.inputs[..w].copy_from_slice(self.speech.get(i)),
        }
        self.model
            .input_norm
            .apply_row_f32(&self.inputs, &mut self.x)?;
        self.net.step(&self.model.net, &self.x, &mut self.y)?;
        let mut a = [0.0f64; 3];
        self.model.output_norm.invert_row_f32(&self.y, &mut a)?;
        self.post.step(&mut a);
        if let Some((alive, v, e)) = &mut self.alive {
            // The features of frame `i` itself: the delayed rows before the first frame are
            // the first frame's copies.
            let row = self.speech.get(i + self.delay as i64);
            alive.step(row[*v], row[*e], &mut a)?;
        }
        self.ready.push_back(LiveFrame {
            frame: self.net_done,
            angles: a,
        });
        self.net_done += 1;
        Ok(())
    }

    /// Hands out the computed frames whose centre's audio has arrived.
    fn release(&mut self, out: &mut Vec<LiveFrame>) {
        let exist = if self.finished {
            self.speech_frames
        } else {
            self.frames_existing()
        };
        while let Some(f) = self.ready.front() {
            if f.frame >= exist {
                if self.finished {
                    // Rows computed past the recording's last frame: not frames of it.
                    self.ready.clear();
                }
                break;
            }
            if let Some(f) = self.ready.pop_front() {
                self.emitted += 1;
                out.push(f);
            }
        }
    }
}

/// The frames of a whole recording as a track (pitch, yaw, roll at 100 Hz).
pub(crate) fn frames_track(frames: &[LiveFrame]) -> Result<Track> {
    let mut y = Array2::<f64>::zeros((frames.len(), 3));
    for (mut r, f) in y.rows_mut().into_iter().zip(frames) {
        r[0] = f.angles[0];
        r[1] = f.angles[1];
        r[2] = f.angles[2];
    }
    Ok(Track::new(y, 100.0, vec!["pitch", "yaw", "roll"])?)
}
