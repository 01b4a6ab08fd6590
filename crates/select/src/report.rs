//! The `select` computation end to end, its JSON report, the pictures
//! (score heatmap per phase as in the paper's Fig. 11, AII/ADI curves as in
//! Fig. 7) and the rig-layout fragment.

use super::exact::{self, Limits};
use super::{EventFrame, ScoreMatrix, SelectionError, assignment, forward_pass, max_set, min_set, mse, reverse_pass};
use gaitrig_core::body::{GaitEvent, Phase, Side};
use plotters::prelude::*;
use serde::Serialize;
use std::path::Path;

/// A forward step, with camera names.
#[derive(Debug, Clone, Serialize)]
pub struct ForwardJson {
    /// The set.
    pub cameras: Vec<String>,
    /// The camera added (null for the minimum set).
    pub added: Option<String>,
    /// MSE, mm^2.
    pub mse: f64,
    /// AII, 0..1.
    pub aii: f64,
}

/// A reverse step, with camera names.
#[derive(Debug, Clone, Serialize)]
pub struct ReverseJson {
    /// The set.
    pub cameras: Vec<String>,
    /// The camera removed (null for the forward set).
    pub removed: Option<String>,
    /// MSE, mm^2.
    pub mse: f64,
    /// ADI.
    pub adi: f64,
}

/// An exact optimum, with camera names.
#[derive(Debug, Clone, Serialize)]
pub struct OptimalJson {
    /// Set size.
    pub k: usize,
    /// The cameras.
    pub cameras: Vec<String>,
    /// MSE, mm^2.
    pub mse: f64,
    /// Optimality proven.
    pub proven: bool,
    /// MSE of the greedy forward-pass set of this size, if the pass has one.
    pub greedy_mse: Option<f64>,
    /// (greedy - optimum) / optimum, if the pass has a set of this size.
    pub greedy_gap: Option<f64>,
    /// Branch-and-bound nodes.
    pub nodes: u64,
    /// Wall time, seconds.
    pub seconds: f64,
}

/// The whole `select` result (JSON keys as issue 7 lists them, plus a few).
#[derive(Debug, Clone, Serialize)]
pub struct SelectReport {
    /// Format version.
    pub version: u32,
    /// Where the scores came from (the scores file's comment lines).
    pub provenance: Vec<String>,
    /// Minimum set.
    pub min_set: Vec<String>,
    /// Maximum set.
    pub max_set: Vec<String>,
    /// Forward pass.
    pub forward: Vec<ForwardJson>,
    /// The step the forward pass stops at.
    pub forward_stop: ForwardJson,
    /// Reverse pass.
    pub reverse: Vec<ReverseJson>,
    /// The step the reverse pass stops at.
    pub reverse_stop: ReverseJson,
    /// Per keyframe, the camera of the final (reverse-stop) set.
    pub assignment: Vec<String>,
    /// Per keyframe, the camera of the forward-stop set.
    pub forward_assignment: Vec<String>,
    /// Exact optimum for every k from the minimum- to the maximum-set size.
    pub optimal: Vec<OptimalJson>,
}

