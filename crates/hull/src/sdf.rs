//! The signed distance image of a mask: for each pixel, its Euclidean
//! distance (px) to the silhouette's edge, positive inside, negative outside.
//!
//! Exact (Felzenszwalb and Huttenlocher's linear-time squared distance
//! transform, columns then rows) inside a region of interest: the mask's
//! bounding box grown by a margin, clipped to the image. Outside that region
//! every pixel is background, and [`SignedDistance::value`] returns a lower
//! bound of its distance (to the bounding box), which is what the carving's
//! conservative cell tests need. Pixels beyond the image edge are not
//! background: a silhouette cut off by the edge is taken to go on past it.
//!
//! The zero crossing lies half-way between an inside and an outside pixel
//! centre (inside pixels are at `d_out - 0.5`, outside ones at
//! `-(d_in - 0.5)`), and [`SignedDistance::sample`] interpolates bilinearly;
//! the sampled field changes by at most `sqrt(2)` px per px.
//!
//! ```
//! use gaitrig_hull::image::Mask;
//! use gaitrig_hull::sdf::SignedDistance;
//! let mut m = Mask::new(40, 40);
//! for y in 10..30 { for x in 10..30 { m.set(x, y, true); } }
//! let d = SignedDistance::new(&m, 8);
//! assert_eq!(d.value(20, 20), 9.5);   // 10 px to the first outside pixel
//! assert_eq!(d.value(5, 20), -4.5);   // 5 px to the first inside pixel
//! assert!(d.sample(9.5, 20.0).abs() < 1e-6); // the edge
//! ```

use crate::image::Mask;

const FAR: f32 = 1e20;

/// A mask's signed distance image (see the module docs).
#[derive(Debug, Clone)]
pub struct SignedDistance {
    width: usize,
    height: usize,
    /// Region of exact values, half-open `(x0, y0, x1, y1)`.
    roi: (usize, usize, usize, usize),
    /// The mask's bounding box, inclusive pixel centres `(x0, y0, x1, y1)`; `None`: empty mask.
    bbox: Option<(f32, f32, f32, f32)>,
    /// Row-major over the region.
    values: Vec<f32>,
}

/// One-dimensional squared distance transform of `f` into `d` (`v`, `z`
/// scratch of at least `n` and `n + 1`): the lower envelope of the parabolas
/// `(q - p)^2 + f(p)` (Felzenszwalb and Huttenlocher 2012).
fn dt1(f: &[f32], d: &mut [f32], v: &mut [usize], z: &mut [f32]) {
    let n = f.len();
    if n == 0 {
        return;
    }
    let mut k = 0usize;
    v[0] = 0;
    z[0] = -f32::INFINITY;
    z[1] = f32::INFINITY;
    let sq = |q: usize| (q * q) as f32;
    for q in 1..n {
        let mut s = ((f[q] + sq(q)) - (f[v[k]] + sq(v[k]))) / (2.0 * (q - v[k]) as f32);
        while s <= z[k] {
            k -= 1;
            s = ((f[q] + sq(q)) - (f[v[k]] + sq(v[k]))) / (2.0 * (q - v[k]) as f32);
        }
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = f32::INFINITY;
    }
    k = 0;
    for (q, out) in d.iter_mut().enumerate() {
        while z[k + 1] < q as f32 {
            k += 1;
        }
        let dq = q as f32 - v[k] as f32;
        *out = dq * dq + f[v[k]];
    }
}

/// Squared distance (px²) of each region pixel to the nearest pixel where
/// `feature` holds, over a `w` x `h` grid.
fn squared_distance(w: usize, h: usize, feature: impl Fn(usize, usize) -> bool) -> Vec<f32> {
    let n = w.max(h);
    let (mut f, mut d, mut v, mut z) = (vec![0f32; n], vec![0f32; n], vec![0usize; n], vec![0f32; n + 1]);
    let mut grid = vec![FAR; w * h];
    // Columns.
    for x in 0..w {
        for (y, fy) in f[..h].iter_mut().enumerate() {
            *fy = if feature(x, y) { 0.0 } else { FAR };
        }
        dt1(&f[..h], &mut d[..h], &mut v, &mut z);
        for y in 0..h {
            grid[y * w + x] = d[y];
        }
    }
    // Rows.
    for y in 0..h {
        f[..w].copy_from_slice(&grid[y * w..(y + 1) * w]);
        dt1(&f[..w], &mut d[..w], &mut v, &mut z);
        grid[y * w..(y + 1) * w].copy_from_slice(&d[..w]);
    }
    grid
}

impl SignedDistance {
    /// The signed distance of `mask`, exact within its bounding box grown by `margin` px.
    pub fn new(mask: &Mask, margin: usize) -> SignedDistance {
        let (w, h) = (mask.width, mask.height);
        let Some((bx0, by0, bx1, by1)) = mask.bbox() else {
            return SignedDistance { width: w, height: h, roi: (0, 0, 0, 0), bbox: None, values: Vec::new() };
        };
        let roi =
            (bx0.saturating_sub(margin), by0.saturating_sub(margin), (bx1 + margin).min(w), (by1 + margin).min(h));
        let (rw, rh) = (roi.2 - roi.0, roi.3 - roi.1);
        let inside = |x: usize, y: usize| mask.get(roi.0 + x, roi.1 + y);
        let to_inside = squared_distance(rw, rh, inside);
        let to_outside = squared_distance(rw, rh, |x, y| !inside(x, y));
        let values = (0..rw * rh)
            .map(|i| {
                let (x, y) = (i % rw, i / rw);
                if inside(x, y) {
                    // No outside pixel in the region: the mask fills the image.
                    if to_outside[i] >= FAR { FAR } else { to_outside[i].sqrt() - 0.5 }
                } else {
                    -(to_inside[i].sqrt() - 0.5)
                }
            })
            .collect();
        SignedDistance {
            width: w,
            height: h,
            roi,
            bbox: Some((bx0 as f32, by0 as f32, (bx1 - 1) as f32, (by1 - 1) as f32)),
            values,
        }
    }

