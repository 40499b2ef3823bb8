//! Scoring synthesised head motion as the paper does (global and local CCA, before and after
//! post-processing) plus the GENEA-style motion metrics, and the linear baselines that every
//! system is compared with.

use crate::error::{Result, SystemError};
#[cfg(feature = "train")]
use hms_cca::{
    derivative_magnitudes, frechet_distance, global_cca, hellinger_histograms, local_cca,
    motion_stats, LocalCcaConfig, MotionStats,
};
use hms_track::{Normaliser, Track};
use ndarray::{concatenate, s, Array2, ArrayView2, Axis};
use serde::{Deserialize, Serialize};

/// Local CCA windows kept per recording in the results (every `LOCAL_CCA_STRIDE`-th
/// window start, i.e. once a second at hop 1): enough to plot, small enough to store.
pub const LOCAL_CCA_STRIDE: usize = 100;
/// Bins of the velocity and acceleration histograms.
#[cfg(feature = "train")]
const HIST_BINS: usize = 100;
/// Window and hop (frames) of the Fréchet distance's window Gaussians.
#[cfg(feature = "train")]
const FRECHET_WINDOW: usize = 30;
#[cfg(feature = "train")]
const FRECHET_HOP: usize = 10;

/// Global and local CCA of original vs synthesised `[pitch, yaw, roll]`.
#[cfg(feature = "train")]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CcaScores {
    /// Mean of the canonical correlations (the paper's global CCA).
    pub global: f64,
    /// The first (largest) canonical correlation.
    pub global_first: f64,
    /// All canonical correlations.
    pub correlations: Vec<f64>,
    /// Local CCA (paper Eq. 2): mean over windows.
    pub local: f64,
    /// Windows scored.
    pub windows: usize,
    /// Windows in which a canonical variate was constant (scored 0).
    pub degenerate_windows: usize,
    /// Local CCA of every [`LOCAL_CCA_STRIDE`]-th window start (for plots).
    pub local_trace: Vec<f64>,
}

/// Scores `synth` against `orig` (frames x 3 each).
///
/// # Errors
/// Different lengths, too few frames, non-finite or constant columns.
#[cfg(feature = "train")]
pub fn cca_scores(
    orig: ArrayView2<'_, f64>,
    synth: ArrayView2<'_, f64>,
    local: &LocalCcaConfig,
) -> Result<CcaScores> {
    let g = global_cca(&orig, &synth)?;
    let l = local_cca(&orig, &synth, &g, local)?;
    let step = (LOCAL_CCA_STRIDE / local.hop()).max(1);
    Ok(CcaScores {
        global: g.mean(),
        global_first: g.first(),
        correlations: g.correlations.to_vec(),
        local: l.score,
        windows: l.n_windows(),
        degenerate_windows: l.degenerate_windows,
        local_trace: l.per_window.iter().step_by(step).copied().collect(),
    })
}

/// Motion metrics of synthesised motion against the original (GENEA-style).
#[cfg(feature = "train")]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MotionScores {
    /// Mean velocity, acceleration and jerk magnitudes of the synthesised motion (deg/s,
    /// deg/s^2, deg/s^3).
    pub stats: MotionStats,
    /// Hellinger distance of the velocity-magnitude histograms (0 = identical).
    pub hellinger_velocity: f64,
    /// Hellinger distance of the acceleration-magnitude histograms.
    pub hellinger_acceleration: f64,
    /// Fréchet distance between Gaussian fits of 0.3 s windows.
    pub frechet: f64,
}

