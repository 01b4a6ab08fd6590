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

/// A drawing backend's error (`plotters`' errors are generic over the backend).
type DrawError = Box<dyn std::error::Error + Send + Sync>;

fn perr<E: Into<DrawError>>(path: &Path) -> impl Fn(E) -> GaitError + '_ {
    move |e| GaitError::Plot { source: e.into(), path: path.into() }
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
) -> Result<(), DrawError>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let areas = root.split_evenly((2, 1));
    let (t0, t1) = match (s.t.first(), s.t.last()) {
        (Some(&a), Some(&b)) if b > a => (a, b),
        _ => (0.0, 1.0),
    };
    for (si, side) in [Side::Left, Side::Right].into_iter().enumerate() {
        let area = &areas[si];
        let mut ch = ChartBuilder::on(area)
            .caption(format!("{} footprint (% of full contact)", side.name()), ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(50)
            .build_cartesian_2d(t0..t1, -5.0..115.0)?;
        ch.configure_mesh().x_desc("time (s)").y_desc("contact (%)").draw()?;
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
            ch.draw_series(LineSeries::new(sg, col.stroke_width(2)))?;
        }
        for e in events.iter().filter(|e| e.side == side && e.event != GaitEvent::CIC) {
            let c = RGBColor(220, 0, 0);
            ch.draw_series(std::iter::once(PathElement::new(vec![(e.t, -5.0), (e.t, 108.0)], c.mix(0.6))))?;
            ch.draw_series(std::iter::once(Text::new(
                e.event.name().to_string(),
                (e.t, 112.0),
                ("sans-serif", 12).into_font().color(&c),
            )))?;
        }
    }
    Ok(())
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
) -> Result<(), DrawError>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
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
            .build_cartesian_2d(0.0..100.0, (lo - pad)..(hi + pad))?;
        ch.configure_mesh().x_desc("gait cycle (%)").draw()?;
        // Normative band.
        let mut band: Vec<(f64, f64)> =
            norm.pct.iter().zip(norm.mean[j].iter().zip(&norm.sd[j])).map(|(&p, (m, s))| (p, m + s)).collect();
        band.extend(norm.pct.iter().zip(norm.mean[j].iter().zip(&norm.sd[j])).rev().map(|(&p, (m, s))| (p, m - s)));
        ch.draw_series(std::iter::once(Polygon::new(band, RGBColor(160, 160, 160).mix(0.35))))?
            .label("normative ±1 SD")
            .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], RGBColor(160, 160, 160).mix(0.35).filled()));
        for st in stats {
            let col = side_color(st.side);
            let pts = |k: f64| -> Vec<(f64, f64)> {
                (0..CYCLE_POINTS).map(|i| (i as f64, st.mean[j][i] + k * st.sd[j][i])).collect()
            };
            ch.draw_series(LineSeries::new(pts(0.0), col.stroke_width(2)))?
                .label(format!("{} (n = {})", st.side.name(), st.n))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], col.stroke_width(2)));
            for k in [-1.0, 1.0] {
                ch.draw_series(LineSeries::new(pts(k), col.mix(0.5)))?;
            }
        }
        ch.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerLeft)
            .draw()?;
    }
    Ok(())
}
