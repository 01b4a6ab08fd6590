//! Screened Poisson surface reconstruction (Kazhdan and Hoppe 2013) of an
//! oriented point cloud into a triangle mesh, with low-density parts trimmed.
//!
//! Method: the indicator function chi is solved for on a regular grid of
//! nodes (cell width h = 1.1 x the longest extent / 2^depth) by least squares:
//! finite-difference gradients along the grid edges match the splatted
//! normal field V (trilinear weights, each sample carrying its area, from its
//! 8th-neighbour distance), and, screened, chi is pulled to 0 at the samples
//! (weight `screening` x sample area / h^2). The normal equations (the grid
//! Laplacian plus the screening term, symmetric positive definite) are
//! solved by Jacobi-preconditioned conjugate gradients, cascadic: coarse
//! grids first, each solution interpolated as the start of the next finer
//! one. Grids up to `dense_depth` (default 5) are dense; finer ones are narrow
//! bands: only the nodes within `band_cells` cells of a cell holding a sample
//! are unknowns, and the band's outer neighbours take the coarser level's
//! values (Dirichlet); far from the samples chi is flat. The iso-value is the
//! area-weighted mean of chi at the samples. The surface is extracted by
//! marching tetrahedra on the Freudenthal (Kuhn) decomposition of the
//! crossed cells of the finest level, with one vertex per crossed grid edge,
//! so a closed level set inside the band gives a closed, edge-manifold mesh;
//! each triangle is oriented along the gradient of chi (outwards).
//!
//! Interior samples: a mesh made of overlapping closed parts (the digital
//! actor, and reconstructions made from it) has vertices inside other parts
//! whose normals claim a surface there, and screening would pull the
//! iso-surface through the body. So, before the screened solve, an
//! unscreened cascade one level coarser (relative residual 1e-4) gives chi at
//! every sample; chi is lower inside, the median sample sits on the surface,
//! half a jump `J = 2 (outside - median)` below the value far away; samples
//! more than `interior_cut` x J below the median are dropped (default 0.75;
//! 0 turns it off).
//!
//! Screening defaults to 256, so that the surface interpolates dense inputs.
//! Depth: a cell of about the sample spacing or a bit more (7 for a 1 m
//! sphere, 8 for the 1.8 m actor); memory is about 60 bytes per grid node.
//! The measurements behind these defaults and the comparison with Kazhdan's
//! implementation in Open3D are in `docs/mesh-repair.md`.
//!
//! Trimming: Poisson closes every surface, also where there were no samples
//! (holes, cut ends). With `trim`, a triangle is trimmed off when one of its
//! vertices is farther from its nearest sample than `trim_radius_cells`
//! cells plus that sample's 8th-neighbour distance (the sample density is
//! low there). A closed, densely enough sampled surface loses nothing, so it
//! stays watertight.
//!
//! Invariants of the result: triangles are oriented outwards and refer to
//! existing vertices; vertex normals are set.
//!
//! ```
//! use gaitrig_mesh::poisson::{reconstruct, PoissonOptions, is_watertight};
//! use gaitrig_mesh::metric::fibonacci_sphere;
//! let pts = fibonacci_sphere(3000, 0.5, 0.0);
//! let nrm: Vec<_> = pts.iter().map(|p| p.coords.normalize()).collect();
//! let m = reconstruct(&pts, &nrm, &PoissonOptions { depth: 5, ..PoissonOptions::default() }).unwrap();
//! assert!(is_watertight(&m));
//! ```

use super::Mesh;
use super::icp::Cloud;
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use std::collections::HashMap;

/// Errors of reconstruction.
#[derive(Debug, thiserror::Error)]
pub enum PoissonError {
    /// Too few points.
    #[error("{points} points are too few for a surface (need at least {min})")]
    TooFew {
        /// Points given.
        points: usize,
        /// Minimum.
        min: usize,
    },
    /// Points and normals differ in number.
    #[error("{normals} normals for {points} points")]
    NormalCount {
        /// Normals.
        normals: usize,
        /// Points.
        points: usize,
    },
    /// A point or normal is not finite, or a normal is zero.
    #[error("point {index} has a non-finite coordinate or a zero or non-finite normal")]
    BadPoint {
        /// Index.
        index: usize,
    },
    /// The points span no volume.
    #[error("the points are degenerate (bounding box extent {extent} m)")]
    Degenerate {
        /// Longest extent.
        extent: f64,
    },
    /// A parameter is out of range.
    #[error("option {field} = {value} is out of range ({range})")]
    BadOption {
        /// The option.
        field: &'static str,
        /// Its value.
        value: f64,
        /// The allowed range.
        range: &'static str,
    },
    /// The solver produced no surface.
    #[error("the reconstruction has no surface (all trimmed or no zero crossing)")]
    NoSurface,
}

/// Options of [`reconstruct`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoissonOptions {
    /// Finest grid: `2^depth` cells along the longest side (1..=9).
    pub depth: usize,
    /// Screening weight (0: plain Poisson).
    pub screening: f64,
    /// Conjugate-gradient iteration cap on the finest grid (coarser grids get 4x, 16x ...).
    pub cg_iterations: usize,
    /// Grids of the cascade (1: the finest only).
    pub levels: usize,
    /// Trimming radius, in cells.
    pub trim_radius_cells: f64,
    /// Trim the low-density parts.
    pub trim: bool,
    /// Grids up to this depth are dense; finer ones are solved only in a
    /// narrow band around the samples (values outside the band come from
    /// the next coarser grid).
    pub dense_depth: usize,
    /// Half-width of the narrow band, in cells of its grid.
    pub band_cells: usize,
    /// Samples lying inside the solid by more than this fraction of the
    /// indicator's jump (from an unscreened solve one level coarser) are
    /// dropped before the solve; 0 keeps every sample.
    pub interior_cut: f64,
}

