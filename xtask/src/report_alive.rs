//! The alive-motion part of an experiment's report: the liveliness table of every entry (frozen
//! time in speech and in pauses, power above 1 Hz), the deterministic systems beside their
//! alive motion (K = 1, seeds 0..4, and white noise of the same variance), the alive motion's
//! files under `motion/<system> (alive)/`, and a plot of original, deterministic and alive
//! motion.

use crate::plots::Plot;
use anyhow::{anyhow, Context, Result};
use hms_system::experiment::TestMotion;
use hms_system::{AliveSeedScores, Entry, Liveliness, Results};
use hms_track::Track;
use plotters::prelude::*;
use std::fmt::Write as _;
use std::path::Path;

/// Mean and standard deviation (ddof 0) of `v`.
fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n;
    (m, var.sqrt())
}

/// The mean liveliness of an entry's test recordings (`None` in older results).
fn entry_liveliness(e: &Entry) -> Option<[f64; 3]> {
    let l: Vec<Liveliness> = e
        .speakers
        .iter()
        .flat_map(|s| &s.test)
        .map(|t| t.liveliness)
        .collect::<Option<_>>()?;
    mean_of(&l)
}

fn mean_of(l: &[Liveliness]) -> Option<[f64; 3]> {
    if l.is_empty() {
        return None;
    }
    let n = l.len() as f64;
    let m = |f: fn(&Liveliness) -> f64| l.iter().map(f).sum::<f64>() / n;
    Some([
        m(|x| x.frozen_speech),
        m(|x| x.frozen_pause),
        m(|x| x.power_above_1hz),
    ])
}

/// Per seed, the mean over an entry's speakers of `f` of their alive scores (`white`: of the
/// white-noise alternative); `None` without alive scores.
fn per_seed(e: &Entry, white: bool, f: fn(&AliveSeedScores) -> f64) -> Option<Vec<f64>> {
    let runs: Vec<&Vec<AliveSeedScores>> = e
        .speakers
        .iter()
        .map(|s| {
            s.alive
                .as_ref()
                .map(|a| if white { &a.white } else { &a.ar })
        })
        .collect::<Option<_>>()?;
    let seeds = runs.iter().map(|r| r.len()).min()?;
    let n = runs.len() as f64;
    Some(
        (0..seeds)
            .map(|k| runs.iter().map(|r| f(&r[k])).sum::<f64>() / n)
            .collect(),
    )
}

/// Mean test-recording value of `f` of the deterministic scores.
fn det(e: &Entry, f: fn(&hms_system::RecordingScores) -> f64) -> f64 {
    let t: Vec<_> = e.speakers.iter().flat_map(|s| &s.test).collect();
    t.iter().map(|t| f(t)).sum::<f64>() / t.len().max(1) as f64
}

/// Appends the alive-motion section to the report `s` (nothing for results without
/// liveliness, written before it was measured).
pub(crate) fn section(s: &mut String, r: &Results) {
    let orig: Option<Vec<Liveliness>> = r.original.iter().map(|o| o.liveliness).collect();
    let Some(orig) = orig.and_then(|o| mean_of(&o)) else {
        return;
    };
    let threshold = {
        let t: Vec<f64> = r
            .original
            .iter()
            .filter_map(|o| o.liveliness.map(|l| l.threshold))
            .collect();
        mean_sd(&t).0
    };
    let pauses = {
        let t: Vec<f64> = r
            .original
            .iter()
            .filter_map(|o| o.liveliness.map(|l| l.pause_share))
            .collect();
        mean_sd(&t).0
    };
    let _ = writeln!(s, "\n## Liveliness: frozen head and fast motion\n");
    let _ = writeln!(
        s,
        "Frozen: the share of frames in runs of at least {} frames ({:.1} s) whose angular speed is below the original recording's {:.0}th speed percentile (mean {threshold:.2} deg/s over the test recordings), in speech and in pauses. A pause: at least {} frames unvoiced (voicing < {}) and quieter than the recording's median energy ({:.0}% of the test frames). Power > 1 Hz: the share of the motion's power above 1 Hz (Welch, {}-frame Hann segments). After post-processing, mean over test recordings.\n",
        hms_system::format::FROZEN_MIN_FRAMES,
        hms_system::format::FROZEN_MIN_FRAMES as f64 / 100.0,
        hms_system::format::FROZEN_QUANTILE * 100.0,
        hms_system::alive::MIN_PAUSE_FRAMES,
        hms_system::alive::VOICING_THRESHOLD,
        pauses * 100.0,
        hms_cca::WELCH_SEGMENT,
    );
    let _ = writeln!(
        s,
        "| | frozen in speech | frozen in pauses | power > 1 Hz |"
    );
    let _ = writeln!(s, "|---|---|---|---|");
    let _ = writeln!(
        s,
        "| original | {:.3} | {:.3} | {:.3} |",
        orig[0], orig[1], orig[2]
    );
    for e in r.entries() {
        if let Some(l) = entry_liveliness(e) {
            let _ = writeln!(
                s,
                "| {} | {:.3} | {:.3} | {:.3} |",
                e.name, l[0], l[1], l[2]
            );
        }
    }
    alive_table(s, r, orig);
}

