//! The sync flash: rendering it into frames (for the synthetic rig) and
//! finding its onset in real frames, to measure each camera's timestamp
//! offset to sub-frame precision.
//!
//! # Rolling-shutter model
//! Row `r` of a frame whose row 0 starts exposing at `s` exposes during
//! `[s + r L, s + r L + E]` (`L` the line time = readout / height, `E` the
//! exposure time). An LED on during `[f, f + D]` lights the row by the
//! fraction of its exposure that overlaps the flash
//! ([`row_lit_fraction`]). With `D > E + period`, the frame in which the
//! flash starts shows a ramp from dark to lit, and the row where it reaches
//! half brightness, `r_half`, satisfies `s + r_half L + E / 2 = f`.
//!
//! # Measuring an offset
//! [`detect_onset`] takes one camera's frames around a flash (row profiles:
//! per-row median over the region of the frame minus the first, dark,
//! frame, so a moving subject does not matter) and finds the first frame
//! whose profile crosses half the full flash step, and `r_half` to sub-row
//! precision. The frame's true row-0 exposure start is then
//! `s = f - E/2 - r_half L` on the rig clock (the box reports `f`), and the
//! camera's offset is its reported timestamp minus `s`
//! ([`offset_from_onset`]). A flash whose half-crossing falls in the
//! vertical blanking (row 0 is already past half) is skipped. `gaitctl
//! sync` takes the median over several flashes, spaced so their onsets land
//! on different rows.
//!
//! ```
//! use gaitrig_core::clock::MonoNs;
//! use gaitrig_core::flash::{row_lit_fraction, FlashWindow, RowTiming};
//! let t = RowTiming { row0_start: MonoNs(1_000_000), line_ns: 10_000.0, exposure_ns: 1_000_000.0, height: 1000 };
//! let f = [FlashWindow { on: MonoNs(3_500_000), duration_ns: 50_000_000 }];
//! // Row 200 exposes 3.0-4.0 ms: half lit.
//! assert!((row_lit_fraction(&t, 200, &f) - 0.5).abs() < 1e-9);
//! assert_eq!(row_lit_fraction(&t, 0, &f), 0.0);
//! assert_eq!(row_lit_fraction(&t, 999, &f), 1.0);
//! ```

use crate::clock::MonoNs;
use crate::config::trigger::FlashSection;
use crate::config::{CameraConfig, ControlValue};
use std::collections::VecDeque;
use std::sync::Mutex;

/// A frame the flash model could not decode or encode.
#[derive(Debug, thiserror::Error)]
#[error("camera {camera}: sync flash: JPEG: {source}")]
pub struct FlashError {
    /// Camera id.
    pub camera: String,
    /// What the JPEG codec said.
    #[source]
    pub source: turbojpeg::Error,
}

/// When the rows of one frame expose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowTiming {
    /// Start of row 0's exposure, rig clock.
    pub row0_start: MonoNs,
    /// Line time (readout / height), ns.
    pub line_ns: f64,
    /// Exposure time, ns.
    pub exposure_ns: f64,
    /// Rows.
    pub height: u32,
}

/// One flash of the LED on the rig clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FlashWindow {
    /// LED on.
    pub on: MonoNs,
    /// On time, ns.
    pub duration_ns: u64,
}

/// The fraction (0..=1) of row `r`'s exposure during which any flash was on.
pub fn row_lit_fraction(t: &RowTiming, r: u32, flashes: &[FlashWindow]) -> f64 {
    let start = t.row0_start.0 as f64 + r as f64 * t.line_ns;
    let end = start + t.exposure_ns.max(1.0);
    let lit: f64 = flashes
        .iter()
        .map(|f| {
            let (a, b) = (f.on.0 as f64, f.on.0 as f64 + f.duration_ns as f64);
            (end.min(b) - start.max(a)).max(0.0)
        })
        .sum();
    (lit / t.exposure_ns.max(1.0)).clamp(0.0, 1.0)
}

