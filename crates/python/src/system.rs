//! Trained systems: `System.load` (a [`SystemBundle`] folder that `cargo xtask experiment`
//! writes), `System.synthesise` / `System.synthesise_file` (what `cargo xtask synth` computes)
//! and `System.write_bvh`.

use crate::arrays::{count, matrix, to_numpy2, vector};
use crate::compute;
use crate::errors::{data, message, raise, to_py, Kind, OrRaise};
use crate::speech::{channel, sample_rate};
use hms_speech::WavStream;
use hms_system::{limits, SynthOptions, SystemBundle};
use ndarray::Array2;
use numpy::PyArray2;
use pyo3::prelude::*;
use std::path::{Path, PathBuf};

/// A failure inside a computation: the context to prefix and the error.
type Failure = (String, Box<dyn std::error::Error + Send + Sync>);

/// The BLAS settings a synthesis changes, restored when it ends so that a call leaves the
/// process as it found it (other calls, e.g. `cca`, run with OpenBLAS's own threading).
struct BlasSettings {
    threads: usize,
    single: bool,
}

impl BlasSettings {
    /// Applies a `blas_threads` choice as `cargo xtask synth --blas-threads` does: `n >= 1`
    /// sets OpenBLAS to `n` threads per call and, for `n == 1`, lets hms-nets split large GEMMs
    /// over rayon's threads itself; 0 keeps OpenBLAS's own thread count. Returns the settings
    /// found, to restore.
    fn apply(n: usize) -> Self {
        let found = Self {
            threads: hms_blas::num_threads(),
            single: hms_nets::single_threaded_blas(),
        };
        if n != 0 {
            hms_blas::set_num_threads(n);
        }
        hms_nets::set_single_threaded_blas(n == 1);
        found
    }
}

impl Drop for BlasSettings {
    fn drop(&mut self) {
        hms_blas::set_num_threads(self.threads);
        hms_nets::set_single_threaded_blas(self.single);
    }
}

/// The synthesis options, checked against the limits of `cargo xtask synth`'s flags.
struct Options {
    synth: SynthOptions,
    rate_out: Option<f64>,
    blas_threads: usize,
}

/// The keyword options of `synthesise` and `synthesise_file`, as Python gave them.
struct Given {
    scale: f64,
    smooth: Option<i64>,
    rate_out: Option<f64>,
    chunk_seconds: f64,
    blstm_halo_seconds: f64,
    blas_threads: i64,
    alive: f64,
    seed: i64,
}

fn options(g: Given) -> PyResult<Options> {
    let refused = |e: limits::OutOfLimit| data(e.to_string());
    limits::SCALE.check_f64(g.scale).map_err(refused)?;
    limits::ALIVE.check_f64(g.alive).map_err(refused)?;
    let seed = u64::try_from(g.seed).map_err(|_| data(format!("seed: {} is negative", g.seed)))?;
    let smooth = g
        .smooth
        .map(|w| {
            limits::SMOOTH_WINDOW
                .check_count(count(w, "smooth")?)
                .map_err(refused)
        })
        .transpose()?;
    if let Some(r) = g.rate_out {
        limits::MOTION_RATE
            .check_f64(r)
            .map_err(|e| data(format!("rate_out: {e}")))?;
    }
    limits::CHUNK_SECONDS
        .check_f64(g.chunk_seconds)
        .map_err(refused)?;
    limits::BLSTM_HALO_SECONDS
        .check_f64(g.blstm_halo_seconds)
        .map_err(refused)?;
    let blas_threads = limits::BLAS_THREADS
        .check_count(count(g.blas_threads, "blas_threads")?)
        .map_err(refused)?;
    Ok(Options {
        synth: SynthOptions {
            chunk_frames: (g.chunk_seconds * 100.0) as usize,
            blstm_halo: (g.blstm_halo_seconds * 100.0).round() as usize,
            scale: g.scale,
            smooth_window: smooth,
            alive: g.alive,
            alive_seed: seed,
            ..SynthOptions::default()
        },
        rate_out: g.rate_out,
        blas_threads,
    })
}

/// A trained system: speech in, head motion (pitch, yaw, roll) out.
///
/// System.load(path, speaker=None) reads a bundle folder (e.g.
/// `target/hmsynth-results/dnn-quick/models/dnn`), validated on load; with `speaker` only
/// that speaker's network is read.
#[pyclass(frozen, module = "hmsynth", name = "System")]
struct System {
    bundle: SystemBundle,
    path: PathBuf,
}

impl System {
    /// The speaker to synthesise: `speaker`, or the bundle's pooled network (a `best`
    /// bundle's), or its only speaker.
    fn speaker(&self, speaker: Option<String>) -> PyResult<String> {
        match speaker {
            Some(s) => Ok(s),
            None => self
                .bundle
                .default_speaker()
                .map(str::to_string)
                .map_err(|e| {
                    data(format!(
                        "{}: {e}; choose one with speaker=",
                        self.path.display()
                    ))
                }),
        }
    }

