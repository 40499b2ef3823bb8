//! One system's job: its pooled net, one network per speaker (in two passes for a common
//! epoch), their scores, the untrained controls and the bundle.
//!
//! With a pooled net ([`crate::SystemConfig::pooled_init`]) every speaker's training and
//! validation data is first prepared, normalised as its speaker net sees it, and the pooled
//! net is trained on them all; the speaker nets start from it. With
//! [`crate::Selection::CommonEpoch`] a first pass trains every speaker's net as configured
//! and keeps only its validation curve; the second trains them all for the epoch those
//! curves choose together ([`SystemPlan::at_common_epoch`]).

use super::alive::{fit_and_score, fit_pooled, recording_data, SpeakerAlive};
use super::bottleneck::TrainedBottleneck;
use super::diagnose::diagnose;
use super::fit::{angle_score, fit_net, initial_net, NetFit, Scorer, Start};
use super::hooks::{Event, Hooks, StepKey};
use super::score::{angles, entry, fixed_rescaler, mean_scores, score, train_rescaler, Post};
use super::steps::{KeyHasher, Steps};
use super::{Prepared, Rec, Tally, TestMotion};
use crate::alive::AliveModel;
use crate::bundle::{Provenance, SystemBundle};
use crate::config::{Selection, LINEAR_BASE_REACH, LINEAR_BASE_STEP};
use crate::error::{Result, SystemError};
use crate::eval::{cca_scores, LinearMap};
use crate::pipeline::{to_f32, InputPipeline, SpeakerModel};
use crate::plan::SystemPlan;
use crate::post::post_process;
use crate::results::{pooled_epoch, Entry, EntryKind, InferenceChoice, NetSummary, SpeakerResult};
use hms_corpus::Split;
use hms_nets::{Inference, NetConfig, Network, TrainReport};
use hms_post::VarianceRescaler;
use hms_track::{Normaliser, Track};
use ndarray::{s, Array2};
use std::collections::BTreeMap;
use std::time::Instant;

/// What one system's job produced.
pub(super) struct SystemRun {
    pub(super) entry: Entry,
    pub(super) control: Option<Entry>,
    pub(super) bundle: SystemBundle,
    pub(super) motion: Vec<TestMotion>,
    pub(super) tally: Tally,
}

/// A system's job as it runs: what it reads and what it has gathered so far.
struct SystemJob<'c, 'a> {
    ctx: &'c Prepared<'a>,
    /// The system's plan (the first pass's, for a common-epoch run).
    plan: &'c SystemPlan,
    pipeline: InputPipeline,
    /// The bottleneck net's key hash ("" for a system that does not read it).
    bn_hash: &'c str,
    tally: Tally,
    motion: Vec<TestMotion>,
}

/// One speaker's recordings and data as its network sees them.
struct SpeakerData<'c, 'a> {
    tri: Vec<&'c Rec<'a>>,
    vai: Vec<&'c Rec<'a>>,
    tei: Vec<&'c Rec<'a>>,
    /// The network's inputs (before normalisation) of the validation recordings.
    xva: Vec<Track>,
    xnorm: Normaliser,
    /// Targets of the training and validation recordings (before normalisation).
    ttr: Vec<Track>,
    tva: Vec<Track>,
    ynorm: Normaliser,
    /// The linear map under the network, if any.
    linear: Option<LinearMap>,
    /// (inputs, targets) per recording as the network trains on them.
    tr: Vec<(Array2<f32>, Array2<f32>)>,
    va: Vec<(Array2<f32>, Array2<f32>)>,
}

/// A trained speaker net with what scoring it needs.
struct TrainedSpeaker<'c, 'a> {
    key: StepKey,
    t0: Instant,
    data: SpeakerData<'c, 'a>,
    layout: NetConfig,
    rescaler: VarianceRescaler,
    net: Network<f32>,
    summary: NetSummary,
    choice: Option<InferenceChoice>,
}

