//! Silhouettes: the person's mask in one camera image, by background
//! subtraction against frames of the empty scene, optionally fused with a
//! pose network's segmentation mask.
//!
//! # The background model
//! Learnt per pixel from a few frames of the empty treadmill (the belt
//! running): the expected colour `E` (mean RGB), the noise `σ` (RMS
//! deviation over the frames and channels, at least [`SilhouetteConfig::min_sigma`]:
//! sensor and JPEG noise, and the belt's texture passing), and the envelope
//! of the two distortions of Horprasert, Harwood and Davis (1999) over the
//! frames: the *brightness distortion* `α = I·E / E·E` (the gain that best
//! explains the pixel `I` as the background's colour; a shadow has `α < 1`,
//! a brighter exposure `α > 1`) and the *chromaticity distortion*
//! `CD = |I - α E| / σ` (what no gain explains).
//!
//! # Classifying a frame
//! Exposure drifts: the frame's global gain `g` is the median `α` over a
//! sparse sample of pixels (the person covers a small part of the image),
//! and `α' = α / g`. A pixel is the person when its colour is one no gain
//! explains (`CD` above the envelope by [`SilhouetteConfig::chroma_threshold`]),
//! or when it is darker than a shadow can make it (`α'` below the envelope
//! times [`SilhouetteConfig::shadow_floor`]) or brighter than the envelope by
//! [`SilhouetteConfig::highlight`]. A shadow (darker, same chromaticity) and
//! the moving belt (within its envelope) are background. The decision is
//! kept as a score in 0..=255 (128 and above: the person), so that another
//! source can be fused before thresholding ([`Fusion`]).
//!
//! # Cleaning
//! A 3x3 majority filter (JPEG and sensor speckle), then connected
//! components: person blobs smaller than [`SilhouetteConfig::min_blob`] of
//! the image are dropped, and background holes inside the person smaller
//! than [`SilhouetteConfig::max_hole`] of its area are filled.
//!
//! ```
//! use gaitrig_hull::image::RgbImage;
//! use gaitrig_hull::silhouette::{BackgroundModel, SilhouetteConfig};
//! let mut bg = RgbImage::new(64, 48);
//! bg.data.iter_mut().enumerate().for_each(|(i, p)| *p = 120 + (i % 7) as u8);
//! let model = BackgroundModel::learn(&[bg.clone(), bg.clone()], &SilhouetteConfig::default()).unwrap();
//! // A red square, and a shadow (the background at 60 %) beside it.
//! let mut f = bg.clone();
//! for y in 10..30 { for x in 10..30 { let i = (y * 64 + x) * 3; f.data[i..i + 3].copy_from_slice(&[200, 40, 30]); } }
//! for y in 10..30 { for x in 40..60 { let i = (y * 64 + x) * 3; for c in 0..3 { f.data[i + c] = (f.data[i + c] as f32 * 0.6) as u8; } } }
//! let m = model.silhouette(&f, None, &SilhouetteConfig::default()).unwrap();
//! assert_eq!(m.count(), 400 - 4); // the majority filter takes the four corner pixels
//! ```

use rayon::prelude::*;

use crate::image::{Mask, RgbImage};

/// Errors of silhouette extraction.
#[derive(Debug, thiserror::Error)]
pub enum SilhouetteError {
    /// No background frames.
    #[error("no background frames to learn from")]
    NoFrames,
    /// Frames of different sizes.
    #[error("image is {got:?} px but the background model is {want:?} px")]
    Size {
        /// Its size.
        got: (usize, usize),
        /// The model's.
        want: (usize, usize),
    },
}

/// How a segmentation mask is combined with the background subtraction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fusion {
    /// The background subtraction alone (the segmentation, if given, is ignored).
    Background,
    /// The segmentation alone.
    Segmentation,
    /// A weighted mean of the two scores; `weight` is the background's (0..=1).
    Mean {
        /// Weight of the background subtraction.
        weight: f32,
    },
    /// The person in both.
    Both,
    /// The person in either.
    Either,
}

/// Parameters of silhouette extraction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SilhouetteConfig {
    /// Noise floor of the background model (grey levels).
    pub min_sigma: f32,
    /// `CD` above the pixel's envelope by this many `σ` is the person.
    pub chroma_threshold: f32,
    /// The darkest a shadow makes a pixel, as a fraction of the envelope's low end.
    pub shadow_floor: f32,
    /// Brighter than the envelope's high end by this fraction is the person.
    pub highlight: f32,
    /// Pixels darker than this mean level carry no chromaticity (grey levels).
    pub dark_level: f32,
    /// Smallest person blob kept, as a fraction of the image.
    pub min_blob: f64,
    /// Largest hole filled, as a fraction of the person's area.
    pub max_hole: f64,
    /// Combination with a segmentation mask.
    pub fusion: Fusion,
}

