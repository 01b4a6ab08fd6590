//! Which detected person is the subject, in each camera and frame.
//!
//! Each person is reduced to [`ANCHORS`] anchors that left/right swaps do
//! not move: the midpoint of their hips and the midpoint of their shoulders
//! (each when both points have at least `min_score`). Every pair of cameras
//! and every pair of their people with hips proposes a 3D subject (each
//! anchor the midpoint of the two rays); a proposal is supported by each
//! camera that has a person all of whose anchors, where the proposal has
//! them too, are within the gate of their projections (the nearest such
//! person is that camera's). Two anchors keep a proposal made of one
//! person's hips in one view and another's in the next from fitting. The subject is the proposal with the most supporting cameras;
//! among equals, the one nearest the reference point: the subject's last
//! position while it is fresh, else the rig's focus (where the cameras look:
//! the treadmill). While the last position is fresh (younger than
//! [`AssocOptions::memory_s`]), proposals farther from it than a walking
//! subject can move are refused, so a bystander is never taken for the
//! subject in a frame where the subject is poorly seen: that frame has no
//! subject instead. Cameras whose people all miss the gate have no subject
//! in that frame, and nothing of theirs is triangulated.
//!
//! ```
//! use gaitrig_markerless::subject::AssocOptions;
//! let o = AssocOptions::default();
//! assert!(o.gate_px > 0.0 && o.memory_s > 0.0);
//! ```

use nalgebra::Point3;

use crate::triangulate::{Cam, Obs, midpoint};

/// Anchors per person: hip centre, shoulder centre.
pub const ANCHORS: usize = 2;

/// A person's anchors in one camera (`None` where not seen).
pub type Anchors = [Option<Obs>; ANCHORS];

/// Settings of the association.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct AssocOptions {
    /// A camera supports a proposal when one of its anchors is within this
    /// distance of the projection (px, for a 1920-wide image; scaled).
    pub gate_px: f64,
    /// How fast the subject's anchor can move (m/s), plus `slack_m`.
    pub max_speed_m_s: f64,
    /// Allowed jump between frames regardless of time, m.
    pub slack_m: f64,
    /// How long the last position is trusted, s.
    pub memory_s: f64,
}

impl Default for AssocOptions {
    fn default() -> Self {
        AssocOptions { gate_px: 60.0, max_speed_m_s: 3.0, slack_m: 0.25, memory_s: 1.0 }
    }
}

/// One frame's verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct Assignment {
    /// Per camera, the index of the subject among its people.
    pub person: Vec<Option<usize>>,
    /// The subject's anchor (hip centre), when found.
    pub anchor: Option<Point3<f64>>,
}

/// Follows the subject through the frames, in order.
#[derive(Debug, Clone)]
pub struct Associator {
    opts: AssocOptions,
    focus: Option<Point3<f64>>,
    last: Option<(f64, Point3<f64>)>,
}

impl Associator {
    /// Starts with no history; `focus` is the rig's focus, when known.
    pub fn new(opts: AssocOptions, focus: Option<Point3<f64>>) -> Associator {
        Associator { opts, focus, last: None }
    }