    /// Image width, px.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height, px.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Whether the mask is empty.
    pub fn is_empty(&self) -> bool {
        self.bbox.is_none()
    }

    /// The value at a pixel (any integer position; beyond the region of
    /// exact values a lower bound of the distance, negative).
    #[inline]
    pub fn value(&self, x: i64, y: i64) -> f32 {
        let (x0, y0, x1, y1) = self.roi;
        if x >= x0 as i64 && y >= y0 as i64 && x < x1 as i64 && y < y1 as i64 {
            let rw = x1 - x0;
            return self.values[(y as usize - y0) * rw + (x as usize - x0)];
        }
        self.outside_bound(x as f32, y as f32)
    }

    #[inline]
    fn outside_bound(&self, x: f32, y: f32) -> f32 {
        match self.bbox {
            None => -FAR,
            Some((bx0, by0, bx1, by1)) => {
                let dx = (bx0 - x).max(x - bx1).max(0.0);
                let dy = (by0 - y).max(y - by1).max(0.0);
                -((dx * dx + dy * dy).sqrt() - 0.5).max(0.5)
            }
        }
    }

    /// Bilinear interpolation at a sub-pixel position.
    #[inline]
    pub fn sample(&self, u: f64, v: f64) -> f32 {
        let (fx, fy) = (u.floor(), v.floor());
        let (x, y) = (fx as i64, fy as i64);
        let (tx, ty) = ((u - fx) as f32, (v - fy) as f32);
        let (x0, y0, x1, y1) = self.roi;
        let (a, b, c, d) = if x >= x0 as i64 && y >= y0 as i64 && x + 1 < x1 as i64 && y + 1 < y1 as i64 {
            let rw = x1 - x0;
            let i = (y as usize - y0) * rw + (x as usize - x0);
            (self.values[i], self.values[i + 1], self.values[i + rw], self.values[i + rw + 1])
        } else {
            if self.bbox.is_none() {
                return -FAR;
            }
            (self.value(x, y), self.value(x + 1, y), self.value(x, y + 1), self.value(x + 1, y + 1))
        };
        let top = a + (b - a) * tx;
        let bottom = c + (d - c) * tx;
        top + (bottom - top) * ty
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn brute(mask: &Mask, x: usize, y: usize) -> f32 {
        let me = mask.get(x, y);
        let mut best = f32::INFINITY;
        for yy in 0..mask.height {
            for xx in 0..mask.width {
                if mask.get(xx, yy) != me {
                    let d = ((xx as f32 - x as f32).powi(2) + (yy as f32 - y as f32).powi(2)).sqrt();
                    best = best.min(d);
                }
            }
        }
        if me { best - 0.5 } else { -(best - 0.5) }
    }

    proptest! {
        #[test]
        fn exact_within_the_region_and_a_bound_beyond(seed in 0u64..1000, w in 8usize..30, h in 8usize..30) {
            let mut m = Mask::new(w, h);
            let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            // A few random blobs.
            for _ in 0..3 {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1);
                let cx = (s >> 33) as usize % w;
                let cy = (s >> 13) as usize % h;
                let r = 1 + (s >> 50) as usize % 4;
                for y in cy.saturating_sub(r)..(cy + r).min(h) {
                    for x in cx.saturating_sub(r)..(cx + r).min(w) {
                        m.set(x, y, true);
                    }
                }
            }
            // An interior pixel whose nearest outside pixel is off the image
            // has no exact value here; the brute force treats the image edge
            // alike (beyond it is not background), so compare where both are finite.
            let d = SignedDistance::new(&m, 3);
            for y in 0..h {
                for x in 0..w {
                    let want = brute(&m, x, y);
                    let got = d.value(x as i64, y as i64);
                    if !want.is_finite() { continue; }
                    let in_roi = x >= d.roi.0 && x < d.roi.2 && y >= d.roi.1 && y < d.roi.3;
                    if in_roi {
                        prop_assert!((got - want).abs() < 1e-4, "({x},{y}): {got} vs {want}");
                    } else {
                        prop_assert!(got < 0.0 && got >= want - 1e-4, "({x},{y}): bound {got} vs {want}");
                    }
                }
            }
        }
    }

    #[test]
    fn empty_mask_is_far_outside() {
        let d = SignedDistance::new(&Mask::new(5, 5), 2);
        assert!(d.is_empty());
        assert!(d.sample(2.0, 2.0) < -1e10);
    }

    #[test]
    fn a_mask_cut_by_the_image_edge_goes_on_past_it() {
        let mut m = Mask::new(20, 20);
        for y in 0..20 {
            for x in 0..6 {
                m.set(x, y, true);
            }
        }
        let d = SignedDistance::new(&m, 4);
        // Pixel (0, 10) is 6 px from the first outside pixel (x = 6), not 1 from the edge.
        assert_eq!(d.value(0, 10), 5.5);
    }
}