impl Default for SilhouetteConfig {
    fn default() -> Self {
        SilhouetteConfig {
            min_sigma: 2.5,
            chroma_threshold: 4.0,
            shadow_floor: 0.45,
            highlight: 0.18,
            dark_level: 12.0,
            min_blob: 2e-4,
            max_hole: 5e-3,
            fusion: Fusion::Background,
        }
    }
}

/// A person-probability image from another source (a pose network's
/// segmentation, e.g. BlazePose's), any size: it is resampled bilinearly to
/// the frame. Values 0..=1.
#[derive(Debug, Clone, PartialEq)]
pub struct Segmentation {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Row-major probabilities.
    pub prob: Vec<f32>,
}

impl Segmentation {
    /// The probability at frame pixel `(x, y)` of a `w` x `h` frame.
    fn at(&self, x: usize, y: usize, w: usize, h: usize) -> f32 {
        if self.width == 0 || self.height == 0 {
            return 0.0;
        }
        let u = ((x as f32 + 0.5) * self.width as f32 / w as f32 - 0.5).clamp(0.0, (self.width - 1) as f32);
        let v = ((y as f32 + 0.5) * self.height as f32 / h as f32 - 0.5).clamp(0.0, (self.height - 1) as f32);
        let (x0, y0) = (u.floor() as usize, v.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (tx, ty) = (u - x0 as f32, v - y0 as f32);
        let g = |x: usize, y: usize| self.prob[y * self.width + x];
        let top = g(x0, y0) + (g(x1, y0) - g(x0, y0)) * tx;
        let bot = g(x0, y1) + (g(x1, y1) - g(x0, y1)) * tx;
        top + (bot - top) * ty
    }
}

/// The per-pixel background model (see the module docs).
#[derive(Debug, Clone)]
pub struct BackgroundModel {
    width: usize,
    height: usize,
    /// Mean colour.
    mean: Vec<[f32; 3]>,
    /// `1 / σ`.
    inv_sigma: Vec<f32>,
    /// Envelope of `α / g` over the frames: low, high.
    alpha: Vec<[f32; 2]>,
    /// Highest `CD` over the frames.
    cd: Vec<f32>,
    /// Pixels sampled for the frame gain (bright enough to carry it).
    gain_sample: Vec<u32>,
}

#[inline]
fn distortions(p: [u8; 3], e: [f32; 3], inv_sigma: f32) -> (f32, f32) {
    let i = [p[0] as f32, p[1] as f32, p[2] as f32];
    let ee = e[0] * e[0] + e[1] * e[1] + e[2] * e[2];
    let alpha = if ee > 1e-3 { (i[0] * e[0] + i[1] * e[1] + i[2] * e[2]) / ee } else { 1.0 };
    let d = [i[0] - alpha * e[0], i[1] - alpha * e[1], i[2] - alpha * e[2]];
    let cd = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() * inv_sigma;
    (alpha, cd)
}

fn median(v: &mut [f32]) -> f32 {
    if v.is_empty() {
        return 1.0;
    }
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f32::total_cmp).1
}