    /// The subject in one frame at time `t_s`: `people[c]` holds camera
    /// `c`'s people's anchors.
    pub fn assign(&mut self, t_s: f64, cams: &[Option<Cam>], people: &[Vec<Anchors>]) -> Assignment {
        let n = cams.len();
        let fresh = self.last.filter(|(t, _)| (t_s - t).abs() <= self.opts.memory_s);
        let reference = fresh.map(|(_, p)| p).or(self.focus);
        let reach = fresh.map(|(t, _)| self.opts.slack_m + self.opts.max_speed_m_s * (t_s - t).abs());
        let gate = |k: &Cam| self.opts.gate_px * k.model().intrinsics.width as f64 / 1920.0;
        // A camera's best person for a proposal: (index, summed error).
        let matches = |c: usize, x: &[Option<Point3<f64>>; ANCHORS]| -> Option<(usize, f64)> {
            let k = cams[c].as_ref()?;
            people[c]
                .iter()
                .enumerate()
                .filter_map(|(i, a)| {
                    let mut sum = 0.0;
                    let mut compared = 0;
                    for (xk, ak) in x.iter().zip(a) {
                        if let (Some(xk), Some(ak)) = (xk, ak) {
                            let e = k.error_px(xk, ak);
                            if e > gate(k) {
                                return None;
                            }
                            sum += e;
                            compared += 1;
                        }
                    }
                    (compared > 0).then_some((i, sum))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1))
        };
        // (support, distance to reference, summed error, anchors)
        type Best = (usize, f64, f64, [Option<Point3<f64>>; ANCHORS]);
        let mut best: Option<Best> = None;
        for a in 0..n {
            let Some(ka) = &cams[a] else { continue };
            for b in a + 1..n {
                let Some(kb) = &cams[b] else { continue };
                for pa in &people[a] {
                    for pb in &people[b] {
                        let mut x = [None; ANCHORS];
                        for k in 0..ANCHORS {
                            if let (Some(oa), Some(ob)) = (&pa[k], &pb[k]) {
                                x[k] = midpoint(ka, oa, kb, ob)
                                    .filter(|p| ka.error_px(p, oa) <= gate(ka) && kb.error_px(p, ob) <= gate(kb));
                                if x[k].is_none() {
                                    break;
                                }
                            }
                        }
                        let Some(hip) = x[0] else { continue };
                        if (0..ANCHORS).any(|k| pa[k].is_some() && pb[k].is_some() && x[k].is_none()) {
                            continue;
                        }
                        if let (Some(r), Some((_, p))) = (reach, fresh)
                            && (hip - p).norm() > r
                        {
                            continue;
                        }
                        let (mut support, mut err) = (0, 0.0);
                        for c in 0..n {
                            if let Some((_, e)) = matches(c, &x) {
                                support += 1;
                                err += e;
                            }
                        }
                        let d = reference.map_or(0.0, |r| (hip - r).norm());
                        let better = match best {
                            None => true,
                            Some((s, bd, be, _)) => {
                                support > s || (support == s && (d < bd - 0.05 || (d <= bd + 0.05 && err < be)))
                            }
                        };
                        if better {
                            best = Some((support, d, err, x));
                        }
                    }
                }
            }
        }
        let Some((_, _, _, x)) = best else {
            return Assignment { person: vec![None; n], anchor: None };
        };
        let person = (0..n).map(|c| matches(c, &x).map(|(i, _)| i)).collect();
        let hip = x[0];
        if let Some(h) = hip {
            self.last = Some((t_s, h));
        }
        Assignment { person, anchor: hip }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use gaitrig_core::camera::{CameraModel, CameraPose, Distortion, Intrinsics};

    fn cams() -> Vec<Option<Cam>> {
        let k = Intrinsics::from_hfov(1920, 1080, 78.0);
        [90.0, 60.0, 165.0, 270.0, 210.0, 15.0, 330.0]
            .iter()
            .map(|&a| {
                let pose = CameraPose::on_rig(a, 0.5, 2.5, 0.9);
                Some(Cam::new(&CameraModel { intrinsics: k, distortion: Distortion::default(), pose }, 20.0))
            })
            .collect()
    }

    #[test]
    fn the_subject_is_the_person_at_the_focus_and_stays_chosen() {
        let cams = cams();
        let subject = Point3::new(0.0, 0.0, 0.9);
        let bystander = Point3::new(0.3, 1.1, 0.95);
        let up = nalgebra::Vector3::new(0.0, 0.0, 0.5);
        let see = |k: &Cam, p: Point3<f64>| [k.observe_point(&p, 1.0), k.observe_point(&(p + up), 1.0)];
        // Every camera sees both; the order of people differs per camera.
        let anchors: Vec<Vec<Anchors>> = cams
            .iter()
            .enumerate()
            .map(|(c, k)| {
                let k = k.as_ref().unwrap();
                let (s, b) = (see(k, subject), see(k, bystander));
                if c % 2 == 0 { vec![b, s] } else { vec![s, b] }
            })
            .collect();
        let mut a = Associator::new(AssocOptions::default(), Some(Point3::new(0.0, 0.0, 0.9)));
        let v = a.assign(0.0, &cams, &anchors);
        assert_eq!(v.person, (0..7).map(|c| Some(if c % 2 == 0 { 1 } else { 0 })).collect::<Vec<_>>());
        assert!((v.anchor.unwrap() - subject).norm() < 1e-6);
        // The subject is seen only by cameras 0 and 1 next; the bystander by
        // all: the bystander is too far from the subject's last place.
        let anchors2: Vec<Vec<Anchors>> = cams
            .iter()
            .enumerate()
            .map(|(c, k)| {
                let k = k.as_ref().unwrap();
                let mut v = vec![see(k, bystander)];
                if c < 2 {
                    v.push(see(k, subject));
                }
                v
            })
            .collect();
        let v = a.assign(1.0 / 60.0, &cams, &anchors2);
        assert_eq!(v.person[0], Some(1));
        assert_eq!(v.person[1], Some(1));
        assert!(v.person[2..].iter().all(Option::is_none), "{:?}", v.person);
        // Without anyone near the subject's last place: no subject at all.
        let only_bystander: Vec<Vec<Anchors>> =
            cams.iter().map(|k| vec![see(k.as_ref().unwrap(), bystander)]).collect();
        assert_eq!(a.assign(2.0 / 60.0, &cams, &only_bystander).anchor, None);
    }
}