/// Pixel rows `[y0, y1)` and columns `[x0, x1)` of a region given as fractions.
pub fn region_px(region: [f64; 4], width: u32, height: u32) -> (u32, u32, u32, u32) {
    let c = |v: f64, n: u32| ((v.clamp(0.0, 1.0) * n as f64).round() as u32).min(n);
    let (x0, y0, x1, y1) = (c(region[0], width), c(region[1], height), c(region[2], width), c(region[3], height));
    (x0, y0, x1.max(x0 + 1).min(width), y1.max(y0 + 1).min(height))
}

fn jpeg_err(camera: &str, source: turbojpeg::Error) -> FlashError {
    FlashError { camera: camera.to_string(), source }
}

/// Renders the flash into an MJPEG frame: every row of the region is
/// brightened by `gain x` its lit fraction (saturating), then re-encoded at
/// `quality`. Returns `None` (nothing to do) when no row is lit.
pub fn overlay_flash(
    camera: &str,
    jpeg: &[u8],
    timing: &RowTiming,
    flashes: &[FlashWindow],
    region: [f64; 4],
    gain: f32,
    quality: u8,
) -> Result<Option<Vec<u8>>, FlashError> {
    let first = row_lit_fraction(timing, 0, flashes);
    let last = row_lit_fraction(timing, timing.height.saturating_sub(1), flashes);
    let any_lit =
        first > 0.0 || last > 0.0 || (0..timing.height).step_by(8).any(|r| row_lit_fraction(timing, r, flashes) > 0.0);
    if !any_lit {
        return Ok(None);
    }
    let mut img = turbojpeg::decompress(jpeg, turbojpeg::PixelFormat::RGB).map_err(|e| jpeg_err(camera, e))?;
    let (w, h) = (img.width as u32, img.height as u32);
    let (x0, y0, x1, y1) = region_px(region, w, h);
    for y in y0..y1 {
        // Rows of the decoded image map onto sensor rows by height ratio.
        let sensor_row = ((y as f64 + 0.5) * timing.height as f64 / h as f64) as u32;
        let add = gain * row_lit_fraction(timing, sensor_row.min(timing.height.saturating_sub(1)), flashes) as f32;
        if add <= 0.0 {
            continue;
        }
        let row = &mut img.pixels[y as usize * img.pitch..][..w as usize * 3];
        for px in &mut row[x0 as usize * 3..x1 as usize * 3] {
            *px = (*px as f32 + add).round().min(255.0) as u8;
        }
    }
    let view = turbojpeg::Image {
        pixels: img.pixels.as_slice(),
        width: img.width,
        pitch: img.pitch,
        height: img.height,
        format: img.format,
    };
    turbojpeg::compress(view, quality as i32, turbojpeg::Subsamp::Sub2x1)
        .map(|b| Some(b.to_vec()))
        .map_err(|e| jpeg_err(camera, e))
}

/// A decoded grayscale frame region, for onset detection.
#[derive(Debug, Clone)]
pub struct GrayRegion {
    /// Pixels, row-major, `width x rows`.
    pub pixels: Vec<u8>,
    /// Region width.
    pub width: usize,
    /// First image row of the region.
    pub y0: u32,
    /// Full image height (sensor rows).
    pub image_height: u32,
}

/// Decodes the region of an MJPEG frame to grayscale.
pub fn decode_region(camera: &str, jpeg: &[u8], region: [f64; 4]) -> Result<GrayRegion, FlashError> {
    let img = turbojpeg::decompress(jpeg, turbojpeg::PixelFormat::GRAY).map_err(|e| jpeg_err(camera, e))?;
    let (x0, y0, x1, y1) = region_px(region, img.width as u32, img.height as u32);
    let width = (x1 - x0) as usize;
    let mut pixels = Vec::with_capacity(width * (y1 - y0) as usize);
    for y in y0..y1 {
        pixels.extend_from_slice(&img.pixels[y as usize * img.pitch + x0 as usize..][..width]);
    }
    Ok(GrayRegion { pixels, width, y0, image_height: img.height as u32 })
}

/// Where a flash starts in one camera's frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Onset {
    /// Index (into the frames given) of the first frame that shows the flash.
    pub frame: usize,
    /// Sensor row (sub-row precision) where that frame reaches half the flash step.
    pub row_half: f64,
    /// The full flash step, grey levels (a quality figure).
    pub step: f32,
}

