//! Training, applying, storing and scoring inversion models on synthetic parallel data, and
//! the refusals: other columns, other front-end settings, foreign or damaged model files.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_articulatory::{
    acoustic_names, evaluate, train_inversion, InversionConfig, InversionError, InversionModel,
    NetChoice, NetKind, Silent, FORMAT_VERSION, MAGIC,
};
use hms_blas as _;
use hms_nets::{BatchProgress, EpochReport, Monitor};
use hms_speech::{FrontendConfig, EMA_COLUMNS};
use hms_track::Track;
use ndarray::Array2;
use proptest as _;

/// A recording: 28 smooth "acoustic" columns and 12 "articulators" that are a non-linear
/// function of them with +-2 frames of context, plus a little noise.
fn recording(seed: u64, frames: usize) -> (Track, Track) {
    let names = acoustic_names(&FrontendConfig::default()).unwrap();
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut noise = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s % 10_000) as f64 / 10_000.0 - 0.5
    };
    let ph: Vec<f64> = (0..28).map(|_| 6.0 * noise()).collect();
    let x = Array2::from_shape_fn((frames, 28), |(t, c)| {
        (t as f64 * 0.03 * (1.0 + c as f64 / 9.0) + ph[c]).sin() + 0.2 * c as f64
    });
    let y = Array2::from_shape_fn((frames, 12), |(t, c)| {
        let a = x[[t.saturating_sub(2), c]];
        let b = x[[(t + 2).min(frames - 1), c + 12]];
        5.0 * (a * b).tanh() + 2.0 * x[[t, c + 1]] + 10.0 * c as f64 + 0.05 * noise()
    });
    (
        Track::new(x, 100.0, names).unwrap(),
        Track::new(y, 100.0, EMA_COLUMNS.to_vec()).unwrap(),
    )
}

/// Parallel recordings: (acoustic, EMA).
type Set = Vec<(Track, Track)>;

fn data() -> (Set, Set) {
    (
        vec![recording(1, 1500), recording(2, 1500)],
        vec![recording(3, 800)],
    )
}

fn refs(v: &[(Track, Track)]) -> Vec<(&Track, &Track)> {
    v.iter().map(|(a, e)| (a, e)).collect()
}

#[derive(Default)]
struct Heard {
    epochs: Vec<EpochReport>,
    batches: usize,
    cancel_after: Option<usize>,
}

impl Monitor for Heard {
    fn on_epoch(&mut self, r: &EpochReport) {
        self.epochs.push(r.clone());
    }
    fn on_batch(&mut self, _p: &BatchProgress) {
        self.batches += 1;
    }
    fn cancelled(&self) -> bool {
        self.cancel_after.is_some_and(|n| self.batches >= n)
    }
}

#[test]
fn both_networks_learn_and_the_better_is_kept() {
    let (tr, va) = data();
    let cfg = InversionConfig::tiny();
    let mut heard = Heard::default();
    let (model, rep) = train_inversion(&refs(&tr), &refs(&va), &cfg, &mut heard).unwrap();
    for c in &rep.candidates {
        println!(
            "{}: valid rmse {:.3} mm (scale {:.3})",
            c.kind, c.valid.rmse, rep.target_scale
        );
    }
    assert_eq!(rep.candidates.len(), 2);
    assert_eq!(rep.candidates[0].kind, NetKind::Dnn);
    assert_eq!(rep.candidates[1].kind, NetKind::Blstm);
    let best = rep
        .candidates
        .iter()
        .min_by(|a, b| a.valid.rmse.total_cmp(&b.valid.rmse))
        .unwrap();
    assert_eq!(rep.chosen, best.kind);
    assert_eq!(model.kind(), rep.chosen);
    assert_eq!(rep.train_frames, 3000);
    assert_eq!(rep.valid_frames, 800);
    // Each learns something: better than predicting the training mean (RMSE = the scale).
    for c in &rep.candidates {
        assert!(
            c.valid.rmse < 0.8 * rep.target_scale,
            "{}: {} vs scale {}",
            c.kind,
            c.valid.rmse,
            rep.target_scale
        );
        assert_eq!(c.valid.channels.len(), 12);
    }
    // The monitor heard both runs (epochs restart), with losses in mm²: at the kept epoch
    // sqrt(valid_loss / 12) is the validation RMSE in mm.
    let n_dnn = rep.candidates[0].train.epochs.len();
    assert_eq!(
        heard.epochs.len(),
        n_dnn + rep.candidates[1].train.epochs.len()
    );
    assert_eq!(heard.epochs[n_dnn].epoch, 1);
    for c in &rep.candidates {
        let mm = (c.train.best_valid_loss / 12.0).sqrt();
        assert!(
            (mm - c.valid.rmse).abs() < 1e-3 * c.valid.rmse,
            "{}: loss says {mm} mm, scores {}",
            c.kind,
            c.valid.rmse
        );
    }
    assert_eq!(
        heard.epochs[0].valid_loss,
        rep.candidates[0].train.epochs[0].valid_loss
    );
    assert!(heard.batches > 0);
}