impl Default for PoissonOptions {
    fn default() -> Self {
        PoissonOptions {
            depth: 8,
            screening: 256.0,
            cg_iterations: 100,
            levels: 4,
            trim_radius_cells: 2.0,
            trim: true,
            dense_depth: 5,
            band_cells: 4,
            interior_cut: 0.75,
        }
    }
}

/// A regular grid of nodes.
#[derive(Debug, Clone, Copy)]
struct Grid {
    origin: Point3<f64>,
    h: f64,
    n: [usize; 3],
}

impl Grid {
    fn len(&self) -> usize {
        self.n[0] * self.n[1] * self.n[2]
    }
    fn idx(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.n[0] * (j + self.n[1] * k)
    }
    fn node(&self, i: usize, j: usize, k: usize) -> Point3<f64> {
        self.origin + Vector3::new(i as f64, j as f64, k as f64) * self.h
    }
    /// The cell containing `p` (clamped) and the 8 trilinear weights.
    fn weights(&self, p: &Point3<f64>) -> ([usize; 3], [f64; 8]) {
        let mut c = [0usize; 3];
        let mut f = [0.0; 3];
        for a in 0..3 {
            let x = ((p[a] - self.origin[a]) / self.h).clamp(0.0, (self.n[a] - 2) as f64 + 0.999_999);
            c[a] = x.floor() as usize;
            f[a] = x - c[a] as f64;
        }
        let mut w = [0.0; 8];
        for (b, wb) in w.iter_mut().enumerate() {
            let (dx, dy, dz) = (b & 1, (b >> 1) & 1, (b >> 2) & 1);
            *wb = (if dx == 1 { f[0] } else { 1.0 - f[0] })
                * (if dy == 1 { f[1] } else { 1.0 - f[1] })
                * (if dz == 1 { f[2] } else { 1.0 - f[2] });
        }
        (c, w)
    }
    fn corner(&self, c: [usize; 3], b: usize) -> usize {
        self.idx(c[0] + (b & 1), c[1] + ((b >> 1) & 1), c[2] + ((b >> 2) & 1))
    }
    fn interpolate(&self, field: &[f64], p: &Point3<f64>) -> f64 {
        let (c, w) = self.weights(p);
        (0..8).map(|b| w[b] * field[self.corner(c, b)]).sum()
    }
}

/// The grid of `depth` over the padded box `lo..hi`.
fn grid_for(lo: &Point3<f64>, hi: &Point3<f64>, extent: f64, depth: usize) -> Grid {
    let h = 1.1 * extent / 2f64.powi(depth as i32);
    let pad = 0.05 * extent + 2.0 * h;
    let origin = lo - Vector3::repeat(pad);
    let n = [0, 1, 2].map(|a| (((hi[a] - lo[a]) + 2.0 * pad) / h).ceil() as usize + 1);
    Grid { origin, h, n }
}

/// One sample on a grid: its cell, weights, screening weight.
struct Splat {
    cell: [usize; 3],
    w: [f64; 8],
}

/// Regularisation of the Laplacian's diagonal.
const EPS: f64 = 1e-8;

/// Jacobi-preconditioned conjugate gradients on `apply(x) = rhs`, from `x`.
/// Stops at `iters` iterations or when the residual is below `tol` x |rhs|.
fn cg(
    apply: &dyn Fn(&[f64], &mut [f64]),
    rhs: &[f64],
    diag: &[f64],
    mut x: Vec<f64>,
    (iters, tol): (usize, f64),
) -> Vec<f64> {
    let n = rhs.len();
    let dot = |a: &[f64], b: &[f64]| a.par_iter().zip(b.par_iter()).map(|(x, y)| x * y).sum::<f64>();
    let mut r = vec![0.0; n];
    apply(&x, &mut r);
    r.par_iter_mut().zip(rhs.par_iter()).for_each(|(ri, bi)| *ri = bi - *ri);
    let mut z: Vec<f64> = r.par_iter().zip(diag.par_iter()).map(|(ri, di)| ri / di).collect();
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    let b_norm = dot(rhs, rhs).sqrt().max(1e-300);
    let mut ap = vec![0.0; n];
    let mut done = iters;
    for it in 0..iters {
        apply(&p, &mut ap);
        let pap = dot(&p, &ap);
        if pap <= 0.0 || !pap.is_finite() {
            break;
        }
        let alpha = rz / pap;
        x.par_iter_mut().zip(p.par_iter()).for_each(|(xi, pi)| *xi += alpha * pi);
        r.par_iter_mut().zip(ap.par_iter()).for_each(|(ri, api)| *ri -= alpha * api);
        if dot(&r, &r).sqrt() < tol * b_norm {
            done = it + 1;
            break;
        }
        z.par_iter_mut().zip(r.par_iter().zip(diag.par_iter())).for_each(|(zi, (ri, di))| *zi = ri / di);
        let rz_new = dot(&r, &z);
        let beta = rz_new / rz;
        rz = rz_new;
        p.par_iter_mut().zip(z.par_iter()).for_each(|(pi, zi)| *pi = zi + beta * *pi);
    }
    tracing::debug!(unknowns = n, iterations = done, residual = dot(&r, &r).sqrt() / b_norm, "poisson cg");
    x
}

