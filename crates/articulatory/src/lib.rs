//! Articulatory features for hmsynth: EMA tracks and acoustic-to-articulatory inversion.
//!
//! The paper's 52-column input (Haag & Shimodaira 2016, section 3.1) adds to the 28 acoustic
//! columns 12 articulatory coordinates (x, y of the upper lip, lower lip, jaw, tongue tip,
//! tongue body, tongue dorsum) and their deltas. New speech comes without articulography, so
//! the coordinates are estimated from the audio by acoustic-to-articulatory inversion, a
//! network trained on parallel audio + EMA recordings:
//!
//! - EMA data: EST track files, MNGU0's format ([`read_est`], [`write_est`], [`EstTrack`],
//!   re-exported from `hms-track`), and the 12 coordinates by channel name with short gaps
//!   filled and a band-limited resampling to 100 Hz ([`read_ema`], [`ema_from_est`],
//!   [`EmaConfig`], [`EmaReport`]; `hms-corpus` loads a manifest's EMA files with them).
//! - [`InversionConfig`]: the recipe (presets [`InversionConfig::paper`],
//!   [`InversionConfig::quick`], [`InversionConfig::tiny`]): a DNN on the acoustic frames
//!   stacked over +-c frames ([`hms_stack`]), a DNN-BLSTM over the whole recording, or both with
//!   the better kept by its RMSE on the validation recordings ([`NetChoice::Best`]).
//! - [`train_inversion`]: z-scored inputs, targets centred per coordinate over one common scale
//!   (so the loss is the squared error in mm and weights coordinates as the RMSE does), early
//!   stopping on validation recordings, a [`hms_nets::Monitor`] that hears losses in mm².
//! - [`InversionModel`]: apply to an acoustic track (12 columns named
//!   [`hms_speech::EMA_COLUMNS`], same grid), refuse features made with other front-end
//!   settings ([`InversionModel::apply_checked`]), the 52 columns ([`InversionModel::features`]),
//!   a versioned model file (magic, format version, front-end settings, context, normalisers,
//!   network) written atomically and validated on load.
//! - [`evaluate`] / [`score_tracks`]: RMSE in mm, overall and per coordinate, and Pearson
//!   correlation per coordinate, pooled over frames.
//!
//! # Measured (simulated corpus)
//! `cargo xtask train-inversion --out MODEL` on the default simulated corpus (seed 2016,
//! 3 speakers x 4 recordings x 4 minutes; 6 recordings train, 3 validate, 3 test) with
//! [`InversionConfig::paper`]: validation RMSE 1.984 mm for the DNN, 1.974 mm for the BLSTM
//! (kept); test RMSE 1.985 mm (the DNN alone, `--net dnn`: 1.993 mm), correlation 0.997-0.999 for the lip and jaw heights, 0.90 /
//! 0.80 / 0.64 / 0.45 for the tongue-tip height, tongue-body front-back and height and
//! tongue-dorsum height, about 0 for the other five coordinates. Those five (lip and jaw
//! front-back, tongue-tip and tongue-dorsum front-back) are random walks in the simulator
//! that do not reach the audio, and the tongue coordinates only partly do (`docs/CORPUS.md`),
//! so about 1.8 mm is the floor there; deep networks reach about 1 mm on real MNGU0 data
//! (Uria et al. 2012), which this repository does not have: the EST reader is checked
//! against speech_tools' `ch_track` on hand-written files instead.
//!
//! # References
//! - K. Richmond, *Estimating articulatory parameters from the acoustic speech signal*, PhD
//!   thesis, University of Edinburgh, 2002 (MLP inversion on context windows).
//! - K. Richmond, P. Hoole, S. King, *Announcing the electromagnetic articulography (day 1)
//!   subset of the mngu0 articulatory corpus*, Interspeech 2011 (the corpus, EST track files).
//! - B. Uria, S. Renals, K. Richmond, *A deep neural network for acoustic-articulatory speech
//!   inversion*, NIPS workshop on deep learning, 2011; B. Uria, I. Murray, S. Renals,
//!   K. Richmond, *Deep architectures for articulatory inversion*, Interspeech 2012 (deep
//!   feed-forward inversion near 1 mm RMSE on mngu0).
//! - P. Liu, Q. Yu, Z. Wu, S. Kang, H. Meng, L. Cai, *A deep recurrent approach for
//!   acoustic-to-articulatory inversion*, ICASSP 2015 (BLSTM inversion).
//! - Edinburgh Speech Tools, `speech_class/EST_TrackFile.cc` (the EST track format).
//!
//! # Example
//! ```
//! # use hms_blas as _;
//! use hms_articulatory::{
//!     acoustic_names, evaluate, train_inversion, InversionConfig, InversionModel, NetChoice,
//!     Silent,
//! };
//! use hms_speech::EMA_COLUMNS;
//! use hms_track::Track;
//! use ndarray::Array2;
//!
//! // Acoustic tracks with the front-end's 28 columns, and "articulators" that follow them.
//! let mut cfg = InversionConfig::tiny();
//! cfg.choice = NetChoice::Dnn;
//! let names = acoustic_names(&cfg.frontend)?;
//! let make = |phase: f64| -> Result<(Track, Track), hms_track::TrackError> {
//!     let x = Array2::from_shape_fn((600, 28), |(t, c)| {
//!         ((t as f64 * 0.05 * (1.0 + c as f64 / 10.0)) + phase).sin()
//!     });
//!     let y = Array2::from_shape_fn((600, 12), |(t, c)| 3.0 * x[[t, c]] + 2.0 * x[[t, c + 12]]);
//!     Ok((Track::new(x, 100.0, names.clone())?, Track::new(y, 100.0, EMA_COLUMNS.to_vec())?))
//! };
//! let (a1, e1) = make(0.0)?;
//! let (a2, e2) = make(1.3)?;
//! let (model, report) = train_inversion(&[(&a1, &e1)], &[(&a2, &e2)], &cfg, &mut Silent)?;
//! assert_eq!(report.chosen, hms_articulatory::NetKind::Dnn);
//!
//! let estimate = model.apply(&a2)?;
//! assert_eq!(estimate.names(), EMA_COLUMNS);
//! assert_eq!(estimate.n_frames(), a2.n_frames());
//! let scores = evaluate(&model, &[(&a2, &e2)])?;
//! assert!(scores.rmse < report.target_scale); // better than predicting the mean
//!
//! // A model file round trip.
//! let path = std::env::temp_dir().join("hms-articulatory-doc.hmsinv");
//! model.save(&path)?;
//! let back = InversionModel::load(&path)?;
//! assert_eq!(back.apply(&a2)?.data(), estimate.data());
//! # std::fs::remove_file(&path).ok();
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod config;
mod ema;
mod error;
mod eval;
mod model;
mod train;

pub use config::{BlstmSpec, DnnSpec, InversionConfig, NetChoice, NetKind};
pub use error::{InversionError, Result};
pub use eval::{evaluate, score_tracks, ChannelScore, InversionScores};
pub use model::{acoustic_names, InversionModel, FORMAT_VERSION, MAGIC};
pub use train::{train_inversion, CandidateReport, InversionReport, Silent};

// EMA data: the 12 coordinates on the 100 Hz grid, and EST track files (hms-track).
pub use ema::{
    check_ema_covers, ema_channel_map, ema_coordinate, ema_from_est, ema_from_samples, read_ema,
    resample_to_grid, EmaConfig, EmaError, EmaGap, EmaReport, EmaResult, EMA_COVERAGE_TOLERANCE_S,
    EMA_MAX_GAP_S,
};
pub use hms_track::{parse_est, read_est, write_est, ByteOrder, EstError, EstFormat, EstTrack};

#[cfg(test)]
use hms_blas as _;
#[cfg(test)]
use proptest as _;
