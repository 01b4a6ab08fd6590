//! Where an emulated camera's MJPEG frames come from.
//!
//! A [`FrameFeed`] gives the JPEG for frame `n` at a size. [`SyntheticFeed`]
//! loops the synthetic rig's rendered gait cycle of one camera (the digital
//! actor on the treadmill, MJPEG), the same frames `source::synthetic` serves.
//! [`PatternFeed`] encodes a test pattern (a moving bar, and the frame number
//! as a row of blocks) with turbojpeg, [`PATTERN_FRAMES`] distinct frames per
//! size, cached; the synthetic feed falls back to it at sizes it has no
//! rendering for (a client may negotiate any offered size).

use std::collections::HashMap;
use std::sync::Arc;

/// A feed of MJPEG frames.
pub trait FrameFeed: Send {
    /// The JPEG of frame `n` at `width` x `height`.
    fn frame(&mut self, n: u64, width: u32, height: u32) -> Result<Arc<Vec<u8>>, FeedError>;
}

/// Errors of frame feeds.
#[derive(Debug, thiserror::Error)]
pub enum FeedError {
    /// JPEG encoding failed.
    #[error("fakecam: encoding a {width}x{height} test frame failed: {source}")]
    Encode {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// The encoder's error.
        source: turbojpeg::Error,
    },
    /// The frame source failed.
    #[error("fakecam: frame source: {0}")]
    Source(#[source] gaitrig_sim::synthetic::SyntheticError),
}

/// Distinct frames per size in [`PatternFeed`].
pub const PATTERN_FRAMES: u64 = 12;

/// A test-pattern feed. See the module docs.
#[derive(Debug, Default)]
pub struct PatternFeed {
    cache: HashMap<(u32, u32), Vec<Arc<Vec<u8>>>>,
    /// A per-camera tint, so cameras' frames differ.
    pub tint: u8,
}

/// Encodes one test-pattern frame.
pub fn pattern_jpeg(k: u64, width: u32, height: u32, tint: u8) -> Result<Vec<u8>, FeedError> {
    let (w, h) = (width as usize, height as usize);
    let mut px = vec![0u8; w * h * 3];
    let bar = (k as usize * w / PATTERN_FRAMES as usize) % w.max(1);
    let bw = (w / 16).max(1);
    for y in 0..h {
        for x in 0..w {
            let o = (y * w + x) * 3;
            let g = ((x * 255) / w.max(1)) as u8;
            let on_bar = x >= bar && x < bar + bw;
            let block = (x / (w / 16).max(1)).min(15);
            let bit = y < h / 12 && (k >> block) & 1 == 1;
            let v = if on_bar || bit { 255 } else { g / 2 };
            px[o] = v;
            px[o + 1] = v.saturating_add(tint / 2);
            px[o + 2] = ((y * 255) / h.max(1)) as u8 / 2 + tint / 4;
        }
    }
    let img = turbojpeg::Image {
        pixels: px.as_slice(),
        width: w,
        pitch: w * 3,
        height: h,
        format: turbojpeg::PixelFormat::RGB,
    };
    let out = turbojpeg::compress(img, 80, turbojpeg::Subsamp::Sub2x1).map_err(|source| FeedError::Encode {
        width,
        height,
        source,
    })?;
    Ok(out.to_vec())
}

impl PatternFeed {
    /// A pattern feed with a per-camera tint.
    pub fn with_tint(tint: u8) -> PatternFeed {
        PatternFeed { cache: HashMap::new(), tint }
    }
}

impl FrameFeed for PatternFeed {
    fn frame(&mut self, n: u64, width: u32, height: u32) -> Result<Arc<Vec<u8>>, FeedError> {
        if !self.cache.contains_key(&(width, height)) {
            let mut v = Vec::with_capacity(PATTERN_FRAMES as usize);
            for k in 0..PATTERN_FRAMES {
                v.push(Arc::new(pattern_jpeg(k, width, height, self.tint)?));
            }
            self.cache.insert((width, height), v);
        }
        let frames = &self.cache[&(width, height)];
        Ok(frames[(n % PATTERN_FRAMES) as usize].clone())
    }
}

/// The synthetic rig's rendered cycle of one camera, looped.
#[derive(Debug)]
pub struct SyntheticFeed {
    cycle: Arc<Vec<Vec<u8>>>,
    width: u32,
    height: u32,
    fallback: PatternFeed,
}

impl SyntheticFeed {
    /// Loops `cycle` (JPEGs of `width` x `height`).
    pub fn new(cycle: Arc<Vec<Vec<u8>>>, width: u32, height: u32, tint: u8) -> SyntheticFeed {
        SyntheticFeed { cycle, width, height, fallback: PatternFeed::with_tint(tint) }
    }

    /// One feed per camera of a rig: renders (or loads from the cache) the
    /// synthetic cycles of `rig`'s cameras at their configured modes.
    pub fn for_rig(rig: &gaitrig_core::config::RigConfig) -> Result<Vec<SyntheticFeed>, FeedError> {
        let clock: gaitrig_core::clock::SharedClock =
            Arc::new(gaitrig_core::clock::MockClock::new(gaitrig_core::clock::MonoNs(0), 0));
        let cams = gaitrig_sim::synthetic::SyntheticRig::prepare(rig, clock).map_err(FeedError::Source)?.into_cameras();
        Ok(cams
            .iter()
            .zip(&rig.cameras)
            .enumerate()
            .map(|(i, (c, cfg))| SyntheticFeed::new(c.cycle().clone(), cfg.mode.width, cfg.mode.height, (i * 37) as u8))
            .collect())
    }
}

impl FrameFeed for SyntheticFeed {
    fn frame(&mut self, n: u64, width: u32, height: u32) -> Result<Arc<Vec<u8>>, FeedError> {
        if (width, height) == (self.width, self.height) && !self.cycle.is_empty() {
            let k = (n % self.cycle.len() as u64) as usize;
            return Ok(Arc::new(self.cycle[k].clone()));
        }
        self.fallback.frame(n, width, height)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn pattern_frames_are_valid_jpegs_of_the_size() {
        let mut f = PatternFeed::default();
        let a = f.frame(0, 64, 48).unwrap();
        let b = f.frame(1, 64, 48).unwrap();
        assert_ne!(a, b);
        let h = turbojpeg::read_header(&a).unwrap();
        assert_eq!((h.width, h.height), (64, 48));
        assert_eq!(&a[..2], &[0xFF, 0xD8]);
        assert!(a.ends_with(&[0xFF, 0xD9]));
    }
}