/// The systems' deterministic rows beside their alive ones.
fn alive_table(s: &mut String, r: &Results, orig: [f64; 3]) {
    let with: Vec<&Entry> = r
        .systems
        .iter()
        .filter(|e| e.speakers.iter().all(|x| x.alive.is_some()))
        .collect();
    if with.is_empty() {
        return;
    }
    let k = with[0].speakers[0].alive.as_ref().map_or(1.0, |a| a.k);
    let _ = writeln!(
        s,
        "\n## Alive motion beside the deterministic systems\n\nAlive: the system's post-processed output with its high band (the output minus its quadratic Savitzky-Golay smoothing over a window chosen per speaker on the validation recordings) replaced by K = {k} times a sample of its speakers' alive models (an AR process per angle fitted to the high band of the original training recordings, the innovations' scale for speech and pauses apart; `hms_system::alive`), mean ± standard deviation over seeds 0..{}. White: white noise of the same scale instead. The paper tables above keep the deterministic scores.\n",
        hms_system::format::ALIVE_SEEDS - 1
    );
    let _ = writeln!(s, "| | windows | AR orders (p, y, r) | local CCA post | global CCA post | Hellinger vel. | Hellinger acc. | frozen in speech | frozen in pauses | power > 1 Hz |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    for e in &with {
        let _ = writeln!(
            s,
            "| {} | | | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
            e.name,
            det(e, |t| t.post.local),
            det(e, |t| t.post.global),
            det(e, |t| t.motion.hellinger_velocity),
            det(e, |t| t.motion.hellinger_acceleration),
            entry_liveliness(e).map_or(f64::NAN, |l| l[0]),
            entry_liveliness(e).map_or(f64::NAN, |l| l[1]),
            entry_liveliness(e).map_or(f64::NAN, |l| l[2]),
        );
        let orders: Vec<String> = e
            .speakers
            .iter()
            .filter_map(|x| x.alive.as_ref())
            .map(|a| format!("{}/{}/{}", a.orders[0], a.orders[1], a.orders[2]))
            .collect();
        let windows: Vec<String> = e
            .speakers
            .iter()
            .filter_map(|x| x.alive.as_ref())
            .map(|a| a.window.to_string())
            .collect();
        for (label, white) in [("alive", false), ("white", true)] {
            let cell = |f: fn(&AliveSeedScores) -> f64| {
                per_seed(e, white, f).map_or("-".into(), |v| {
                    let (m, sd) = mean_sd(&v);
                    format!("{m:.3} ± {sd:.3}")
                })
            };
            let _ = writeln!(
                s,
                "| {} ({label}) | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                e.name,
                windows.join(", "),
                if white {
                    "0".to_string()
                } else {
                    orders.join(", ")
                },
                cell(|x| x.local_cca_post),
                cell(|x| x.global_cca_post),
                cell(|x| x.hellinger_velocity),
                cell(|x| x.hellinger_acceleration),
                cell(|x| x.frozen_speech),
                cell(|x| x.frozen_pause),
                cell(|x| x.power_above_1hz),
            );
        }
    }
    window_table(s, &with);
    hold_table(s, &with);
    frozen_table(s, &with, orig);
}