impl BackgroundModel {
    /// Learns the model from frames of the empty scene.
    pub fn learn(frames: &[RgbImage], cfg: &SilhouetteConfig) -> Result<BackgroundModel, SilhouetteError> {
        let first = frames.first().ok_or(SilhouetteError::NoFrames)?;
        let (w, h) = (first.width, first.height);
        for f in frames {
            if (f.width, f.height) != (w, h) {
                return Err(SilhouetteError::Size { got: (f.width, f.height), want: (w, h) });
            }
        }
        let n = w * h;
        let inv = 1.0 / frames.len() as f32;
        let mean: Vec<[f32; 3]> = (0..n)
            .into_par_iter()
            .with_min_len(4096)
            .map(|i| {
                let mut s = [0f32; 3];
                for f in frames {
                    for (c, sc) in s.iter_mut().enumerate() {
                        *sc += f.data[i * 3 + c] as f32;
                    }
                }
                [s[0] * inv, s[1] * inv, s[2] * inv]
            })
            .collect();
        let inv_sigma: Vec<f32> = (0..n)
            .into_par_iter()
            .with_min_len(4096)
            .map(|i| {
                let mut s = 0f32;
                for f in frames {
                    for (c, m) in mean[i].iter().enumerate() {
                        let d = f.data[i * 3 + c] as f32 - m;
                        s += d * d;
                    }
                }
                let sigma = (s * inv / 3.0).sqrt().max(cfg.min_sigma);
                1.0 / sigma
            })
            .collect();
        // Gain sample: every 97th pixel that is not dark.
        let gain_sample: Vec<u32> =
            (0..n).step_by(97).filter(|&i| mean[i].iter().sum::<f32>() > 3.0 * 40.0).map(|i| i as u32).collect();
        let mut model = BackgroundModel {
            width: w,
            height: h,
            mean,
            inv_sigma,
            alpha: vec![[f32::INFINITY, f32::NEG_INFINITY]; n],
            cd: vec![0.0; n],
            gain_sample,
        };
        for f in frames {
            let g = model.gain(f);
            let (mean, inv_sigma) = (&model.mean, &model.inv_sigma);
            model.alpha.par_iter_mut().zip(model.cd.par_iter_mut()).enumerate().with_min_len(4096).for_each(
                |(i, (a, cd))| {
                    let p = [f.data[i * 3], f.data[i * 3 + 1], f.data[i * 3 + 2]];
                    let (alpha, c) = distortions(p, mean[i], inv_sigma[i]);
                    let alpha = alpha / g;
                    a[0] = a[0].min(alpha);
                    a[1] = a[1].max(alpha);
                    *cd = cd.max(c);
                },
            );
        }
        Ok(model)
    }

    /// The model's image size.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// The frame's global gain against the background (see the module docs).
    pub fn gain(&self, frame: &RgbImage) -> f32 {
        let mut a: Vec<f32> = self
            .gain_sample
            .iter()
            .map(|&i| {
                let i = i as usize;
                let p = [frame.data[i * 3], frame.data[i * 3 + 1], frame.data[i * 3 + 2]];
                distortions(p, self.mean[i], self.inv_sigma[i]).0
            })
            .collect();
        let g = median(&mut a);
        if g.is_finite() && g > 0.05 { g } else { 1.0 }
    }

    /// The person score of each pixel, 0..=255 (128 and above: the person),
    /// and the frame's gain.
    pub fn score(&self, frame: &RgbImage, cfg: &SilhouetteConfig) -> Result<(Vec<u8>, f32), SilhouetteError> {
        if (frame.width, frame.height) != (self.width, self.height) {
            return Err(SilhouetteError::Size { got: (frame.width, frame.height), want: (self.width, self.height) });
        }
        let g = self.gain(frame);
        let n = self.width * self.height;
        let scores: Vec<u8> = (0..n)
            .into_par_iter()
            .with_min_len(4096)
            .map(|i| {
                let p = [frame.data[i * 3], frame.data[i * 3 + 1], frame.data[i * 3 + 2]];
                let e = self.mean[i];
                let (alpha, cd) = distortions(p, e, self.inv_sigma[i]);
                let alpha = alpha / g;
                let [lo, hi] = self.alpha[i];
                // Margins, each positive for the person, in comparable units:
                // chromaticity in σ, brightness in tenths of the envelope.
                let dark = (e[0] + e[1] + e[2]) / 3.0 < cfg.dark_level;
                let chroma = if dark { -1.0 } else { (cd - self.cd[i] - cfg.chroma_threshold) / 2.0 };
                let darker = (lo * cfg.shadow_floor - alpha) / (0.1 * lo.max(0.05));
                let brighter = (alpha - hi * (1.0 + cfg.highlight)) / (0.1 * hi.max(0.05));
                let m = chroma.max(darker).max(brighter);
                (128.0 + 40.0 * m).clamp(0.0, 255.0) as u8
            })
            .collect();
        Ok((scores, g))
    }

    /// The cleaned silhouette of a frame, fused with `segmentation` as
    /// [`SilhouetteConfig::fusion`] says.
    pub fn silhouette(
        &self,
        frame: &RgbImage,
        segmentation: Option<&Segmentation>,
        cfg: &SilhouetteConfig,
    ) -> Result<Mask, SilhouetteError> {
        let (scores, _) = self.score(frame, cfg)?;
        let (w, h) = (self.width, self.height);
        let fused: Vec<u8> = match (cfg.fusion, segmentation) {
            (Fusion::Background, _) | (_, None) => scores.iter().map(|&s| u8::from(s >= 128)).collect(),
            (rule, Some(seg)) => scores
                .par_iter()
                .enumerate()
                .with_min_len(4096)
                .map(|(i, &s)| fuse(rule, s as f32 / 255.0, seg.at(i % w, i / w, w, h)))
                .collect(),
        };
        Ok(clean(w, h, &fused, cfg))
    }
}

