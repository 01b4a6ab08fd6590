//! Gap filling and zero-lag low-pass filtering of triangulated trajectories.
//!
//! Per coordinate of a keypoint, sampled at the frame rate:
//! 1. Interior gaps of at most [`SmoothOptions::max_gap`] frames are filled
//!    by linear interpolation between the samples on either side; longer
//!    gaps, and gaps at either end, stay missing.
//! 2. Each run of consecutive samples is low-pass filtered with a Butterworth
//!    filter run forward and backward (scipy's `sosfiltfilt`, as Pose2Sim's
//!    filtering does with `filtfilt`; odd extension at both ends), so the
//!    filter adds no lag. [`SmoothOptions::order`] is the order of the
//!    zero-lag result, as Pose2Sim counts it: order 4 is a 2nd-order
//!    Butterworth applied twice. The design and the filtering are
//!    [`sci_rs`]'s, a Rust port of scipy's. A run too short for the filter's
//!    edge padding (`3 * (order + 1)` samples or fewer) is left unfiltered and
//!    counted.
//!
//! ```
//! use gaitrig_markerless::smooth::{fill_gaps, lowpass};
//! let mut y = vec![Some(0.0), None, None, Some(3.0), None];
//! assert_eq!(fill_gaps(&mut y, 2), 2);
//! assert_eq!(y, vec![Some(0.0), Some(1.0), Some(2.0), Some(3.0), None]);
//! let mut flat: Vec<Option<f64>> = vec![Some(2.0); 100];
//! assert_eq!(lowpass(&mut flat, 60.0, 6.0, 4).unwrap(), 0);
//! assert!(flat.iter().all(|v| (v.unwrap() - 2.0).abs() < 1e-9));
//! ```

use nalgebra::Point3;
use sci_rs::signal::filter::design::{DigitalFilter, FilterBandType, FilterOutputType, SosFormatFilter, butter_dyn};
use sci_rs::signal::filter::sosfiltfilt_dyn;

/// Settings of the smoothing.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SmoothOptions {
    /// Longest interior gap filled, frames.
    pub max_gap: usize,
    /// Low-pass cut-off (Hz); `None`: no filtering.
    pub cutoff_hz: Option<f64>,
    /// Order of the zero-lag filter (even, 2..=8).
    pub order: usize,
}

impl Default for SmoothOptions {
    fn default() -> Self {
        SmoothOptions { max_gap: 10, cutoff_hz: Some(6.0), order: 4 }
    }
}

/// A filter that cannot be designed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SmoothError {
    /// Cut-off not inside (0, fs/2).
    #[error("low-pass cut-off {cutoff_hz} Hz must be above 0 and below half the frame rate ({fs_hz} Hz / 2)")]
    Cutoff {
        /// Cut-off.
        cutoff_hz: f64,
        /// Sampling rate.
        fs_hz: f64,
    },
    /// Order not even in 2..=8.
    #[error("filter order {0} must be even, 2 to 8 (the zero-lag order, as Pose2Sim counts it)")]
    Order(usize),
}

/// Fills interior gaps of at most `max_gap` samples linearly; returns how
/// many samples it filled.
pub fn fill_gaps(y: &mut [Option<f64>], max_gap: usize) -> usize {
    let mut filled = 0;
    let mut last: Option<usize> = None;
    for i in 0..y.len() {
        if y[i].is_none() {
            continue;
        }
        if let Some(a) = last {
            let gap = i - a - 1;
            if gap > 0
                && gap <= max_gap
                && let (Some(ya), Some(yb)) = (y[a], y[i])
            {
                for (k, v) in y[a + 1..i].iter_mut().enumerate() {
                    let w = (k + 1) as f64 / (gap + 1) as f64;
                    *v = Some(ya + (yb - ya) * w);
                }
                filled += gap;
            }
        }
        last = Some(i);
    }
    filled
}

/// The second-order sections of a Butterworth low-pass whose zero-lag
/// (forward-backward) order is `order`.
pub fn design(
    fs_hz: f64,
    cutoff_hz: f64,
    order: usize,
) -> Result<Vec<sci_rs::signal::filter::design::Sos<f64>>, SmoothError> {
    if !(cutoff_hz > 0.0 && cutoff_hz < fs_hz / 2.0 && cutoff_hz.is_finite()) {
        return Err(SmoothError::Cutoff { cutoff_hz, fs_hz });
    }
    if !(2..=8).contains(&order) || !order.is_multiple_of(2) {
        return Err(SmoothError::Order(order));
    }
    let f = butter_dyn(
        order / 2,
        vec![cutoff_hz],
        Some(FilterBandType::Lowpass),
        Some(false),
        Some(FilterOutputType::Sos),
        Some(fs_hz),
    );
    match f {
        DigitalFilter::Sos(SosFormatFilter { sos }) => Ok(sos),
        _ => Err(SmoothError::Order(order)),
    }
}

