//! Plots (SVG and PNG, with `plotters`): the footprint curves with the events
//! marked (the paper's Fig. 15) and the joint angles over the gait cycle
//! against the normative band (Fig. 16).
//!
//! Text needs a system sans-serif font (Debian: `fonts-dejavu-core`).
//!
//! ```no_run
//! use gaitrig_gait::plots::{plot_footprints, FootprintSeries};
//! let s = FootprintSeries { t: vec![0.0, 0.1], pct: [vec![Some(0.0), Some(50.0)], vec![Some(100.0), Some(0.0)]] };
//! plot_footprints(&s, &[], "out/footprint".as_ref()).unwrap();
//! ```

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::GaitError;
use crate::cycles::{CYCLE_POINTS, SideStats};
use crate::events::Event;
use crate::normative::Normative;
use gaitrig_core::body::{GaitEvent, Side};

/// Footprint curves for plotting (% of full contact per frame).
#[derive(Debug, Clone)]
pub struct FootprintSeries {
    /// Times (s).
    pub t: Vec<f64>,
    /// Left and right, % of full contact.
    pub pct: [Vec<Option<f64>>; 2],
}

fn side_color(s: Side) -> RGBColor {
    match s {
        Side::Left => RGBColor(200, 30, 30),
        Side::Right => RGBColor(30, 60, 200),
    }
}

fn perr<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> GaitError + '_ {
    move |e| GaitError::Plot { message: e.to_string(), path: path.into() }
}

/// Writes `<stem>.svg` and `<stem>.png`.
pub fn plot_footprints(s: &FootprintSeries, events: &[Event], stem: &Path) -> Result<[PathBuf; 2], GaitError> {
    let svg = stem.with_extension("svg");
    let png = stem.with_extension("png");
    {
        let root = SVGBackend::new(&svg, (1000, 600)).into_drawing_area();
        draw_footprints(&root, s, events).map_err(perr(&svg))?;
        root.present().map_err(perr(&svg))?;
    }
    {
        let root = BitMapBackend::new(&png, (1000, 600)).into_drawing_area();
        draw_footprints(&root, s, events).map_err(perr(&png))?;
        root.present().map_err(perr(&png))?;
    }
    Ok([svg, png])
}

fn draw_footprints<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    s: &FootprintSeries,
    events: &[Event],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let areas = root.split_evenly((2, 1));
    let (t0, t1) = match (s.t.first(), s.t.last()) {
        (Some(&a), Some(&b)) if b > a => (a, b),
        _ => (0.0, 1.0),
    };
    for (si, side) in [Side::Left, Side::Right].into_iter().enumerate() {
        let area = &areas[si];
        let marked: Vec<&Event> = events.iter().filter(|e| e.side == side && e.event != GaitEvent::CIC).collect();
        let c = RGBColor(220, 0, 0);
        let font = ("sans-serif", 12).into_font().color(&c);
        let w_px: Vec<f64> = marked
            .iter()
            .map(|e| area.estimate_text_size(e.event.name(), &font).map_or(16.0, |(w, _)| w as f64))
            .collect();
        // Head room above the curves for the label rows (x estimated as
        // the chart below will place it).
        let (aw, ah) = area.dim_in_pixel();
        let (left, right) = (60.0, aw as f64 - 10.0);
        let est_x: Vec<f64> = marked.iter().map(|e| left + (e.t - t0) / (t1 - t0) * (right - left)).collect();
        let extra_rows = label_rows(&est_x, &w_px, LABEL_GAP_PX).into_iter().max().unwrap_or(0) as f64;
        let plot_h = (ah as f64 - 90.0).max(60.0);
        let top_value = -5.0 + 120.0 / (1.0 - (extra_rows * LABEL_ROW_PX as f64 / plot_h).min(0.6));
        let mut ch = ChartBuilder::on(area)
            .caption(format!("{} footprint (% of full contact)", side.name()), ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(50)
            .build_cartesian_2d(t0..t1, -5.0..top_value)
            .map_err(|e| e.to_string())?;
        ch.configure_mesh().x_desc("time (s)").y_desc("contact (%)").draw().map_err(|e| e.to_string())?;
        let col = side_color(side);
        // Line segments between present samples.
        let mut seg: Vec<(f64, f64)> = Vec::new();
        let mut segs = Vec::new();
        for (t, v) in s.t.iter().zip(&s.pct[si]) {
            match v {
                Some(v) => seg.push((*t, *v)),
                None if !seg.is_empty() => segs.push(std::mem::take(&mut seg)),
                None => {}
            }
        }
        segs.push(seg);
        for sg in segs {
            ch.draw_series(LineSeries::new(sg, col.stroke_width(2))).map_err(|e| e.to_string())?;
        }
        // Labels in pixels, stacked in rows wherever they would overlap.
        let x_px: Vec<f64> = marked.iter().map(|e| ch.backend_coord(&(e.t, 0.0)).0 as f64).collect();
        let rows = label_rows(&x_px, &w_px, LABEL_GAP_PX);
        let (_, top) = ch.backend_coord(&(t0, top_value));
        for ((e, &row), (&x, &w)) in marked.iter().zip(&rows).zip(x_px.iter().zip(&w_px)) {
            let y = top + 2 + row as i32 * LABEL_ROW_PX;
            let (_, bottom) = ch.backend_coord(&(e.t, -5.0));
            root.draw(&PathElement::new(vec![(x as i32, y + LABEL_ROW_PX - 2), (x as i32, bottom)], c.mix(0.6)))
                .map_err(|e| e.to_string())?;
            root.draw(&Text::new(e.event.name().to_string(), ((x - w / 2.0).round() as i32, y), font.clone()))
                .map_err(|e| e.to_string())?;
        }
    }
    Ok(())
}