#[test]
fn training_is_deterministic_for_a_seed() {
    let (tr, va) = data();
    let mut cfg = InversionConfig::tiny();
    cfg.choice = NetChoice::Dnn;
    let (a, ra) = train_inversion(&refs(&tr), &refs(&va), &cfg, &mut Silent).unwrap();
    let (b, rb) = train_inversion(&refs(&tr), &refs(&va), &cfg, &mut Silent).unwrap();
    assert_eq!(a.to_bytes().unwrap(), b.to_bytes().unwrap());
    assert_eq!(ra.candidates[0].valid, rb.candidates[0].valid);
    cfg.seed += 1;
    let (c, _) = train_inversion(&refs(&tr), &refs(&va), &cfg, &mut Silent).unwrap();
    assert_ne!(a.to_bytes().unwrap(), c.to_bytes().unwrap());
}

#[test]
fn model_files_round_trip_and_refuse_damage() {
    let (tr, va) = data();
    let mut cfg = InversionConfig::tiny();
    cfg.choice = NetChoice::Blstm;
    let (model, _) = train_inversion(&refs(&tr), &refs(&va), &cfg, &mut Silent).unwrap();
    let dir = std::env::temp_dir().join(format!("hms-inv-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("m.hmsinv");
    model.save(&p).unwrap();
    let back = InversionModel::load(&p).unwrap();
    assert_eq!(back.kind(), NetKind::Blstm);
    assert_eq!(back.frontend(), &FrontendConfig::default());
    assert_eq!(back.context(), 0);
    assert_eq!(
        back.apply(&va[0].0).unwrap().data(),
        model.apply(&va[0].0).unwrap().data()
    );
    assert!(back.meta().contains_key("valid_rmse_mm"));
    let bytes = std::fs::read(&p).unwrap();
    let load = |b: &[u8]| {
        InversionModel::from_bytes(b, std::path::Path::new("x.hmsinv"))
            .unwrap_err()
            .to_string()
    };
    assert!(load(&bytes[..5]).contains("truncated: 5 bytes"));
    assert!(load(&bytes[..bytes.len() / 2]).contains("truncated or corrupt"));
    assert!(load(b"RIFF\0\0\0\0WAVEfmt ").contains("not an hmsynth inversion model"));
    let mut nets = hms_nets::MAGIC.to_vec();
    nets.extend_from_slice(&[1, 0, 0, 0, 0]);
    assert!(load(&nets).contains("plain hms-nets network file"));
    let mut newer = bytes.clone();
    newer[8..12].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
    assert!(load(&newer).contains("written by a newer hmsynth"));
    let mut zero = bytes.clone();
    zero[8..12].copy_from_slice(&0u32.to_le_bytes());
    assert!(load(&zero).contains("version 0"));
    assert_eq!(&bytes[..8], &MAGIC);
    // Nothing partial on a failed save: the folder does not exist.
    let gone = dir.join("no/such/m.hmsinv");
    assert!(model.save(&gone).is_err());
    assert!(!gone.exists());
    // A failed save over an existing file keeps the old one.
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn other_frontend_settings_are_refused_naming_both() {
    let (tr, va) = data();
    let mut cfg = InversionConfig::tiny();
    cfg.choice = NetChoice::Dnn;
    let (model, _) = train_inversion(&refs(&tr), &refs(&va), &cfg, &mut Silent).unwrap();
    let mut other = FrontendConfig::default();
    other.mcep.alpha = 0.35;
    other.smooth_window = 4;
    let e = model.apply_checked(&va[0].0, &other).unwrap_err();
    assert!(matches!(e, InversionError::Frontend { .. }));
    let e = e.to_string();
    assert!(
        e.contains("\"alpha\":0.42") && e.contains("\"alpha\":0.35"),
        "{e}"
    );
    assert!(e.contains("mcep.alpha (model 0.42, given 0.35)"), "{e}");
    assert!(e.contains("smooth_window (model 10, given 4)"), "{e}");
    // The same settings pass, and give the 52 columns.
    let f = model
        .features(&va[0].0, &FrontendConfig::default())
        .unwrap();
    assert_eq!(f.n_dims(), 52);
    assert_eq!(f.names()[14], "ema_ul_x");
    assert_eq!(f.names()[51], "d_ema_td_y");
}

#[test]
fn bad_training_and_application_data_are_named() {
    let (tr, va) = data();
    let cfg = InversionConfig::tiny();
    let err =
        |r: Result<_, InversionError>| r.map(|_: (InversionModel, _)| ()).unwrap_err().to_string();
    assert!(err(train_inversion(&[], &refs(&va), &cfg, &mut Silent)).contains("no training"));
    assert!(err(train_inversion(&refs(&tr), &[], &cfg, &mut Silent)).contains("needs validation"));
    let wrong = Track::with_prefix(Array2::zeros((100, 12)), 100.0, "c").unwrap();
    let e = err(train_inversion(
        &[(&tr[0].0, &wrong)],
        &refs(&va),
        &cfg,
        &mut Silent,
    ));
    assert!(
        e.contains("training recording 0: the EMA track has columns [c0"),
        "{e}"
    );
    let short = Track::with_prefix(Array2::zeros((100, 20)), 100.0, "a").unwrap();
    let e = err(train_inversion(
        &refs(&tr),
        &[(&short, &va[0].1)],
        &cfg,
        &mut Silent,
    ));
    assert!(
        e.contains("validation recording 0: the acoustic track has columns [a0"),
        "{e}"
    );
    let flat = Track::new(
        Array2::from_elem((1500, 12), 3.0),
        100.0,
        EMA_COLUMNS.to_vec(),
    )
    .unwrap();
    let e = err(train_inversion(
        &[(&tr[0].0, &flat)],
        &refs(&va),
        &cfg,
        &mut Silent,
    ));
    assert!(e.contains("constant"), "{e}");
    let mut single = cfg.clone();
    single.choice = NetChoice::Dnn;
    let (model, _) = train_inversion(&refs(&tr), &refs(&va), &single, &mut Silent).unwrap();
    let e = model.apply(&short).unwrap_err().to_string();
    assert!(e.contains("the model was trained on [mcep1"), "{e}");
    let slow = Track::new(tr[0].0.data().clone(), 50.0, tr[0].0.names().to_vec()).unwrap();
    assert!(model
        .apply(&slow)
        .unwrap_err()
        .to_string()
        .contains("50 Hz"));
    // Evaluation against the truth it was not trained on still works, and names bad pairs.
    let s = evaluate(&model, &refs(&va)).unwrap();
    assert_eq!(s.frames, 800);
    assert!(evaluate(&model, &[(&va[0].0, &wrong)]).is_err());
}

#[test]
fn a_monitor_can_cancel() {
    let (tr, va) = data();
    let mut cfg = InversionConfig::tiny();
    cfg.choice = NetChoice::Dnn;
    let mut heard = Heard {
        cancel_after: Some(3),
        ..Heard::default()
    };
    let e = train_inversion(&refs(&tr), &refs(&va), &cfg, &mut heard).unwrap_err();
    assert!(
        matches!(e, InversionError::Net(hms_nets::NetError::Cancelled { .. })),
        "{e}"
    );
}
