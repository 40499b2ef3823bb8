//! The acoustic-to-articulatory inversion step: trained on every speaker's training
//! recordings' measured EMA (or taken from the step store) and scored on the test ones.

use super::fit::NetMonitor;
use super::hooks::{Event, Hooks};
use super::steps::{track_hash, KeyHasher, Steps};
use super::ExperimentInput;
use crate::error::{Result, SystemError};
use crate::results::InversionSummary;
use hms_articulatory::{
    evaluate as evaluate_inversion, train_inversion, InversionError, InversionModel,
    InversionReport,
};
use hms_corpus::Split;
use hms_nets::NetError;
use hms_track::Track;
use serde::{Deserialize, Serialize};

/// What a stored inversion step holds.
#[derive(Serialize, Deserialize)]
struct StoredInversion {
    model: Vec<u8>,
    report: InversionReport,
    seconds: f64,
}

/// Trains the inversion model (or takes it from the step store) and scores it on the test
/// recordings.
pub(super) fn fit_inversion(
    input: &ExperimentInput<'_>,
    hooks: &mut dyn Hooks,
    steps: &mut Steps,
) -> Result<(InversionModel, InversionSummary)> {
    let cfg = input.config;
    let pairs = |split: Split| -> Result<Vec<(&Track, &Track)>> {
        input
            .corpus
            .iter()
            .filter(|r| r.split == split)
            .map(|r| {
                r.ema.as_ref().map(|e| (&r.speech, e)).ok_or_else(|| {
                    SystemError::Corpus(format!(
                        "recording {} has no EMA track to train or score the inversion on (use --ema none)",
                        r.id
                    ))
                })
            })
            .collect()
    };
    let (train, valid, test) = (
        pairs(Split::Train)?,
        pairs(Split::Valid)?,
        pairs(Split::Test)?,
    );
    let mut kh = KeyHasher::new("inversion");
    kh.json(&cfg.inversion);
    for (a, e) in train.iter().chain(&valid) {
        kh.text(&track_hash(a));
        kh.text(&track_hash(e));
    }
    let key = kh.finish("inversion");
    let (stored, t0) = steps.begin(hooks, &key.name, Some(&key));
    let had_stored = stored.is_some();
    let decoded = stored.and_then(|bytes| {
        let s: StoredInversion = bincode::deserialize(&bytes).ok()?;
        let m = InversionModel::from_bytes(&s.model, std::path::Path::new("inversion")).ok()?;
        Some((m, s))
    });
    if had_stored && decoded.is_none() {
        hooks.event(Event::Note {
            step: &key.name,
            message: "the stored result could not be read; training again",
        });
        hooks.event(Event::Retrains { step: &key.name });
    }
    let (model, report, seconds, reused) = match decoded {
        Some((m, s)) => (m, s.report, s.seconds, true),
        None => {
            let mut mon = NetMonitor {
                hooks: &mut *hooks,
                step: key.name.clone(),
                max_epochs: cfg.inversion.dnn.train.schedule.max_epochs,
                scorer: None,
                error: None,
                scores: Vec::new(),
            };
            let (m, report) =
                train_inversion(&train, &valid, &cfg.inversion, &mut mon).map_err(|e| match e {
                    InversionError::Net(NetError::Cancelled { epoch, update }) => {
                        SystemError::Cancelled {
                            stage: format!("inversion (epoch {epoch}, update {update})"),
                        }
                    }
                    other => other.into(),
                })?;
            let seconds = t0.elapsed().as_secs_f64();
            let stored = StoredInversion {
                model: m.to_bytes()?,
                report: report.clone(),
                seconds,
            };
            let bytes = bincode::serialize(&stored)
                .map_err(|e| SystemError::Store(format!("encoding step inversion: {e}")))?;
            hooks.save_step(&key, &bytes)?;
            (m, report, seconds, false)
        }
    };
    let test_scores = evaluate_inversion(&model, &test)?;
    hooks.event(Event::StepDone {
        step: &key.name,
        seconds: t0.elapsed().as_secs_f64(),
    });
    Ok((
        model,
        InversionSummary {
            report,
            test: test_scores,
            seconds: if reused { 0.0 } else { seconds },
            reused,
        },
    ))
}