/// One pixel's fused decision from the background score and the segmentation probability (both 0..=1).
pub fn fuse(rule: Fusion, background: f32, segmentation: f32) -> u8 {
    let (b, s) = (background >= 128.0 / 255.0, segmentation >= 0.5);
    u8::from(match rule {
        Fusion::Background => b,
        Fusion::Segmentation => s,
        Fusion::Mean { weight } => {
            let w = weight.clamp(0.0, 1.0);
            // The background score's threshold maps to 0.5.
            let bp = (background - 128.0 / 255.0 + 0.5).clamp(0.0, 1.0);
            w * bp + (1.0 - w) * segmentation >= 0.5
        }
        Fusion::Both => b && s,
        Fusion::Either => b || s,
    })
}

/// Majority filter, small blobs dropped, small holes filled (see the module docs).
pub fn clean(w: usize, h: usize, raw: &[u8], cfg: &SilhouetteConfig) -> Mask {
    // 3x3 majority.
    let maj: Vec<u8> = (0..w * h)
        .into_par_iter()
        .with_min_len(4096)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let mut n = 0;
            let mut t = 0;
            for yy in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                for xx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                    n += 1;
                    t += raw[yy * w + xx] as u32;
                }
            }
            u8::from(2 * t > n)
        })
        .collect();
    let mut mask = Mask { width: w, height: h, data: maj };
    // Person blobs.
    let min_blob = (cfg.min_blob * (w * h) as f64).ceil() as usize;
    let (labels, sizes, _) = components(&mask, 1);
    for (p, &l) in mask.data.iter_mut().zip(&labels) {
        if *p != 0 && sizes[l as usize] < min_blob {
            *p = 0;
        }
    }
    // Holes: background components off the border, small against the person.
    let area = mask.count();
    let max_hole = (cfg.max_hole * area as f64) as usize;
    let (labels, sizes, border) = components(&mask, 0);
    for (p, &l) in mask.data.iter_mut().zip(&labels) {
        if *p == 0 && !border[l as usize] && sizes[l as usize] <= max_hole {
            *p = 1;
        }
    }
    mask
}

