//! Exact k-median camera selection by branch and bound: choose k cameras
//! minimising MSE = (1/F) sum_f min_{c in S} `a[c][f]`^2.
//!
//! Incumbent: greedy addition followed by best-improvement swaps. Search:
//! depth-first include/exclude over the cameras (ordered by their own cost),
//! after removing cameras dominated by another on every keyframe. Bounds at a
//! node with chosen set S, current per-frame cost `cur`, r picks left from the
//! remaining cameras R:
//! - LB1 = sum_f min(cur_f, min_{c in R} `w[c][f]`) (every frame gets its best
//!   remaining camera);
//! - LB2 = cost(S) - (sum of the r largest single-camera gains over R): the
//!   gain of adding a set is at most the sum of its members' single gains
//!   (the objective is supermodular in that sense);
//! - LB3, the Lagrangian bound: relaxing "every frame is served by exactly one
//!   chosen camera" with multipliers λ_f gives, for any λ,
//!   `Σ_f λ_f + Σ_{c∈S} ρ_c + (sum of the r smallest ρ_c over R)` with
//!   `ρ_c = Σ_f min(0, w[c][f] - λ_f)`. λ is tuned once at the root by
//!   subgradient ascent (`lagrangian`); at the root it reaches the linear
//!   relaxation's bound, which for k-median is usually within a fraction of a
//!   percent of the optimum, so whole subtrees are cut.
//!
//! A node is pruned when max(LB1, LB2) >= incumbent. The result is `proven`
//! when the search finishes within the node limit.
//!
//! ```
//! use gaitrig_select::{exact, ScoreMatrix};
//! let m = ScoreMatrix::new(
//!     vec!["a".into(), "b".into(), "c".into()], vec![0.2; 3], vec![0.0, 90.0, 180.0],
//!     vec![vec![1.0, 5.0, 5.0], vec![5.0, 1.0, 5.0], vec![2.0, 2.0, 2.0]],
//! ).unwrap();
//! let r = exact::optimum(&m, 1, &exact::Limits::default());
//! assert_eq!(r.cameras, vec![2]);
//! assert!(r.proven);
//! ```

use super::{ScoreMatrix, mse};

/// Search limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Maximum branch-and-bound nodes per k.
    pub max_nodes: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits { max_nodes: 20_000_000 }
    }
}

/// The optimum for one k.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Optimum {
    /// Number of cameras.
    pub k: usize,
    /// The cameras (indices, ascending).
    pub cameras: Vec<usize>,
    /// MSE, mm^2.
    pub mse: f64,
    /// Whether optimality was proven (false: node limit hit; best found).
    pub proven: bool,
    /// Nodes explored.
    pub nodes: u64,
}

/// Greedy addition from the empty set to k, then best-improvement swaps.
fn heuristic(w: &[Vec<f64>], k: usize) -> Vec<usize> {
    let c = w.len();
    let f = w[0].len();
    let cost = |s: &[usize]| -> f64 { (0..f).map(|j| s.iter().map(|&i| w[i][j]).fold(f64::INFINITY, f64::min)).sum() };
    let mut s: Vec<usize> = Vec::new();
    while s.len() < k.min(c) {
        let mut best = (usize::MAX, f64::INFINITY);
        for i in 0..c {
            if s.contains(&i) {
                continue;
            }
            s.push(i);
            let v = cost(&s);
            s.pop();
            if v < best.1 {
                best = (i, v);
            }
        }
        s.push(best.0);
    }
    let mut cur = cost(&s);
    loop {
        let mut improved = false;
        for pos in 0..s.len() {
            for i in 0..c {
                if s.contains(&i) {
                    continue;
                }
                let old = s[pos];
                s[pos] = i;
                let v = cost(&s);
                if v < cur - 1e-12 {
                    cur = v;
                    improved = true;
                } else {
                    s[pos] = old;
                }
            }
        }
        if !improved {
            break;
        }
    }
    s
}