/// Trains and scores one system (its pooled net, if any, and one net per speaker, or takes
/// them from the step store), with its untrained control when comparisons are asked for.
/// `bn`: the trained bottleneck net, for a system that reads it.
pub(super) fn run_system(
    ctx: &Prepared<'_>,
    plan: &SystemPlan,
    bn: Option<&TrainedBottleneck>,
    hooks: &mut dyn Hooks,
    steps: &mut Steps,
) -> Result<SystemRun> {
    let pipeline = InputPipeline::new(
        plan.system,
        plan.cfg.context,
        if plan.reads_bottleneck {
            bn.map(|b| b.net.clone())
        } else {
            None
        },
        &plan.cfg.frontend,
    )?;
    let mut job = SystemJob {
        ctx,
        plan,
        pipeline,
        bn_hash: bn.map_or("", |b| b.key_hash.as_str()),
        tally: Tally::default(),
        motion: Vec::new(),
    };
    // The pooled net and its step key's hash (part of every speaker net's key).
    let pooled = if plan.pooled() {
        Some(job.train_pooled(hooks, steps)?)
    } else {
        None
    };
    let start = pooled.as_ref().map(|p| (&p.0, p.1.as_str()));
    let (last, common_kept) = if plan.common_epoch() {
        let (e, loss) = job.first_pass(start, hooks, steps)?;
        (plan.at_common_epoch(e), Some((e, loss)))
    } else {
        (plan.clone(), None)
    };
    let speakers = job.last_pass(&last, start, hooks, steps)?;
    let pooled = match pooled {
        Some((net, _, summary)) => Some((job.pooled_model(net)?, summary)),
        None => None,
    };
    job.finish(speakers, common_kept, pooled)
}

/// A speaker or pooled net's targets for recording `r`: the 9 head-motion columns, or with
/// `angle_targets` pitch, yaw and roll alone.
fn net_target(cfg: &crate::SystemConfig, r: &Rec<'_>) -> Result<Track> {
    Ok(if cfg.angle_targets {
        r.r.head.select_indices(&[0, 1, 2])?
    } else {
        r.r.head.clone()
    })
}