/// Gap kept between two event labels in one row, px.
pub const LABEL_GAP_PX: f64 = 3.0;
/// Height of a row of event labels, px.
const LABEL_ROW_PX: i32 = 14;

/// Rows for labels centred at `x` (px) of widths `w` (px): each label, in
/// order of `x`, takes the lowest row where it keeps `gap` px from the
/// label before it in that row, so no two labels overlap however close
/// their events are.
pub fn label_rows(x: &[f64], w: &[f64], gap: f64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..x.len().min(w.len())).collect();
    order.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    let mut right_edge: Vec<f64> = Vec::new();
    let mut rows = vec![0; order.len()];
    for i in order {
        let (lo, hi) = (x[i] - w[i] / 2.0, x[i] + w[i] / 2.0);
        let r = right_edge.iter().position(|&e| lo >= e + gap).unwrap_or(right_edge.len());
        if r == right_edge.len() {
            right_edge.push(hi);
        } else {
            right_edge[r] = hi;
        }
        rows[i] = r;
    }
    rows
}

/// Writes `<stem>.svg` and `<stem>.png`: 3 panels (hip, knee, ankle), mean ± SD
/// per side over the normative mean ± SD band.
pub fn plot_angles(stats: &[SideStats], norm: &Normative, stem: &Path) -> Result<[PathBuf; 2], GaitError> {
    let svg = stem.with_extension("svg");
    let png = stem.with_extension("png");
    {
        let root = SVGBackend::new(&svg, (1200, 420)).into_drawing_area();
        draw_angles(&root, stats, norm).map_err(perr(&svg))?;
        root.present().map_err(perr(&svg))?;
    }
    {
        let root = BitMapBackend::new(&png, (1200, 420)).into_drawing_area();
        draw_angles(&root, stats, norm).map_err(perr(&png))?;
        root.present().map_err(perr(&png))?;
    }
    Ok([svg, png])
}

fn draw_angles<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    stats: &[SideStats],
    norm: &Normative,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let panels = root.split_evenly((1, 3));
    let titles = ["Hip flexion (deg)", "Knee flexion (deg)", "Ankle dorsiflexion (deg)"];
    for j in 0..3 {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for (m, s) in norm.mean[j].iter().zip(&norm.sd[j]) {
            lo = lo.min(m - s);
            hi = hi.max(m + s);
        }
        for st in stats {
            for (m, s) in st.mean[j].iter().zip(&st.sd[j]) {
                lo = lo.min(m - s);
                hi = hi.max(m + s);
            }
        }
        if !lo.is_finite() || !hi.is_finite() {
            (lo, hi) = (-10.0, 10.0);
        }
        let pad = 0.08 * (hi - lo).max(1.0);
        let mut ch = ChartBuilder::on(&panels[j])
            .caption(titles[j], ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(0.0..100.0, (lo - pad)..(hi + pad))
            .map_err(|e| e.to_string())?;
        ch.configure_mesh().x_desc("gait cycle (%)").draw().map_err(|e| e.to_string())?;
        // Normative band.
        let mut band: Vec<(f64, f64)> =
            norm.pct.iter().zip(norm.mean[j].iter().zip(&norm.sd[j])).map(|(&p, (m, s))| (p, m + s)).collect();
        band.extend(norm.pct.iter().zip(norm.mean[j].iter().zip(&norm.sd[j])).rev().map(|(&p, (m, s))| (p, m - s)));
        ch.draw_series(std::iter::once(Polygon::new(band, RGBColor(160, 160, 160).mix(0.35))))
            .map_err(|e| e.to_string())?
            .label("normative ±1 SD")
            .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], RGBColor(160, 160, 160).mix(0.35).filled()));
        for st in stats {
            let col = side_color(st.side);
            let pts = |k: f64| -> Vec<(f64, f64)> {
                (0..CYCLE_POINTS).map(|i| (i as f64, st.mean[j][i] + k * st.sd[j][i])).collect()
            };
            ch.draw_series(LineSeries::new(pts(0.0), col.stroke_width(2)))
                .map_err(|e| e.to_string())?
                .label(format!("{} (n = {})", st.side.name(), st.n))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], col.stroke_width(2)));
            for k in [-1.0, 1.0] {
                ch.draw_series(LineSeries::new(pts(k), col.mix(0.5))).map_err(|e| e.to_string())?;
            }
        }
        ch.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerLeft)
            .draw()
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// However close the events, no two labels of one row overlap, and
        /// a label goes up a row only when the rows below are taken there.
        #[test]
        fn labels_never_overlap(xs in prop::collection::vec(0.0f64..900.0, 0..40), w in 10.0f64..30.0) {
            let ws = vec![w; xs.len()];
            let rows = label_rows(&xs, &ws, LABEL_GAP_PX);
            for i in 0..xs.len() {
                for j in i + 1..xs.len() {
                    if rows[i] == rows[j] {
                        prop_assert!((xs[i] - xs[j]).abs() >= w + LABEL_GAP_PX - 1e-9, "{} {} row {}", xs[i], xs[j], rows[i]);
                    }
                }
                for r in 0..rows[i] {
                    prop_assert!((0..xs.len()).any(|j| j != i && rows[j] == r && (xs[i] - xs[j]).abs() < w + LABEL_GAP_PX));
                }
            }
        }
    }

    #[test]
    fn close_events_stack_and_far_ones_share_a_row() {
        // IC and FF 4 px apart, TO far away.
        let rows = label_rows(&[100.0, 104.0, 400.0], &[16.0, 16.0, 16.0], LABEL_GAP_PX);
        assert_eq!(rows, vec![0, 1, 0]);
    }
}