/// Solves for chi on the dense grid `g`, starting from `x0`.
fn solve(
    g: &Grid,
    points: &[Point3<f64>],
    normals: &[Vector3<f64>],
    area: &[f64],
    opt: &PoissonOptions,
    x0: Option<Vec<f64>>,
    iters: (usize, f64),
) -> Vec<f64> {
    let n = g.len();
    let splats: Vec<Splat> = points
        .iter()
        .map(|p| {
            let (cell, w) = g.weights(p);
            Splat { cell, w }
        })
        .collect();
    // Normal field at the nodes (1/m).
    let mut v = vec![Vector3::<f64>::zeros(); n];
    let h3 = g.h * g.h * g.h;
    for ((s, nrm), a) in splats.iter().zip(normals).zip(area) {
        for b in 0..8 {
            v[g.corner(s.cell, b)] += nrm * (s.w[b] * a / h3);
        }
    }
    // Right-hand side: the divergence term.
    let [nx, ny, nz] = g.n;
    let strides = [1, nx, nx * ny];
    let mut rhs = vec![0.0; n];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let a = g.idx(i, j, k);
                let ijk = [i, j, k];
                for d in 0..3 {
                    if ijk[d] + 1 < g.n[d] {
                        let b = a + strides[d];
                        let ge = g.h * 0.5 * (v[a][d] + v[b][d]);
                        rhs[a] -= ge;
                        rhs[b] += ge;
                    }
                }
            }
        }
    }
    drop(v);
    let screen: Vec<f64> = area.iter().map(|a| opt.screening * a / (g.h * g.h)).collect();
    // Diagonal.
    let mut diag = vec![EPS; n];
    diag.par_iter_mut().enumerate().for_each(|(a, dg)| {
        let i = a % nx;
        let j = (a / nx) % ny;
        let k = a / (nx * ny);
        for (c, len) in [i, j, k].into_iter().zip(g.n) {
            *dg += f64::from(u8::from(c > 0)) + f64::from(u8::from(c + 1 < len));
        }
    });
    for (s, sw) in splats.iter().zip(&screen) {
        for b in 0..8 {
            diag[g.corner(s.cell, b)] += sw * s.w[b] * s.w[b];
        }
    }
    let apply = |x: &[f64], y: &mut [f64]| {
        y.par_iter_mut().enumerate().with_min_len(4096).for_each(|(a, ya)| {
            let i = a % nx;
            let j = (a / nx) % ny;
            let k = a / (nx * ny);
            let ijk = [i, j, k];
            let mut acc = EPS * x[a];
            for d in 0..3 {
                if ijk[d] > 0 {
                    acc += x[a] - x[a - strides[d]];
                }
                if ijk[d] + 1 < g.n[d] {
                    acc += x[a] - x[a + strides[d]];
                }
            }
            *ya = acc;
        });
        if opt.screening == 0.0 {
            return;
        }
        for (s, sw) in splats.iter().zip(&screen) {
            let val: f64 = (0..8).map(|b| s.w[b] * x[g.corner(s.cell, b)]).sum();
            for b in 0..8 {
                y[g.corner(s.cell, b)] += sw * s.w[b] * val;
            }
        }
    };
    cg(&apply, &rhs, &diag, x0.unwrap_or_else(|| vec![0.0; n]), iters)
}

/// The active nodes of a narrow-band grid: a bit per node of the dense
/// index space, with per-word ranks, so a node's position in the compact
/// arrays is found in constant time.
struct Band {
    bits: Vec<u64>,
    ranks: Vec<u32>,
    /// Dense indices of the active nodes, ascending.
    nodes: Vec<usize>,
}

impl Band {
    /// Every node within `r` cells (Chebyshev) of a cell holding a sample.
    fn new(g: &Grid, points: &[Point3<f64>], r: usize) -> Band {
        let mut cells: Vec<usize> = points
            .par_iter()
            .map(|p| {
                let (c, _) = g.weights(p);
                g.idx(c[0], c[1], c[2])
            })
            .collect();
        cells.par_sort_unstable();
        cells.dedup();
        let [nx, ny, nz] = g.n;
        let mut bits = vec![0u64; g.len().div_ceil(64)];
        for &c in &cells {
            let (i, j, k) = (c % nx, (c / nx) % ny, c / (nx * ny));
            for kk in k.saturating_sub(r)..=(k + 1 + r).min(nz - 1) {
                for jj in j.saturating_sub(r)..=(j + 1 + r).min(ny - 1) {
                    let row = g.idx(0, jj, kk);
                    for ii in i.saturating_sub(r)..=(i + 1 + r).min(nx - 1) {
                        let a = row + ii;
                        bits[a / 64] |= 1 << (a % 64);
                    }
                }
            }
        }
        let mut ranks = Vec::with_capacity(bits.len());
        let mut nodes = Vec::new();
        for (w, &word) in bits.iter().enumerate() {
            ranks.push(nodes.len() as u32);
            let mut m = word;
            while m != 0 {
                nodes.push(w * 64 + m.trailing_zeros() as usize);
                m &= m - 1;
            }
        }
        Band { bits, ranks, nodes }
    }

    /// The compact index of dense node `a`, if active.
    fn rank(&self, a: usize) -> Option<usize> {
        let word = *self.bits.get(a / 64)?;
        let b = a % 64;
        if (word >> b) & 1 == 0 {
            return None;
        }
        Some(self.ranks[a / 64] as usize + (word & ((1u64 << b) - 1)).count_ones() as usize)
    }
}

/// The solution of one level: dense, or on a narrow band with the next
/// coarser level outside it.
enum Field {
    Dense { g: Grid, x: Vec<f64> },
    Band { g: Grid, band: Band, x: Vec<f64>, parent: Box<Field> },
}