/// The alive motion's frozen time over many seeds beside the original's.
fn frozen_table(s: &mut String, with: &[&Entry], orig: [f64; 3]) {
    let rows: Vec<(&str, Vec<f64>, Vec<f64>)> = with
        .iter()
        .filter_map(|e| {
            let d: Vec<_> = e
                .speakers
                .iter()
                .map(|x| x.alive.as_ref().and_then(|a| a.frozen.as_ref()))
                .collect::<Option<_>>()?;
            let seeds = d.iter().map(|f| f.pause.len().min(f.speech.len())).min()?;
            let n = d.len() as f64;
            let mean = |f: fn(&hms_system::FrozenDraws) -> &Vec<f64>| -> Vec<f64> {
                (0..seeds)
                    .map(|k| d.iter().map(|x| f(x)[k]).sum::<f64>() / n)
                    .collect()
            };
            Some((e.name.as_str(), mean(|f| &f.speech), mean(|f| &f.pause)))
        })
        .collect();
    let Some(seeds) = rows.iter().map(|r| r.2.len()).min().filter(|&n| n > 0) else {
        return;
    };
    let _ = writeln!(
        s,
        "\nThe alive motion's frozen time over seeds 0..{}: a hold is rare (about one per test recording), so its share varies from seed to seed by more than the table above can settle. Mean ± standard deviation over the seeds, and the standard error of the mean.\n",
        seeds - 1
    );
    let _ = writeln!(
        s,
        "| | frozen in speech | frozen in pauses | its standard error | pauses against the original |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|");
    let _ = writeln!(s, "| original | {:.4} | {:.4} | | |", orig[0], orig[1]);
    for (name, speech, pause) in &rows {
        let (sm, ssd) = mean_sd(speech);
        let (pm, psd) = mean_sd(pause);
        let ratio = if orig[1] > 0.0 {
            format!("{:+.0}%", (pm / orig[1] - 1.0) * 100.0)
        } else {
            "-".into()
        };
        let _ = writeln!(
            s,
            "| {name} (alive) | {sm:.4} ± {ssd:.4} | {pm:.4} ± {psd:.4} | {:.4} | {ratio} |",
            psd / (pause.len() as f64).sqrt()
        );
    }
}

/// The holds each speaker's model learnt: from the original alone, so one system's models
/// show them.
fn hold_table(s: &mut String, with: &[&Entry]) {
    let Some(e) = with.iter().find(|e| {
        e.speakers
            .iter()
            .any(|x| x.alive.as_ref().is_some_and(|a| a.holds.is_some()))
    }) else {
        return;
    };
    let _ = writeln!(
        s,
        "\nHolds: in a pause the head holds its pose for a duration drawn from the original's frozen runs in the training pauses; a hold starts at a pause frame with the probability under which the holds fill the same share of the training pauses as the original's frozen runs (speech ends a hold, and the frame after a hold moves).\n"
    );
    let _ = writeln!(
        s,
        "| speaker | holds in training pauses | mean hold (s) | frozen in training pauses | onset per pause frame |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|");
    for x in &e.speakers {
        let Some(h) = x.alive.as_ref().and_then(|a| a.holds.as_ref()) else {
            continue;
        };
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} | {:.4} | {:.2e} |",
            x.speaker,
            h.count,
            h.mean_frames / 100.0,
            h.pause_share,
            h.onset
        );
    }
}

/// How each speaker's high-band window was chosen: every candidate's validation scores.
fn window_table(s: &mut String, with: &[&Entry]) {
    let _ = writeln!(
        s,
        "\nThe window choice, on the validation recordings (means over seeds 0..{}): the lowest mean of the two Hellinger distances among the windows whose local CCA after post-processing lies at most {} below the deterministic output's (`*`: chosen).\n",
        hms_system::format::ALIVE_SEEDS - 1,
        hms_system::format::ALIVE_CCA_SLACK
    );
    let _ = writeln!(
        s,
        "| system | speaker | window (frames) | local CCA post | Hellinger vel. | Hellinger acc. |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for e in with {
        for x in &e.speakers {
            let Some(a) = &x.alive else { continue };
            for w in &a.windows {
                let _ = writeln!(
                    s,
                    "| {} | {} | {}{} | {:.3} | {:.3} | {:.3} |",
                    e.name,
                    x.speaker,
                    w.window,
                    if w.window == a.window { " *" } else { "" },
                    w.local_cca_post,
                    w.hellinger_velocity,
                    w.hellinger_acceleration
                );
            }
        }
    }
}