/// The linear map under a net, if the configuration asks for one: fitted on the training
/// recordings `tri` to the net's targets `ttr` z-normalised by `ynorm`; the net learns the rest.
fn base_map(
    cfg: &crate::SystemConfig,
    tri: &[&Rec<'_>],
    ttr: &[Track],
    ynorm: &Normaliser,
) -> Result<Option<LinearMap>> {
    if !cfg.linear_base {
        return Ok(None);
    }
    let heads = ttr
        .iter()
        .map(|h| Ok(ynorm.apply(h)?.into_data()))
        .collect::<Result<Vec<_>>>()?;
    let pairs: Vec<(&Track, ndarray::ArrayView2<'_, f64>)> = tri
        .iter()
        .zip(&heads)
        .map(|(r, y)| (&r.speech, y.view()))
        .collect();
    Ok(Some(LinearMap::fit_targets(
        &pairs,
        LINEAR_BASE_REACH,
        LINEAR_BASE_STEP,
    )?))
}

/// The speakers' results of a system's last pass: its trained and untrained speakers, the
/// speaker models and their kept epochs.
struct LastPass {
    trained: Vec<SpeakerResult>,
    untrained: Vec<SpeakerResult>,
    models: BTreeMap<String, SpeakerModel>,
    best_epochs: BTreeMap<String, usize>,
    /// Every speaker's alive motion model, and the residual data they were fitted on.
    alive: BTreeMap<String, AliveModel>,
    alive_data: Vec<SpeakerAlive>,
}

impl<'c, 'a> SystemJob<'c, 'a> {
    /// The recordings of `split`, of speaker `spk` or of all.
    fn pick(&self, spk: Option<&str>, split: Split) -> Vec<&'c Rec<'a>> {
        self.ctx.pick(spk, split)
    }

    /// Trains the pooled net on every speaker's training recordings, early-stopped on all
    /// their validation recordings: the net, its key's hash and its summary.
    fn train_pooled(
        &mut self,
        hooks: &mut dyn Hooks,
        steps: &mut Steps,
    ) -> Result<(Network<f32>, String, NetSummary)> {
        let plan = self.plan;
        let (mut tr, mut va) = (Vec::new(), Vec::new());
        for spk in &self.ctx.speakers {
            let d = self.speaker_data(plan, spk)?;
            tr.extend(d.tr);
            va.extend(d.va);
        }
        let layout = plan.layout(self.pipeline.width(self.ctx.speech_columns.len()))?;
        let mut kh = KeyHasher::new("pooled");
        // It watches its validation loss whatever the speaker nets watch.
        let mut view = plan.step_view();
        view.selection = Selection::Loss;
        kh.json(&(plan.system, view, self.ctx.input.diagnose));
        if plan.reads_bottleneck {
            kh.text(self.bn_hash);
        }
        if plan.cfg.linear_base {
            kh.linear_base();
        }
        for r in self
            .pick(None, Split::Train)
            .iter()
            .chain(&self.pick(None, Split::Valid))
        {
            kh.text(&r.hash);
        }
        let key = kh.finish(&format!("{}/pooled", plan.system));
        let (stored, t0) = steps.begin(hooks, &key.name, Some(&key));
        // Over linear maps it starts as the speaker nets do: at the maps themselves.
        let fit = NetFit {
            key: &key,
            layout: &layout,
            train: *plan.train(),
            diagnose: self.ctx.input.diagnose,
            choose: Vec::new(),
            scorer: None,
            start: Start::Seeded { speaker: true },
        };
        let (net, summary, _) = fit_net(hooks, &fit, stored, &plan.cfg, (&tr, &va))?;
        self.tally.add(&key.name, &summary);
        hooks.event(Event::StepDone {
            step: &key.name,
            seconds: t0.elapsed().as_secs_f64(),
        });
        Ok((net, key.hash, summary))
    }

    /// The pooled net as a model for a speaker the corpus does not have: its normalisers,
    /// variance rescaler and linear map (if any) fitted on every speaker's training
    /// recordings together, as one average speaker. (Each speaker's data was normalised with
    /// its own statistics when the net was trained; a new voice has none, so the pooled ones
    /// stand in.) A recurrent net runs with the configuration's first inference candidate.
    fn pooled_model(&self, net: Network<f32>) -> Result<SpeakerModel> {
        let cfg = &self.plan.cfg;
        let tri = self.pick(None, Split::Train);
        let xtr = tri
            .iter()
            .map(|r| self.pipeline.inputs(&r.speech))
            .collect::<Result<Vec<_>>>()?;
        let input_norm = Normaliser::fit(&xtr.iter().collect::<Vec<_>>())?;
        let ttr = tri
            .iter()
            .map(|r| net_target(cfg, r))
            .collect::<Result<Vec<_>>>()?;
        let output_norm = Normaliser::fit(&ttr.iter().collect::<Vec<_>>())?;
        let linear = base_map(cfg, &tri, &ttr, &output_norm)?;
        let model = SpeakerModel {
            net,
            input_norm,
            output_norm,
            inference: self
                .plan
                .inference_choice()
                .first()
                .copied()
                .unwrap_or(Inference::Whole),
            rescaler: train_rescaler(&tri)?,
            linear,
            causal: None,
        };
        let model = self.with_causal_stats(model, &tri)?;
        model.check()?;
        Ok(model)
    }

    /// The first pass of a common-epoch run: every speaker's net trained as configured; the
    /// epoch with the lowest validation loss averaged over the speakers, with that loss.
    fn first_pass(
        &mut self,
        pooled: Option<(&Network<f32>, &str)>,
        hooks: &mut dyn Hooks,
        steps: &mut Steps,
    ) -> Result<(usize, f64)> {
        let mut reports: Vec<TrainReport> = Vec::new();
        for spk in &self.ctx.speakers {
            let t = self.train_speaker(self.plan, spk, pooled, hooks, steps)?;
            reports.push(t.summary.report);
            hooks.event(Event::StepDone {
                step: &t.key.name,
                seconds: t.t0.elapsed().as_secs_f64(),
            });
        }
        let reports: Vec<&TrainReport> = reports.iter().collect();
        pooled_epoch(&reports, 1).ok_or_else(|| {
            SystemError::Input(format!(
                "{}: no epoch of the first pass has a finite validation loss averaged over the speakers",
                self.plan.system
            ))
        })
    }

    /// The pass whose nets are kept: every speaker's net trained under `plan`, scored on its
    /// test and validation recordings, with its untrained control.
    fn last_pass(
        &mut self,
        plan: &SystemPlan,
        pooled: Option<(&Network<f32>, &str)>,
        hooks: &mut dyn Hooks,
        steps: &mut Steps,
    ) -> Result<LastPass> {
        let mut out = LastPass {
            trained: Vec::new(),
            untrained: Vec::new(),
            models: BTreeMap::new(),
            best_epochs: BTreeMap::new(),
            alive: BTreeMap::new(),
            alive_data: Vec::new(),
        };
        for spk in &self.ctx.speakers {
            let t = self.train_speaker(plan, spk, pooled, hooks, steps)?;
            let (key, t0) = (t.key.clone(), t.t0);
            out.best_epochs
                .insert(spk.clone(), t.summary.report.best_epoch);
            let (mut result, control, model) = self.score_speaker(plan, spk, t)?;
            // The alive motion model, beside the speaker's kept network.
            let data = SpeakerAlive {
                train: recording_data(
                    &self.pick(Some(spk), Split::Train),
                    &model,
                    &self.pipeline,
                    &plan.cfg,
                )?,
                valid: recording_data(
                    &self.pick(Some(spk), Split::Valid),
                    &model,
                    &self.pipeline,
                    &plan.cfg,
                )?,
            };
            let (alive, scores) = fit_and_score(
                spk,
                &plan.system.name(),
                &data,
                &self.pick(Some(spk), Split::Test),
                &mut self.motion,
                &plan.cfg,
                plan.system.is_causal(),
            )?;
            result.alive = Some(scores);
            out.alive.insert(spk.clone(), alive);
            out.alive_data.push(data);
            out.trained.push(result);
            out.untrained.extend(control);
            out.models.insert(spk.clone(), model);
            hooks.event(Event::StepDone {
                step: &key.name,
                seconds: t0.elapsed().as_secs_f64(),
            });
        }
        Ok(out)
    }

    /// The key of speaker `spk`'s step under `plan`: everything its net depends on.
    fn speaker_key(&self, plan: &SystemPlan, spk: &str, pooled_hash: Option<&str>) -> StepKey {
        let mut kh = KeyHasher::new("speaker");
        kh.json(&(plan.system, plan.step_view(), self.ctx.input.diagnose));
        // Only a system that reads the bottleneck depends on it: a `dnn` net trained in an
        // `all` run is reused by a `dnn` run.
        if plan.reads_bottleneck {
            kh.text(self.bn_hash);
        }
        if let Some(h) = pooled_hash {
            kh.text(h);
        }
        for r in self
            .pick(Some(spk), Split::Train)
            .iter()
            .chain(&self.pick(Some(spk), Split::Valid))
        {
            kh.text(&r.hash);
        }
        // The map under the network is fitted by code whose settings the configuration does
        // not hold: they go into the key with it.
        if plan.cfg.linear_base {
            kh.linear_base();
        }
        // The score that chooses the epoch and the inference is computed by this code.
        match plan.cfg.selection {
            Selection::LocalCca => {
                kh.text("select-on-local-cca: epoch and inference by the post-processed score");
            }
            Selection::AngleLoss => {
                kh.text("select-on-angle-loss: epoch and inference by the angle columns' loss");
            }
            Selection::Loss | Selection::CommonEpoch => {}
        }
        kh.finish(&format!("{}/{spk}", plan.system))
    }

    /// Speaker `spk`'s recordings, and its training and validation data normalised as its
    /// net sees them (over the linear map, if any).
    fn speaker_data(&self, plan: &SystemPlan, spk: &str) -> Result<SpeakerData<'c, 'a>> {
        let cfg = &plan.cfg;
        let (tri, vai, tei) = (
            self.pick(Some(spk), Split::Train),
            self.pick(Some(spk), Split::Valid),
            self.pick(Some(spk), Split::Test),
        );
        let inputs = |rs: &[&Rec<'_>]| -> Result<Vec<Track>> {
            rs.iter().map(|r| self.pipeline.inputs(&r.speech)).collect()
        };
        let (xtr, xva) = (inputs(&tri)?, inputs(&vai)?);
        let xnorm = Normaliser::fit(&xtr.iter().collect::<Vec<_>>())?;
        let (ttr, tva) = (
            tri.iter()
                .map(|r| net_target(cfg, r))
                .collect::<Result<Vec<_>>>()?,
            vai.iter()
                .map(|r| net_target(cfg, r))
                .collect::<Result<Vec<_>>>()?,
        );
        let ynorm = Normaliser::fit(&ttr.iter().collect::<Vec<_>>())?;
        let linear = base_map(cfg, &tri, &ttr, &ynorm)?;
        let prep = |x: &[Track],
                    rs: &[&Rec<'_>],
                    ts: &[Track]|
         -> Result<Vec<(Array2<f32>, Array2<f32>)>> {
            x.iter()
                .zip(rs)
                .zip(ts)
                .map(|((x, r), t)| {
                    let mut y = ynorm.apply(t)?.into_data();
                    if let Some(l) = &linear {
                        y -= &l.predict(&r.speech)?;
                    }
                    Ok((to_f32(xnorm.apply(x)?.data()), to_f32(&y)))
                })
                .collect()
        };
        let (tr, va) = (prep(&xtr, &tri, &ttr)?, prep(&xva, &vai, &tva)?);
        Ok(SpeakerData {
            tri,
            vai,
            tei,
            xva,
            xnorm,
            ttr,
            tva,
            ynorm,
            linear,
            tr,
            va,
        })
    }

    /// Trains speaker `spk`'s net under `plan` (or takes it from the step store), from the
    /// pooled net if there is one.
    fn train_speaker(
        &mut self,
        plan: &SystemPlan,
        spk: &str,
        pooled: Option<(&Network<f32>, &str)>,
        hooks: &mut dyn Hooks,
        steps: &mut Steps,
    ) -> Result<TrainedSpeaker<'c, 'a>> {
        let cfg = &plan.cfg;
        let key = self.speaker_key(plan, spk, pooled.map(|p| p.1));
        let (stored, t0) = steps.begin(hooks, &key.name, Some(&key));
        let data = self.speaker_data(plan, spk)?;
        let layout = plan.layout(self.pipeline.width(self.ctx.speech_columns.len()))?;
        let rescaler = train_rescaler(&data.tri)?;
        // Early stopping on the validation recordings' local CCA after post-processing,
        // computed as the report computes it (map added back, de-normalised, rescaled and
        // smoothed), when the configuration asks for it.
        let valid_linear = match &data.linear {
            Some(l) => data
                .vai
                .iter()
                .map(|r| l.predict(&r.speech))
                .collect::<Result<Vec<_>>>()?,
            None => Vec::new(),
        };
        let valid_orig: Vec<Array2<f64>> = data.vai.iter().map(|r| angles(&r.r.head)).collect();
        let local_cca = |preds: &[Array2<f64>]| -> Result<f64> {
            if preds.len() != valid_orig.len() {
                return Err(SystemError::Input(format!(
                    "{} predictions for {} validation recordings",
                    preds.len(),
                    valid_orig.len()
                )));
            }
            let mut sum = 0.0;
            for (k, (p, orig)) in preds.iter().zip(&valid_orig).enumerate() {
                let y = match valid_linear.get(k) {
                    Some(l) => p + l,
                    None => p.clone(),
                };
                let raw = data
                    .ynorm
                    .invert_matrix(y.view())?
                    .slice(s![.., ..3])
                    .to_owned();
                let post = post_process(&raw, &rescaler, &cfg.post, 1.0)?;
                sum += cca_scores(orig.view(), post.view(), &cfg.local_cca)?.local;
            }
            Ok(sum / preds.len().max(1) as f64)
        };
        // Early stopping on the angle columns' validation loss, when asked for: minus the
        // per-frame squared error summed over pitch, yaw and roll, averaged over the
        // validation frames (the paper's loss convention, on three of its columns).
        let angle_loss = |preds: &[Array2<f64>]| -> Result<f64> { angle_score(preds, &data.va) };
        let scorer: Option<Scorer<'_>> = match cfg.selection {
            Selection::LocalCca => Some(&local_cca),
            Selection::AngleLoss => Some(&angle_loss),
            Selection::Loss | Selection::CommonEpoch => None,
        };
        let fit = NetFit {
            key: &key,
            layout: &layout,
            train: *plan.train(),
            diagnose: self.ctx.input.diagnose,
            choose: plan.inference_choice(),
            scorer,
            start: match pooled {
                Some((n, _)) => Start::From(n),
                None => Start::Seeded { speaker: true },
            },
        };
        let (net, summary, choice) = fit_net(hooks, &fit, stored, cfg, (&data.tr, &data.va))?;
        self.tally.add(&key.name, &summary);
        Ok(TrainedSpeaker {
            key,
            t0,
            data,
            layout,
            rescaler,
            net,
            summary,
            choice,
        })
    }

    /// Scores a trained speaker net on its test and validation recordings (keeping the test
    /// recordings' motion), diagnoses it if asked, and scores its untrained control with the
    /// comparisons: its result, the control's and the speaker model.
    fn score_speaker(
        &mut self,
        plan: &SystemPlan,
        spk: &str,
        t: TrainedSpeaker<'c, 'a>,
    ) -> Result<(SpeakerResult, Option<SpeakerResult>, SpeakerModel)> {
        let cfg = &plan.cfg;
        let d = &t.data;
        // The test inputs only once the first pass is past.
        let xte = d
            .tei
            .iter()
            .map(|r| self.pipeline.inputs(&r.speech))
            .collect::<Result<Vec<_>>>()?;
        let model = SpeakerModel {
            net: t.net,
            input_norm: d.xnorm.clone(),
            output_norm: d.ynorm.clone(),
            inference: t.choice.as_ref().map_or(Inference::Whole, |c| c.chosen),
            rescaler: t.rescaler.clone(),
            linear: d.linear.clone(),
            causal: None,
        };
        let model = self.with_causal_stats(model, &d.tri)?;
        model.check()?;
        // Test recordings keep their synthesised motion; validation ones only their scores.
        let score_all = |xs: &[Track], rs: &[&Rec<'_>], keep: &mut Vec<_>| {
            xs.iter()
                .zip(rs)
                .map(|(x, r)| {
                    score(
                        r,
                        model.predict(x, &r.speech)?,
                        Post::Model(&model),
                        cfg,
                        &plan.system.name(),
                        keep,
                    )
                })
                .collect::<Result<Vec<_>>>()
        };
        let test = score_all(&xte, &d.tei, &mut self.motion)?;
        let valid = score_all(&d.xva, &d.vai, &mut Vec::new())?;
        let diagnostics = if self.ctx.input.diagnose {
            let norm = |ts: &[Track]| -> Result<Vec<Array2<f64>>> {
                ts.iter()
                    .map(|h| Ok(d.ynorm.apply(h)?.into_data()))
                    .collect()
            };
            Some(diagnose(
                &model,
                plan.recurrent,
                cfg,
                (&d.tr, &d.va),
                (&d.tri, &d.vai),
                (&norm(&d.ttr)?, &norm(&d.tva)?),
            )?)
        } else {
            None
        };
        let result = SpeakerResult {
            speaker: spk.to_string(),
            valid_mean: Some(mean_scores(&valid)?),
            mean: mean_scores(&test)?,
            net: Some(t.summary),
            inference: t.choice,
            diagnostics,
            test,
            ridge: None,
            alive: None,
        };
        let control = if self.ctx.input.comparisons {
            Some(self.score_control(plan, spk, &model, &t.layout, &xte, &d.tei, &d.tri)?)
        } else {
            None
        };
        Ok((result, control, model))
    }

    /// The untrained control of a speaker model: its seeded start in place of its net,
    /// scored on the test recordings.
    #[allow(clippy::too_many_arguments)]
    fn score_control(
        &mut self,
        plan: &SystemPlan,
        spk: &str,
        model: &SpeakerModel,
        layout: &NetConfig,
        xte: &[Track],
        tei: &[&Rec<'_>],
        tri: &[&Rec<'_>],
    ) -> Result<SpeakerResult> {
        let control = SpeakerModel {
            net: initial_net(layout, &plan.cfg, true)?,
            inference: Inference::Whole,
            causal: None,
            ..model.clone()
        };
        let control = self.with_causal_stats(control, tri)?;
        let name = format!("{} (untrained)", plan.system);
        let mut test = Vec::new();
        for (x, r) in xte.iter().zip(tei) {
            test.push(score(
                r,
                control.predict(x, &r.speech)?,
                Post::Model(&control),
                &plan.cfg,
                &name,
                &mut self.motion,
            )?);
        }
        Ok(SpeakerResult {
            speaker: spk.to_string(),
            net: None,
            inference: None,
            diagnostics: None,
            mean: mean_scores(&test)?,
            valid_mean: None,
            test,
            ridge: None,
            alive: None,
        })
    }

    /// `model` with the fixed variance statistics of its predictions on the training
    /// recordings `tri` when the system is causal ([`crate::causal`]); unchanged otherwise.
    fn with_causal_stats(&self, mut model: SpeakerModel, tri: &[&Rec<'_>]) -> Result<SpeakerModel> {
        if !self.plan.system.is_causal() {
            return Ok(model);
        }
        let preds = tri
            .iter()
            .map(|r| model.predict(&self.pipeline.inputs(&r.speech)?, &r.speech))
            .collect::<Result<Vec<_>>>()?;
        model.causal = Some(fixed_rescaler(&preds, &model.rescaler)?);
        Ok(model)
    }

    /// The system's entry, its control's and its bundle.
    fn finish(
        self,
        last: LastPass,
        common_kept: Option<(usize, f64)>,
        pooled: Option<(SpeakerModel, NetSummary)>,
    ) -> Result<SystemRun> {
        let (input, system) = (&self.ctx.input, self.plan.system);
        let mut e = entry(system.name(), EntryKind::System(system), last.trained)?;
        e.common_epoch_kept = common_kept;
        let (pooled_model, pooled_summary) = pooled.unzip();
        e.pooled = pooled_summary;
        let control = if input.comparisons {
            Some(entry(
                format!("{system} (untrained)"),
                EntryKind::Untrained(system),
                last.untrained,
            )?)
        } else {
            None
        };
        let notes = common_kept
            .map(|(e, loss)| {
                (
                    "common_epoch".to_string(),
                    format!("every speaker's network trained for and kept at epoch {e} (first-pass validation loss averaged over the speakers {loss:.4})"),
                )
            })
            .into_iter()
            .collect();
        let bundle = SystemBundle::new(
            self.plan.cfg.clone(),
            self.ctx.speech_columns.clone(),
            self.ctx.inversion.clone(),
            self.pipeline,
            last.models,
            Provenance {
                hmsynth: env!("CARGO_PKG_VERSION").into(),
                corpus: input.corpus_name.into(),
                corpus_manifest_sha256: input.manifest_sha256.map(str::to_string),
                best_epochs: last.best_epochs,
                notes,
            },
        )?
        .with_pooled(pooled_model)?;
        let mut bundle = bundle;
        let chosen: Vec<usize> = last.alive.values().map(AliveModel::window).collect();
        for (id, a) in last.alive {
            bundle = bundle.with_alive(&id, a)?;
        }
        if bundle.pooled().is_some() {
            // The pooled model's alive motion: every speaker's recordings together.
            let a = fit_pooled(&last.alive_data, &chosen)?;
            bundle = bundle.with_alive(SystemBundle::POOLED, a)?;
        }
        Ok(SystemRun {
            entry: e,
            control,
            bundle,
            motion: self.motion,
            tally: self.tally,
        })
    }
}