/// Runs the framework. `reverse` is the matrix of the reverse pass (the
/// repaired scores) or `None` for the same matrix; its cameras must match.
pub fn run(
    m: &ScoreMatrix,
    events: &[EventFrame],
    reverse: Option<&ScoreMatrix>,
    aii_step: f64,
    adi_max: f64,
    limits: &Limits,
    provenance: Vec<String>,
) -> Result<SelectReport, SelectionError> {
    if let Some(r) = reverse
        && (r.cameras != m.cameras || r.frames() != m.frames())
    {
        return Err(SelectionError::Matrix {
            reason: "the reverse-pass scores must list the same cameras and keyframes".into(),
        });
    }
    if let Some(e) = events.iter().find(|e| e.keyframe >= m.frames()) {
        return Err(SelectionError::Matrix {
            reason: format!("event keyframe {} beyond {} keyframes", e.keyframe + 1, m.frames()),
        });
    }
    let names = |s: &[usize]| s.iter().map(|&c| m.cameras[c].clone()).collect::<Vec<_>>();
    let min = min_set(m, events);
    let max = max_set(m);
    let (fw, fstop) = forward_pass(m, &min, &max, aii_step);
    let rm = reverse.unwrap_or(m);
    let (rv, rstop) = reverse_pass(rm, &fw[fstop].cameras, &min, adi_max);
    let fj = |s: &super::ForwardStep| ForwardJson {
        cameras: names(&s.cameras),
        added: s.added.map(|c| m.cameras[c].clone()),
        mse: s.mse,
        aii: s.aii,
    };
    let rj = |s: &super::ReverseStep| ReverseJson {
        cameras: names(&s.cameras),
        removed: s.removed.map(|c| m.cameras[c].clone()),
        mse: s.mse,
        adi: s.adi,
    };
    let mut optimal = Vec::new();
    for k in min.len().min(max.len())..=max.len().max(min.len()) {
        let t0 = std::time::Instant::now();
        let o = exact::optimum(m, k, limits);
        let greedy = fw.iter().find(|s| s.cameras.len() == k).map(|s| s.mse);
        optimal.push(OptimalJson {
            k,
            cameras: names(&o.cameras),
            mse: o.mse,
            proven: o.proven,
            greedy_mse: greedy,
            greedy_gap: greedy.map(|g| if o.mse > 0.0 { (g - o.mse) / o.mse } else { 0.0 }),
            nodes: o.nodes,
            seconds: t0.elapsed().as_secs_f64(),
        });
    }
    Ok(SelectReport {
        version: 1,
        provenance,
        min_set: names(&min),
        max_set: names(&max),
        forward: fw.iter().map(fj).collect(),
        forward_stop: fj(&fw[fstop]),
        reverse: rv.iter().map(rj).collect(),
        reverse_stop: rj(&rv[rstop]),
        assignment: names(&assignment(m, &rv[rstop].cameras)),
        forward_assignment: names(&assignment(m, &fw[fstop].cameras)),
        optimal,
    })
}

/// The phase of every keyframe, from the reference (right) foot's events;
/// `None` where the events do not bound it.
pub fn keyframe_phases(events: &[EventFrame], frames: usize) -> Vec<Option<Phase>> {
    let at = |e: GaitEvent| events.iter().find(|x| x.event == e && x.foot == Side::Right).map(|x| x.keyframe);
    (0..frames)
        .map(|f| {
            Phase::ALL.into_iter().find(|p| {
                let (a, b) = p.bounds();
                match (at(a), at(b)) {
                    (Some(a), Some(b)) if a <= b => f >= a && f < b,
                    (Some(a), Some(b)) => f >= a || f < b,
                    _ => false,
                }
            })
        })
        .collect()
}

/// A drawing backend's error (`plotters`' errors are generic over the backend).
type DrawError = Box<dyn std::error::Error + Send + Sync>;

fn draw_err(path: &Path) -> impl FnOnce(DrawError) -> SelectionError {
    let path = path.to_path_buf();
    move |source| SelectionError::Plot { source, path }
}

/// Mean score per phase over (angle, height): `[phase][height][angle]`, with
/// the sorted distinct angles and heights.
pub fn phase_grid(m: &ScoreMatrix, phases: &[Option<Phase>]) -> (Vec<f64>, Vec<f64>, Vec<Vec<Vec<f64>>>) {
    let mut angles: Vec<f64> = m.angle_deg.clone();
    angles.sort_by(f64::total_cmp);
    angles.dedup();
    let mut heights: Vec<f64> = m.height_m.clone();
    heights.sort_by(f64::total_cmp);
    heights.dedup();
    let mut g = vec![vec![vec![f64::NAN; angles.len()]; heights.len()]; Phase::ALL.len()];
    for (pi, p) in Phase::ALL.iter().enumerate() {
        let frames: Vec<usize> = phases.iter().enumerate().filter(|(_, q)| **q == Some(*p)).map(|(f, _)| f).collect();
        if frames.is_empty() {
            continue;
        }
        for c in 0..m.cameras.len() {
            let hi = heights.iter().position(|&h| h == m.height_m[c]).unwrap_or(0);
            let ai = angles.iter().position(|&a| a == m.angle_deg[c]).unwrap_or(0);
            g[pi][hi][ai] = frames.iter().map(|&f| m.scores[c][f]).sum::<f64>() / frames.len() as f64;
        }
    }
    (angles, heights, g)
}

