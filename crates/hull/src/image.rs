//! Images the hull works on: RGB8 frames as decoded from the cameras' JPEGs,
//! and binary masks (the person's silhouette), both row-major without
//! padding, pixel centres at integer coordinates (OpenCV's convention, as
//! [`gaitrig_core::camera::CameraModel::project`] uses).
//!
//! ```
//! use gaitrig_hull::image::Mask;
//! let mut m = Mask::new(4, 3);
//! m.set(1, 2, true);
//! assert!(m.get(1, 2) && !m.get(2, 1));
//! assert_eq!(m.count(), 1);
//! assert_eq!(m.bbox(), Some((1, 2, 2, 3)));
//! ```

/// An RGB8 image.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// `width * height * 3` bytes, R G B per pixel.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// A black image.
    pub fn new(width: usize, height: usize) -> RgbImage {
        RgbImage { width, height, data: vec![0; width * height * 3] }
    }

    /// The pixel at `(x, y)`.
    #[inline]
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width + x) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }
}

/// A binary mask: `true` where the person is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// One byte per pixel, 0 (background) or 1 (person).
    pub data: Vec<u8>,
}

impl Mask {
    /// An empty mask.
    pub fn new(width: usize, height: usize) -> Mask {
        Mask { width, height, data: vec![0; width * height] }
    }

    /// From one byte per pixel; any non-zero byte is the person.
    pub fn from_bytes(width: usize, height: usize, bytes: &[u8]) -> Mask {
        Mask { width, height, data: bytes.iter().map(|&b| u8::from(b != 0)).collect() }
    }

    /// Whether `(x, y)` is the person.
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> bool {
        self.data[y * self.width + x] != 0
    }

    /// Sets `(x, y)`.
    #[inline]
    pub fn set(&mut self, x: usize, y: usize, v: bool) {
        self.data[y * self.width + x] = u8::from(v);
    }

    /// Pixels set.
    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&b| b != 0).count()
    }

    /// The bounding box of the set pixels as `(x0, y0, x1, y1)`, half-open;
    /// `None` when the mask is empty.
    pub fn bbox(&self) -> Option<(usize, usize, usize, usize)> {
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        for y in 0..self.height {
            let row = &self.data[y * self.width..(y + 1) * self.width];
            let Some(first) = row.iter().position(|&b| b != 0) else { continue };
            let last = row.iter().rposition(|&b| b != 0).unwrap_or(first);
            x0 = x0.min(first);
            x1 = x1.max(last + 1);
            y0 = y0.min(y);
            y1 = y + 1;
        }
        (x0 != usize::MAX).then_some((x0, y0, x1, y1))
    }

    /// Set pixels on each image edge: `[left, right, top, bottom]`.
    pub fn border_pixels(&self) -> [usize; 4] {
        let (w, h) = (self.width, self.height);
        if w == 0 || h == 0 {
            return [0; 4];
        }
        let col = |x: usize| (0..h).filter(|&y| self.get(x, y)).count();
        let row = |y: usize| self.data[y * w..(y + 1) * w].iter().filter(|&&b| b != 0).count();
        [col(0), col(w - 1), row(0), row(h - 1)]
    }

    /// Intersection over union with another mask of the same size (1 when both are empty).
    pub fn iou(&self, other: &Mask) -> f64 {
        let (mut inter, mut union) = (0usize, 0usize);
        for (&a, &b) in self.data.iter().zip(&other.data) {
            let (a, b) = (a != 0, b != 0);
            inter += usize::from(a && b);
            union += usize::from(a || b);
        }
        if union == 0 { 1.0 } else { inter as f64 / union as f64 }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn iou_and_border() {
        let mut a = Mask::new(10, 10);
        let mut b = Mask::new(10, 10);
        for y in 0..10 {
            for x in 0..5 {
                a.set(x, y, true);
            }
            for x in 0..10 {
                b.set(x, y, true);
            }
        }
        assert!((a.iou(&b) - 0.5).abs() < 1e-12);
        assert_eq!(a.border_pixels(), [10, 0, 5, 5]);
        assert_eq!(Mask::new(3, 3).iou(&Mask::new(3, 3)), 1.0);
        assert_eq!(Mask::new(3, 3).bbox(), None);
    }
}