fn median_u8_diff(a: &[u8], b: &[u8], scratch: &mut Vec<i16>) -> f32 {
    scratch.clear();
    scratch.extend(a.iter().zip(b).map(|(&x, &y)| x as i16 - y as i16));
    let n = scratch.len();
    if n == 0 {
        return 0.0;
    }
    let (_, m, _) = scratch.select_nth_unstable(n / 2);
    *m as f32
}

/// Finds the flash onset in frames of one camera, in capture order, the
/// first of which must be dark (before the flash). Needs a fully lit frame
/// among them for the step height. `None` when there is no clear step
/// (smaller than `min_step` grey levels) or the half-crossing falls into the
/// vertical blanking.
pub fn detect_onset(frames: &[GrayRegion], min_step: f32) -> Option<Onset> {
    let base = frames.first()?;
    let rows = base.pixels.len() / base.width.max(1);
    if rows < 3 || frames.len() < 3 {
        return None;
    }
    let mut scratch = Vec::with_capacity(base.width);
    let profiles: Vec<Vec<f32>> = frames
        .iter()
        .map(|f| {
            (0..rows)
                .map(|r| {
                    let a = f.pixels.get(r * base.width..(r + 1) * base.width).unwrap_or(&[]);
                    let b = &base.pixels[r * base.width..(r + 1) * base.width];
                    median_u8_diff(a, b, &mut scratch)
                })
                .collect()
        })
        .collect();
    // The step: the brightest frame's median row difference.
    let step = profiles
        .iter()
        .map(|p| {
            let mut v = p.clone();
            v.sort_by(f32::total_cmp);
            v[v.len() / 2]
        })
        .fold(0.0f32, f32::max);
    if step < min_step {
        return None;
    }
    // Smooth over a few rows against JPEG block noise.
    let smooth = |p: &[f32], r: usize| -> f32 {
        let lo = r.saturating_sub(2);
        let hi = (r + 3).min(p.len());
        p[lo..hi].iter().sum::<f32>() / (hi - lo) as f32 / step
    };
    let half = 0.5f32;
    let (n, p) = profiles.iter().enumerate().skip(1).find(|(_, p)| (0..rows).any(|r| smooth(p, r) >= half))?;
    if smooth(p, 0) >= half {
        return None; // crossed during the blanking, before row 0
    }
    let r = (1..rows).find(|&r| smooth(p, r) >= half)?;
    let (a, b) = (smooth(p, r - 1), smooth(p, r));
    let frac = if b > a { ((half - a) / (b - a)).clamp(0.0, 1.0) } else { 0.5 };
    Some(Onset { frame: n, row_half: base.y0 as f64 + (r - 1) as f64 + frac as f64, step })
}

/// The camera's timestamp offset from one onset: `reported - s` where the
/// frame's true row-0 start is `s = flash_on - E/2 - row_half L`.
pub fn offset_from_onset(reported: MonoNs, flash_on: MonoNs, row_half: f64, line_ns: f64, exposure_ns: f64) -> i64 {
    let s = flash_on.0 as f64 - exposure_ns / 2.0 - row_half * line_ns;
    (reported.0 as f64 - s).round() as i64
}

/// What [`measure_offset`] needs to know about a camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraTiming {
    /// Nominal frame period, ns.
    pub period_ns: f64,
    /// Line time, ns.
    pub line_ns: f64,
    /// Exposure time, ns.
    pub exposure_ns: f64,
    /// Region the LED lights.
    pub region: [f64; 4],
    /// Smallest flash step that counts, grey levels.
    pub min_step: f32,
}

/// Smallest brightness step that counts as the flash, grey levels.
pub const MIN_STEP: f32 = 12.0;

/// What the onset detection assumes of a camera: its period, rolling-shutter
/// line time (`readout_fraction` of the period over the image height) and
/// exposure (`exposure_time_absolute` in 100 µs units when the camera sets
/// it, else the flash section's `exposure_ms`).
pub fn camera_timing(cam: &CameraConfig, flash: &FlashSection) -> CameraTiming {
    let period = cam.mode.period_ns() as f64;
    let exposure_ns = match cam.controls.get("exposure_time_absolute") {
        Some(ControlValue::Int(v)) if *v > 0 => *v as f64 * 100_000.0,
        _ => flash.exposure_ms * 1e6,
    };
    CameraTiming {
        period_ns: period,
        line_ns: period * flash.readout_fraction / cam.mode.height.max(1) as f64,
        exposure_ns,
        region: flash.region,
        min_step: MIN_STEP,
    }
}