    /// Synthesises from pieces that `next` fills (empty: the end), at `rate` Hz, then
    /// resamples to the output rate: the loop of `cargo xtask synth`.
    fn run(
        &self,
        rate: u32,
        speaker: &str,
        opts: &Options,
        mut next: impl FnMut(&mut Vec<f64>) -> Result<(), Failure>,
        source: &str,
    ) -> Result<Array2<f64>, Failure> {
        let model = self.path.display().to_string();
        let _blas = BlasSettings::apply(opts.blas_threads);
        let mut synth = self
            .bundle
            .synthesiser(rate, speaker, opts.synth)
            .map_err(|e| (model.clone(), e.into()))?;
        let mut block = Vec::new();
        loop {
            next(&mut block)?;
            if block.is_empty() {
                break;
            }
            synth
                .push(&block)
                .map_err(|e| (format!("synthesising from {source}"), e.into()))?;
        }
        let motion = synth
            .finish()
            .map_err(|e| (format!("synthesising from {source}"), e.into()))?;
        match opts.rate_out {
            Some(r) if r != 100.0 => hms_post::resample_motion(motion.view(), 100.0, r)
                .map_err(|e| (format!("rate_out {r}"), e.into())),
            _ => Ok(motion.into_data()),
        }
    }
}

#[pymethods]
impl System {
    /// System.load(path, speaker=None) -> System
    ///
    /// Reads and validates a system bundle folder; with `speaker`, only that speaker's
    /// network (the others are not read).
    #[staticmethod]
    #[pyo3(signature = (path, speaker=None))]
    fn load(py: Python<'_>, path: PathBuf, speaker: Option<String>) -> PyResult<Self> {
        let manifest = path.join(hms_system::format::MANIFEST);
        let bundle = compute(py, || match &speaker {
            Some(s) => SystemBundle::load_speaker(&path, s),
            None => SystemBundle::load(&path),
        })
        .or_raise(&path.display().to_string(), &[&manifest])?;
        Ok(Self { bundle, path })
    }

    /// The speakers whose head-motion style the system has (list of str).
    #[getter]
    fn speakers(&self) -> Vec<String> {
        self.bundle
            .speakers()
            .iter()
            .map(|s| s.to_string())
            .collect()
    }

    /// The system's name: "dnn", "dnn-bn", "dnn-blstm", "dnn-blstm-bn", or a causal one with
    /// its look-ahead ("causal-lstm-bn-100ms").
    #[getter]
    fn name(&self) -> String {
        self.bundle.system().name()
    }

    /// The bundle folder it was loaded from.
    #[getter]
    fn path(&self) -> PathBuf {
        self.path.clone()
    }

    /// The names of the speech-feature columns the system reads (28, or 52 with EMA).
    #[getter]
    fn speech_columns(&self) -> Vec<String> {
        self.bundle.speech_columns().to_vec()
    }

    fn __repr__(&self) -> String {
        format!(
            "System(name={:?}, speakers={:?}, path={:?})",
            self.name(),
            self.speakers(),
            self.path.display().to_string()
        )
    }