/// Writes the alive motion of seed 0 (entries `"<system> (alive)"`) as `.npy` under
/// `out/motion/<entry>/`, for the plots and for listening tests.
pub(crate) fn write_motion(out: &Path, motion: &[TestMotion]) -> Result<()> {
    for m in motion.iter().filter(|m| m.entry.ends_with(" (alive)")) {
        let dir = out.join("motion").join(&m.entry);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let t = Track::with_start(m.post.clone(), 100.0, m.start, vec!["pitch", "yaw", "roll"])?;
        let mut extra = serde_json::Map::new();
        extra.insert("system".into(), m.entry.clone().into());
        extra.insert("speaker".into(), m.speaker.clone().into());
        extra.insert("alive_k".into(), hms_system::format::ALIVE_K.into());
        extra.insert("alive_seed".into(), 0.into());
        t.write_npy(&hms_track::id_path(&dir, "", &m.recording, ".npy")?, extra)?;
    }
    Ok(())
}

/// `plots` with the alive motion plots of every system added (drawn unless `no_plots`; after
/// [`crate::plots::draw_all`], which registers the font).
pub(crate) fn with_plots(
    out: &Path,
    r: &Results,
    mut plots: Vec<Plot>,
    no_plots: bool,
) -> Result<Vec<Plot>> {
    if no_plots {
        return Ok(plots);
    }
    let Some(rec) = r
        .systems
        .first()
        .and_then(|e| e.speakers.first())
        .and_then(|s| s.test.first())
        .map(|t| t.recording.clone())
    else {
        return Ok(plots);
    };
    let read =
        |entry: &str| Track::read_npy(&out.join("motion").join(entry).join(format!("{rec}.npy")));
    let Ok((orig, _)) = read("original") else {
        return Ok(plots);
    };
    for e in &r.systems {
        let (Ok((det, _)), Ok((alive, _))) = (read(&e.name), read(&format!("{} (alive)", e.name)))
        else {
            continue;
        };
        let name = format!("motion-alive-{}.png", e.name);
        let path = out.join("plots").join(&name);
        let tmp = out
            .join("plots")
            .join(format!(".{name}.tmp-{}.png", std::process::id()));
        let drawn = motion_plot(&tmp, &e.name, &rec, [&orig, &det, &alive]);
        if drawn.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        drawn?;
        std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))?;
        plots.push(Plot {
            file: format!("plots/{name}"),
            what: format!(
                "{}: original, deterministic and alive (K = 1, seed 0) pitch, yaw, roll on a 20 s excerpt of {rec}",
                e.name
            ),
        });
    }
    Ok(plots)
}

fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("drawing: {e}")
}

/// Original, deterministic and alive motion of one system on a 20 s excerpt.
fn motion_plot(path: &Path, system: &str, recording: &str, series: [&Track; 3]) -> Result<()> {
    let n = series.iter().map(|t| t.n_frames()).min().unwrap_or(0);
    if n < 2 {
        return Err(anyhow!("{recording}: too few frames to plot"));
    }
    let len = (crate::plots::EXCERPT_S * 100.0) as usize;
    let ex = if n <= len {
        0..n
    } else {
        (n - len) / 2..(n - len) / 2 + len
    };
    let root = BitMapBackend::new(path, (1200, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (title, body) = root.split_vertically(50);
    title
        .draw_text(
            &format!("{system}: original, deterministic and alive head motion, test recording {recording}"),
            &("sans-serif", 24).into_font().color(&BLACK),
            (20, 15),
        )
        .map_err(err)?;
    let styles = [
        ("original", BLACK),
        ("deterministic", RGBColor(31, 119, 180)),
        ("alive (K = 1, seed 0)", RGBColor(214, 39, 40)),
    ];
    let t0 = series[0].time_of(ex.start);
    let t1 = series[0].time_of(ex.end - 1);
    for (k, panel) in body.split_evenly((3, 1)).iter().enumerate() {
        let vals = ex
            .clone()
            .flat_map(|i| series.iter().map(move |s| s.data()[[i, k]]));
        let (lo, hi) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
        let pad = ((hi - lo) * 0.05).max(1e-3);
        let mut chart = ChartBuilder::on(panel)
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(t0..t1, lo - pad..hi + pad)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(format!("{} (deg)", ["pitch", "yaw", "roll"][k]))
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(err)?;
        for (s, (label, c)) in series.iter().zip(styles) {
            chart
                .draw_series(LineSeries::new(
                    ex.clone().map(|i| (s.time_of(i), s.data()[[i, k]])),
                    c.stroke_width(2),
                ))
                .map_err(err)?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_spread_are_those_of_the_seeds() {
        let (m, sd) = mean_sd(&[1.0, 2.0, 3.0]);
        assert!((m - 2.0).abs() < 1e-12);
        assert!((sd - (2.0f64 / 3.0).sqrt()).abs() < 1e-12);
    }
}
