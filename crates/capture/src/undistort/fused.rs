//! Fused decode and undistortion: the JPEG is decoded one iMCU row at a time
//! ([`super::rawjpeg`]) into per-plane row rings ([`super::ring`]), and each
//! output row is remapped as soon as every source row it reads is in, while
//! those rows are still in the cache. No full decoded frame is written out
//! and read back; the output goes straight into the caller's buffer (the
//! loaned sample).
//!
//! Schedule (the same at plan time and at run time, so the ring sizes the
//! plan computes hold): the image is decoded in bands of [`BAND_ROWS`] luma
//! rows (a whole number of iMCU rows). Before band `k`, padded source rows
//! `[0, a_k)` of a plane are in (row 0 is the top border); decoding it
//! writes rows `[a_k, b_k)`; then output rows are remapped in order while
//! the last source row the next one reads ([`super::remap::source_rows`]) is
//! below `b_k`. After the last iMCU row the bottom border rows are filled
//! and the remaining output rows remapped. The ring of a plane must hold
//! every row from the lowest row any not-yet-remapped output row reads up
//! to `b_k`: its size is the largest `b_k - min(first row of output rows
//! still to do)` over the schedule, rounded up to whole pages. The output is
//! bit-identical to decoding the whole frame and then remapping it.
//!
//! ```
//! use gaitrig_capture::undistort::fused::ring_rows_needed;
//! // Output row y reads source rows y..y+1 (padded y+1..y+2): with 8-row
//! // iMCU rows the ring needs 10 rows at most.
//! let rows: Vec<(usize, usize)> = (0..64).map(|y| (y + 1, y + 2)).collect();
//! assert!(ring_rows_needed(&rows, 64, 8, 8) <= 10);
//! ```

use super::UndistortError;
use super::jpeg::Subsampling;
use super::map::PlaneMap;
use super::rawjpeg::{RawInfo, RawSession};
use super::remap::{PAD_BOTTOM, PAD_TOP, RemapScratch, SrcPlane, remap_rows, remap_rows_pair, source_rows};
use super::{OutputLayout, output_layout};

/// Luma rows decoded per remap step (8 iMCU rows of 4:2:2): remapping after
/// every iMCU row costs more in switching between decoder and kernels than
/// it saves in cache (measured with `bench_undistort --only fused`: about
/// 0.2-0.4 ms a 1080p frame less with 64 rows than with 8).
pub const BAND_ROWS: usize = 64;

/// Largest rows per iMCU row per plane handled (libjpeg allows sampling
/// factors up to 4, i.e. 32 rows).
const MAX_IMCU_ROWS: usize = 32;

/// The smallest ring (padded rows) for a plane of `height` rows decoded
/// `imcu_rows` rows at a time in `imcu_count` steps, whose output rows read
/// the padded source rows `rows` (see the module docs).
pub fn ring_rows_needed(rows: &[(usize, usize)], height: usize, imcu_rows: usize, imcu_count: usize) -> usize {
    let n = rows.len();
    // suffix[y] = lowest first row of output rows y.. (n: none left).
    let mut suffix = vec![usize::MAX; n + 1];
    for y in (0..n).rev() {
        suffix[y] = suffix[y + 1].min(rows[y].0);
    }
    let end = height + PAD_TOP;
    let mut next = 0usize;
    let mut need = imcu_rows;
    let step = |b: usize, next: &mut usize, need: &mut usize| {
        if *next < n {
            *need = (*need).max(b.saturating_sub(suffix[*next]));
        }
        while *next < n && rows[*next].1 < b {
            *next += 1;
        }
    };
    for k in 0..imcu_count {
        let b = (PAD_TOP + (k + 1) * imcu_rows).min(end);
        step(b, &mut next, &mut need);
    }
    step(end + PAD_BOTTOM, &mut next, &mut need);
    need
}

/// One subsampling's rings and schedule.
#[derive(Debug)]
pub struct FusedPlan {
    /// Output subsampling.
    out: Subsampling,
    imcu_rows: [usize; 3],
    imcu_count: usize,
    /// iMCU rows decoded per remap step.
    band: usize,
    rings: Vec<SrcPlane>,
    rows: Vec<Vec<(usize, usize)>>,
    scratch_row: Vec<u8>,
    remap: Vec<RemapScratch>,
}

impl FusedPlan {
    /// Plans the planes of a JPEG of subsampling `ss` for an image of
    /// `width` x `height` decoded with `raw`'s iMCU geometry, remapped
    /// through `maps` into an output of subsampling `out` (same plane count).
    pub fn new(
        maps: &[PlaneMap],
        ss: Subsampling,
        out: Subsampling,
        width: usize,
        height: usize,
        raw: &RawInfo,
    ) -> FusedPlan {
        let mut rings = Vec::new();
        let mut rows = Vec::new();
        let mut widest = 0;
        let band = (BAND_ROWS / raw.imcu_rows[0].max(1)).max(1);
        for (i, map) in maps.iter().enumerate().take(ss.planes()) {
            let (pw, ph) = ss.plane_size(i, width, height);
            let r = source_rows(map, ph);
            let need = ring_rows_needed(&r, ph, raw.imcu_rows[i] * band, raw.imcu_count.div_ceil(band));
            let ring = SrcPlane::ring(pw, ph, if i == 0 { 0 } else { 128 }, need);
            widest = widest.max(ring.stride);
            rings.push(ring);
            rows.push(r);
        }
        FusedPlan {
            out,
            imcu_rows: raw.imcu_rows,
            imcu_count: raw.imcu_count,
            band,
            remap: maps.iter().map(RemapScratch::new).collect(),
            rings,
            rows,
            scratch_row: vec![0; widest + 64],
        }
    }