/// Multipliers of the Lagrangian bound by subgradient ascent (Polyak steps
/// against the incumbent `ub`). Returns (ρ per camera, Σ λ, best bound).
fn lagrangian(w: &[Vec<f64>], k: usize, ub: f64) -> (Vec<f64>, f64, f64) {
    let c = w.len();
    let f = w[0].len();
    let bound_at = |lambda: &[f64]| -> (f64, Vec<f64>) {
        let rho: Vec<f64> = w.iter().map(|r| r.iter().zip(lambda).map(|(a, l)| (a - l).min(0.0)).sum()).collect();
        let mut sorted = rho.clone();
        sorted.sort_unstable_by(f64::total_cmp);
        (lambda.iter().sum::<f64>() + sorted[..k.min(c)].iter().sum::<f64>(), rho)
    };
    // Start at each frame's best camera (the bound is then LB1 of the root).
    let mut lambda: Vec<f64> = (0..f).map(|t| w.iter().map(|r| r[t]).fold(f64::INFINITY, f64::min)).collect();
    let (mut best, mut best_rho) = bound_at(&lambda);
    let mut best_lambda = lambda.clone();
    let mut mu = 2.0;
    let mut stale = 0;
    for _ in 0..2000 {
        let (l, rho) = bound_at(&lambda);
        if l > best + 1e-12 {
            (best, best_rho, best_lambda, stale) = (l, rho.clone(), lambda.clone(), 0);
        } else {
            stale += 1;
            if stale >= 30 {
                mu /= 2.0;
                stale = 0;
                lambda.clone_from(&best_lambda);
                if mu < 1e-6 {
                    break;
                }
                continue;
            }
        }
        // The k cameras of the relaxed optimum, and the subgradient.
        let mut idx: Vec<usize> = (0..c).collect();
        idx.sort_unstable_by(|&a, &b| rho[a].total_cmp(&rho[b]));
        let chosen = &idx[..k.min(c)];
        let g: Vec<f64> =
            (0..f).map(|t| 1.0 - chosen.iter().filter(|&&i| w[i][t] < lambda[t]).count() as f64).collect();
        let norm: f64 = g.iter().map(|x| x * x).sum();
        if norm == 0.0 {
            break; // λ is optimal: the relaxed solution is feasible
        }
        let step = mu * (ub - l).max(1e-9 * ub.abs().max(1.0)) / norm;
        for (lt, gt) in lambda.iter_mut().zip(&g) {
            *lt += step * gt;
        }
    }
    (best_rho, best_lambda.iter().sum(), best)
}

struct Search<'a> {
    w: &'a [Vec<f64>],
    /// ρ per camera of the Lagrangian bound, and Σ λ.
    rho: Vec<f64>,
    lambda_sum: f64,
    order: Vec<usize>,
    /// suffix_min[i][f] = min over order[i..] of w[.][f].
    suffix_min: Vec<Vec<f64>>,
    /// Cost of the incumbent.
    best: f64,
    /// A node is cut when its bound is within `tol` of the incumbent: no
    /// better set below it (optimality is proven to this relative 1e-10).
    tol: f64,
    best_set: Vec<usize>,
    nodes: u64,
    max_nodes: u64,
    aborted: bool,
}