/// Low-pass filters every run of present samples in place (zero lag);
/// returns how many samples were in runs too short to filter.
pub fn lowpass(y: &mut [Option<f64>], fs_hz: f64, cutoff_hz: f64, order: usize) -> Result<usize, SmoothError> {
    let sos = design(fs_hz, cutoff_hz, order)?;
    let padlen = 3 * (2 * sos.len() + 1);
    let mut unfiltered = 0;
    let mut i = 0;
    while i < y.len() {
        if y[i].is_none() {
            i += 1;
            continue;
        }
        let start = i;
        while i < y.len() && y[i].is_some() {
            i += 1;
        }
        let run: Vec<f64> = y[start..i].iter().flatten().copied().collect();
        if run.len() <= padlen {
            unfiltered += run.len();
            continue;
        }
        let out = sosfiltfilt_dyn(run.iter(), &sos);
        for (v, o) in y[start..i].iter_mut().zip(out) {
            *v = Some(o);
        }
    }
    Ok(unfiltered)
}

/// What smoothing one trajectory did.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct SmoothStats {
    /// Frames filled by interpolation.
    pub filled: usize,
    /// Frames left unfiltered (in runs too short).
    pub unfiltered: usize,
}

/// A trajectory: one point per frame, `None` where it is missing.
pub type Track = Vec<Option<Point3<f64>>>;

/// Fills and filters a trajectory (each coordinate on its own).
pub fn smooth_points(
    p: &[Option<Point3<f64>>],
    fs_hz: f64,
    opts: &SmoothOptions,
) -> Result<(Track, SmoothStats), SmoothError> {
    let mut coords: Vec<Vec<Option<f64>>> = (0..3).map(|k| p.iter().map(|q| q.map(|q| q[k])).collect()).collect();
    let mut stats = SmoothStats::default();
    for (k, c) in coords.iter_mut().enumerate() {
        let f = fill_gaps(c, opts.max_gap);
        let u = match opts.cutoff_hz {
            Some(fc) => lowpass(c, fs_hz, fc, opts.order)?,
            None => 0,
        };
        if k == 0 {
            stats = SmoothStats { filled: f, unfiltered: u };
        }
    }
    let out = (0..p.len())
        .map(|i| match (coords[0][i], coords[1][i], coords[2][i]) {
            (Some(x), Some(y), Some(z)) => Some(Point3::new(x, y, z)),
            _ => None,
        })
        .collect();
    Ok((out, stats))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn long_and_edge_gaps_stay_missing() {
        let mut y = vec![None, Some(1.0), None, None, None, Some(5.0), None];
        assert_eq!(fill_gaps(&mut y, 2), 0);
        assert_eq!(y[2], None);
        assert_eq!(fill_gaps(&mut y, 3), 3);
        assert_eq!(y[3], Some(3.0));
        assert_eq!((y[0], y[6]), (None, None));
    }

    #[test]
    fn the_filter_passes_slow_motion_and_stops_fast_noise() {
        let fs = 60.0;
        let n = 600;
        let slow: Vec<f64> = (0..n).map(|i| (2.0 * std::f64::consts::PI * 1.0 * i as f64 / fs).sin()).collect();
        let mut y: Vec<Option<f64>> =
            (0..n).map(|i| Some(slow[i] + 0.2 * (2.0 * std::f64::consts::PI * 20.0 * i as f64 / fs).sin())).collect();
        assert_eq!(lowpass(&mut y, fs, 6.0, 4).unwrap(), 0);
        // Away from the ends the 1 Hz wave passes without lag and the 20 Hz is gone.
        let worst = (30..n - 30).map(|i| (y[i].unwrap() - slow[i]).abs()).fold(0.0, f64::max);
        assert!(worst < 0.01, "{worst}");
    }

    #[test]
    fn short_runs_are_left_and_counted_and_bad_designs_refused() {
        let mut y: Vec<Option<f64>> = (0..30).map(|i| if i == 8 { None } else { Some(i as f64) }).collect();
        // Runs of 8 and 21 samples; order 4 pads 9 samples, so the first is too short.
        assert_eq!(lowpass(&mut y, 60.0, 6.0, 4).unwrap(), 8);
        assert_eq!(y[3], Some(3.0));
        assert!(matches!(lowpass(&mut y, 60.0, 30.0, 4), Err(SmoothError::Cutoff { .. })));
        assert!(matches!(lowpass(&mut y, 60.0, 6.0, 3), Err(SmoothError::Order(3))));
    }
}