impl Field {
    fn grid(&self) -> &Grid {
        match self {
            Field::Dense { g, .. } | Field::Band { g, .. } => g,
        }
    }

    /// chi at `p`: trilinear on the finest level whose cell around `p` is
    /// entirely known.
    fn value(&self, p: &Point3<f64>) -> f64 {
        match self {
            Field::Dense { g, x } => g.interpolate(x, p),
            Field::Band { g, band, x, parent } => {
                let (c, w) = g.weights(p);
                let mut acc = 0.0;
                for (b, wb) in w.iter().enumerate() {
                    match band.rank(g.corner(c, b)) {
                        Some(r) => acc += wb * x[r],
                        None => return parent.value(p),
                    }
                }
                acc
            }
        }
    }

    /// chi at the grid's node `a`, if this level holds it.
    fn at(&self, a: usize) -> Option<f64> {
        match self {
            Field::Dense { x, .. } => x.get(a).copied(),
            Field::Band { band, x, .. } => band.rank(a).map(|r| x[r]),
        }
    }
}

/// Solves for chi on the narrow band of `g`, with `parent` giving the
/// values at the band's outer neighbours and the initial guess.
#[allow(clippy::too_many_arguments)]
fn solve_band(
    g: &Grid,
    band: &Band,
    parent: &Field,
    points: &[Point3<f64>],
    normals: &[Vector3<f64>],
    area: &[f64],
    opt: &PoissonOptions,
    iters: (usize, f64),
) -> Vec<f64> {
    const NONE: u32 = u32::MAX;
    let m = band.nodes.len();
    let [nx, ny, _] = g.n;
    let strides = [1, nx, nx * ny];
    let ijk_of = |a: usize| [a % nx, (a / nx) % ny, a / (nx * ny)];
    // Per sample: the compact indices of its cell's corners (all in the band).
    let splats: Vec<([u32; 8], [f64; 8])> = points
        .par_iter()
        .map(|p| {
            let (c, w) = g.weights(p);
            let r = std::array::from_fn(|b| band.rank(g.corner(c, b)).map_or(NONE, |r| r as u32));
            (r, w)
        })
        .collect();
    let mut v = vec![Vector3::<f64>::zeros(); m];
    let h3 = g.h * g.h * g.h;
    for (((r, w), nrm), a) in splats.iter().zip(normals).zip(area) {
        for b in 0..8 {
            if r[b] != NONE {
                v[r[b] as usize] += nrm * (w[b] * a / h3);
            }
        }
    }
    // Neighbours: active (compact index) or known from the parent (summed).
    let nb: Vec<([u32; 6], f64, f64)> = band
        .nodes
        .par_iter()
        .map(|&a| {
            let ijk = ijk_of(a);
            let mut out = [NONE; 6];
            let (mut deg, mut fixed) = (0.0, 0.0);
            for d in 0..3 {
                for (s, ok) in [(0, ijk[d] > 0), (1, ijk[d] + 1 < g.n[d])] {
                    if !ok {
                        continue;
                    }
                    let b = if s == 0 { a - strides[d] } else { a + strides[d] };
                    deg += 1.0;
                    match band.rank(b) {
                        Some(r) => out[2 * d + s] = r as u32,
                        None => {
                            let q = ijk_of(b);
                            fixed += parent.value(&g.node(q[0], q[1], q[2]));
                        }
                    }
                }
            }
            (out, deg, fixed)
        })
        .collect();
    // Right-hand side: the divergence term, plus the known neighbours.
    let mut rhs: Vec<f64> = nb.iter().map(|n| n.2).collect();
    for (ra, &a) in band.nodes.iter().enumerate() {
        let ijk = ijk_of(a);
        for d in 0..3 {
            if ijk[d] + 1 < g.n[d] {
                let vb = nb[ra].0[2 * d + 1];
                let vbd = if vb == NONE { 0.0 } else { v[vb as usize][d] };
                let ge = g.h * 0.5 * (v[ra][d] + vbd);
                rhs[ra] -= ge;
                if vb != NONE {
                    rhs[vb as usize] += ge;
                }
            }
            if ijk[d] > 0 && nb[ra].0[2 * d] == NONE {
                rhs[ra] += g.h * 0.5 * v[ra][d];
            }
        }
    }
    drop(v);
    let screen: Vec<f64> = area.iter().map(|a| opt.screening * a / (g.h * g.h)).collect();
    let mut diag: Vec<f64> = nb.iter().map(|n| EPS + n.1).collect();
    for ((r, w), sw) in splats.iter().zip(&screen) {
        for b in 0..8 {
            if r[b] != NONE {
                diag[r[b] as usize] += sw * w[b] * w[b];
            }
        }
    }
    let apply = |x: &[f64], y: &mut [f64]| {
        y.par_iter_mut().zip(nb.par_iter()).enumerate().with_min_len(4096).for_each(|(ra, (ya, (n, deg, _)))| {
            let mut acc = (EPS + deg) * x[ra];
            for &q in n {
                if q != NONE {
                    acc -= x[q as usize];
                }
            }
            *ya = acc;
        });
        if opt.screening == 0.0 {
            return;
        }
        for ((r, w), sw) in splats.iter().zip(&screen) {
            let val: f64 = (0..8).filter(|&b| r[b] != NONE).map(|b| w[b] * x[r[b] as usize]).sum();
            for b in 0..8 {
                if r[b] != NONE {
                    y[r[b] as usize] += sw * w[b] * val;
                }
            }
        }
    };
    let x0: Vec<f64> = band
        .nodes
        .par_iter()
        .map(|&a| {
            let q = ijk_of(a);
            parent.value(&g.node(q[0], q[1], q[2]))
        })
        .collect();
    cg(&apply, &rhs, &diag, x0, iters)
}

