//! The bottleneck net's job: trained once on every speaker's training data and shared by
//! the systems that read its features.

use super::fit::{f32_pair, fit_net, NetFit, Start};
use super::hooks::{Event, Hooks};
use super::steps::{BottleneckNetKey, KeyHasher, Steps};
use super::{Prepared, Rec, Tally};
use crate::error::Result;
use crate::pipeline::Bottleneck;
use crate::results::NetSummary;
use hms_corpus::Split;
use hms_track::Normaliser;
use ndarray::Array2;

/// The trained bottleneck net with its summary, its step key's hash (part of the keys of
/// the systems that read it) and its training's tally.
pub(super) struct TrainedBottleneck {
    pub(super) net: Bottleneck,
    pub(super) summary: NetSummary,
    pub(super) key_hash: String,
    pub(super) tally: Tally,
}

/// Trains the bottleneck net on every speaker's training data (or takes it from the step
/// store): the net, its summary, its step key's hash (part of the keys of the systems that
/// read it) and its tally.
pub(super) fn fit_bottleneck(
    ctx: &Prepared<'_>,
    hooks: &mut dyn Hooks,
    steps: &mut Steps,
) -> Result<TrainedBottleneck> {
    let (input, cfg, speech_columns) = (&ctx.input, ctx.input.config, &ctx.speech_columns);
    let pick = |spk: Option<&str>, split: Split| ctx.pick(spk, split);
    let mut tally = Tally::default();
    let mut kh = KeyHasher::new("bottleneck");
    kh.json(&(
        cfg.hidden,
        cfg.context,
        BottleneckNetKey::of(&cfg.bottleneck),
        cfg.train,
        cfg.ema,
        &speech_columns,
    ));
    kh.json(&input.diagnose);
    for r in pick(None, Split::Train)
        .iter()
        .chain(&pick(None, Split::Valid))
    {
        kh.text(&r.hash);
    }
    let key = kh.finish("bottleneck");
    let key_hash = key.hash.clone();
    let (stored, t0) = steps.begin(hooks, &key.name, Some(&key));
    let train_recs = pick(None, Split::Train);
    let norm = Normaliser::fit(&train_recs.iter().map(|r| &r.speech).collect::<Vec<_>>())?;
    let hnorm = Normaliser::fit(&train_recs.iter().map(|r| &r.r.head).collect::<Vec<_>>())?;
    let prep = |r: &Rec<'_>| -> Result<(Array2<f32>, Array2<f32>)> {
        let x = hms_stack::stack_context(&norm.apply(&r.speech)?, cfg.context, cfg.context)?;
        Ok(f32_pair(&x, &hnorm.apply(&r.r.head)?))
    };
    let tr = train_recs
        .iter()
        .map(|r| prep(r))
        .collect::<Result<Vec<_>>>()?;
    let va = pick(None, Split::Valid)
        .iter()
        .map(|r| prep(r))
        .collect::<Result<Vec<_>>>()?;
    let layout = cfg.bottleneck_net(speech_columns.len())?;
    let fit = NetFit {
        key: &key,
        layout: &layout,
        train: cfg.train,
        diagnose: input.diagnose,
        choose: Vec::new(),
        scorer: None,
        start: Start::Seeded { speaker: false },
    };
    let (net, summary, _) = fit_net(hooks, &fit, stored, cfg, (&tr, &va))?;
    tally.add("bottleneck", &summary);
    hooks.event(Event::StepDone {
        step: &key.name,
        seconds: t0.elapsed().as_secs_f64(),
    });
    let b = Bottleneck {
        net,
        input_norm: norm,
        output_norm: hnorm,
        context: cfg.context,
        tap: cfg.bottleneck.position,
        stack: cfg.bottleneck.stack,
        stack_step: cfg.bottleneck.stack_step,
    };
    b.check()?;
    Ok(TrainedBottleneck {
        net: b,
        summary,
        key_hash,
        tally,
    })
}