/// Motion metrics of `synth` against `orig` (frames x 3, degrees, `rate` frames/s). The
/// histograms share bins up to the original's largest magnitude (larger values fall in the
/// last bin), so every system is binned alike for one recording.
///
/// # Errors
/// Too few frames or non-finite values.
#[cfg(feature = "train")]
pub fn motion_scores(
    orig: ArrayView2<'_, f64>,
    synth: ArrayView2<'_, f64>,
    rate: f64,
) -> Result<MotionScores> {
    let upper = |order| -> Result<Option<f64>> {
        let m = derivative_magnitudes(orig, rate, order)?;
        let top = m.iter().copied().fold(0.0, f64::max);
        Ok((top > 0.0).then_some(top))
    };
    Ok(MotionScores {
        stats: motion_stats(synth, rate)?,
        hellinger_velocity: hellinger_histograms(orig, synth, rate, 1, HIST_BINS, upper(1)?)?
            .hellinger,
        hellinger_acceleration: hellinger_histograms(orig, synth, rate, 2, HIST_BINS, upper(2)?)?
            .hellinger,
        frechet: frechet_distance(orig, synth, FRECHET_WINDOW, FRECHET_HOP)?,
    })
}

/// A linear map from speech features with context to head motion, fitted by ridge
/// regression on z-normalised features: the baselines of the experiment (frame-wise, and with
/// +-1 s of context as `corpus-stats` measures predictability), and the linear reference of the
/// training diagnostics.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearMap {
    offsets: Vec<i64>,
    norm: Normaliser,
    /// (features x offsets + 1) x targets, the last row the bias.
    w: Array2<f64>,
}

/// Ridge penalty per training frame on z-normalised features (tiny: it only keeps the
/// normal equations well conditioned), of the map under the speaker networks and of the
/// training diagnostics' reference.
pub(crate) const RIDGE: f64 = 1e-4;

#[cfg(feature = "train")]
/// The penalties the linear baselines choose from on each speaker's validation recordings
/// (the highest local CCA after post-processing wins): [`RIDGE`] (in effect least squares) up to 10, where
/// the +-1 s map's 1,093 coefficients per angle are strongly shrunk.
pub(crate) const RIDGE_GRID: [f64; 6] = [RIDGE, 1e-3, 1e-2, 1e-1, 1.0, 10.0];

impl LinearMap {
    /// Offsets `-reach, -reach + step, ..., reach` frames (`reach = 0`: frame-wise).
    fn offsets(reach: usize, step: usize) -> Vec<i64> {
        if reach == 0 {
            return vec![0];
        }
        let (r, st) = (reach as i64, step.max(1) as i64);
        (-r / st..=r / st).map(|k| k * st).collect()
    }

    fn design(&self, x: &Array2<f64>) -> Array2<f64> {
        let n = x.nrows();
        let mut cols = Vec::with_capacity(self.offsets.len() + 1);
        for &o in &self.offsets {
            let idx: Vec<usize> = (0..n)
                .map(|t| (t as i64 + o).clamp(0, n as i64 - 1) as usize)
                .collect();
            cols.push(x.select(Axis(0), &idx));
        }
        cols.push(Array2::ones((n, 1)));
        let views: Vec<_> = cols.iter().map(|c| c.view()).collect();
        // Every block has n rows: concatenation cannot fail.
        concatenate(Axis(1), &views).unwrap_or_else(|_| Array2::zeros((n, 1)))
    }

