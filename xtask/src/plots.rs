//! PNG plots of an experiment (plotters, bitmap backend, the embedded DejaVu Sans font, so
//! nothing is needed from the system at run time): original vs synthesised motion on a test
//! excerpt per system, local CCA over time, global and local CCA per speaker as grouped bars,
//! and every network's training and validation loss per epoch.

use anyhow::{anyhow, Context, Result};
use hms_system::{EntryKind, Results};
use hms_track::Track;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};
use std::path::{Path, PathBuf};

/// The font every plot uses, registered once.
static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

fn font() -> Result<()> {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *DONE.get_or_init(|| register_font("sans-serif", FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(anyhow!("the embedded DejaVu Sans font could not be loaded"))
    }
}

/// Seconds of the motion excerpt.
pub(crate) const EXCERPT_S: f64 = 20.0;

/// Distinct colours for up to 10 series (then they repeat).
fn colour(i: usize) -> RGBColor {
    const P: [RGBColor; 10] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
    ];
    P[i % P.len()]
}

fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("drawing: {e}")
}

/// Draws the series labels of `chart` in its upper right corner.
fn legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    size: u32,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", size))
        .draw()
        .map_err(err)
}

fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-6);
    (lo - pad, hi + pad)
}

/// The start frame of the excerpt of `n` frames: 20 s from the middle of the recording, or
/// the whole of a shorter one.
fn excerpt(n: usize) -> std::ops::Range<usize> {
    let len = (EXCERPT_S * 100.0) as usize;
    if n <= len {
        return 0..n;
    }
    let start = (n - len) / 2;
    start..start + len
}

/// Original vs synthesised pitch, yaw and roll of one system on one test recording.
fn motion_plot(
    path: &Path,
    system: &str,
    recording: &str,
    orig: &Track,
    synth: &Track,
) -> Result<()> {
    let n = orig.n_frames().min(synth.n_frames());
    let ex = excerpt(n);
    let root = BitMapBackend::new(path, (1200, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (title, body) = root.split_vertically(50);
    title
        .draw_text(
            &format!(
                "{system}: original vs synthesised head motion, test recording {recording} ({:.0}-{:.0} s)",
                orig.time_of(ex.start),
                orig.time_of(ex.end - 1)
            ),
            &("sans-serif", 24).into_font().color(&BLACK),
            (20, 15),
        )
        .map_err(err)?;
    for (k, panel) in body.split_evenly((3, 1)).iter().enumerate() {
        let name = ["pitch", "yaw", "roll"][k];
        let t = |i: usize| orig.time_of(i);
        let (lo, hi) = range(
            ex.clone()
                .flat_map(|i| [orig.data()[[i, k]], synth.data()[[i, k]]]),
        );
        let mut chart = ChartBuilder::on(panel)
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(t(ex.start)..t(ex.end - 1), lo..hi)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(format!("{name} (deg)"))
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new(
                ex.clone().map(|i| (t(i), orig.data()[[i, k]])),
                BLACK.stroke_width(2),
            ))
            .map_err(err)?
            .label("original")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        chart
            .draw_series(LineSeries::new(
                ex.clone().map(|i| (t(i), synth.data()[[i, k]])),
                colour(1).stroke_width(2),
            ))
            .map_err(err)?
            .label(format!("{system} (post-processed)"))
            .legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour(1).stroke_width(2))
            });
        legend(&mut chart, 14)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Local CCA over time of every entry on one test recording.