/// The cascade of `opt.levels` grids up to `opt.depth`: dense grids up to
/// `dense_depth`, narrow bands above; conjugate gradients stop at the
/// relative residual `tol`.
#[allow(clippy::too_many_arguments)]
fn cascade(
    lo: &Point3<f64>,
    hi: &Point3<f64>,
    extent: f64,
    points: &[Point3<f64>],
    unit: &[Vector3<f64>],
    area: &[f64],
    opt: &PoissonOptions,
    tol: f64,
) -> Option<Field> {
    let mut field: Option<Field> = None;
    for d in opt.depth + 1 - opt.levels..=opt.depth {
        let t0 = std::time::Instant::now();
        let g = grid_for(lo, hi, extent, d);
        let iters = (opt.cg_iterations * 4usize.pow((opt.depth - d) as u32), tol);
        field = Some(match field.take() {
            Some(parent) if d > opt.dense_depth => {
                let band = Band::new(&g, points, opt.band_cells);
                let x = solve_band(&g, &band, &parent, points, unit, area, opt, iters);
                tracing::debug!(
                    depth = d,
                    nodes = band.nodes.len(),
                    secs = t0.elapsed().as_secs_f64(),
                    "poisson band level"
                );
                Field::Band { g, band, x, parent: Box::new(parent) }
            }
            parent => {
                let x0 = parent.map(|f| {
                    (0..g.len())
                        .into_par_iter()
                        .map(|a| f.value(&g.node(a % g.n[0], (a / g.n[0]) % g.n[1], a / (g.n[0] * g.n[1]))))
                        .collect()
                });
                let x = solve(&g, points, unit, area, opt, x0, iters);
                tracing::debug!(depth = d, nodes = g.len(), secs = t0.elapsed().as_secs_f64(), "poisson dense level");
                Field::Dense { g, x }
            }
        });
    }
    field
}

/// Relative residual at which conjugate gradients stop.
const TOL: f64 = 1e-7;
/// The same for the unscreened pre-solve that finds the interior samples
/// (only the sign of chi against a level half a jump away matters there).
const PRE_TOL: f64 = 1e-4;

/// Which samples lie inside the solid, from the unscreened indicator `chi`
/// at the samples (lower inside) and its value `outside` far from them:
/// the median sample sits on the surface, half a jump `J = 2 (outside -
/// median)` below `outside`; a sample more than `cut` x J below the median
/// is inside. A surface with no interior samples has none flagged only if
/// fewer than half of them are interior (the median must be a surface
/// sample).
fn flag_interior(chi: &[f64], outside: f64, cut: f64) -> Vec<bool> {
    if chi.is_empty() {
        return Vec::new();
    }
    let mut sorted = chi.to_vec();
    let mid = sorted.len() / 2;
    let (_, med, _) = sorted.select_nth_unstable_by(mid, f64::total_cmp);
    let med = *med;
    let jump = 2.0 * (outside - med);
    if !(jump > 0.0 && jump.is_finite()) {
        return vec![false; chi.len()];
    }
    chi.iter().map(|&c| med - c > cut * jump).collect()
}

/// Checked input, its bounding box and the samples' spacing and area.
struct Prepared {
    unit: Vec<Vector3<f64>>,
    lo: Point3<f64>,
    hi: Point3<f64>,
    extent: f64,
    cloud: Cloud,
    spacing: Vec<f64>,
    area: Vec<f64>,
    inner: Vec<bool>,
}

/// Fewest samples for a surface.
const MIN: usize = 10;