/// Which of a camera's frames (reported timestamps, capture order) to
/// examine for a flash at `flash_on`: from 3 periods before to 5 after.
pub fn frames_around(reported: &[MonoNs], flash_on: MonoNs, period_ns: f64) -> std::ops::Range<usize> {
    let lo = flash_on.0 as f64 - 3.0 * period_ns;
    let hi = flash_on.0 as f64 + 5.0 * period_ns;
    let a = reported.partition_point(|t| (t.0 as f64) < lo);
    let b = reported.partition_point(|t| (t.0 as f64) <= hi);
    a..b.max(a)
}

/// One camera's offset from one flash: decodes the frames (reported
/// timestamp, MJPEG) around it, finds the onset, and converts it. `None`
/// when this flash shows no usable onset in this camera.
pub fn measure_offset(
    camera: &str,
    frames: &[(MonoNs, &[u8])],
    flash_on: MonoNs,
    timing: &CameraTiming,
) -> Result<Option<i64>, FlashError> {
    let decoded = frames.iter().map(|(_, j)| decode_region(camera, j, timing.region)).collect::<Result<Vec<_>, _>>()?;
    Ok(detect_onset(&decoded, timing.min_step).and_then(|o| {
        frames
            .get(o.frame)
            .map(|(reported, _)| offset_from_onset(*reported, flash_on, o.row_half, timing.line_ns, timing.exposure_ns))
    }))
}

/// The median of a camera's per-flash offsets, ns (`None` without any).
pub fn median_offset(offsets: &[i64]) -> Option<i64> {
    let mut v = offsets.to_vec();
    v.sort_unstable();
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some((v[n / 2 - 1] + v[n / 2]) / 2),
    }
}

/// How much the LED brightens a fully lit row of a synthetic frame, grey
/// levels (below 255 minus the brightest wall of the synthetic lab, so no row
/// saturates and the step is the same in every row).
pub const LED_GAIN: f32 = 40.0;

/// Flashes the LED remembers (the oldest are forgotten).
const LED_KEPT: usize = 32;

/// The sync flash LED of the simulated box: when it was on, on the rig clock.
#[derive(Debug, Default)]
pub struct FlashLed {
    windows: Mutex<VecDeque<FlashWindow>>,
}

impl FlashLed {
    /// Switches the LED on (the box does it when it handles `FLASH`).
    pub fn switch_on(&self, w: FlashWindow) {
        let mut g = self.windows.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if g.len() == LED_KEPT {
            g.pop_front();
        }
        g.push_back(w);
    }