fn draw_heatmap<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    m: &ScoreMatrix,
    phases: &[Option<Phase>],
    title: &str,
) -> Result<(), DrawError>
where
    DB::ErrorType: 'static,
{
    let (angles, heights, g) = phase_grid(m, phases);
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 22))?;
    let areas = root.split_evenly((2, 3));
    // One colour scale for all phases, so that they compare, from the 2nd
    // to the 95th percentile of every cell: the few worst cells (leg swaps
    // in double support) saturate instead of washing out the others.
    let mut all: Vec<f64> = g.iter().flatten().flatten().copied().filter(|v| v.is_finite()).collect();
    all.sort_by(f64::total_cmp);
    let pct = |x: f64| all.get(((all.len().saturating_sub(1)) as f64 * x).round() as usize).copied();
    let (lo, hi) = (pct(0.02).unwrap_or(0.0), pct(0.95).unwrap_or(1.0));
    for (pi, area) in areas.iter().enumerate() {
        let p = Phase::ALL[pi];
        let vals: Vec<f64> = g[pi].iter().flatten().copied().filter(|v| v.is_finite()).collect();
        let mut sorted = vals.clone();
        sorted.sort_by(f64::total_cmp);
        let q = |x: f64| {
            if sorted.is_empty() { f64::NAN } else { sorted[((sorted.len() - 1) as f64 * x) as usize] }
        };
        let (good, bad) = (q(0.15), q(0.85));
        let mut chart = ChartBuilder::on(area)
            .caption(format!("{}  (green: acceptable, red: avoid)", p.name()), ("sans-serif", 15))
            .margin(6)
            .x_label_area_size(28)
            .y_label_area_size(36)
            .build_cartesian_2d(-0.5..angles.len() as f64 - 0.5, -0.5..heights.len() as f64 - 0.5)?;
        let ang = angles.clone();
        let hts = heights.clone();
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(9)
            .y_labels(heights.len())
            .x_label_formatter(&move |x| ang.get(*x as usize).map_or(String::new(), |a| format!("{a:.0}")))
            .y_label_formatter(&move |y| hts.get(*y as usize).map_or(String::new(), |h| format!("{h:.1}")))
            .x_desc("angle (deg)")
            .y_desc("height (m)")
            .draw()?;
        for (hi_, row) in g[pi].iter().enumerate() {
            for (ai, &v) in row.iter().enumerate() {
                let (x0, y0) = (ai as f64 - 0.5, hi_ as f64 - 0.5);
                let color = if v.is_finite() {
                    let t = if hi > lo { ((v - lo) / (hi - lo)).clamp(0.0, 1.0) } else { 0.5 };
                    ViridisRGB::get_color(1.0 - t)
                } else {
                    RGBColor(200, 200, 200)
                };
                chart.draw_series(std::iter::once(Rectangle::new([(x0, y0), (x0 + 1.0, y0 + 1.0)], color.filled())))?;
                if v.is_finite() && (v <= good || v >= bad) {
                    let c = if v <= good { RGBColor(0, 140, 0) } else { RGBColor(220, 0, 0) };
                    chart.draw_series(std::iter::once(Rectangle::new(
                        [(x0 + 0.08, y0 + 0.08), (x0 + 0.92, y0 + 0.92)],
                        c.stroke_width(2),
                    )))?;
                }
            }
        }
    }
    Ok(root.present()?)
}

/// Writes the heatmap as SVG and PNG (`heatmap.svg`, `heatmap.png` in `dir`).
pub fn write_heatmap(dir: &Path, m: &ScoreMatrix, events: &[EventFrame], label: &str) -> Result<(), SelectionError> {
    let phases = keyframe_phases(events, m.frames());
    let title = format!(
        "Mean evaluation score per gait phase, mm (yellow = low = good, purple = high; scale 2nd-95th percentile) - {label}"
    );
    let svg = dir.join("heatmap.svg");
    draw_heatmap(SVGBackend::new(&svg, (1500, 800)).into_drawing_area(), m, &phases, &title).map_err(draw_err(&svg))?;
    let png = dir.join("heatmap.png");
    draw_heatmap(BitMapBackend::new(&png, (1500, 800)).into_drawing_area(), m, &phases, &title)
        .map_err(draw_err(&png))?;
    Ok(())
}