fn prepare(points: &[Point3<f64>], normals: &[Vector3<f64>], opt: &PoissonOptions) -> Result<Prepared, PoissonError> {
    if points.len() < MIN {
        return Err(PoissonError::TooFew { points: points.len(), min: MIN });
    }
    if normals.len() != points.len() {
        return Err(PoissonError::NormalCount { normals: normals.len(), points: points.len() });
    }
    if !(1..=9).contains(&opt.depth) {
        return Err(PoissonError::BadOption { field: "depth", value: opt.depth as f64, range: "1..=9" });
    }
    if !(1..=opt.depth).contains(&opt.levels) {
        return Err(PoissonError::BadOption { field: "levels", value: opt.levels as f64, range: "1..=depth" });
    }
    if !(opt.screening >= 0.0 && opt.screening.is_finite()) {
        return Err(PoissonError::BadOption { field: "screening", value: opt.screening, range: ">= 0" });
    }
    if !(0.0..=10.0).contains(&opt.interior_cut) {
        return Err(PoissonError::BadOption { field: "interior_cut", value: opt.interior_cut, range: "0..=10" });
    }
    if !(opt.trim_radius_cells > 0.0 && opt.trim_radius_cells.is_finite()) {
        return Err(PoissonError::BadOption { field: "trim_radius_cells", value: opt.trim_radius_cells, range: "> 0" });
    }
    let mut unit = Vec::with_capacity(normals.len());
    for (index, (p, n)) in points.iter().zip(normals).enumerate() {
        let l = n.norm();
        if !p.coords.iter().all(|c| c.is_finite()) || !l.is_finite() || l <= 0.0 {
            return Err(PoissonError::BadPoint { index });
        }
        unit.push(n / l);
    }
    let (mut lo, mut hi) = (points[0], points[0]);
    for p in points {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    let extent = (hi - lo).max();
    if extent <= 1e-9 {
        return Err(PoissonError::Degenerate { extent });
    }
    // Sample areas from the 8th-neighbour distance.
    let cloud = Cloud::new(points);
    let spacing: Vec<f64> = points
        .par_iter()
        .map(|p| {
            let nb = cloud.knn(p, 9);
            nb.last().map_or(0.0, |&i| (cloud.point(i) - p).norm())
        })
        .collect();
    let area: Vec<f64> = spacing.iter().map(|r| std::f64::consts::PI * r * r / 8.0).collect();
    // Samples inside the solid: dropped (see the module docs).
    let inner = if opt.interior_cut > 0.0 && opt.depth > 1 {
        let pre = PoissonOptions {
            screening: 0.0,
            depth: opt.depth - 1,
            levels: (opt.levels - 1).clamp(1, opt.depth - 1),
            ..*opt
        };
        let f = cascade(&lo, &hi, extent, points, &unit, &area, &pre, PRE_TOL).ok_or(PoissonError::NoSurface)?;
        let chi: Vec<f64> = points.par_iter().map(|p| f.value(p)).collect();
        flag_interior(&chi, f.value(&(lo - Vector3::repeat(0.05 * extent))), opt.interior_cut)
    } else {
        vec![false; points.len()]
    };
    Ok(Prepared { unit, lo, hi, extent, cloud, spacing, area, inner })
}

/// Which samples [`reconstruct`] drops as lying inside the solid (see the
/// module docs; all `false` with `interior_cut` 0). Same checks and errors
/// as [`reconstruct`].
pub fn interior_samples(
    points: &[Point3<f64>],
    normals: &[Vector3<f64>],
    opt: &PoissonOptions,
) -> Result<Vec<bool>, PoissonError> {
    Ok(prepare(points, normals, opt)?.inner)
}

/// Reconstructs a surface from points and their outward normals.
pub fn reconstruct(
    points: &[Point3<f64>],
    normals: &[Vector3<f64>],
    opt: &PoissonOptions,
) -> Result<Mesh, PoissonError> {
    let t_start = std::time::Instant::now();
    let Prepared { unit, lo, hi, extent, cloud, spacing, area, inner } = prepare(points, normals, opt)?;
    let kept: Vec<usize> = (0..points.len()).filter(|&i| !inner[i]).collect();
    tracing::debug!(
        interior = points.len() - kept.len(),
        secs = t_start.elapsed().as_secs_f64(),
        "poisson interior samples"
    );
    let (points, unit, area): (Vec<_>, Vec<_>, Vec<_>) = if kept.len() == inner.len() {
        (points.to_vec(), unit, area)
    } else {
        (
            kept.iter().map(|&i| points[i]).collect(),
            kept.iter().map(|&i| unit[i]).collect(),
            kept.iter().map(|&i| area[i]).collect(),
        )
    };
    if points.len() < MIN {
        return Err(PoissonError::TooFew { points: points.len(), min: MIN });
    }
    let field = cascade(&lo, &hi, extent, &points, &unit, &area, opt, TOL);
    let field = field.ok_or(PoissonError::NoSurface)?;
    let g = *field.grid();
    let wsum: f64 = area.iter().sum();
    let iso = points.iter().zip(&area).map(|(p, a)| a * field.value(p)).sum::<f64>() / wsum.max(1e-300);
    let t0 = std::time::Instant::now();
    let (verts, tris) = marching_tetrahedra(&field, iso);
    tracing::debug!(triangles = tris.len(), secs = t0.elapsed().as_secs_f64(), "poisson surface");
    let t0 = std::time::Instant::now();
    let keep: Vec<bool> = if opt.trim {
        let r = opt.trim_radius_cells * g.h;
        verts
            .par_iter()
            .map(|v| {
                let (j, d) = cloud.nearest(v);
                d <= r + spacing[j]
            })
            .collect()
    } else {
        vec![true; verts.len()]
    };
    let mut mesh = compact(&verts, &tris, &keep);
    tracing::debug!(secs = t0.elapsed().as_secs_f64(), "poisson trim");
    if mesh.triangles.is_empty() {
        return Err(PoissonError::NoSurface);
    }
    mesh.normals = Some(mesh.vertex_normals());
    Ok(mesh)
}

/// The six tetrahedra of a cell (corner bits x=1, y=2, z=4), all around the
/// main diagonal 0-7: the Freudenthal decomposition, conforming between cells.
const TETS: [[usize; 4]; 6] = [[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]];

/// The iso-surface `chi = iso` of the piecewise-linear interpolant on the
/// grid's tetrahedra (of the cells whose 8 corners the finest level
/// holds); triangles face increasing chi.
fn marching_tetrahedra(field: &Field, iso: f64) -> (Vec<Point3<f64>>, Vec<[u32; 3]>) {
    let g = *field.grid();
    let [nx, ny, nz] = g.n;
    let pos = |a: usize| g.node(a % nx, (a / nx) % ny, a / (nx * ny));
    // The crossed cells (by corner 0) and their corner values.
    let crossed = |a: usize| -> Option<(usize, [f64; 8])> {
        let c = [a % nx, (a / nx) % ny, a / (nx * ny)];
        if c[0] + 1 >= nx || c[1] + 1 >= ny || c[2] + 1 >= nz {
            return None;
        }
        let mut vals = [0.0; 8];
        for (b, v) in vals.iter_mut().enumerate() {
            *v = field.at(g.corner(c, b))?;
        }
        let up = vals.iter().filter(|&&v| v > iso).count();
        (up != 0 && up != 8).then_some((a, vals))
    };
    let cells: Vec<(usize, [f64; 8])> = match field {
        Field::Dense { .. } => (0..g.len()).into_par_iter().filter_map(crossed).collect(),
        Field::Band { band, .. } => band.nodes.par_iter().filter_map(|&a| crossed(a)).collect(),
    };
    let mut verts: Vec<Point3<f64>> = Vec::new();
    let mut tris: Vec<[u32; 3]> = Vec::new();
    let mut edge: HashMap<(usize, usize), u32> = HashMap::new();
    for &(a0, vals) in &cells {
        let c = [a0 % nx, (a0 / nx) % ny, a0 / (nx * ny)];
        let idx: [usize; 8] = std::array::from_fn(|b| g.corner(c, b));
        let chi_of = |a: usize| idx.iter().position(|&x| x == a).map_or(0.0, |q| vals[q]);
        for t in TETS {
            let nodes = t.map(|b| idx[b]);
            let up: Vec<usize> = (0..4).filter(|&q| vals[t[q]] > iso).collect();
            if up.is_empty() || up.len() == 4 {
                continue;
            }
            let down: Vec<usize> = (0..4).filter(|&q| vals[t[q]] <= iso).collect();
            let mut vert = |a: usize, b: usize| -> u32 {
                let key = (a.min(b), a.max(b));
                *edge.entry(key).or_insert_with(|| {
                    let (lo, hi) = (key.0, key.1);
                    let (vl, vh) = (chi_of(lo), chi_of(hi));
                    let tt = if (vh - vl).abs() > 1e-300 { ((iso - vl) / (vh - vl)).clamp(0.0, 1.0) } else { 0.5 };
                    verts.push(pos(lo) + (pos(hi) - pos(lo)) * tt);
                    (verts.len() - 1) as u32
                })
            };
            // Direction of increasing chi: from the centroid of the low
            // corners to that of the high ones.
            let cen = |s: &[usize]| s.iter().map(|&q| pos(nodes[q]).coords).sum::<Vector3<f64>>() / s.len() as f64;
            let dir = cen(&up) - cen(&down);
            let mut emit = |a: u32, b: u32, c: u32, verts: &Vec<Point3<f64>>| {
                let (pa, pb, pc) = (verts[a as usize], verts[b as usize], verts[c as usize]);
                if (pb - pa).cross(&(pc - pa)).dot(&dir) >= 0.0 {
                    tris.push([a, b, c]);
                } else {
                    tris.push([a, c, b]);
                }
            };
            let (odd, rest): (usize, Vec<usize>) = match (up.len(), down.len()) {
                (1, _) => (up[0], down.clone()),
                (3, _) => (down[0], up.clone()),
                _ => (usize::MAX, Vec::new()),
            };
            if odd != usize::MAX {
                let a = vert(nodes[odd], nodes[rest[0]]);
                let b = vert(nodes[odd], nodes[rest[1]]);
                let c = vert(nodes[odd], nodes[rest[2]]);
                emit(a, b, c, &verts);
            } else {
                // Two up (u0, u1), two down (d0, d1): the quad u0d0, u0d1, u1d1, u1d0.
                let q0 = vert(nodes[up[0]], nodes[down[0]]);
                let q1 = vert(nodes[up[0]], nodes[down[1]]);
                let q2 = vert(nodes[up[1]], nodes[down[1]]);
                let q3 = vert(nodes[up[1]], nodes[down[0]]);
                emit(q0, q1, q2, &verts);
                emit(q0, q2, q3, &verts);
            }
        }
    }
    (verts, tris)
}

/// Keeps the triangles whose three vertices are kept (and are distinct),
/// dropping unused vertices.
fn compact(verts: &[Point3<f64>], tris: &[[u32; 3]], keep: &[bool]) -> Mesh {
    let mut map = vec![u32::MAX; verts.len()];
    let mut out_v = Vec::new();
    let mut out_t = Vec::with_capacity(tris.len());
    for t in tris {
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            continue;
        }
        if !t.iter().all(|&i| keep.get(i as usize).copied().unwrap_or(false)) {
            continue;
        }
        let mut nt = [0u32; 3];
        for (k, &i) in t.iter().enumerate() {
            if map[i as usize] == u32::MAX {
                map[i as usize] = out_v.len() as u32;
                out_v.push(verts[i as usize]);
            }
            nt[k] = map[i as usize];
        }
        out_t.push(nt);
    }
    Mesh { vertices: out_v, triangles: out_t, normals: None }
}