fn local_cca_plot(path: &Path, r: &Results, recording: &str) -> Result<()> {
    let mut series: Vec<(String, Vec<f64>)> = Vec::new();
    for e in r.entries() {
        if matches!(e.kind, EntryKind::Untrained(_)) {
            continue;
        }
        if let Some(t) = e
            .speakers
            .iter()
            .flat_map(|s| &s.test)
            .find(|t| t.recording == recording)
        {
            series.push((e.name.clone(), t.post.local_trace.clone()));
        }
    }
    let len = series.iter().map(|s| s.1.len()).max().unwrap_or(0);
    if len < 2 {
        return Ok(());
    }
    let step = hms_system::format::LOCAL_CCA_STRIDE as f64 / 100.0;
    let (lo, hi) = range(series.iter().flat_map(|s| s.1.iter().copied()));
    let root = BitMapBackend::new(path, (1200, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("Local CCA over time (300-frame windows, after post-processing), {recording}"),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..(len - 1) as f64 * step, lo.min(0.0)..hi.max(0.5))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("window start (s)")
        .y_desc("local CCA")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    for (i, (name, v)) in series.iter().enumerate() {
        let c = colour(i);
        let style = if name.starts_with("linear") {
            c.stroke_width(1)
        } else {
            c.stroke_width(2)
        };
        chart
            .draw_series(LineSeries::new(
                v.iter().enumerate().map(|(k, &y)| (k as f64 * step, y)),
                style,
            ))
            .map_err(err)?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }
    legend(&mut chart, 14)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Global and local CCA (after post-processing) per speaker and entry, as grouped bars.
fn bars_plot(path: &Path, r: &Results) -> Result<()> {
    let entries: Vec<_> = r.entries().collect();
    let mut groups: Vec<String> = r.corpus.speakers.clone();
    groups.push("mean".into());
    let root = BitMapBackend::new(path, (1400, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let panels = root.split_evenly((2, 1));
    let n = entries.len().max(1) as f64;
    for (pi, panel) in panels.iter().enumerate() {
        let (what, pick): (&str, fn(&hms_system::ScoreSummary) -> f64) = if pi == 0 {
            ("global CCA", |s| s.global_cca_post)
        } else {
            ("local CCA", |s| s.local_cca_post)
        };
        let value = |e: &hms_system::Entry, g: usize| -> f64 {
            if g < r.corpus.speakers.len() {
                e.speakers
                    .iter()
                    .find(|s| s.speaker == r.corpus.speakers[g])
                    .map_or(f64::NAN, |s| pick(&s.mean))
            } else {
                pick(&e.mean)
            }
        };
        let top = entries
            .iter()
            .flat_map(|e| (0..groups.len()).map(move |g| value(e, g)))
            .filter(|v| v.is_finite())
            .fold(0.1f64, f64::max)
            * 1.15;
        let labels = groups.clone();
        let mut chart = ChartBuilder::on(panel)
            .caption(
                format!("{what} per speaker (after post-processing), systems, untrained controls and linear baselines"),
                ("sans-serif", 20),
            )
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(-0.5..(groups.len() as f64 - 0.5), 0.0..top)
            .map_err(err)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(groups.len() * 2 + 1)
            .x_label_formatter(&|x| {
                let k = x.round();
                if (x - k).abs() < 1e-6 && k >= 0.0 && (k as usize) < labels.len() {
                    labels[k as usize].clone()
                } else {
                    String::new()
                }
            })
            .y_desc(what)
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(err)?;
        let width = 0.8 / n;
        for (i, e) in entries.iter().enumerate() {
            let c = colour(i);
            let fill = if matches!(e.kind, EntryKind::Untrained(_)) {
                c.mix(0.35).filled()
            } else {
                c.filled()
            };
            chart
                .draw_series((0..groups.len()).filter_map(|g| {
                    let v = value(e, g);
                    v.is_finite().then(|| {
                        let x0 = g as f64 - 0.4 + i as f64 * width;
                        Rectangle::new([(x0, 0.0), (x0 + width * 0.9, v.max(0.0))], fill)
                    })
                }))
                .map_err(err)?
                .label(e.name.clone())
                .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], fill));
        }
        legend(&mut chart, 12)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Training and validation loss per epoch of every network, one panel per kind.
fn loss_plot(path: &Path, r: &Results) -> Result<()> {
    let mut panels: Vec<(String, Vec<(String, &hms_nets::TrainReport)>)> = Vec::new();
    if let Some(b) = &r.bottleneck {
        panels.push((
            "bottleneck net (all speakers)".into(),
            vec![("all".into(), &b.report)],
        ));
    }
    for e in &r.systems {
        let nets: Vec<_> = e
            .speakers
            .iter()
            .filter_map(|s| s.net.as_ref().map(|n| (s.speaker.clone(), &n.report)))
            .collect();
        panels.push((format!("{} speaker nets", e.name), nets));
    }
    if panels.is_empty() {
        return Ok(());
    }
    let cols = 2usize.min(panels.len());
    let rows = panels.len().div_ceil(cols);
    let root = BitMapBackend::new(path, (700 * cols as u32, 420 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let areas = root.split_evenly((rows, cols));
    for ((title, nets), area) in panels.iter().zip(areas.iter()) {
        let epochs = nets
            .iter()
            .map(|n| n.1.epochs.len())
            .max()
            .unwrap_or(1)
            .max(1);
        let (lo, hi) = range(nets.iter().flat_map(|n| {
            std::iter::once(n.1.initial_valid_loss)
                .chain(n.1.epochs.iter().flat_map(|e| [e.train_loss, e.valid_loss]))
        }));
        let mut chart = ChartBuilder::on(area)
            .caption(title.clone(), ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..epochs as f64, lo..hi)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("epoch (0 = initial)")
            .y_desc("loss (sum over the 9 outputs)")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(err)?;
        for (i, (spk, rep)) in nets.iter().enumerate() {
            let c = colour(i);
            let train = c.mix(0.45).stroke_width(1);
            chart
                .draw_series(LineSeries::new(
                    rep.epochs.iter().map(|e| (e.epoch as f64, e.train_loss)),
                    train,
                ))
                .map_err(err)?
                .label(format!("{spk} train"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], train));
            let valid = c.stroke_width(2);
            chart
                .draw_series(LineSeries::new(
                    std::iter::once((0.0, rep.initial_valid_loss))
                        .chain(rep.epochs.iter().map(|e| (e.epoch as f64, e.valid_loss))),
                    valid,
                ))
                .map_err(err)?
                .label(format!("{spk} valid (best epoch {})", rep.best_epoch))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], valid));
        }
        legend(&mut chart, 11)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// A plot written, with what it shows.
pub(crate) struct Plot {
    /// Path relative to the results folder.
    pub(crate) file: String,
    /// One line on what it shows.
    pub(crate) what: String,
}

/// Draws every plot of the results in `out` (reading the motion files under `out/motion/`)
/// into `out/plots/`; returns what was drawn.
pub(crate) fn draw_all(out: &Path, r: &Results) -> Result<Vec<Plot>> {
    font()?;
    let dir = out.join("plots");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut plots = Vec::new();
    let tmp =
        |name: &str| -> PathBuf { dir.join(format!(".{name}.tmp-{}.png", std::process::id())) };
    let mut put = |name: &str, what: String, draw: &dyn Fn(&Path) -> Result<()>| -> Result<()> {
        let t = tmp(name);
        let result = draw(&t).and_then(|()| {
            if !t.exists() {
                return Ok(false);
            }
            std::fs::rename(&t, dir.join(name)).with_context(|| format!("writing {name}"))?;
            Ok(true)
        });
        if result.is_err() {
            let _ = std::fs::remove_file(&t);
        }
        if !result? {
            return Ok(());
        }
        plots.push(Plot {
            file: format!("plots/{name}"),
            what,
        });
        Ok(())
    };
    // The first test recording of the first speaker.
    let rec = r
        .systems
        .first()
        .and_then(|e| e.speakers.first())
        .and_then(|s| s.test.first())
        .map(|t| t.recording.clone());
    if let Some(rec) = &rec {
        let orig_path = out.join("motion/original").join(format!("{rec}.npy"));
        if let Ok((orig, _)) = Track::read_npy(&orig_path) {
            for e in &r.systems {
                let p = out.join("motion").join(&e.name).join(format!("{rec}.npy"));
                let Ok((synth, _)) = Track::read_npy(&p) else {
                    continue;
                };
                let name = format!("motion-{}.png", e.name);
                put(
                    &name,
                    format!(
                        "{}: original vs synthesised pitch, yaw, roll on a 20 s excerpt of {rec}",
                        e.name
                    ),
                    &|p| motion_plot(p, &e.name, rec, &orig, &synth),
                )?;
            }
        }
        put(
            "local-cca.png",
            format!("local CCA over time on {rec}, every system and baseline"),
            &|p| local_cca_plot(p, r, rec),
        )?;
    }
    put(
        "cca-bars.png",
        "global and local CCA per speaker, systems, controls and baselines".into(),
        &|p| bars_plot(p, r),
    )?;
    put(
        "losses.png",
        "training and validation loss per epoch of every network".into(),
        &|p| loss_plot(p, r),
    )?;
    Ok(plots)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_excerpt_is_20_s_from_the_middle_or_the_whole_of_a_shorter_recording() {
        assert_eq!(excerpt(24_000), 11_000..13_000);
        assert_eq!(excerpt(2_000), 0..2_000);
        assert_eq!(excerpt(350), 0..350);
    }

    #[test]
    fn a_motion_plot_of_a_recording_shorter_than_the_excerpt_is_drawn() {
        font().unwrap();
        let dir = std::env::temp_dir().join(format!("hms-plots-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let t = Track::new(
            ndarray::Array2::from_shape_fn((350, 3), |(t, j)| ((t + j) as f64 * 0.05).sin()),
            100.0,
            vec!["pitch", "yaw", "roll"],
        )
        .unwrap();
        let p = dir.join("m.png");
        motion_plot(&p, "dnn", "short", &t, &t).unwrap();
        assert!(std::fs::metadata(&p).unwrap().len() > 1000);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