    /// The flashes that were on at some time in `[from, to]`, into `out` (cleared first).
    pub fn windows_between(&self, from: MonoNs, to: MonoNs, out: &mut Vec<FlashWindow>) {
        out.clear();
        let g = self.windows.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        out.extend(g.iter().filter(|w| w.on <= to && w.on.add_ns(w.duration_ns) >= from).copied());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A textured frame (gradient + noise), so medians and JPEG are realistic.
    pub(crate) fn base_frame(w: usize, h: usize, seed: u64) -> Vec<u8> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut rgb = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                let v = (40 + (x * 60 / w) + (y * 40 / h)) as i32 + rng.random_range(-12..12);
                let i = (y * w + x) * 3;
                rgb[i] = v.clamp(0, 255) as u8;
                rgb[i + 1] = (v + 5).clamp(0, 255) as u8;
                rgb[i + 2] = (v - 5).clamp(0, 255) as u8;
            }
        }
        let img = turbojpeg::Image {
            pixels: rgb.as_slice(),
            width: w,
            pitch: w * 3,
            height: h,
            format: turbojpeg::PixelFormat::RGB,
        };
        turbojpeg::compress(img, 85, turbojpeg::Subsamp::Sub2x1).expect("encode").to_vec()
    }

    #[test]
    fn onset_row_and_offset_are_recovered_from_rendered_frames() {
        let (w, h) = (320usize, 240u32);
        let period = 16_666_667f64;
        let line = period * 0.9 / h as f64;
        let exposure = 4_000_000.0;
        let base = base_frame(w, h as usize, 1);
        let region = [0.0, 0.0, 1.0, 1.0];
        let s0 = 10_000_000_000u64;
        let offset = 3_700_000i64;
        for (i, phase_in_frame) in [0.15f64, 0.4, 0.7].into_iter().enumerate() {
            // Flash onset so that half-crossing lands at ~phase of frame 3's readout.
            let s3 = s0 as f64 + 3.0 * period;
            let on = MonoNs((s3 + exposure / 2.0 + phase_in_frame * h as f64 * line) as u64);
            let flashes = [FlashWindow { on, duration_ns: 60_000_000 }];
            let frames: Vec<GrayRegion> = (0..8)
                .map(|k| {
                    let t = RowTiming {
                        row0_start: MonoNs((s0 as f64 + k as f64 * period) as u64),
                        line_ns: line,
                        exposure_ns: exposure,
                        height: h,
                    };
                    let jpg = overlay_flash("cam0", &base, &t, &flashes, region, 90.0, 85)
                        .expect("overlay")
                        .unwrap_or_else(|| base.clone());
                    decode_region("cam0", &jpg, region).expect("decode")
                })
                .collect();
            let o = detect_onset(&frames, 20.0).expect("onset");
            assert_eq!(o.frame, 3, "case {i}: {o:?}");
            let expect_row = phase_in_frame * h as f64;
            assert!((o.row_half - expect_row).abs() < 1.5, "case {i}: row {} expected {expect_row}", o.row_half);
            let reported = MonoNs((s3 + offset as f64) as u64);
            let est = offset_from_onset(reported, on, o.row_half, line, exposure);
            assert!((est - offset).abs() < 100_000, "case {i}: offset {est} vs {offset}");
        }
    }

    #[test]
    fn no_flash_and_blanking_crossings_give_no_onset() {
        let (w, h) = (160usize, 120u32);
        let base = base_frame(w, h as usize, 2);
        let region = [0.0, 0.0, 1.0, 1.0];
        let dark: Vec<GrayRegion> = (0..5).map(|_| decode_region("c", &base, region).expect("decode")).collect();
        assert!(detect_onset(&dark, 20.0).is_none());
        // Half-crossing in the blanking between frames 2 and 3.
        let period = 16_666_667f64;
        let line = period * 0.9 / h as f64;
        let exposure = 2_000_000.0;
        let s3 = 1e10 + 3.0 * period;
        let on = MonoNs((s3 - 0.05 * period + exposure / 2.0) as u64);
        let fl = [FlashWindow { on, duration_ns: 60_000_000 }];
        let frames: Vec<GrayRegion> = (0..7)
            .map(|k| {
                let t = RowTiming {
                    row0_start: MonoNs((1e10 + k as f64 * period) as u64),
                    line_ns: line,
                    exposure_ns: exposure,
                    height: h,
                };
                let jpg = overlay_flash("c", &base, &t, &fl, region, 90.0, 85)
                    .expect("overlay")
                    .unwrap_or_else(|| base.clone());
                decode_region("c", &jpg, region).expect("decode")
            })
            .collect();
        assert!(detect_onset(&frames, 20.0).is_none());
    }

    #[test]
    fn corrupt_jpeg_names_the_camera() {
        let e = decode_region("cam4", &[0xFF, 0xD8, 1, 2, 3], [0.0, 0.0, 1.0, 1.0]).expect_err("corrupt");
        assert!(e.to_string().contains("cam4"), "{e}");
    }

    #[test]
    fn camera_timing_uses_the_exposure_control() {
        let cfg =
            crate::config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../../firmware-config/synthetic.toml").as_ref())
                .expect("rig");
        let mut cam = cfg.cameras[0].clone();
        cam.controls.insert("exposure_time_absolute".into(), crate::config::ControlValue::Int(50));
        let t = camera_timing(&cam, &FlashSection::default());
        assert_eq!(t.exposure_ns, 5_000_000.0);
        assert_eq!(t.region, [0.0, 0.0, 1.0, 1.0]);
    }
}
