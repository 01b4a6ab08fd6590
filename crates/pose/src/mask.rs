//! A person mask: how likely each pixel shows the person (BlazePose's
//! segmentation), at a chosen fraction of the camera image's resolution.
//! The shape-from-silhouette work reads it: [`PersonMask::at_pixel`] takes
//! a point in pixels of the full camera image (OpenCV convention: the
//! centre of the top-left pixel is (0, 0)) and looks it up in the mask.
//!
//! Invariant: `data.len() == width * height`; the mask covers the whole
//! image, each mask pixel covering `scale` x `scale` image pixels
//! (`scale = image_width / width`, the same vertically).
//!
//! ```
//! use gaitrig_pose::mask::PersonMask;
//! // A 4x2 mask of an 8x4 image: the person fills the right half.
//! let m = PersonMask::new(4, 2, 8, 4, vec![0, 0, 255, 255, 0, 0, 255, 255]).unwrap();
//! assert_eq!(m.scale(), 2.0);
//! assert!(m.is_person(6.0, 1.0));
//! assert!(!m.is_person(1.0, 1.0));
//! assert_eq!(m.at_pixel(8.0, 0.0), None); // outside the image
//! assert!((m.person_fraction() - 0.5).abs() < 1e-12);
//! ```

/// A mask that does not fit its image.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MaskError {
    /// The data is not `width * height` bytes.
    #[error("mask of {width}x{height} needs {} bytes, got {len}", *width as usize * *height as usize)]
    Size {
        /// Mask width.
        width: u32,
        /// Mask height.
        height: u32,
        /// Bytes given.
        len: usize,
    },
    /// The mask is empty or larger than its image.
    #[error("mask of {width}x{height} does not fit an image of {image_width}x{image_height}")]
    Shape {
        /// Mask width.
        width: u32,
        /// Mask height.
        height: u32,
        /// Image width.
        image_width: u32,
        /// Image height.
        image_height: u32,
    },
}

/// A person mask over a camera image (0 = background .. 255 = person).
#[derive(Debug, Clone, PartialEq)]
pub struct PersonMask {
    width: u32,
    height: u32,
    image_width: u32,
    image_height: u32,
    data: Vec<u8>,
}

impl PersonMask {
    /// The value at or above which a mask pixel counts as the person.
    pub const THRESHOLD: u8 = 128;

    /// A mask of `width` x `height` (row-major bytes) over an image of
    /// `image_width` x `image_height`.
    pub fn new(
        width: u32,
        height: u32,
        image_width: u32,
        image_height: u32,
        data: Vec<u8>,
    ) -> Result<PersonMask, MaskError> {
        if data.len() != width as usize * height as usize {
            return Err(MaskError::Size { width, height, len: data.len() });
        }
        if width == 0 || height == 0 || width > image_width || height > image_height {
            return Err(MaskError::Shape { width, height, image_width, image_height });
        }
        Ok(PersonMask { width, height, image_width, image_height, data })
    }

    /// Mask width, px.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Mask height, px.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// The camera image's size, px.
    pub fn image_size(&self) -> (u32, u32) {
        (self.image_width, self.image_height)
    }
    /// Image pixels per mask pixel (horizontally).
    pub fn scale(&self) -> f64 {
        self.image_width as f64 / self.width as f64
    }
    /// The mask bytes, row-major.
    pub fn data(&self) -> &[u8] {
        &self.data
    }
    /// The mask value at mask pixel (`mx`, `my`).
    pub fn get(&self, mx: u32, my: u32) -> Option<u8> {
        (mx < self.width && my < self.height).then(|| self.data[my as usize * self.width as usize + mx as usize])
    }
    /// The mask value under image pixel (`u`, `v`) (nearest mask pixel);
    /// `None` outside the image.
    pub fn at_pixel(&self, u: f64, v: f64) -> Option<u8> {
        if !(u >= -0.5 && v >= -0.5 && u < self.image_width as f64 - 0.5 && v < self.image_height as f64 - 0.5) {
            return None;
        }
        let mx = ((u + 0.5) * self.width as f64 / self.image_width as f64).floor() as u32;
        let my = ((v + 0.5) * self.height as f64 / self.image_height as f64).floor() as u32;
        self.get(mx.min(self.width - 1), my.min(self.height - 1))
    }
    /// Whether image pixel (`u`, `v`) shows the person (value >= [`Self::THRESHOLD`]).
    pub fn is_person(&self, u: f64, v: f64) -> bool {
        self.at_pixel(u, v).is_some_and(|m| m >= Self::THRESHOLD)
    }
    /// The fraction of mask pixels that show the person.
    pub fn person_fraction(&self) -> f64 {
        self.data.iter().filter(|&&m| m >= Self::THRESHOLD).count() as f64 / self.data.len() as f64
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn wrong_sizes_are_errors() {
        assert!(matches!(PersonMask::new(2, 2, 4, 4, vec![0; 3]), Err(MaskError::Size { .. })));
        assert!(matches!(PersonMask::new(8, 2, 4, 4, vec![0; 16]), Err(MaskError::Shape { .. })));
        assert!(matches!(PersonMask::new(0, 0, 4, 4, vec![]), Err(MaskError::Shape { .. })));
    }

    proptest! {
        #[test]
        fn every_image_pixel_maps_to_the_mask_pixel_that_covers_it(
            scale in 1u32..6, w in 1u32..20, h in 1u32..20, u in 0u32..400, v in 0u32..400) {
            let (iw, ih) = (w * scale, h * scale);
            let data: Vec<u8> = (0..w * h).map(|i| (i % 251) as u8).collect();
            let m = PersonMask::new(w, h, iw, ih, data).unwrap();
            let (u, v) = (u % iw, v % ih);
            prop_assert_eq!(m.at_pixel(u as f64, v as f64), m.get(u / scale, v / scale));
            prop_assert_eq!(m.at_pixel(iw as f64 - 0.5, 0.0), None);
            prop_assert_eq!(m.at_pixel(-0.6, 0.0), None);
        }
    }
}