fn draw_curves<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    r: &SelectReport,
    label: &str,
) -> Result<(), DrawError>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let kmax = r.forward.iter().map(|s| s.cameras.len()).max().unwrap_or(1).max(1);
    let ymax = r.reverse.iter().map(|s| s.adi).filter(|v| v.is_finite()).fold(1.0f64, f64::max).min(3.0) * 100.0;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("Forward (AII) and reverse (ADI) pass ({label})"), ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d(0.5..kmax as f64 + 0.5, 0.0..ymax.max(100.0) * 1.05)?;
    chart.configure_mesh().x_desc("cameras").y_desc("index (%)").draw()?;
    let fw: Vec<(f64, f64)> = r.forward.iter().map(|s| (s.cameras.len() as f64, 100.0 * s.aii)).collect();
    chart
        .draw_series(LineSeries::new(fw.clone(), BLUE.stroke_width(2)))?
        .label("AII (forward)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
    chart.draw_series(fw.iter().map(|&p| Circle::new(p, 4, BLUE.filled())))?;
    let rv: Vec<(f64, f64)> = r
        .reverse
        .iter()
        .filter(|s| s.adi.is_finite())
        .map(|s| (s.cameras.len() as f64, 100.0 * s.adi.min(3.0)))
        .collect();
    chart
        .draw_series(LineSeries::new(rv.clone(), RED.stroke_width(2)))?
        .label("ADI (reverse)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED));
    chart.draw_series(rv.iter().map(|&p| Circle::new(p, 4, RED.filled())))?;
    let fs = r.forward_stop.cameras.len() as f64;
    let rs = r.reverse_stop.cameras.len() as f64;
    chart.draw_series(std::iter::once(PathElement::new(vec![(fs, 0.0), (fs, 100.0)], BLUE.mix(0.4))))?;
    chart.draw_series(std::iter::once(PathElement::new(vec![(rs, 0.0), (rs, 100.0)], RED.mix(0.4))))?;
    chart.configure_series_labels().background_style(WHITE).border_style(BLACK).draw()?;
    Ok(root.present()?)
}

/// Writes the AII/ADI curves (`passes.svg`, `passes.png`).
pub fn write_curves(dir: &Path, r: &SelectReport, label: &str) -> Result<(), SelectionError> {
    let svg = dir.join("passes.svg");
    draw_curves(SVGBackend::new(&svg, (900, 560)).into_drawing_area(), r, label).map_err(draw_err(&svg))?;
    let png = dir.join("passes.png");
    draw_curves(BitMapBackend::new(&png, (900, 560)).into_drawing_area(), r, label).map_err(draw_err(&png))?;
    Ok(())
}

/// The chosen layout as a rig-configuration fragment (`[[camera]]` tables
/// with `id`, `angle_deg`, `height_m`, `radius_m`).
pub fn layout_toml(m: &ScoreMatrix, cameras: &[String], radius_m: f64, provenance: &[String]) -> String {
    let mut s = String::from("# Camera layout chosen by gaitstage select (layout fragment v1).\n");
    for p in provenance {
        s.push_str(&format!("# {p}\n"));
    }
    for (i, name) in cameras.iter().enumerate() {
        let Some(c) = m.cameras.iter().position(|x| x == name) else {
            continue;
        };
        s.push_str(&format!(
            "\n[[camera]]\nid = {}\nangle_deg = {}\nheight_m = {}\nradius_m = {}\n# candidate = \"{}\"\n",
            i,
            m.angle_deg[c],
            m.height_m[c],
            radius_m,
            name.replace('"', "")
        ));
    }
    s
}

/// MSE of a named set (for reporting).
pub fn mse_of(m: &ScoreMatrix, names: &[String]) -> f64 {
    let idx: Vec<usize> = names.iter().filter_map(|n| m.cameras.iter().position(|c| c == n)).collect();
    mse(m, &idx)
}