/// Edges used by exactly one triangle (a hole's or a cut's border).
pub fn boundary_edges(mesh: &Mesh) -> usize {
    edge_use(mesh).values().filter(|&&c| c == 1).count()
}

/// Edges used by more than two triangles.
pub fn nonmanifold_edges(mesh: &Mesh) -> usize {
    edge_use(mesh).values().filter(|&&c| c > 2).count()
}

/// Whether every edge is shared by exactly two triangles.
pub fn is_watertight(mesh: &Mesh) -> bool {
    !mesh.triangles.is_empty() && edge_use(mesh).values().all(|&c| c == 2)
}

fn edge_use(mesh: &Mesh) -> HashMap<(u32, u32), u32> {
    let mut e = HashMap::with_capacity(mesh.triangles.len() * 3 / 2);
    for t in &mesh.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *e.entry((a.min(b), a.max(b))).or_insert(0) += 1;
        }
    }
    e
}

/// Signed volume enclosed by a mesh (positive when oriented outwards).
pub fn signed_volume(mesh: &Mesh) -> f64 {
    mesh.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.vertices[i as usize].coords);
            a.dot(&b.cross(&c)) / 6.0
        })
        .sum()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::metric::{C2cOptions, c2c_hf, fibonacci_sphere};
    use proptest::prelude::*;

    /// An outer sphere of radius 0.5 around a whole inner one of radius 0.3
    /// (outward normals): the inner samples lie inside the solid, like the
    /// actor's overlapping parts.
    fn nested() -> (Vec<Point3<f64>>, Vec<Vector3<f64>>, usize) {
        let mut pts = fibonacci_sphere(6000, 0.5, 0.0);
        let outer = pts.len();
        pts.extend(fibonacci_sphere(2000, 0.3, 0.3));
        let nrm = pts.iter().map(|p| p.coords.normalize()).collect();
        (pts, nrm, outer)
    }

    #[test]
    fn poisson_interior_samples_are_the_enclosed_ones() {
        let (pts, nrm, outer) = nested();
        let o = PoissonOptions { depth: 6, ..PoissonOptions::default() };
        let inner = interior_samples(&pts, &nrm, &o).unwrap();
        assert!(inner[..outer].iter().all(|i| !i), "an outer-sphere sample is flagged");
        assert!(
            inner[outer..].iter().all(|&i| i),
            "{} of the inner samples kept",
            inner[outer..].iter().filter(|i| !**i).count()
        );
        // Off: nothing is flagged; a single surface has no interior samples.
        assert!(interior_samples(&pts, &nrm, &PoissonOptions { interior_cut: 0.0, ..o }).unwrap().iter().all(|i| !i));
        assert!(interior_samples(&pts[..outer], &nrm[..outer], &o).unwrap().iter().all(|i| !i));
    }

    #[test]
    fn poisson_drops_the_enclosed_surface() {
        let (pts, nrm, _) = nested();
        let o = PoissonOptions { depth: 6, ..PoissonOptions::default() };
        let m = reconstruct(&pts, &nrm, &o).unwrap();
        assert!(is_watertight(&m), "boundary {} nonmanifold {}", boundary_edges(&m), nonmanifold_edges(&m));
        let worst = m.vertices.iter().map(|v| (v.coords.norm() - 0.5).abs()).fold(0.0, f64::max);
        assert!(worst < 0.02, "a vertex {worst} m off the outer sphere");
        // Without the cut the inner samples leave surface inside.
        let all = reconstruct(&pts, &nrm, &PoissonOptions { interior_cut: 0.0, ..o }).unwrap();
        assert!(all.vertices.iter().any(|v| v.coords.norm() < 0.45));
    }

    proptest! {
        #[test]
        fn poisson_flag_interior_is_a_threshold_below_the_median(
            chi in prop::collection::vec(-3.0f64..0.0, 1..200),
            cut in 0.05f64..2.0,
        ) {
            let f = flag_interior(&chi, 0.0, cut);
            prop_assert_eq!(f.len(), chi.len());
            let mut s = chi.clone();
            s.sort_by(f64::total_cmp);
            let med = s[s.len() / 2];
            for (c, fl) in chi.iter().zip(&f) {
                // Flagged exactly when more than cut x the jump 2 (0 - med) below the median.
                prop_assert_eq!(*fl, med - c > cut * 2.0 * (0.0 - med));
            }
            // At most half are flagged (the median and everything above it stay).
            prop_assert!(f.iter().filter(|x| **x).count() <= chi.len() / 2);
            // With the outside level not above the median, nothing is flagged.
            prop_assert!(flag_interior(&chi, med, cut).iter().all(|x| !x));
        }
    }

    #[test]
    fn small_sphere_is_closed_and_close() {
        let pts = fibonacci_sphere(6000, 0.5, 0.0);
        let nrm: Vec<_> = pts.iter().map(|p| p.coords.normalize()).collect();
        let m = reconstruct(&pts, &nrm, &PoissonOptions { depth: 6, ..PoissonOptions::default() }).unwrap();
        assert!(m.vertices.iter().all(|v| (v.coords.norm() - 0.5).abs() < 0.02));
        assert!(is_watertight(&m), "boundary {} nonmanifold {}", boundary_edges(&m), nonmanifold_edges(&m));
        assert!(signed_volume(&m) > 0.0);
        let truth = fibonacci_sphere(40_000, 0.5, 0.7);
        let s = c2c_hf(&m.vertices, &truth, &C2cOptions::default()).unwrap();
        assert!(s.mean_mm < 5.0, "{s:?}");
    }

    #[test]
    fn bad_input_is_an_error() {
        let pts = fibonacci_sphere(100, 0.5, 0.0);
        let nrm: Vec<_> = pts.iter().map(|p| p.coords.normalize()).collect();
        let o = PoissonOptions::default();
        assert!(matches!(reconstruct(&pts[..5], &nrm[..5], &o), Err(PoissonError::TooFew { .. })));
        assert!(matches!(reconstruct(&pts, &nrm[..50], &o), Err(PoissonError::NormalCount { .. })));
        let mut bad = nrm.clone();
        bad[7] = Vector3::zeros();
        assert!(matches!(reconstruct(&pts, &bad, &o), Err(PoissonError::BadPoint { index: 7 })));
        let same = vec![Point3::new(1.0, 1.0, 1.0); 20];
        assert!(matches!(reconstruct(&same, &nrm[..20], &o), Err(PoissonError::Degenerate { .. })));
        assert!(matches!(
            reconstruct(&pts, &nrm, &PoissonOptions { interior_cut: -1.0, ..o }),
            Err(PoissonError::BadOption { field: "interior_cut", .. })
        ));
        assert!(matches!(
            reconstruct(&pts, &nrm, &PoissonOptions { depth: 0, ..o }),
            Err(PoissonError::BadOption { field: "depth", .. })
        ));
    }
}