    /// synthesise(audio, rate, speaker=None, *, scale=1.0, smooth=None, rate_out=None,
    ///            chunk_seconds=50.0, blstm_halo_seconds=2.0, blas_threads=1, alive=0.0,
    ///            seed=0) -> ndarray (T, 3)
    ///
    /// Head motion for speech, as `cargo xtask synth` computes it: pitch, yaw, roll in
    /// degrees, float64, C-contiguous, T = ceil(n / 160) frames at 100 Hz for n samples at
    /// 16 kHz (after resampling), or resampled to `rate_out` frames per second.
    ///
    /// audio: 1-D float32 or float64 samples of one channel; rate: its sample rate (Hz);
    /// speaker: whose style (without it: the pooled network of a `best` bundle, else its only speaker); scale: amplitude around the
    /// mean (0..=100); smooth: Savitzky-Golay window in frames (odd 5..=1001, 0 = off, None =
    /// the bundle's); chunk_seconds / blstm_halo_seconds: streaming in bounded memory, as the
    /// CLI's flags; blas_threads: OpenBLAS threads per call during this synthesis (1, the
    /// CLI's default, lets the networks split large products over the cores themselves;
    /// 0 = OpenBLAS's own), restored afterwards; the setting is process-wide while the call
    /// runs, so concurrent syntheses should use one value; alive: the alive motion's
    /// multiplier (0..=10: 0 the deterministic output, 1 the original's amplitude, as
    /// `--alive`); seed: its seed (>= 0, as `--seed`).
    #[pyo3(signature = (audio, rate, speaker=None, *, scale=1.0, smooth=None, rate_out=None,
                        chunk_seconds=50.0, blstm_halo_seconds=2.0, blas_threads=1,
                        alive=0.0, seed=0))]
    fn synthesise<'py>(
        &self,
        py: Python<'py>,
        audio: &Bound<'py, PyAny>,
        rate: &Bound<'py, PyAny>,
        speaker: Option<String>,
        scale: f64,
        smooth: Option<i64>,
        rate_out: Option<f64>,
        chunk_seconds: f64,
        blstm_halo_seconds: f64,
        blas_threads: i64,
        alive: f64,
        seed: i64,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let samples = vector(audio, "audio")?;
        // The synthesiser checks each piece it is fed; the whole array is checked here so
        // that the message gives the sample's index in it.
        if let Some(i) = samples.iter().position(|x| !x.is_finite()) {
            return Err(data(format!(
                "audio: non-finite value {} at sample {i}",
                samples[i]
            )));
        }
        let rate = sample_rate(rate, "rate")?;
        let opts = options(Given {
            scale,
            smooth,
            rate_out,
            chunk_seconds,
            blstm_halo_seconds,
            blas_threads,
            alive,
            seed,
        })?;
        let speaker = self.speaker(speaker)?;
        let out = compute(py, move || {
            // Pieces of one second, as the CLI reads its WAV file.
            let mut pieces = samples.chunks(rate as usize);
            self.run(
                rate,
                &speaker,
                &opts,
                |block| {
                    block.clear();
                    block.extend_from_slice(pieces.next().unwrap_or(&[]));
                    Ok(())
                },
                "audio",
            )
        })
        .map_err(|(ctx, e)| to_py(&*e, &ctx, &[]))?;
        Ok(to_numpy2(py, out))
    }

    /// synthesise_file(wav, channel=0, speaker=None, **options) -> ndarray (T, 3)
    ///
    /// As `synthesise`, streaming `channel` of a WAV file in bounded memory: exactly what
    /// `cargo xtask synth --wav WAV --channel CHANNEL` writes. Takes the same keyword options.
    #[pyo3(signature = (wav, channel=0, speaker=None, *, scale=1.0, smooth=None,
                        rate_out=None, chunk_seconds=50.0, blstm_halo_seconds=2.0,
                        blas_threads=1, alive=0.0, seed=0))]
    fn synthesise_file<'py>(
        &self,
        py: Python<'py>,
        wav: PathBuf,
        channel: i64,
        speaker: Option<String>,
        scale: f64,
        smooth: Option<i64>,
        rate_out: Option<f64>,
        chunk_seconds: f64,
        blstm_halo_seconds: f64,
        blas_threads: i64,
        alive: f64,
        seed: i64,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let ch = self::channel(channel)?;
        let opts = options(Given {
            scale,
            smooth,
            rate_out,
            chunk_seconds,
            blstm_halo_seconds,
            blas_threads,
            alive,
            seed,
        })?;
        let speaker = self.speaker(speaker)?;
        let source = wav.display().to_string();
        let out = compute(py, || {
            let mut stream = WavStream::open(&wav, ch).map_err(|e| (String::new(), e.into()))?;
            let rate = stream.rate();
            self.run(
                rate,
                &speaker,
                &opts,
                |block| {
                    stream
                        .next_block(rate as usize, block)
                        .map_err(|e| (String::new(), e.into()))
                },
                &source,
            )
        })
        .map_err(|(ctx, e)| to_py(&*e, &ctx, &[wav.as_path()]))?;
        Ok(to_numpy2(py, out))
    }

    /// write_bvh(motion, path, rate=100.0)
    ///
    /// Writes pitch, yaw, roll (degrees, frames x 3, as `synthesise` returns them) at `rate`
    /// frames per second as a single-joint BVH ("Head", Y up, ZXY channels) for Blender and
    /// other animation tools, atomically (an earlier file stays whole on an error): the
    /// `.bvh` output of `cargo xtask synth`.
    #[pyo3(signature = (motion, path, rate=100.0))]
    fn write_bvh(
        &self,
        py: Python<'_>,
        motion: &Bound<'_, PyAny>,
        path: PathBuf,
        rate: f64,
    ) -> PyResult<()> {
        write_bvh_file(py, motion, &path, rate)
    }
}

/// The `.bvh` output of `cargo xtask synth` (its `write_bvh_file`).
fn write_bvh_file(
    py: Python<'_>,
    motion: &Bound<'_, PyAny>,
    path: &Path,
    rate: f64,
) -> PyResult<()> {
    let m = matrix(motion, "motion")?;
    if m.ncols() != 3 {
        return Err(data(format!(
            "motion: expected frames x 3 (pitch, yaw, roll in degrees), got {} x {}",
            m.nrows(),
            m.ncols()
        )));
    }
    limits::MOTION_RATE
        .check_f64(rate)
        .map_err(|e| data(e.to_string()))?;
    compute(py, || {
        let rots = hms_mocap::rotation::from_angle_rows_deg(m.view());
        hms_mocap::write_bvh(path, "Head", &rots, rate)
    })
    .map_err(|e| {
        let context = format!("writing {}", path.display());
        if path.is_dir() {
            // A folder where the file should go: the Rust message says so; an OSError.
            raise(Kind::File, format!("{context}: {}", message(&e)))
        } else {
            to_py(&e, &context, &[])
        }
    })
}

/// Adds this module's class.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<System>()?;
    Ok(())
}