    /// Fits the map from speech features to pitch, yaw and roll (the first 3 columns of each
    /// head track), with offsets every `step` frames within `+-reach` frames.
    ///
    /// # Errors
    /// No training data, tracks of other columns, or a singular system.
    pub fn fit(train: &[(&Track, &Track)], reach: usize, step: usize) -> Result<Self> {
        let targets: Vec<(&Track, ArrayView2<'_, f64>)> = train
            .iter()
            .map(|(s, h)| (*s, h.data().slice(s![.., ..3])))
            .collect();
        Self::fit_targets(&targets, reach, step)
    }

    /// Fits the map from speech features to any target columns (frames x targets, as many
    /// frames as each speech track), with the conditioning penalty of 1e-4 per training frame.
    ///
    /// # Errors
    /// No training data, tracks of other columns or lengths, or a singular system.
    pub fn fit_targets(
        train: &[(&Track, ArrayView2<'_, f64>)],
        reach: usize,
        step: usize,
    ) -> Result<Self> {
        let mut maps = Self::fit_penalties(train, reach, step, &[RIDGE])?;
        maps.pop()
            .ok_or_else(|| SystemError::Input("linear map: no penalty".into()))
    }

    /// Maps fitted with each ridge penalty of `penalties` (per training frame, on the
    /// z-normalised features; the bias is not penalised), in that order: the normal equations
    /// are accumulated once and solved once per penalty.
    ///
    /// # Errors
    /// As [`LinearMap::fit_targets`], and a penalty that is negative or not finite.
    pub fn fit_penalties(
        train: &[(&Track, ArrayView2<'_, f64>)],
        reach: usize,
        step: usize,
        penalties: &[f64],
    ) -> Result<Vec<Self>> {
        if let Some(p) = penalties.iter().find(|p| !(p.is_finite() && **p >= 0.0)) {
            return Err(SystemError::Input(format!(
                "linear map: ridge penalty {p} must be finite and >= 0"
            )));
        }
        let speech: Vec<&Track> = train.iter().map(|(s, _)| *s).collect();
        if let Some(s) = speech.iter().find(|s| s.n_frames() == 0) {
            return Err(SystemError::Input(format!(
                "linear map: a training track without frames ({} columns)",
                s.n_dims()
            )));
        }
        let norm = Normaliser::fit(&speech)?;
        let d = train.first().map_or(0, |(_, y)| y.ncols());
        let map = LinearMap {
            offsets: Self::offsets(reach, step),
            norm,
            w: Array2::zeros((0, d)),
        };
        let k = speech[0].n_dims() * map.offsets.len() + 1;
        let mut xtx = Array2::<f64>::zeros((k, k));
        let mut xty = Array2::<f64>::zeros((k, d));
        let mut n = 0usize;
        for (sp, y) in train {
            if y.nrows() != sp.n_frames() || y.ncols() != d {
                return Err(SystemError::Input(format!(
                    "linear map: {} x {} targets for {} frames of speech, {d} target columns expected",
                    y.nrows(),
                    y.ncols(),
                    sp.n_frames()
                )));
            }
            let x = map.design(map.norm.apply(sp)?.data());
            xtx += &x.t().dot(&x);
            xty += &x.t().dot(y);
            n += x.nrows();
        }
        penalties
            .iter()
            .map(|&ridge| {
                let mut a = xtx.clone();
                for i in 0..k - 1 {
                    a[[i, i]] += ridge * n as f64;
                }
                let mut m = map.clone();
                m.w = solve_spd(&a, &xty)?;
                Ok(m)
            })
            .collect()
    }

    /// How far along the time axis the map's outputs respond to one input frame, in the
    /// terms of [`hms_nets::input_reach`] (a perturbation of one frame's z-scored features in
    /// a random +-1 direction; `probes` directions, seeded): the response `o` frames away is
    /// the direction times the coefficients of offset `o`, exactly, since the map is linear.
    /// At least one direction is drawn (`probes` 0 counts as 1).
    pub fn reach(&self, probes: usize, seed: u64) -> hms_nets::InputReach {
        use rand::{rngs::StdRng, Rng, SeedableRng};
        let features = self.w.nrows().saturating_sub(1) / self.offsets.len().max(1);
        let far = self
            .offsets
            .iter()
            .map(|o| o.unsigned_abs())
            .max()
            .unwrap_or(0) as usize;
        let mut acc = vec![0.0; far + 1];
        let mut rng = StdRng::seed_from_u64(seed);
        for _ in 0..probes.max(1) {
            let dir: Vec<f64> = (0..features)
                .map(|_| if rng.gen::<bool>() { 1.0 } else { -1.0 })
                .collect();
            for (k, o) in self.offsets.iter().enumerate() {
                let block = self.w.slice(s![k * features..(k + 1) * features, ..]);
                let r: f64 = block
                    .columns()
                    .into_iter()
                    .map(|c| c.iter().zip(&dir).map(|(w, d)| w * d).sum::<f64>().powi(2))
                    .sum::<f64>()
                    .sqrt();
                acc[o.unsigned_abs() as usize] += r;
            }
        }
        hms_nets::InputReach::from_response(&acc, probes.max(1))
    }

    /// Predictions (frames x targets) for speech features. Frames beyond either end of
    /// `speech` repeat its first or last frame (as in fitting), so a piece of a longer
    /// recording gives the whole recording's values at its frames at least
    /// [`LinearMap::reach_frames`] from its ends.
    ///
    /// # Errors
    /// Features with other columns.
    pub fn predict(&self, speech: &Track) -> Result<Array2<f64>> {
        let z = self.norm.apply(speech)?;
        let x = z.data();
        let (n, f, d) = (x.nrows(), x.ncols(), self.w.ncols());
        let k = self.offsets.len();
        // One product per offset, added shifted: the same sum as the design matrix's product
        // without holding that matrix (n x 1,093 for +-1 s of 52 columns).
        let bias = self.w.row(k * f);
        let mut out = Array2::<f64>::zeros((n, d));
        out.rows_mut().into_iter().for_each(|mut r| r.assign(&bias));
        if n == 0 {
            return Ok(out);
        }
        for (j, &o) in self.offsets.iter().enumerate() {
            let p = x.dot(&self.w.slice(s![j * f..(j + 1) * f, ..]));
            for t in 0..n {
                let src = (t as i64 + o).clamp(0, n as i64 - 1) as usize;
                let mut row = out.row_mut(t);
                row += &p.row(src);
            }
        }
        Ok(out)
    }

    /// The farthest offset in frames (100 for the +-1 s map, 0 for the frame-wise one).
    pub fn reach_frames(&self) -> usize {
        self.offsets
            .iter()
            .map(|o| o.unsigned_abs())
            .max()
            .unwrap_or(0) as usize
    }

    /// Coefficients (features x offsets + 1 bias row, times targets).
    pub fn coefficients(&self) -> usize {
        self.w.len()
    }

    /// Target columns it predicts.
    pub fn outputs(&self) -> usize {
        self.w.ncols()
    }

    /// The speech columns it reads.
    pub fn input_names(&self) -> &[String] {
        self.norm.names()
    }

    /// Encodes the map: 8 magic bytes, the format version (u32 little-endian), then the
    /// bincode (1.x) encoding of the offsets, the speech normaliser and the coefficients.
    ///
    /// # Errors
    /// An encoding failure.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let stored = StoredLinearMap {
            offsets: self.offsets.clone(),
            norm: self.norm.clone(),
            rows: self.w.nrows(),
            cols: self.w.ncols(),
            w: self.w.iter().copied().collect(),
        };
        let mut out = LINEAR_MAGIC.to_vec();
        out.extend_from_slice(&LINEAR_VERSION.to_le_bytes());
        out.extend(
            bincode::serialize(&stored)
                .map_err(|e| SystemError::Input(format!("encoding a linear map: {e}")))?,
        );
        Ok(out)
    }

    /// Decodes [`LinearMap::to_bytes`]; `path` names the file in errors.
    ///
    /// # Errors
    /// [`SystemError::Bundle`]: a short or foreign file, another version, a truncated or
    /// corrupt payload, or parts that do not fit (offsets not strictly increasing or beyond
    /// +-[`LINEAR_MAX_OFFSET`], coefficients not features x offsets + 1 rows, not finite).
    pub fn from_bytes(bytes: &[u8], path: &std::path::Path) -> Result<Self> {
        use bincode::Options;
        let err = |detail: String| SystemError::Bundle {
            path: path.to_path_buf(),
            detail,
        };
        if bytes.len() < 12 || bytes[..8] != LINEAR_MAGIC {
            return Err(err(format!(
                "not an hmsynth linear map file ({} bytes, starting {:02X?}; a linear map file starts {:02X?} and has at least 12)",
                bytes.len(),
                &bytes[..bytes.len().min(8)],
                LINEAR_MAGIC
            )));
        }
        let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
        if version != LINEAR_VERSION {
            return Err(err(format!(
                "linear map format version {version}; this build reads version {LINEAR_VERSION}"
            )));
        }
        // Trailing bytes are refused (bincode's default); serde caps what a length prefix
        // can make it reserve ahead, so a forged length fails as truncated.
        let s: StoredLinearMap = bincode::DefaultOptions::new()
            .with_fixint_encoding()
            .deserialize(&bytes[12..])
            .map_err(|e| {
                err(format!(
                    "truncated or corrupt linear map (or its normaliser): {e}"
                ))
            })?;
        if s.offsets.is_empty()
            || s.offsets.windows(2).any(|w| w[0] >= w[1])
            || s.offsets
                .iter()
                .any(|o| o.unsigned_abs() > LINEAR_MAX_OFFSET as u64)
        {
            return Err(err(format!(
                "field `offsets` {:?} must be strictly increasing, within +-{LINEAR_MAX_OFFSET}",
                s.offsets
            )));
        }
        let want = s
            .norm
            .names()
            .len()
            .checked_mul(s.offsets.len())
            .and_then(|r| r.checked_add(1));
        if want != Some(s.rows) || s.rows.checked_mul(s.cols) != Some(s.w.len()) || s.cols == 0 {
            return Err(err(format!(
                "coefficients of {} x {} ({} values) for {} speech columns at {} offsets (want {} rows)",
                s.rows,
                s.cols,
                s.w.len(),
                s.norm.names().len(),
                s.offsets.len(),
                want.map_or_else(|| "too many".to_string(), |r| r.to_string())
            )));
        }
        if let Some(i) = s.w.iter().position(|v| !v.is_finite()) {
            return Err(err(format!("coefficient {i} is {}, not finite", s.w[i])));
        }
        let w = Array2::from_shape_vec((s.rows, s.cols), s.w)
            .map_err(|e| err(format!("coefficients: {e}")))?;
        Ok(LinearMap {
            offsets: s.offsets,
            norm: s.norm,
            w,
        })
    }
}

/// Magic bytes of a [`LinearMap`] file.
pub const LINEAR_MAGIC: [u8; 8] = *b"HMSLINR\0";
/// The [`LinearMap`] file format version this build writes and reads.
pub const LINEAR_VERSION: u32 = 1;
/// The farthest offset a stored [`LinearMap`] may have (1 minute at 100 Hz).
pub const LINEAR_MAX_OFFSET: usize = 6_000;

#[derive(Serialize, Deserialize)]
struct StoredLinearMap {
    offsets: Vec<i64>,
    norm: Normaliser,
    rows: usize,
    cols: usize,
    w: Vec<f64>,
}

/// The means over speakers (or recordings) of the four scores of the paper's tables.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScoreSummary {
    /// Global CCA before post-processing.
    pub global_cca: f64,
    /// Local CCA before post-processing.
    pub local_cca: f64,
    /// Global CCA after post-processing.
    pub global_cca_post: f64,
    /// Local CCA after post-processing.
    pub local_cca_post: f64,
}

impl ScoreSummary {
    /// The four scores by name, in a fixed order.
    pub fn named(&self) -> [(&'static str, f64); 4] {
        [
            ("global_cca", self.global_cca),
            ("local_cca", self.local_cca),
            ("global_cca_post", self.global_cca_post),
            ("local_cca_post", self.local_cca_post),
        ]
    }

    /// The mean of several summaries.
    ///
    /// # Errors
    /// An empty list.
    pub fn mean(of: &[ScoreSummary]) -> Result<ScoreSummary> {
        if of.is_empty() {
            return Err(SystemError::Corpus("no scores to average".into()));
        }
        let n = of.len() as f64;
        let sum = |f: fn(&ScoreSummary) -> f64| of.iter().map(f).sum::<f64>() / n;
        Ok(ScoreSummary {
            global_cca: sum(|s| s.global_cca),
            local_cca: sum(|s| s.local_cca),
            global_cca_post: sum(|s| s.global_cca_post),
            local_cca_post: sum(|s| s.local_cca_post),
        })
    }
}

/// Solves `a x = b` for a symmetric positive definite `a` (k x k) and every column of `b`, by
/// Cholesky factorisation in Rust. LAPACK is not used here on purpose: OpenBLAS's threaded LU
/// (`dgetrf_parallel`) keeps per-thread job tables on the stack and overflows the 2 MiB stack of
/// a spawned thread (a segfault, seen in the test harness); a Cholesky of the ridge system
/// (k ~ 1,100) takes a fraction of a second.
fn solve_spd(a: &Array2<f64>, b: &Array2<f64>) -> Result<Array2<f64>> {
    let k = a.nrows();
    if a.ncols() != k || b.nrows() != k {
        return Err(SystemError::Input(format!(
            "linear map: normal equations of {} x {} with {} right-hand rows",
            a.nrows(),
            a.ncols(),
            b.nrows()
        )));
    }
    // Lower factor, row-major, so that every inner product runs over two contiguous rows.
    let mut l = vec![0.0f64; k * k];
    for j in 0..k {
        let (done, rest) = l.split_at_mut(j * k);
        let row_j = &mut rest[..k];
        for i in 0..j {
            let row_i = &done[i * k..i * k + i];
            let dot: f64 = row_i.iter().zip(&row_j[..i]).map(|(p, q)| p * q).sum();
            row_j[i] = (a[[j, i]] - dot) / done[i * k + i];
        }
        let diag = a[[j, j]] - row_j[..j].iter().map(|v| v * v).sum::<f64>();
        if !(diag.is_finite() && diag > 0.0) {
            return Err(SystemError::Input(format!(
                "linear map: the normal equations are not positive definite (pivot {j} of {k} is {diag})"
            )));
        }
        row_j[j] = diag.sqrt();
    }
    let mut x = b.to_owned();
    for mut col in x.columns_mut() {
        // L z = b, then L^T x = z.
        for i in 0..k {
            let row = &l[i * k..i * k + i];
            let dot: f64 = row.iter().zip(col.iter()).map(|(p, q)| p * q).sum();
            col[i] = (col[i] - dot) / l[i * k + i];
        }
        for i in (0..k).rev() {
            let mut v = col[i];
            for r in i + 1..k {
                v -= l[r * k + i] * col[r];
            }
            col[i] = v / l[i * k + i];
        }
    }
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_spd_systems_and_refuses_the_rest() {
        // a = m m^T + k I from a fixed, non-trivial m; b = a x0 for a known x0.
        let k = 37;
        let m = Array2::from_shape_fn((k, k), |(i, j)| ((i * 7 + j * 13) % 11) as f64 - 5.0);
        let a = m.dot(&m.t()) + Array2::<f64>::eye(k) * k as f64;
        let x0 = Array2::from_shape_fn((k, 3), |(i, j)| (i as f64 - 0.5 * j as f64).sin());
        let b = a.dot(&x0);
        let x = solve_spd(&a, &b).unwrap();
        let err = (&x - &x0).iter().fold(0.0f64, |e, v| e.max(v.abs()));
        assert!(err < 1e-10, "{err}");
        // Not positive definite: named, not a NaN result.
        let mut bad = a.clone();
        bad[[5, 5]] = -1.0;
        let e = solve_spd(&bad, &b).unwrap_err().to_string();
        assert!(
            e.contains("positive definite") && e.contains("pivot 5"),
            "{e}"
        );
        assert!(solve_spd(&a, &b.slice(s![..3, ..]).to_owned()).is_err());
    }

    #[test]
    fn a_ridge_map_of_a_delayed_copy_reaches_exactly_the_delay() {
        use rand::{rngs::StdRng, Rng, SeedableRng};
        let mut rng = StdRng::seed_from_u64(4);
        let x = Array2::from_shape_fn((3000, 3), |_| rng.gen_range(-1.0..1.0));
        // y[t] = x[t + 30]: the input 30 frames later (the last frames clamp, like the map).
        let y = Array2::from_shape_fn((3000, 3), |(t, j)| x[[(t + 30).min(2999), j]]);
        let speech = Track::new(x, 100.0, vec!["a", "b", "c"]).unwrap();
        let map = LinearMap::fit_targets(&[(&speech, y.view())], 50, 10).unwrap();
        let r = map.reach(8, 1);
        assert_eq!((r.half, r.most, r.probes), (30, 30, 8), "{:?}", r.profile);
        assert!(r.profile[30] > 0.99, "{:?}", r.profile);
        let frame = LinearMap::fit_targets(&[(&speech, y.view())], 0, 10).unwrap();
        assert_eq!((frame.reach(8, 1).half, frame.reach(8, 1).most), (0, 0));
    }

    #[test]
    fn penalties_shrink_the_map_and_the_smallest_is_the_plain_fit() {
        // y = x w + noise with few frames per coefficient: the least-squares fit follows the
        // noise; a ridge penalty shrinks the coefficients (their norm falls strictly with the
        // penalty) and, past some point, predicts held-out frames better (ridge regression,
        // Hoerl & Kennard 1970).
        use rand::{rngs::StdRng, Rng, SeedableRng};
        let mut rng = StdRng::seed_from_u64(9);
        let n = 400;
        let x = Array2::from_shape_fn((2 * n, 6), |_| rng.gen_range(-1.0..1.0));
        let y = Array2::from_shape_fn((2 * n, 1), |(t, _)| {
            0.3 * x[[t, 0]] - 0.2 * x[[t, 1]] + rng.gen_range(-2.0..2.0)
        });
        let train = Track::new(
            x.slice(s![..n, ..]).to_owned(),
            100.0,
            vec!["a", "b", "c", "d", "e", "f"],
        )
        .unwrap();
        let held = Track::new(
            x.slice(s![n.., ..]).to_owned(),
            100.0,
            vec!["a", "b", "c", "d", "e", "f"],
        )
        .unwrap();
        let pairs = [(&train, y.slice(s![..n, ..]))];
        let grid = RIDGE_GRID;
        let maps = LinearMap::fit_penalties(&pairs, 20, 5, &grid).unwrap();
        assert_eq!(maps.len(), grid.len());
        assert_eq!(maps[0], LinearMap::fit_targets(&pairs, 20, 5).unwrap());
        let norm = |m: &LinearMap| m.w.slice(s![..-1, ..]).iter().map(|w| w * w).sum::<f64>();
        for w in maps.windows(2) {
            assert!(
                norm(&w[1]) < norm(&w[0]),
                "{} !< {}",
                norm(&w[1]),
                norm(&w[0])
            );
        }
        let mse = |m: &LinearMap| {
            let p = m.predict(&held).unwrap();
            (&p - &y.slice(s![n.., ..]))
                .iter()
                .map(|e| e * e)
                .sum::<f64>()
                / n as f64
        };
        assert!(
            mse(&maps[4]) < mse(&maps[0]),
            "{} vs {}",
            mse(&maps[4]),
            mse(&maps[0])
        );
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            let e = LinearMap::fit_penalties(&pairs, 0, 1, &[bad]).unwrap_err();
            assert!(e.to_string().contains("ridge penalty"), "{e}");
        }
    }

    fn random_map(seed: u64) -> (LinearMap, Track) {
        use rand::{rngs::StdRng, Rng, SeedableRng};
        let mut rng = StdRng::seed_from_u64(seed);
        let x = Array2::from_shape_fn((700, 4), |_| rng.gen_range(-1.0..1.0));
        let y = Array2::from_shape_fn((700, 2), |_| rng.gen_range(-1.0..1.0));
        let speech = Track::new(x, 100.0, vec!["a", "b", "c", "d"]).unwrap();
        let map = LinearMap::fit_targets(&[(&speech, y.view())], 40, 10).unwrap();
        (map, speech)
    }

    #[test]
    fn predictions_are_the_design_matrix_product_and_pieces_agree_inside() {
        let (map, speech) = random_map(5);
        let want = map
            .design(map.norm.apply(&speech).unwrap().data())
            .dot(&map.w);
        let got = map.predict(&speech).unwrap();
        let err = (&got - &want).iter().fold(0.0f64, |e, v| e.max(v.abs()));
        assert!(err < 1e-12, "{err}");
        assert_eq!((map.reach_frames(), map.outputs()), (40, 2));
        assert_eq!(map.coefficients(), (4 * 9 + 1) * 2);
        // A piece of the recording gives the whole recording's values at least the reach
        // from its ends (streamed synthesis relies on it), and others near them.
        let piece = map
            .predict(&speech.slice_frames(200..500).unwrap())
            .unwrap();
        let inner = (&piece.slice(s![40..260, ..]) - &got.slice(s![240..460, ..]))
            .iter()
            .fold(0.0f64, |e, v| e.max(v.abs()));
        assert!(inner < 1e-12, "{inner}");
        let edge = (&piece.slice(s![..5, ..]) - &got.slice(s![200..205, ..]))
            .iter()
            .fold(0.0f64, |e, v| e.max(v.abs()));
        assert!(edge > 1e-6, "the clamped edge should differ: {edge}");
    }

    #[test]
    fn linear_map_files_round_trip_and_refuse_damage() {
        let (map, _) = random_map(6);
        let bytes = map.to_bytes().unwrap();
        let p = std::path::Path::new("/some/linear-spk1.hmslin");
        assert_eq!(LinearMap::from_bytes(&bytes, p).unwrap(), map);
        let fails = |b: &[u8]| LinearMap::from_bytes(b, p).unwrap_err().to_string();
        // Truncated, foreign, another version: named with the file.
        for e in [
            fails(&bytes[..bytes.len() - 3]),
            fails(&bytes[..10]),
            fails(b"HMSNET\0\0 and then some"),
        ] {
            assert!(e.starts_with("/some/linear-spk1.hmslin: "), "{e}");
        }
        assert!(fails(&bytes[..bytes.len() - 3]).contains("truncated"));
        let e = fails(b"HMSNET\0\0 and then some");
        assert!(
            e.contains("starting [48, 4D, 53, 4E, 45, 54, 00, 00]"),
            "the file's own first bytes: {e}"
        );
        let mut trailing = bytes.clone();
        trailing.push(0);
        assert!(fails(&trailing).contains("corrupt"), "{}", fails(&trailing));
        let mut v2 = bytes.clone();
        v2[8] = 2;
        assert!(fails(&v2).contains("version 2"), "{}", fails(&v2));
        // Parts that do not fit: coefficients of the wrong count, offsets out of order, a
        // coefficient that is not finite.
        let stored = |f: &dyn Fn(&mut StoredLinearMap)| {
            let mut s = StoredLinearMap {
                offsets: map.offsets.clone(),
                norm: map.norm.clone(),
                rows: map.w.nrows(),
                cols: map.w.ncols(),
                w: map.w.iter().copied().collect(),
            };
            f(&mut s);
            let mut out = LINEAR_MAGIC.to_vec();
            out.extend_from_slice(&LINEAR_VERSION.to_le_bytes());
            out.extend(bincode::serialize(&s).unwrap());
            fails(&out)
        };
        let e = stored(&|s| {
            s.rows -= 1;
            s.w.truncate(s.rows * s.cols);
        });
        assert!(e.contains("want 37 rows"), "{e}");
        let e = stored(&|s| s.offsets.swap(0, 1));
        assert!(e.contains("field `offsets`"), "{e}");
        let e = stored(&|s| s.offsets[0] = -7000);
        assert!(e.contains("field `offsets`"), "{e}");
        let e = stored(&|s| {
            s.cols = 0;
            s.w.clear();
        });
        assert!(e.contains("coefficients of 37 x 0"), "{e}");
        let e = stored(&|s| s.w[3] = f64::NAN);
        assert!(e.contains("coefficient 3 is NaN"), "{e}");
    }
}