    /// Whether the plan fits a JPEG with this iMCU geometry.
    pub fn fits(&self, raw: &RawInfo) -> bool {
        self.imcu_rows == raw.imcu_rows && self.imcu_count == raw.imcu_count
    }

    /// Padded rows of memory behind each plane's ring.
    pub fn ring_rows(&self) -> Vec<usize> {
        self.rings.iter().map(|r| r.ring_rows()).collect()
    }

    /// Decodes the session's image and, unless `out` is `None` (decode
    /// only, for benchmarks), remaps it into `out` (laid out as
    /// [`output_layout`]). `chroma_pair`: planes 1 and 2 share their map.
    pub fn run(
        &mut self,
        session: &mut RawSession<'_>,
        maps: &[PlaneMap],
        chroma_pair: bool,
        mut out: Option<&mut [u8]>,
    ) -> Result<OutputLayout, UndistortError> {
        let raw = session.info();
        let info = raw.info;
        let ss = info.subsampling;
        let layout = output_layout(info.width, info.height, self.out);
        let np = ss.planes();
        if self.out.planes() != np {
            return Err(UndistortError::Unsupported { what: format!("{ss:?} JPEG to {:?} output", self.out) });
        }
        if let Some(o) = &out
            && o.len() < layout.len
        {
            return Err(UndistortError::OutputTooSmall { needed: layout.len, got: o.len() });
        }
        if maps.len() < np || self.rings.len() < np || !self.fits(&raw) {
            return Err(UndistortError::Unsupported { what: "fused plan for another image geometry".into() });
        }
        if raw.imcu_rows.iter().take(np).any(|&r| r == 0 || r > MAX_IMCU_ROWS) {
            return Err(UndistortError::Unsupported { what: format!("iMCU rows {:?}", raw.imcu_rows) });
        }
        for r in self.rings.iter_mut().take(np) {
            r.reset_top();
        }
        let pair = chroma_pair && np == 3;
        let mut next = [0usize; 3];
        let mut ptrs = [[std::ptr::null_mut::<u8>(); MAX_IMCU_ROWS]; 3];
        let scratch = self.scratch_row.as_mut_ptr();
        for k in 0..raw.imcu_count {
            let last = k + 1 == raw.imcu_count;
            let mut avail = [0usize; 3];
            for ((pc, ring), &n) in ptrs.iter_mut().zip(self.rings.iter_mut()).zip(&raw.imcu_rows).take(np) {
                for (r, p) in pc.iter_mut().enumerate().take(n) {
                    *p = ring.row_ptr(PAD_TOP + k * n + r).unwrap_or(scratch);
                }
            }
            let mut rows = [ptrs[0].as_mut_ptr(), ptrs[1].as_mut_ptr(), ptrs[2].as_mut_ptr()];
            // SAFETY: each plane's `imcu_rows` pointers address rows of its ring
            // (stride - PAD_LEFT >= width + PAD_RIGHT - 1 writable bytes, more
            // than libjpeg's block-rounded row) or the scratch row, as wide as
            // the widest stride.
            unsafe { session.read_imcu(&mut rows)? };
            for (c, a) in avail.iter_mut().enumerate().take(np) {
                let n = raw.imcu_rows[c];
                let ring = &mut self.rings[c];
                let end = ring.height + PAD_TOP;
                let (from, to) = ((PAD_TOP + k * n).min(end), (PAD_TOP + (k + 1) * n).min(end));
                ring.restore_right_border(from..to);
                *a = to;
                if last {
                    ring.fill_bottom();
                    *a = end + PAD_BOTTOM;
                }
            }
            let Some(o) = out.as_deref_mut() else {
                continue;
            };
            if !last && (k + 1) % self.band != 0 {
                continue;
            }
            for c in 0..np {
                if pair && c == 2 {
                    continue;
                }
                let rows = &self.rows[c];
                let start = next[c];
                let mut end = start;
                while end < rows.len() && rows[end].1 < avail[c] {
                    end += 1;
                }
                if end == start {
                    continue;
                }
                next[c] = end;
                let d = layout.planes[c];
                let stride = d.stride as usize;
                if pair && c == 1 {
                    let (u, v) = (layout.planes[1], layout.planes[2]);
                    let (lo, hi) = o.split_at_mut(v.offset as usize);
                    let du = &mut lo[u.offset as usize..u.offset as usize + (u.stride * u.height) as usize];
                    let dv = &mut hi[..(v.stride * v.height) as usize];
                    remap_rows_pair(
                        &maps[1],
                        [&self.rings[1], &self.rings[2]],
                        [du, dv],
                        stride,
                        start..end,
                        &mut self.remap[1],
                    )?;
                } else {
                    let dst = &mut o[d.offset as usize..d.offset as usize + (d.stride * d.height) as usize];
                    remap_rows(&maps[c], &self.rings[c], dst, stride, start..end, &mut self.remap[c])?;
                }
            }
        }
        if out.is_some() && (0..np).any(|c| !(pair && c == 2) && next[c] < self.rows[c].len()) {
            return Err(UndistortError::Decoder { message: "fused schedule left output rows undone".into() });
        }
        Ok(layout)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_covers_a_wide_vertical_footprint() {
        // Every output row reads rows 0..=40 (a strong sag): nothing can be
        // remapped before row 40 is in, so the ring must hold the whole span.
        let rows: Vec<(usize, usize)> = (0..100).map(|y| (1 + y / 2, 41 + y / 2)).collect();
        let need = ring_rows_needed(&rows, 100, 8, 13);
        assert!(need >= 41 + 8 - 1, "{need}");
        assert!(need <= 100 + PAD_TOP + PAD_BOTTOM);
    }
}