impl Search<'_> {
    fn dfs(&mut self, idx: usize, chosen: &mut Vec<usize>, cur: &[f64], r: usize, rho_in: f64) {
        self.nodes += 1;
        if self.nodes > self.max_nodes {
            self.aborted = true;
            return;
        }
        let cost: f64 = cur.iter().sum();
        if r == 0 {
            if cost < self.best - self.tol {
                self.best = cost;
                self.best_set = chosen.clone();
            }
            return;
        }
        let left = self.order.len() - idx;
        if left < r {
            return;
        }
        let lb1: f64 = cur.iter().zip(&self.suffix_min[idx]).map(|(a, b)| a.min(*b)).sum();
        if lb1 >= self.best - self.tol {
            return;
        }
        let mut gains: Vec<f64> = self.order[idx..]
            .iter()
            .map(|&c| cur.iter().zip(&self.w[c]).map(|(a, b)| (a - b).max(0.0)).sum())
            .collect();
        let lb2 = if r < gains.len() {
            gains.select_nth_unstable_by(r - 1, |a, b| b.total_cmp(a));
            cost - gains[..r].iter().sum::<f64>()
        } else {
            cost - gains.iter().sum::<f64>()
        };
        if lb2 >= self.best - self.tol {
            return;
        }
        let mut rest: Vec<f64> = self.order[idx..].iter().map(|&c| self.rho[c]).collect();
        let lb3 = if r < rest.len() {
            rest.select_nth_unstable_by(r - 1, f64::total_cmp);
            self.lambda_sum + rho_in + rest[..r].iter().sum::<f64>()
        } else {
            self.lambda_sum + rho_in + rest.iter().sum::<f64>()
        };
        if lb3 >= self.best - self.tol {
            return;
        }
        // Include order[idx].
        let c = self.order[idx];
        let next: Vec<f64> = cur.iter().zip(&self.w[c]).map(|(a, b)| a.min(*b)).collect();
        chosen.push(c);
        self.dfs(idx + 1, chosen, &next, r - 1, rho_in + self.rho[c]);
        chosen.pop();
        if self.aborted {
            return;
        }
        // Exclude it.
        self.dfs(idx + 1, chosen, cur, r, rho_in);
    }
}

/// The exact optimum for k cameras (k clamped to the camera count, at least 1).
pub fn optimum(m: &ScoreMatrix, k: usize, limits: &Limits) -> Optimum {
    let c = m.cameras.len();
    let f = m.frames();
    let k = k.clamp(1, c);
    let w: Vec<Vec<f64>> = m.scores.iter().map(|r| r.iter().map(|v| v * v).collect()).collect();
    // Remove dominated cameras (another is at least as good everywhere and
    // strictly better somewhere, or identical with a lower index), as long as
    // k cameras remain.
    let mut keep: Vec<usize> = (0..c)
        .filter(|&i| {
            !(0..c)
                .any(|j| j != i && (0..f).all(|t| w[j][t] <= w[i][t]) && ((0..f).any(|t| w[j][t] < w[i][t]) || j < i))
        })
        .collect();
    if keep.len() < k {
        keep = (0..c).collect();
    }
    let sub: Vec<Vec<f64>> = keep.iter().map(|&i| w[i].clone()).collect();
    let inc = heuristic(&sub, k);
    let cost =
        |s: &[usize]| -> f64 { (0..f).map(|j| s.iter().map(|&i| sub[i][j]).fold(f64::INFINITY, f64::min)).sum() };
    let mut order: Vec<usize> = (0..sub.len()).collect();
    order.sort_by(|&a, &b| sub[a].iter().sum::<f64>().total_cmp(&sub[b].iter().sum::<f64>()));
    let n = order.len();
    let mut suffix_min = vec![vec![f64::INFINITY; f]; n + 1];
    for i in (0..n).rev() {
        for t in 0..f {
            suffix_min[i][t] = suffix_min[i + 1][t].min(sub[order[i]][t]);
        }
    }
    let big = sub.iter().flat_map(|r| r.iter()).fold(0.0f64, |a, &b| a.max(b)) + 1.0;
    let (rho, lambda_sum, _root) = lagrangian(&sub, k, cost(&inc));
    let mut s = Search {
        w: &sub,
        rho,
        lambda_sum,
        order,
        suffix_min,
        best: cost(&inc),
        tol: 1e-10 * cost(&inc).abs().max(1.0),
        best_set: inc.clone(),
        nodes: 0,
        max_nodes: limits.max_nodes,
        aborted: false,
    };
    let cur = vec![big; f];
    s.dfs(0, &mut Vec::new(), &cur, k, 0.0);
    let mut cams: Vec<usize> = s.best_set.iter().map(|&i| keep[i]).collect();
    cams.sort_unstable();
    Optimum { k, mse: mse(m, &cams), cameras: cams, proven: !s.aborted, nodes: s.nodes }
}