/// 4-connected components of the pixels equal to `value`: labels per pixel
/// (`u32::MAX` elsewhere), sizes and whether each touches the border.
fn components(m: &Mask, value: u8) -> (Vec<u32>, Vec<usize>, Vec<bool>) {
    let (w, h) = (m.width, m.height);
    let mut labels = vec![u32::MAX; w * h];
    let mut sizes = Vec::new();
    let mut border = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if m.data[start] != value || labels[start] != u32::MAX {
            continue;
        }
        let l = sizes.len() as u32;
        let (mut size, mut touches) = (0usize, false);
        labels[start] = l;
        stack.push(start);
        while let Some(i) = stack.pop() {
            size += 1;
            let (x, y) = (i % w, i / w);
            touches |= x == 0 || y == 0 || x == w - 1 || y == h - 1;
            let mut visit = |j: usize| {
                if m.data[j] == value && labels[j] == u32::MAX {
                    labels[j] = l;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        sizes.push(size);
        border.push(touches);
    }
    // Pixels of the other value get label 0's slot only if there is one.
    if sizes.is_empty() {
        sizes.push(0);
        border.push(true);
    }
    for l in labels.iter_mut() {
        if *l == u32::MAX {
            *l = 0;
        }
    }
    (labels, sizes, border)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn textured(w: usize, h: usize, seed: u64) -> RgbImage {
        let mut img = RgbImage::new(w, h);
        let mut s = seed | 1;
        for y in 0..h {
            for x in 0..w {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let n = ((s >> 60) as i32) - 8;
                let base = [150 + (x % 13) as i32, 140 + (y % 9) as i32, 130];
                let i = (y * w + x) * 3;
                for (d, b) in img.data[i..i + 3].iter_mut().zip(base) {
                    *d = (b + n / 3).clamp(0, 255) as u8;
                }
            }
        }
        img
    }

    fn paint(img: &mut RgbImage, x0: usize, y0: usize, x1: usize, y1: usize, f: impl Fn([u8; 3]) -> [u8; 3]) {
        for y in y0..y1 {
            for x in x0..x1 {
                let i = (y * img.width + x) * 3;
                let p = f([img.data[i], img.data[i + 1], img.data[i + 2]]);
                img.data[i..i + 3].copy_from_slice(&p);
            }
        }
    }

    #[test]
    fn shadow_and_gain_are_background_colours_and_darks_are_the_person() {
        let cfg = SilhouetteConfig::default();
        let frames: Vec<RgbImage> = (0..6).map(|s| textured(120, 90, s + 1)).collect();
        let model = BackgroundModel::learn(&frames, &cfg).unwrap();
        let mut f = textured(120, 90, 99);
        // Exposure up 10 %.
        for p in f.data.iter_mut() {
            *p = (*p as f32 * 1.1).min(255.0) as u8;
        }
        paint(&mut f, 10, 10, 40, 60, |_| [30, 30, 36]); // dark trousers
        paint(&mut f, 60, 10, 90, 40, |_| [220, 170, 140]); // skin
        paint(&mut f, 60, 50, 110, 80, |p| p.map(|c| (c as f32 * 0.55) as u8)); // shadow
        let m = model.silhouette(&f, None, &cfg).unwrap();
        let mut truth = Mask::new(120, 90);
        for y in 10..60 {
            for x in 10..40 {
                truth.set(x, y, true);
            }
        }
        for y in 10..40 {
            for x in 60..90 {
                truth.set(x, y, true);
            }
        }
        assert!(m.iou(&truth) > 0.99, "IoU {}", m.iou(&truth));
    }

    #[test]
    fn speckle_goes_and_small_holes_fill() {
        let (w, h) = (100, 80);
        let mut raw = vec![0u8; w * h];
        for y in 20..60 {
            for x in 30..70 {
                raw[y * w + x] = 1;
            }
        }
        // A 4x4 hole and isolated speckle.
        for y in 35..39 {
            for x in 45..49 {
                raw[y * w + x] = 0;
            }
        }
        raw[5 * w + 5] = 1;
        raw[70 * w + 90] = 1;
        // The majority filter shrinks the hole to 12 px (under 1 % of the square).
        let m = clean(w, h, &raw, &SilhouetteConfig { max_hole: 0.01, ..SilhouetteConfig::default() });
        assert_eq!(m.count(), 1600 - 4, "the square less its 4 majority-cut corners");
        assert!(m.get(46, 36) && !m.get(5, 5));
    }

    #[test]
    fn fusion_rules() {
        assert_eq!(fuse(Fusion::Both, 1.0, 0.2), 0);
        assert_eq!(fuse(Fusion::Either, 0.0, 0.9), 1);
        assert_eq!(fuse(Fusion::Segmentation, 1.0, 0.1), 0);
        // Mean: a confident segmentation outvotes a marginal background score.
        assert_eq!(fuse(Fusion::Mean { weight: 0.5 }, 120.0 / 255.0, 0.9), 1);
        assert_eq!(fuse(Fusion::Mean { weight: 0.5 }, 140.0 / 255.0, 0.05), 0);
    }

    #[test]
    fn a_segmentation_of_another_size_is_resampled() {
        let seg = Segmentation { width: 2, height: 1, prob: vec![0.0, 1.0] };
        assert!(seg.at(0, 0, 100, 10) < 0.01);
        assert!(seg.at(99, 0, 100, 10) > 0.99);
        let cfg = SilhouetteConfig { fusion: Fusion::Segmentation, ..SilhouetteConfig::default() };
        let bg = textured(40, 20, 3);
        let model = BackgroundModel::learn(std::slice::from_ref(&bg), &cfg).unwrap();
        let seg = Segmentation { width: 4, height: 2, prob: vec![0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0] };
        let m = model.silhouette(&bg, Some(&seg), &cfg).unwrap();
        assert!(m.get(35, 10) && !m.get(5, 10));
    }

    #[test]
    fn a_frame_of_another_size_is_refused() {
        let cfg = SilhouetteConfig::default();
        let model = BackgroundModel::learn(&[RgbImage::new(8, 8)], &cfg).unwrap();
        let e = model.silhouette(&RgbImage::new(4, 4), None, &cfg).unwrap_err();
        assert!(e.to_string().contains("(4, 4)"), "{e}");
    }
}
