//! The digital actor: a procedural human body walking on a treadmill, with
//! ground-truth keypoints, joint angles and gait events.
//!
//! # Frame and conventions
//! World frame: z up, floor z = 0, x the walking direction, y lateral (the
//! subject's left = +y), metres. The treadmill is at the origin: the pelvis
//! stays near x = 0 (small oscillation), the belt and every stance foot move
//! backward at the belt speed. Time t = 0 is the RIGHT foot's initial contact;
//! everything is periodic in t with period [`Actor::cycle_s`] (one gait cycle,
//! two steps, = 120 / cadence seconds).
//!
//! # Kinematics
//! Sagittal hip flexion, knee flexion and ankle dorsiflexion follow normative
//! curves (built in: Schwartz et al. 2008, free speed, `src/sim/normative/`,
//! CC-BY-SA; another file of the same columns can be passed to
//! [`Actor::with_curves`]). The left side is the right side half a cycle
//! later. Pelvis rotation, obliquity, a constant anterior pelvic tilt
//! ([`PELVIS_TILT_DEG`]), lateral sway, trunk counter-rotation and arm swing
//! are added. Hip adduction is solved at every instant so that each ankle
//! keeps its lateral line (step width); the pelvis height is solved so that the
//! lowest foot point touches the floor, and the pelvis fore-aft position so
//! that the material point of the stance foot touching the floor moves with
//! the belt (rolling without slipping over the heel, the flat sole and the
//! toe). Ground-truth events are *detected* from this foot-floor contact, not
//! asserted.
//!
//! Where the curves and the body do not fit, the geometry wins and the
//! ground-truth angles say so (they are always computed from the geometry):
//! the hip excursion is scaled about its mean so that the stride matches the
//! belt speed at the given cadence ([`Actor::hip_scale`], 0.91 at the
//! defaults); in mid stance the ankle dorsiflexes up to ~5 deg more than the
//! curve so that the sole lies flat; in swing the foot dorsiflexes (initial
//! swing) and the hip flexes (terminal swing, up to ~12 deg around 80 % of the
//! cycle) so that the swinging foot clears the floor by [`SWING_CLEARANCE_M`]
//! (the built-in curves are children's, on adult proportions).
//! [`Actor::driving_angles_at`] gives the curves as driven.
//!
//! # Joint angles (the definitions the gait analysis must reproduce)
//! With the pelvis frame `R` ([`Actor::pelvis_frame_at`]; x forward, y left,
//! z the pelvis vertical; it carries the pelvic tilt), and keypoints:
//! - hip flexion = `atan2(d.x, -d.z)` of `d = R^T (knee - hip)` (the thigh
//!   against the pelvis vertical, in the pelvis sagittal plane);
//! - knee flexion = 180 deg - angle(hip - knee, ankle - knee);
//! - ankle dorsiflexion = 90 deg - angle(knee - ankle, toe - heel) (0 when the
//!   sole line is perpendicular to the shank; dorsiflexion positive).
//!
//! [`joint_angles_from_keypoints`] computes exactly these, and
//! [`Actor::joint_angles_at`] is that function applied to the actor's own
//! keypoints and pelvis frame. Because the pelvis frame carries a constant
//! anterior tilt of [`PELVIS_TILT_DEG`], the thigh against the *world*
//! vertical is the hip flexion minus that tilt.
//!
//! # Keypoints
//! Indexed by [`Keypoint::index`]. Heel = the posterior-inferior calcaneus at
//! the sole (where the heel's rounding meets the flat sole); toe = the front of
//! the flat sole under the toe tip (where the toe's rounding begins); ankle =
//! the joint centre; pelvis = the midpoint of the hip joint centres. Heel and
//! toe lie on the same flat sole line, so the sole line heel->toe is
//! perpendicular to the shank at 0 deg dorsiflexion.
//!
//! ```
//! use gaitrig_sim::actor::{Actor, ActorParams};
//! use gaitrig_core::body::{GaitEvent, Keypoint, Side};
//! let actor = Actor::new(ActorParams::default()).unwrap();
//! assert!((actor.cycle_s() - 120.0 / 110.0).abs() < 1e-12);
//! let ev = actor.events();
//! assert_eq!((ev[0].event, ev[0].side), (GaitEvent::IC, Side::Right));
//! assert!(ev[0].t.abs() < 1e-3);
//! let kp = actor.keypoints_at(0.3);
//! assert!(kp[Keypoint::Pelvis.index()].z > 0.8);
//! ```

use gaitrig_core::body::{GaitEvent, Keypoint, Keypoints, Side};
use gaitrig_mesh::Mesh;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::f64::consts::PI;

/// The built-in normative curves (Schwartz 2008, free speed; CC-BY-SA, see
/// `src/sim/normative/README.md`).
pub const BUILTIN_CURVES_CSV: &str = include_str!("normative/schwartz2008_free_sagittal.csv");

/// Constant anterior pelvic tilt of the actor, degrees. It is part of the
/// pelvis frame, so the hip flexion (against the pelvis vertical) follows the
/// normative curve while the thigh against the world vertical is smaller by
/// this much.
pub const PELVIS_TILT_DEG: f64 = 16.0;

/// A foot region is in contact when its lowest point is within this height of
/// the floor, metres.
pub const CONTACT_EPS_M: f64 = 0.005;

/// Number of keyframes per gait cycle.
pub const KEYFRAMES: usize = 30;

/// Minimum height of a swinging foot above the floor, metres.
pub const SWING_CLEARANCE_M: f64 = 0.008;

/// Body size and gait parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ActorParams {
    /// Standing height, metres (default 1.75).
    pub height_m: f64,
    /// Cadence, steps per minute (default 110).
    pub cadence_steps_per_min: f64,
    /// Belt speed, m/s (default 1.2).
    pub speed_m_s: f64,
    /// Step width: lateral distance between the two ankle lines, metres (default 0.12).
    pub step_width_m: f64,
}

impl Default for ActorParams {
    fn default() -> Self {
        ActorParams { height_m: 1.75, cadence_steps_per_min: 110.0, speed_m_s: 1.2, step_width_m: 0.12 }
    }
}

/// Errors of the digital actor.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// A parameter is outside its range.
    #[error("actor parameter {field} = {value} is outside {range}")]
    BadParam {
        /// Parameter name.
        field: &'static str,
        /// Given value.
        value: f64,
        /// The accepted range, in words.
        range: &'static str,
    },
    /// The normative curves file is malformed.
    #[error("normative curves: {reason} (line {line}) in {source_name}")]
    Curves {
        /// What is wrong.
        reason: String,
        /// 1-based line number (0 for the whole file).
        line: usize,
        /// The file or source the text came from.
        source_name: String,
    },
    /// The kinematics do not produce a plausible gait (e.g. no foot contact).
    #[error("the kinematics give no usable gait: {reason}")]
    Kinematics {
        /// What failed.
        reason: String,
    },
}

/// The body part a mesh vertex belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum BodyPart {
    /// Head and neck.
    Head,
    /// Trunk from the waist to the shoulders.
    Torso,
    /// Pelvis block (hips and buttocks).
    Pelvis,
    /// Upper arm, forearm and hand.
    Arm(Side),
    /// Thigh.
    Thigh(Side),
    /// Shank (lower leg).
    Shank(Side),
    /// Foot.
    Foot(Side),
}

impl BodyPart {
    /// The side, if the part has one.
    pub fn side(self) -> Option<Side> {
        match self {
            BodyPart::Arm(s) | BodyPart::Thigh(s) | BodyPart::Shank(s) | BodyPart::Foot(s) => Some(s),
            _ => None,
        }
    }
    /// A short label, e.g. `"thigh_left"`.
    pub fn label(self) -> String {
        match self {
            BodyPart::Head => "head".into(),
            BodyPart::Torso => "torso".into(),
            BodyPart::Pelvis => "pelvis".into(),
            BodyPart::Arm(s) => format!("arm_{}", s.name()),
            BodyPart::Thigh(s) => format!("thigh_{}", s.name()),
            BodyPart::Shank(s) => format!("shank_{}", s.name()),
            BodyPart::Foot(s) => format!("foot_{}", s.name()),
        }
    }
}

/// The actor's mesh at one instant, labelled per vertex.
#[derive(Debug, Clone)]
pub struct ActorMesh {
    /// The surface in world coordinates.
    pub mesh: Mesh,
    /// The body part of each vertex (same length as `mesh.vertices`).
    pub parts: Vec<BodyPart>,
}

/// Sagittal joint angles, degrees, clinical signs (flexion and dorsiflexion positive).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JointAngles {
    /// Hip flexion (thigh against the pelvis vertical).
    pub hip_flexion_deg: f64,
    /// Knee flexion (180 deg minus the hip-knee-ankle angle).
    pub knee_flexion_deg: f64,
    /// Ankle dorsiflexion (0 when the sole line is perpendicular to the shank).
    pub ankle_dorsiflexion_deg: f64,
}

/// A ground-truth gait event.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EventTime {
    /// The event, for the foot `side` (CIC: the other foot's IC; FA: this foot,
    /// swinging, passes the other ankle).
    pub event: GaitEvent,
    /// The foot the event belongs to.
    pub side: Side,
    /// Time within `[0, cycle_s)`.
    pub t: f64,
}

/// Normative sagittal curves, periodic over the gait cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct NormativeCurves {
    step_pct: f64,
    hip: Vec<f64>,
    knee: Vec<f64>,
    ankle: Vec<f64>,
}

impl NormativeCurves {
    /// Parses a CSV with the columns `cycle_pct`, `hip_flexion_mean_deg`,
    /// `knee_flexion_mean_deg`, `ankle_dorsiflexion_mean_deg` (others are
    /// ignored), rows at evenly spaced percentages from 0; a row at 100 % is
    /// dropped (the cycle is periodic). `source_name` names the file in errors.
    pub fn parse(text: &str, source_name: &str) -> Result<NormativeCurves, ActorError> {
        let err =
            |reason: String, line: usize| ActorError::Curves { reason, line, source_name: source_name.to_string() };
        let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
        let (_, header) = lines.next().ok_or_else(|| err("empty file".into(), 0))?;
        let cols: Vec<&str> = header.split(',').map(str::trim).collect();
        let find =
            |name: &str| cols.iter().position(|c| *c == name).ok_or_else(|| err(format!("missing column {name}"), 1));
        let (ip, ih, ik, ia) = (
            find("cycle_pct")?,
            find("hip_flexion_mean_deg")?,
            find("knee_flexion_mean_deg")?,
            find("ankle_dorsiflexion_mean_deg")?,
        );
        let mut rows: Vec<[f64; 4]> = Vec::new();
        for (n, line) in lines {
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            let mut r = [0.0; 4];
            for (slot, (&idx, name)) in r.iter_mut().zip([ip, ih, ik, ia].iter().zip([
                "cycle_pct",
                "hip_flexion_mean_deg",
                "knee_flexion_mean_deg",
                "ankle_dorsiflexion_mean_deg",
            ])) {
                let s = f.get(idx).ok_or_else(|| err(format!("missing field {name}"), n + 1))?;
                *slot = s
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| err(format!("field {name} is not a number: {s:?}"), n + 1))?;
            }
            if r[0] < 100.0 - 1e-9 {
                rows.push(r);
            }
        }
        if rows.len() < 8 {
            return Err(err(format!("need at least 8 rows below 100 %, found {}", rows.len()), 0));
        }
        let step = rows[1][0] - rows[0][0];
        if rows[0][0].abs() > 1e-9 || step <= 0.0 {
            return Err(err("cycle_pct must start at 0 and increase".into(), 2));
        }
        for (i, r) in rows.iter().enumerate() {
            if (r[0] - i as f64 * step).abs() > 1e-6 {
                return Err(err(format!("cycle_pct {} is not evenly spaced (step {step})", r[0]), i + 2));
            }
        }
        if ((rows.len() as f64) * step - 100.0).abs() > 1e-6 {
            return Err(err(format!("rows do not cover 0..100 % in steps of {step}"), 0));
        }
        Ok(NormativeCurves {
            step_pct: step,
            hip: rows.iter().map(|r| r[1]).collect(),
            knee: rows.iter().map(|r| r[2]).collect(),
            ankle: rows.iter().map(|r| r[3]).collect(),
        })
    }

    /// The built-in curves.
    pub fn builtin() -> NormativeCurves {
        // The built-in file is tested; a failure here is a build defect.
        #[allow(clippy::expect_used)]
        NormativeCurves::parse(BUILTIN_CURVES_CSV, "builtin schwartz2008_free_sagittal.csv")
            .expect("built-in normative curves parse")
    }

    /// Hip flexion, knee flexion and ankle dorsiflexion (degrees) at a cycle
    /// phase in [0, 1) (wrapped), by periodic Catmull-Rom interpolation.
    pub fn eval(&self, phase: f64) -> (f64, f64, f64) {
        let n = self.hip.len();
        let x = phase.rem_euclid(1.0) * 100.0 / self.step_pct;
        let i = x.floor() as isize;
        let u = x - i as f64;
        let cr = |v: &[f64]| {
            let g = |k: isize| v[k.rem_euclid(n as isize) as usize];
            let (p0, p1, p2, p3) = (g(i - 1), g(i), g(i + 1), g(i + 2));
            0.5 * ((2.0 * p1)
                + (-p0 + p2) * u
                + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * u * u
                + (-p0 + 3.0 * p1 - 3.0 * p2 + p3) * u * u * u)
        };
        (cr(&self.hip), cr(&self.knee), cr(&self.ankle))
    }
}

// ---------------------------------------------------------------------------
// Body dimensions and the mesh template
// ---------------------------------------------------------------------------

/// Segments, each with its own rigid transform.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(usize)]
enum Seg {
    Pelvis,
    Torso,
    Head,
    UpperArmL,
    UpperArmR,
    ForearmL,
    ForearmR,
    ThighL,
    ThighR,
    ShankL,
    ShankR,
    FootL,
    FootR,
}
const NSEG: usize = 13;

fn side_idx(side: Side) -> usize {
    match side {
        Side::Left => 0,
        Side::Right => 1,
    }
}

/// Segment lengths and shape sizes, metres, scaled from a 1.75 m adult.
#[derive(Debug, Clone, Copy)]
struct Dims {
    s: f64,
    thigh: f64,
    shank: f64,
    ankle_h: f64,
    hip_half: f64,
    lumbar: f64,
    shoulder_z: f64,
    shoulder_half: f64,
    upper_arm: f64,
    forearm: f64,
    heel_x: f64,
    toe_x: f64,
    heel_r: f64,
    toe_r: f64,
}

impl Dims {
    fn new(height: f64) -> Dims {
        let s = height / 1.75;
        let ankle_h = 0.039 * height;
        let shank = 0.246 * height;
        let thigh = 0.245 * height;
        let foot_len = 0.152 * height;
        Dims {
            s,
            thigh,
            shank,
            ankle_h,
            hip_half: 0.05 * height,
            lumbar: 0.10 * s,
            shoulder_z: 0.40 * s,
            shoulder_half: 0.10 * height,
            upper_arm: 0.186 * height,
            forearm: 0.146 * height,
            heel_x: -0.2 * foot_len,
            toe_x: 0.8 * foot_len,
            heel_r: 0.035 * s,
            toe_r: 0.02 * s,
        }
    }
    /// Local x of the heel keypoint (end of the heel rounding).
    fn heel_kp_x(&self) -> f64 {
        self.heel_x + self.heel_r
    }
    /// Local x of the toe keypoint (start of the toe rounding).
    fn toe_kp_x(&self) -> f64 {
        self.toe_x - self.toe_r
    }
}

/// Mesh template: vertices in segment-local coordinates.
#[derive(Debug, Clone, Default)]
struct Template {
    local: Vec<Point3<f64>>,
    seg: Vec<u8>,
    parts: Vec<BodyPart>,
    tris: Vec<[u32; 3]>,
}

/// One ring of a lofted tube: centre and half-axes along `e1`, `e2`.
#[derive(Debug, Clone, Copy)]
struct Ring {
    c: Point3<f64>,
    a: f64,
    b: f64,
}

/// How far a leg at cycle phase `p` (0 = its IC) is out of support: 0 from
/// 0 to 50 %, rising to 1 by 56 % (after the other foot's contact the
/// trailing leg hands over the body), back to 0 at 100 %.
fn unsupport_w(p: f64) -> f64 {
    smoothstep(0.50, 0.56, p) * (1.0 - smoothstep(0.95, 1.0, p))
}

/// Weight of the swing clearance at leg phase `p`.
fn clearance_w(p: f64) -> f64 {
    smoothstep(0.60, 0.66, p) * (1.0 - smoothstep(0.90, 0.99, p))
}

fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let u = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

fn sgnpow(v: f64, e: f64) -> f64 {
    v.signum() * v.abs().powf(e)
}

impl Template {
    /// Adds a closed tube: rings progress along `d`; `e1` is perpendicular to
    /// `d`; poles close both ends. Triangles are counter-clockwise from outside.
    #[allow(clippy::too_many_arguments)]
    fn tube(
        &mut self,
        seg: Seg,
        part: BodyPart,
        rings: &[Ring],
        d: Vector3<f64>,
        e1: Vector3<f64>,
        around: usize,
        n_exp: f64,
        start_pole: Point3<f64>,
        end_pole: Point3<f64>,
    ) {
        let e2 = d.cross(&e1);
        let base = self.local.len() as u32;
        let push = |t: &mut Template, p: Point3<f64>| {
            t.local.push(p);
            t.seg.push(seg as u8);
            t.parts.push(part);
        };
        for r in rings {
            for j in 0..around {
                let th = 2.0 * PI * j as f64 / around as f64;
                let p = r.c + e1 * (r.a * sgnpow(th.cos(), 2.0 / n_exp)) + e2 * (r.b * sgnpow(th.sin(), 2.0 / n_exp));
                push(self, p);
            }
        }
        let sp = self.local.len() as u32;
        push(self, start_pole);
        let ep = sp + 1;
        push(self, end_pole);
        let v = |r: usize, j: usize| base + (r * around + j % around) as u32;
        for r in 0..rings.len().saturating_sub(1) {
            for j in 0..around {
                let (a, b, c, dd) = (v(r, j), v(r, j + 1), v(r + 1, j + 1), v(r + 1, j));
                self.tris.push([a, b, c]);
                self.tris.push([a, c, dd]);
            }
        }
        let last = rings.len() - 1;
        for j in 0..around {
            self.tris.push([sp, v(0, j + 1), v(0, j)]);
            self.tris.push([ep, v(last, j), v(last, j + 1)]);
        }
    }

    /// A capsule-like limb along local -z from 0 to -len, with radius profile
    /// `prof(s)` (s in [0, 1]) and rounded ends.
    #[allow(clippy::too_many_arguments)]
    fn limb(
        &mut self,
        seg: Seg,
        part: BodyPart,
        len: f64,
        prof: &dyn Fn(f64) -> (f64, f64),
        n_body: usize,
        n_cap: usize,
        around: usize,
    ) {
        let mut rings = Vec::new();
        let (a0, b0) = prof(0.0);
        let (a1, b1) = prof(1.0);
        let c0 = 0.5 * (a0 + b0);
        let c1 = 0.5 * (a1 + b1);
        for k in 1..n_cap {
            let phi = k as f64 / n_cap as f64 * PI / 2.0;
            rings.push(Ring { c: Point3::new(0.0, 0.0, c0 * phi.cos()), a: a0 * phi.sin(), b: b0 * phi.sin() });
        }
        for k in 0..=n_body {
            let s = k as f64 / n_body as f64;
            let (a, b) = prof(s);
            rings.push(Ring { c: Point3::new(0.0, 0.0, -len * s), a, b });
        }
        for k in (1..n_cap).rev() {
            let phi = k as f64 / n_cap as f64 * PI / 2.0;
            rings.push(Ring { c: Point3::new(0.0, 0.0, -len - c1 * phi.cos()), a: a1 * phi.sin(), b: b1 * phi.sin() });
        }
        self.tube(
            seg,
            part,
            &rings,
            -Vector3::z(),
            Vector3::x(),
            around,
            2.0,
            Point3::new(0.0, 0.0, c0),
            Point3::new(0.0, 0.0, -len - c1),
        );
    }

    /// An ellipsoid-like solid along local +z, sections from `prof(s)`:
    /// (centre x, half-width along x, half-width along y) at height
    /// `z0 + s (z1 - z0)`; rounded at both ends by the ring profile itself.
    #[allow(clippy::too_many_arguments)]
    fn column(
        &mut self,
        seg: Seg,
        part: BodyPart,
        z0: f64,
        z1: f64,
        prof: &dyn Fn(f64) -> (f64, f64, f64),
        n_rings: usize,
        around: usize,
        n_exp: f64,
    ) {
        let mut rings = Vec::new();
        for k in 1..n_rings {
            let u = k as f64 / n_rings as f64;
            let s = 0.5 * (1.0 - (PI * u).cos());
            let (cx, a, b) = prof(s);
            rings.push(Ring { c: Point3::new(cx, 0.0, z0 + s * (z1 - z0)), a, b });
        }
        let (cx0, _, _) = prof(0.0);
        let (cx1, _, _) = prof(1.0);
        self.tube(
            seg,
            part,
            &rings,
            Vector3::z(),
            Vector3::x(),
            around,
            n_exp,
            Point3::new(cx0, 0.0, z0),
            Point3::new(cx1, 0.0, z1),
        );
    }

    /// The foot: lofted along local +x from the heel to the toe, flat sole at
    /// z = -ankle_h between the heel and toe keypoints.
    fn foot(&mut self, seg: Seg, side: Side, d: &Dims, n_rings: usize, around: usize) {
        let s = d.s;
        let sole = -d.ankle_h;
        let (xh, xt) = (d.heel_x, d.toe_x);
        let (xhk, xtk) = (d.heel_kp_x(), d.toe_kp_x());
        let lerp = |pts: &[(f64, f64)], x: f64| {
            if x <= pts[0].0 {
                return pts[0].1;
            }
            for w in pts.windows(2) {
                if x <= w[1].0 {
                    let u = (x - w[0].0) / (w[1].0 - w[0].0);
                    return w[0].1 + u * (w[1].1 - w[0].1);
                }
            }
            pts[pts.len() - 1].1
        };
        // Top of the foot (local z) and full width, over local x (1.75 m units).
        let top = [(-0.053, 0.015), (-0.02, 0.035), (0.02, 0.03), (0.08, -0.015), (0.15, -0.04), (0.213, -0.048)]
            .map(|(x, z)| (x * s, z * s));
        let width = [(-0.053, 0.055), (-0.02, 0.068), (0.04, 0.08), (0.12, 0.102), (0.17, 0.095), (0.213, 0.07)]
            .map(|(x, w)| (x * s, w * s));
        let mut rings = Vec::new();
        for k in 1..n_rings {
            let u = k as f64 / n_rings as f64;
            let x = xh + (xt - xh) * 0.5 * (1.0 - (PI * u).cos());
            let env = if x < xhk {
                (1.0 - ((xhk - x) / d.heel_r).powi(2)).max(0.0).sqrt()
            } else if x > xtk {
                (1.0 - ((x - xtk) / d.toe_r).powi(2)).max(0.0).sqrt()
            } else {
                1.0
            };
            let tz = lerp(&top, x);
            let half_h = 0.5 * (tz - sole);
            let zc = sole + half_h;
            let w = lerp(&width, x);
            rings.push(Ring { c: Point3::new(x, 0.0, zc), a: half_h * env, b: 0.5 * w * env });
        }
        let zc_h = sole + 0.5 * (lerp(&top, xh) - sole);
        let zc_t = sole + 0.5 * (lerp(&top, xt) - sole);
        // Rings along +x; e1 = +z so that the ring's bottom (theta = pi) is the sole.
        self.tube(
            seg,
            BodyPart::Foot(side),
            &rings,
            Vector3::x(),
            Vector3::z(),
            around,
            2.6,
            Point3::new(xh, 0.0, zc_h),
            Point3::new(xt, 0.0, zc_t),
        );
    }
}

fn build_template(d: &Dims) -> Template {
    let s = d.s;
    let mut t = Template::default();
    // Pelvis block: local frame of the pelvis without tilt, origin at the hip centres' midpoint.
    t.column(
        Seg::Pelvis,
        BodyPart::Pelvis,
        -0.10 * s,
        d.lumbar + 0.06 * s,
        &|u: f64| {
            let w = 0.145 + 0.045 * (PI * (0.15 + 0.75 * u)).sin();
            let dpt = 0.09 + 0.03 * (PI * (0.1 + 0.8 * u)).sin();
            ((-0.01) * s, dpt * s, w * s)
        },
        44,
        64,
        2.4,
    );
    // Torso: local frame at the lumbar point.
    t.column(
        Seg::Torso,
        BodyPart::Torso,
        -0.02 * s,
        d.shoulder_z + 0.07 * s,
        &|u: f64| {
            let z = u;
            // waist -> chest -> shoulders, then rounding into the neck base.
            let w = if z < 0.75 { 0.145 + 0.045 * (z / 0.75) } else { 0.19 - 0.05 * ((z - 0.75) / 0.25).powi(2) };
            let dp = 0.095 + 0.025 * (PI * z * 0.9).sin();
            let cx = 0.01 * (PI * z).sin();
            (cx * s, dp * s, w * s)
        },
        64,
        72,
        2.5,
    );
    // Head and neck on the torso's head segment (origin at the neck base).
    t.limb(Seg::Head, BodyPart::Head, 0.10 * s, &|_| (0.05 * s, 0.055 * s), 8, 6, 32);
    t.column(
        Seg::Head,
        BodyPart::Head,
        0.05 * s,
        0.30 * s,
        &|u: f64| {
            let r = (PI * u).sin().max(0.0).sqrt();
            (0.01 * s, 0.095 * r * s, 0.078 * r * s)
        },
        36,
        48,
        2.0,
    );
    for side in [Side::Left, Side::Right] {
        let (ua, fa, th, sh, ft) = match side {
            Side::Left => (Seg::UpperArmL, Seg::ForearmL, Seg::ThighL, Seg::ShankL, Seg::FootL),
            Side::Right => (Seg::UpperArmR, Seg::ForearmR, Seg::ThighR, Seg::ShankR, Seg::FootR),
        };
        t.limb(ua, BodyPart::Arm(side), d.upper_arm, &|u| ((0.05 - 0.012 * u) * s, (0.048 - 0.01 * u) * s), 24, 8, 28);
        t.limb(fa, BodyPart::Arm(side), d.forearm, &|u| ((0.04 - 0.014 * u) * s, (0.038 - 0.01 * u) * s), 20, 8, 28);
        // Hand: a flat rounded block past the forearm's end.
        let len = d.forearm;
        t.column(
            fa,
            BodyPart::Arm(side),
            -len - 0.19 * s,
            -len - 0.01 * s,
            &|u: f64| {
                let r = (PI * u).sin().max(0.0).powf(0.6);
                (0.0, 0.045 * r * s, 0.018 * r * s)
            },
            20,
            24,
            2.3,
        );
        let thigh_prof = |u: f64| {
            let r = 0.088 - 0.035 * u + 0.004 * (PI * u).sin();
            (r * s, r * 0.95 * s)
        };
        t.limb(th, BodyPart::Thigh(side), d.thigh, &thigh_prof, 40, 10, 48);
        let shank_prof = |u: f64| {
            let calf = 0.012 * (-((u - 0.3) / 0.2).powi(2)).exp();
            let r = 0.052 - 0.02 * u + calf;
            (r * s, (r - 0.004) * s)
        };
        t.limb(sh, BodyPart::Shank(side), d.shank, &shank_prof, 40, 10, 44);
        t.foot(ft, side, d, 64, 48);
    }
    t
}

// ---------------------------------------------------------------------------
// The actor
// ---------------------------------------------------------------------------

/// Segment transforms and pelvis frame at one instant.
#[derive(Debug, Clone)]
struct Pose {
    seg: [Isometry3<f64>; NSEG],
    pelvis_frame: Rotation3<f64>,
    keypoints: Keypoints,
}

impl Pose {
    fn translate(&mut self, v: Vector3<f64>) {
        for s in &mut self.seg {
            s.translation.vector += v;
        }
        for k in self.keypoints.iter_mut() {
            *k += v;
        }
    }
}

/// The procedural digital actor (see the module docs).
#[derive(Debug, Clone)]
pub struct Actor {
    params: ActorParams,
    curves: NormativeCurves,
    dims: Dims,
    template: Template,
    /// Indices of the sole-line vertices (lowest of each foot ring, and the poles), per side.
    sole: [Vec<usize>; 2],
    /// Kinematic phase at t = 0 (the detected right IC).
    phase0: f64,
    /// Mean of the normative hip curve, degrees.
    hip_mean: f64,
    /// Scale of the hip excursion about its mean that makes the stride match
    /// the belt (1 = the normative curve).
    hip_scale: f64,
    /// Residual slip of the stance feet relative to the belt, m/s.
    slip: f64,
    /// Pelvis x over one cycle of kinematic phase, `PX_N` samples.
    pelvis_x: Vec<f64>,
    events: Vec<EventTime>,
}

const PX_N: usize = 1200;

/// An event, whether it is the rising (true) or falling edge, and its predicate.
type EventPredicate<'a, S> = (GaitEvent, bool, Box<dyn Fn(&S) -> bool + 'a>);

fn rot_x(a: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::x_axis(), a)
}
fn rot_y(a: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::y_axis(), a)
}
fn rot_z(a: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), a)
}
fn iso(r: Rotation3<f64>, p: Point3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(p.coords), UnitQuaternion::from_rotation_matrix(&r))
}

fn angle_between(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let n = a.norm() * b.norm();
    if n <= 0.0 {
        return 0.0;
    }
    (a.dot(b) / n).clamp(-1.0, 1.0).acos()
}

/// Sagittal joint angles from keypoints and the pelvis frame, as the module
/// docs define them (degrees).
pub fn joint_angles_from_keypoints(kp: &Keypoints, pelvis: &Rotation3<f64>, side: Side) -> JointAngles {
    let hip = kp[gaitrig_core::body::hip(side).index()];
    let knee = kp[gaitrig_core::body::knee(side).index()];
    let ankle = kp[gaitrig_core::body::ankle(side).index()];
    let heel = kp[gaitrig_core::body::heel(side).index()];
    let toe = kp[gaitrig_core::body::toe(side).index()];
    let d = pelvis.inverse() * (knee - hip);
    let hip_flexion_deg = d.x.atan2(-d.z).to_degrees();
    let knee_flexion_deg = 180.0 - angle_between(&(hip - knee), &(ankle - knee)).to_degrees();
    let ankle_dorsiflexion_deg = 90.0 - angle_between(&(knee - ankle), &(toe - heel)).to_degrees();
    JointAngles { hip_flexion_deg, knee_flexion_deg, ankle_dorsiflexion_deg }
}

impl Actor {
    /// An actor with the built-in normative curves.
    pub fn new(params: ActorParams) -> Result<Actor, ActorError> {
        Actor::with_curves(params, NormativeCurves::builtin())
    }

    /// An actor driven by the given normative curves.
    pub fn with_curves(params: ActorParams, curves: NormativeCurves) -> Result<Actor, ActorError> {
        let check = |field: &'static str, value: f64, lo: f64, hi: f64, range: &'static str| {
            if value.is_finite() && value >= lo && value <= hi {
                Ok(())
            } else {
                Err(ActorError::BadParam { field, value, range })
            }
        };
        check("height_m", params.height_m, 1.0, 2.3, "[1.0, 2.3] m")?;
        check("cadence_steps_per_min", params.cadence_steps_per_min, 40.0, 200.0, "[40, 200] steps/min")?;
        check("speed_m_s", params.speed_m_s, 0.0, 3.0, "[0, 3] m/s")?;
        check("step_width_m", params.step_width_m, 0.0, 0.4, "[0, 0.4] m")?;
        let dims = Dims::new(params.height_m);
        let template = build_template(&dims);
        let mut sole: [Vec<usize>; 2] = [Vec::new(), Vec::new()];
        for (i, part) in template.parts.iter().enumerate() {
            if let BodyPart::Foot(s) = part {
                // The sole line: vertices within a few mm of the lowest local z
                // for their x, i.e. the ring bottoms and the poles.
                let p = template.local[i];
                if p.y.abs() < 1e-9 && p.z < -dims.ankle_h * 0.3 {
                    sole[side_idx(*s)].push(i);
                }
            }
        }
        let mut actor = Actor {
            params,
            curves,
            dims,
            template,
            sole,
            phase0: 0.0,
            hip_mean: 0.0,
            hip_scale: 1.0,
            slip: 0.0,
            pelvis_x: vec![0.0; PX_N],
            events: Vec::new(),
        };
        actor.hip_mean = actor.curves.hip.iter().sum::<f64>() / actor.curves.hip.len() as f64;
        // Scale the hip excursion so that the stride swept by the stance feet
        // equals the belt's travel in one cycle (stride length follows speed
        // at a given cadence); clamped to [0.6, 1.4], any rest is slip.
        let belt = actor.params.speed_m_s * actor.cycle_s();
        for _ in 0..4 {
            let (_, drift) = actor.solve_pelvis_x();
            let sweep = drift + belt;
            if sweep <= 1e-6 || drift.abs() < 1e-4 {
                break;
            }
            actor.hip_scale = (actor.hip_scale * belt / sweep).clamp(0.6, 1.4);
        }
        let (px, drift) = actor.solve_pelvis_x();
        actor.pelvis_x = px;
        actor.slip = -drift / actor.cycle_s();
        // Detect the right IC and shift time so that t = 0 is that IC.
        let raw = actor.detect_events()?;
        let ic = raw
            .iter()
            .find(|e| e.event == GaitEvent::IC && e.side == Side::Right)
            .map(|e| e.t)
            .ok_or_else(|| ActorError::Kinematics { reason: "no right initial contact".into() })?;
        actor.phase0 = ic / actor.cycle_s();
        actor.events = actor.detect_events()?;
        Ok(actor)
    }

    /// The parameters.
    pub fn params(&self) -> &ActorParams {
        &self.params
    }

    /// One gait cycle (two steps), seconds: 120 / cadence.
    pub fn cycle_s(&self) -> f64 {
        120.0 / self.params.cadence_steps_per_min
    }

    /// The 30 keyframe times in `[0, cycle_s)`, evenly spaced from t = 0.
    pub fn keyframe_times(&self) -> Vec<f64> {
        (0..KEYFRAMES).map(|i| i as f64 * self.cycle_s() / KEYFRAMES as f64).collect()
    }

    fn phase_of(&self, t: f64) -> f64 {
        (t / self.cycle_s() + self.phase0).rem_euclid(1.0)
    }

    /// Keypoints at time t, indexed by [`Keypoint::index`]. Periodic in t.
    pub fn keypoints_at(&self, t: f64) -> Keypoints {
        self.pose_at_phase(self.phase_of(t)).keypoints
    }

    /// The pelvis frame at time t (columns: forward, left, pelvis vertical).
    pub fn pelvis_frame_at(&self, t: f64) -> Rotation3<f64> {
        self.pose_at_phase(self.phase_of(t)).pelvis_frame
    }

    /// Ground-truth sagittal joint angles of one side at time t, computed from
    /// the keypoints and the pelvis frame by [`joint_angles_from_keypoints`].
    pub fn joint_angles_at(&self, t: f64, side: Side) -> JointAngles {
        let pose = self.pose_at_phase(self.phase_of(t));
        joint_angles_from_keypoints(&pose.keypoints, &pose.pelvis_frame, side)
    }

    /// The normative angles (hip, knee, ankle) driving one side at time t.
    pub fn driving_angles_at(&self, t: f64, side: Side) -> JointAngles {
        let p = self.phase_of(t) + if side == Side::Left { 0.5 } else { 0.0 };
        let (h, k, a) = self.curves.eval(p);
        JointAngles { hip_flexion_deg: h, knee_flexion_deg: k, ankle_dorsiflexion_deg: a }
    }

    /// The labelled body mesh at time t, world frame.
    pub fn mesh_at(&self, t: f64) -> ActorMesh {
        let pose = self.pose_at_phase(self.phase_of(t));
        let vertices =
            self.template.local.iter().zip(&self.template.seg).map(|(p, &s)| pose.seg[s as usize] * p).collect();
        ActorMesh {
            mesh: Mesh { vertices, triangles: self.template.tris.clone(), normals: None },
            parts: self.template.parts.clone(),
        }
    }

    /// Ground-truth events over one cycle, both feet, sorted by t.
    pub fn events(&self) -> Vec<EventTime> {
        self.events.clone()
    }

    /// Lowest world z of one foot at time t (negative: below the floor).
    pub fn foot_clearance_at(&self, t: f64, side: Side) -> f64 {
        let pose = self.pose_at_phase(self.phase_of(t));
        let s = self.foot_seg(side);
        self.sole[side_idx(side)]
            .iter()
            .map(|&i| (pose.seg[s] * self.template.local[i]).z)
            .fold(f64::INFINITY, f64::min)
    }

    fn foot_seg(&self, side: Side) -> usize {
        match side {
            Side::Left => Seg::FootL as usize,
            Side::Right => Seg::FootR as usize,
        }
    }

    /// Pose with the pelvis at (0, sway, 0); returns it unsolved in x and z.
    fn raw_pose(&self, phase: f64, extra: [[f64; 2]; 2]) -> Pose {
        let d = &self.dims;
        let w = 2.0 * PI * phase;
        let rot = 4.0f64.to_radians() * w.cos();
        let obl = -3.0f64.to_radians() * w.sin();
        let sway = -0.02 * d.s * w.sin();
        let tilt = PELVIS_TILT_DEG.to_radians();
        let r_mesh = rot_z(rot) * rot_x(obl);
        let r_anat = r_mesh * rot_y(tilt);
        let pelvis_c = Point3::new(0.0, sway, 0.0);
        let mut seg = [Isometry3::identity(); NSEG];
        seg[Seg::Pelvis as usize] = iso(r_mesh, pelvis_c);
        let mut kp = [Point3::origin(); 11];
        kp[Keypoint::Pelvis.index()] = pelvis_c;
        for side in [Side::Left, Side::Right] {
            let sgn = if side == Side::Left { 1.0 } else { -1.0 };
            let ph = phase + if side == Side::Left { 0.5 } else { 0.0 };
            let (h, k, a) = self.curves.eval(ph);
            let h = self.hip_mean + self.hip_scale * (h - self.hip_mean);
            let (h, k, a) = (h.to_radians() + extra[side_idx(side)][1], k.to_radians(), a.to_radians());
            let hip = pelvis_c + r_anat * Vector3::new(0.0, sgn * d.hip_half, 0.0);
            let chain =
                rot_y(-h) * Vector3::new(0.0, 0.0, -d.thigh) + rot_y(-(h - k)) * Vector3::new(0.0, 0.0, -d.shank);
            // Hip adduction so that the ankle stays on its lateral line.
            let target = sgn * 0.5 * self.params.step_width_m;
            let ankle_y = |g: f64| hip.y + (r_anat * rot_x(g) * chain).y;
            let mut g = 0.0;
            for _ in 0..6 {
                let f = ankle_y(g) - target;
                let df = (ankle_y(g + 1e-6) - ankle_y(g - 1e-6)) / 2e-6;
                if df.abs() < 1e-9 {
                    break;
                }
                g -= f / df;
            }
            let r_leg = r_anat * rot_x(g);
            let r_thigh = r_leg * rot_y(-h);
            let knee = hip + r_thigh * Vector3::new(0.0, 0.0, -d.thigh);
            let r_shank = r_leg * rot_y(-(h - k));
            let ankle = knee + r_shank * Vector3::new(0.0, 0.0, -d.shank);
            let psi = sgn * 4.0f64.to_radians();
            let heading = Vector3::new(psi.cos(), psi.sin(), 0.0);
            let sd = r_shank * Vector3::new(0.0, 0.0, -1.0);
            let theta_s = sd.dot(&heading).atan2(-sd.z);
            // Stance-foot flattening: in mid stance the ankle dorsiflexes as
            // far as the floor makes it (the sole lies flat instead of the
            // heel lifting early). This deviates from the normative ankle
            // curve by at most a few degrees; the ground-truth angles are
            // computed from the resulting geometry.
            let beta_kin = theta_s + a;
            let pl = ph.rem_euclid(1.0);
            let wflat = smoothstep(0.03, 0.09, pl) * (1.0 - smoothstep(0.28, 0.44, pl));
            let beta = beta_kin - wflat * beta_kin.min(0.0) + extra[side_idx(side)][0];
            let r_foot = rot_z(psi) * rot_y(-beta);
            let i = side_idx(side);
            let (th, sh, ft) =
                ([Seg::ThighL, Seg::ThighR][i], [Seg::ShankL, Seg::ShankR][i], [Seg::FootL, Seg::FootR][i]);
            seg[th as usize] = iso(r_thigh, hip);
            seg[sh as usize] = iso(r_shank, knee);
            seg[ft as usize] = iso(r_foot, ankle);
            kp[gaitrig_core::body::hip(side).index()] = hip;
            kp[gaitrig_core::body::knee(side).index()] = knee;
            kp[gaitrig_core::body::ankle(side).index()] = ankle;
            kp[gaitrig_core::body::heel(side).index()] = ankle + r_foot * Vector3::new(d.heel_kp_x(), 0.0, -d.ankle_h);
            kp[gaitrig_core::body::toe(side).index()] = ankle + r_foot * Vector3::new(d.toe_kp_x(), 0.0, -d.ankle_h);
        }
        // Trunk, counter-rotating against the pelvis, slightly leaning forward.
        let r_torso = rot_z(-0.5 * rot) * rot_y(3.0f64.to_radians());
        let lumbar = pelvis_c + r_mesh * Vector3::new(0.0, 0.0, d.lumbar);
        seg[Seg::Torso as usize] = iso(r_torso, lumbar);
        let neck = lumbar + r_torso * Vector3::new(0.02 * d.s, 0.0, d.shoulder_z + 0.05 * d.s);
        seg[Seg::Head as usize] = iso(r_torso * rot_y(-5.0f64.to_radians()), neck);
        for side in [Side::Left, Side::Right] {
            let sgn = if side == Side::Left { 1.0 } else { -1.0 };
            let ph = phase + if side == Side::Left { 0.5 } else { 0.0 };
            let wa = 2.0 * PI * ph;
            let flex = (-18.0 * wa.cos() + 4.0).to_radians();
            let elbow = (22.0 - 10.0 * wa.cos()).to_radians();
            let shoulder = lumbar + r_torso * Vector3::new(0.0, sgn * d.shoulder_half, d.shoulder_z);
            let r_up = r_torso * rot_x(sgn * 7.0f64.to_radians()) * rot_y(-flex);
            let elbow_p = shoulder + r_up * Vector3::new(0.0, 0.0, -d.upper_arm);
            let r_fore = r_up * rot_y(-elbow);
            let i = side_idx(side);
            seg[[Seg::UpperArmL, Seg::UpperArmR][i] as usize] = iso(r_up, shoulder);
            seg[[Seg::ForearmL, Seg::ForearmR][i] as usize] = iso(r_fore, elbow_p);
        }
        Pose { seg, pelvis_frame: r_anat, keypoints: Keypoints(kp) }
    }

    /// Lowest sole point of one foot in a pose: (world z, sole index).
    fn lowest(&self, pose: &Pose, side: Side) -> (f64, usize) {
        let s = self.foot_seg(side);
        let mut best = (f64::INFINITY, 0);
        for &i in &self.sole[side_idx(side)] {
            let z = (pose.seg[s] * self.template.local[i]).z;
            if z < best.0 {
                best = (z, i);
            }
        }
        best
    }

    /// Pose at a kinematic phase with the pelvis height solved but x not yet
    /// applied. The pelvis height is the largest over the supporting legs of
    /// the height at which that foot's lowest point touches the floor (see
    /// `unsupport_w`); an unsupporting foot that would go below the floor (or,
    /// in swing, closer than [`SWING_CLEARANCE_M`] to it) is rotated about its
    /// ankle just enough to clear it.
    fn pose_z(&self, phase: f64) -> Pose {
        let leg_phase = |side: Side| (phase + if side == Side::Left { 0.5 } else { 0.0 }).rem_euclid(1.0);
        let mut extra = [[0.0; 2]; 2];
        let mut pose = self.raw_pose(phase, extra);
        let h = [-self.lowest(&pose, Side::Left).0, -self.lowest(&pose, Side::Right).0];
        let zp = [Side::Left, Side::Right]
            .iter()
            .map(|&s| h[side_idx(s)] - 0.3 * unsupport_w(leg_phase(s)))
            .fold(f64::NEG_INFINITY, f64::max);
        let mut changed = false;
        for side in [Side::Left, Side::Right] {
            let i = side_idx(side);
            let lp = leg_phase(side);
            if unsupport_w(lp) <= 0.0 {
                continue;
            }
            let need = SWING_CLEARANCE_M * clearance_w(lp);
            if zp - h[i] >= need {
                continue;
            }
            // Lift with the smallest rotation that clears the floor: in initial
            // swing the foot dorsiflexes about the ankle (the toe is lowest),
            // in terminal swing the leg flexes at the hip (the foot is ahead
            // of the hip), blended smoothly in between.
            let m = smoothstep(0.74, 0.84, lp);
            let lift = |d: f64| {
                let mut e = extra;
                e[i] = [d * (1.0 - m), d * m];
                zp + self.lowest(&self.raw_pose(phase, e), side).0
            };
            let (mut lo, mut hi) = (0.0f64, 30.0f64.to_radians());
            if lift(hi) >= need {
                for _ in 0..24 {
                    let mid = 0.5 * (lo + hi);
                    if lift(mid) >= need {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                }
            }
            extra[i] = [hi * (1.0 - m), hi * m];
            changed = true;
        }
        if changed {
            pose = self.raw_pose(phase, extra);
        }
        pose.translate(Vector3::new(0.0, 0.0, zp));
        pose
    }

    fn pose_at_phase(&self, phase: f64) -> Pose {
        let mut pose = self.pose_z(phase);
        let x = self.pelvis_x_at(phase);
        pose.translate(Vector3::new(x, 0.0, 0.0));
        pose
    }

    fn pelvis_x_at(&self, phase: f64) -> f64 {
        let u = phase.rem_euclid(1.0) * PX_N as f64;
        let i = (u.floor() as usize).min(PX_N - 1);
        let f = u - i as f64;
        self.pelvis_x[i] * (1.0 - f) + self.pelvis_x[(i + 1) % PX_N] * f
    }

    /// Pelvis fore-aft position so that the material contact point of the
    /// stance foot moves backward at the belt speed. Periodic: any mean drift
    /// (stride length different from belt speed x cycle time) is spread evenly
    /// over the cycle as a small slip.
    fn solve_pelvis_x(&self) -> (Vec<f64>, f64) {
        let dt = self.cycle_s() / PX_N as f64;
        let dp = 0.25 / PX_N as f64;
        let mut vx = vec![0.0; PX_N];
        for (n, v) in vx.iter_mut().enumerate() {
            let phase = n as f64 / PX_N as f64;
            let pose = self.pose_z(phase);
            let (pa, pb) = (self.pose_z(phase - dp), self.pose_z(phase + dp));
            let mut wsum = 0.0;
            let mut acc = 0.0;
            for side in [Side::Left, Side::Right] {
                let (z, i) = self.lowest(&pose, side);
                let lp = (phase + if side == Side::Left { 0.5 } else { 0.0 }).rem_euclid(1.0);
                let support = 1.0 - unsupport_w(lp);
                let wgt = (1.0 - z / CONTACT_EPS_M).clamp(0.0, 1.0).powi(2) * support;
                if wgt <= 0.0 {
                    continue;
                }
                let s = self.foot_seg(side);
                let q = self.template.local[i];
                let vrel = ((pb.seg[s] * q).x - (pa.seg[s] * q).x) / (2.0 * dp * self.cycle_s());
                acc += wgt * (-self.params.speed_m_s - vrel);
                wsum += wgt;
            }
            *v = if wsum > 0.0 { acc / wsum } else { 0.0 };
        }
        let mut x = vec![0.0; PX_N];
        for n in 1..PX_N {
            x[n] = x[n - 1] + 0.5 * (vx[n - 1] + vx[n]) * dt;
        }
        let drift = x[PX_N - 1] + 0.5 * (vx[PX_N - 1] + vx[0]) * dt;
        for (n, xi) in x.iter_mut().enumerate() {
            *xi -= drift * n as f64 / PX_N as f64;
        }
        let mean = x.iter().sum::<f64>() / PX_N as f64;
        x.iter_mut().for_each(|xi| *xi -= mean);
        (x, drift)
    }

    /// Mean slip of the stance feet relative to the belt, m/s (0 when the
    /// stride fits the belt speed; non-zero only when the hip scaling hit its
    /// limits, e.g. at extreme speeds).
    pub fn mean_slip_m_s(&self) -> f64 {
        self.slip
    }

    /// The factor applied to the normative hip excursion (about its mean) so
    /// that the stride matches the belt speed.
    pub fn hip_scale(&self) -> f64 {
        self.hip_scale
    }

    /// Velocity (m/s) of the right foot's lowest material point relative to
    /// the belt, when that point is within [`CONTACT_EPS_M`] of the floor; 0 otherwise.
    pub fn stance_slip_at(&self, t: f64) -> f64 {
        let dt = 1e-4;
        let ph = self.phase_of(t);
        let pose = self.pose_at_phase(ph);
        let (z, i) = self.lowest(&pose, Side::Right);
        if z > 0.5 * CONTACT_EPS_M {
            return 0.0;
        }
        let s = self.foot_seg(Side::Right);
        let q = self.template.local[i];
        let a = self.pose_at_phase(self.phase_of(t - dt)).seg[s] * q;
        let b = self.pose_at_phase(self.phase_of(t + dt)).seg[s] * q;
        (b.x - a.x) / (2.0 * dt) + self.params.speed_m_s
    }

    /// Contact state of a foot at a kinematic phase: (heel region, toe region)
    /// lowest heights.
    fn region_heights(&self, pose: &Pose, side: Side) -> (f64, f64) {
        let s = self.foot_seg(side);
        let d = &self.dims;
        let len = d.toe_x - d.heel_x;
        let mut heel = f64::INFINITY;
        let mut toe = f64::INFINITY;
        for &i in &self.sole[side_idx(side)] {
            let q = self.template.local[i];
            let u = (q.x - d.heel_x) / len;
            let z = (pose.seg[s] * q).z;
            if u < 0.3 {
                heel = heel.min(z);
            }
            if u > 0.65 {
                toe = toe.min(z);
            }
        }
        (heel, toe)
    }

    /// Detects the events over one cycle from foot-floor contact and ankle
    /// positions, with times relative to the current `phase0`.
    fn detect_events(&self) -> Result<Vec<EventTime>, ActorError> {
        const N: usize = 2400;
        let cyc = self.cycle_s();
        #[derive(Clone, Copy)]
        struct State {
            contact: [bool; 2],
            heel: [bool; 2],
            full: [bool; 2],
            ankle_x: [f64; 2],
        }
        let state = |t: f64| {
            let pose = self.pose_at_phase(self.phase_of(t));
            let mut st = State { contact: [false; 2], heel: [false; 2], full: [false; 2], ankle_x: [0.0; 2] };
            for side in [Side::Left, Side::Right] {
                let i = side_idx(side);
                let (h, to) = self.region_heights(&pose, side);
                let any = self.lowest(&pose, side).0;
                st.contact[i] = any < CONTACT_EPS_M;
                st.heel[i] = h < CONTACT_EPS_M;
                st.full[i] = h < CONTACT_EPS_M && to < CONTACT_EPS_M;
                st.ankle_x[i] = pose.keypoints[gaitrig_core::body::ankle(side).index()].x;
            }
            st
        };
        // A boolean predicate's rising/falling time, refined by bisection.
        let refine = |t0: f64, t1: f64, f: &dyn Fn(&State) -> bool| {
            let (mut a, mut b) = (t0, t1);
            let fa = f(&state(a));
            for _ in 0..30 {
                let m = 0.5 * (a + b);
                if f(&state(m)) == fa {
                    a = m;
                } else {
                    b = m;
                }
            }
            (0.5 * (a + b)).rem_euclid(cyc)
        };
        let states: Vec<State> = (0..=N).map(|n| state(n as f64 * cyc / N as f64)).collect();
        let mut events = Vec::new();
        for side in [Side::Left, Side::Right] {
            let i = side_idx(side);
            let o = 1 - i;
            let preds: [EventPredicate<'_, State>; 5] = [
                (GaitEvent::IC, true, Box::new(move |s: &State| s.contact[i])),
                (GaitEvent::FF, true, Box::new(move |s: &State| s.full[i])),
                (GaitEvent::HR, false, Box::new(move |s: &State| s.heel[i] && s.contact[i])),
                (GaitEvent::TO, false, Box::new(move |s: &State| s.contact[i])),
                // FA: this foot swings (no contact) and its ankle passes the other's.
                (GaitEvent::FA, true, Box::new(move |s: &State| s.ankle_x[i] > s.ankle_x[o])),
            ];
            for (ev, rising, f) in preds.iter() {
                let mut found = Vec::new();
                for n in 0..N {
                    let (a, b) = (f(&states[n]), f(&states[n + 1]));
                    if a != b && b == *rising {
                        if *ev == GaitEvent::FA && states[n].contact[i] {
                            continue;
                        }
                        let t0 = n as f64 * cyc / N as f64;
                        found.push(refine(t0, t0 + cyc / N as f64, f.as_ref()));
                    }
                }
                if found.len() != 1 {
                    return Err(ActorError::Kinematics {
                        reason: format!(
                            "{} {} occurs {} times per cycle, expected once",
                            side.name(),
                            ev.name(),
                            found.len()
                        ),
                    });
                }
                events.push(EventTime { event: *ev, side, t: found[0] });
            }
        }
        // CIC: the other foot's IC.
        let ics: Vec<EventTime> = events.iter().filter(|e| e.event == GaitEvent::IC).copied().collect();
        for e in ics {
            events.push(EventTime { event: GaitEvent::CIC, side: e.side.other(), t: e.t });
        }
        // Times within a hair of the cycle end wrap to 0.
        for e in &mut events {
            if cyc - e.t < 1e-6 {
                e.t = 0.0;
            }
        }
        events.sort_by(|a, b| a.t.total_cmp(&b.t).then(a.event.cmp(&b.event)));
        Ok(events)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn actor() -> Actor {
        Actor::new(ActorParams::default()).unwrap()
    }

    #[test]
    fn builtin_curves_parse() {
        let c = NormativeCurves::builtin();
        let (h, k, a) = c.eval(0.0);
        assert!((h - 35.8264).abs() < 1e-9 && (k - 5.5537).abs() < 1e-9 && (a + 2.0993).abs() < 1e-9);
        assert!(NormativeCurves::parse("cycle_pct,x\n0,1\n", "f.csv").is_err());
        let e = NormativeCurves::parse(
            "cycle_pct,hip_flexion_mean_deg,knee_flexion_mean_deg,ankle_dorsiflexion_mean_deg\n0,a,1,1\n",
            "f.csv",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("line 2") && e.ends_with("f.csv"), "{e}");
    }

    #[test]
    fn bad_params_are_rejected() {
        let p = ActorParams { height_m: 0.2, ..ActorParams::default() };
        assert!(matches!(Actor::new(p), Err(ActorError::BadParam { field: "height_m", .. })));
        let p = ActorParams { cadence_steps_per_min: f64::NAN, ..ActorParams::default() };
        assert!(Actor::new(p).is_err());
    }

    fn shared() -> &'static Actor {
        static A: std::sync::OnceLock<Actor> = std::sync::OnceLock::new();
        A.get_or_init(actor)
    }

    #[test]
    fn periodic_in_time() {
        let a = shared();
        for t in [0.0, 0.123, 0.5, 0.9] {
            let k0 = a.keypoints_at(t);
            let k1 = a.keypoints_at(t + a.cycle_s());
            let k2 = a.keypoints_at(t - 2.0 * a.cycle_s());
            for i in 0..11 {
                assert!((k0[i] - k1[i]).norm() < 1e-9 && (k0[i] - k2[i]).norm() < 1e-9);
            }
        }
        let kf = a.keyframe_times();
        assert_eq!(kf.len(), 30);
        assert!(kf[0] == 0.0 && kf[29] < a.cycle_s());
    }

    #[test]
    fn events_are_ordered_and_plausible() {
        let a = shared();
        let cyc = a.cycle_s();
        let ev = a.events();
        assert_eq!(ev.len(), 12);
        assert!(ev.windows(2).all(|w| w[0].t <= w[1].t));
        for side in [Side::Left, Side::Right] {
            let t = |e: GaitEvent| {
                let ic = ev.iter().find(|x| x.event == GaitEvent::IC && x.side == side).unwrap().t;
                let te = ev.iter().find(|x| x.event == e && x.side == side).unwrap().t;
                (te - ic).rem_euclid(cyc) / cyc
            };
            let seq: Vec<f64> = GaitEvent::ALL.iter().map(|&e| t(e)).collect();
            assert!(seq.windows(2).all(|w| w[0] < w[1]), "{side:?} events out of order: {seq:?}");
            let stance = t(GaitEvent::TO);
            assert!((0.56..=0.66).contains(&stance), "stance {stance}");
            assert!((0.47..=0.53).contains(&t(GaitEvent::CIC)));
            assert!((0.01..=0.15).contains(&t(GaitEvent::FF)));
            assert!((0.25..=0.45).contains(&t(GaitEvent::HR)));
            assert!((0.68..=0.85).contains(&t(GaitEvent::FA)));
        }
        let ric = ev.iter().find(|x| x.event == GaitEvent::IC && x.side == Side::Right).unwrap();
        assert!(ric.t < 1e-3, "t = 0 is the right IC");
        // At the right IC the right foot is just touching.
        assert!(a.foot_clearance_at(0.0, Side::Right).abs() < CONTACT_EPS_M + 1e-6);
        assert!(a.foot_clearance_at(0.1 * cyc, Side::Right).abs() < 1e-6);
        assert!(a.foot_clearance_at(0.8 * cyc, Side::Right) > 0.005);
    }

    #[test]
    fn feet_stay_on_or_above_the_floor_and_stance_foot_moves_with_the_belt() {
        let a = shared();
        let cyc = a.cycle_s();
        let ev = a.events();
        let find = |e: GaitEvent| ev.iter().find(|x| x.event == e && x.side == Side::Right).unwrap().t;
        let (ff, hr) = (find(GaitEvent::FF), find(GaitEvent::HR));
        for n in 0..120 {
            let t = n as f64 * cyc / 120.0;
            for side in [Side::Left, Side::Right] {
                assert!(a.foot_clearance_at(t, side) > -0.005, "foot below floor at t = {t}");
            }
            if t > ff + 0.02 && t < hr - 0.02 {
                let dt = 1e-3;
                let v = (a.keypoints_at(t + dt)[Keypoint::RHeel.index()].x
                    - a.keypoints_at(t - dt)[Keypoint::RHeel.index()].x)
                    / (2.0 * dt);
                assert!((v + a.params().speed_m_s).abs() < 0.03, "stance heel speed {v} at t = {t}");
            }
        }
        assert!(a.mean_slip_m_s().abs() < 1e-3);
        let m = a.mesh_at(0.3 * cyc);
        let zmin = m.mesh.vertices.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
        assert!(zmin > -0.005 && zmin < 0.002, "mesh lowest point {zmin}");
    }

    #[test]
    fn keypoints_are_consistent_with_angles_and_segments() {
        let a = shared();
        let cyc = a.cycle_s();
        let kp0 = a.keypoints_at(0.0);
        let len = |k: &Keypoints, p: Keypoint, q: Keypoint| (k[p.index()] - k[q.index()]).norm();
        let (thigh, shank, foot) = (
            len(&kp0, Keypoint::RHip, Keypoint::RKnee),
            len(&kp0, Keypoint::RKnee, Keypoint::RAnkle),
            len(&kp0, Keypoint::RHeel, Keypoint::RToe),
        );
        let mut worst = [0.0f64; 3];
        for n in 0..60 {
            let t = n as f64 * cyc / 60.0;
            let k = a.keypoints_at(t);
            assert!((len(&k, Keypoint::RHip, Keypoint::RKnee) - thigh).abs() < 1e-9);
            assert!((len(&k, Keypoint::RKnee, Keypoint::RAnkle) - shank).abs() < 1e-9);
            assert!((len(&k, Keypoint::RHeel, Keypoint::RToe) - foot).abs() < 1e-9);
            let mid = nalgebra::center(&k[Keypoint::LHip.index()], &k[Keypoint::RHip.index()]);
            assert!((mid - k[Keypoint::Pelvis.index()]).norm() < 1e-9);
            for side in [Side::Left, Side::Right] {
                let ja = a.joint_angles_at(t, side);
                // Knee flexion by the law of cosines, independently.
                let (h, kn, an) =
                    (gaitrig_core::body::hip(side), gaitrig_core::body::knee(side), gaitrig_core::body::ankle(side));
                let (l1, l2, l3) = (len(&k, h, kn), len(&k, kn, an), len(&k, h, an));
                let inner = ((l1 * l1 + l2 * l2 - l3 * l3) / (2.0 * l1 * l2)).clamp(-1.0, 1.0).acos().to_degrees();
                assert!((180.0 - inner - ja.knee_flexion_deg).abs() < 1e-6);
                let dr = a.driving_angles_at(t, side);
                worst[0] = worst[0].max((ja.hip_flexion_deg - dr.hip_flexion_deg).abs());
                worst[1] = worst[1].max((ja.knee_flexion_deg - dr.knee_flexion_deg).abs());
                worst[2] = worst[2].max((ja.ankle_dorsiflexion_deg - dr.ankle_dorsiflexion_deg).abs());
            }
        }
        // The geometry follows the driving curves closely: the knee exactly,
        // the hip within its stride scaling, the ankle within the stance
        // flattening and swing clearance corrections.
        assert!(worst[1] < 0.5, "knee deviates {worst:?}");
        assert!(worst[0] < 13.0, "hip deviates {worst:?}");
        assert!(worst[2] < 14.0, "ankle deviates {worst:?}");
    }

    #[test]
    fn mesh_is_sized_labelled_closed_and_deterministic() {
        let a = shared();
        let m = a.mesh_at(0.2);
        let n = m.mesh.vertices.len();
        assert!((20_000..=50_000).contains(&n), "{n} vertices");
        assert_eq!(m.parts.len(), n);
        assert!(m.mesh.triangles.iter().all(|t| t.iter().all(|&i| (i as usize) < n)));
        // Each part's surface is closed and oriented outward: positive volume.
        let mut vol: std::collections::HashMap<BodyPart, f64> = std::collections::HashMap::new();
        for t in &m.mesh.triangles {
            let [p, q, r] = t.map(|i| m.mesh.vertices[i as usize].coords);
            *vol.entry(m.parts[t[0] as usize]).or_default() += p.dot(&q.cross(&r)) / 6.0;
        }
        assert_eq!(vol.len(), 11);
        assert!(vol.values().all(|&v| v > 0.0), "{vol:?}");
        let total: f64 = vol.values().sum();
        assert!((0.04..0.12).contains(&total), "body volume {total} m^3");
        let zmax = m.mesh.vertices.iter().map(|p| p.z).fold(f64::NEG_INFINITY, f64::max);
        assert!((1.65..1.85).contains(&zmax), "top of head {zmax}");
        let b = Actor::new(ActorParams::default()).unwrap().mesh_at(0.2);
        assert_eq!(m.mesh, b.mesh);
    }

    #[test]
    #[ignore = "debug"]
    fn print_dev() {
        let a = shared();
        for n in 0..50 {
            let t = n as f64 * a.cycle_s() / 50.0;
            let ja = a.joint_angles_at(t, Side::Right);
            let dr = a.driving_angles_at(t, Side::Right);
            eprintln!(
                "{:3}% hip {:6.1} {:6.1} knee {:6.1} {:6.1} ankle {:6.1} {:6.1}",
                n * 2,
                ja.hip_flexion_deg,
                dr.hip_flexion_deg,
                ja.knee_flexion_deg,
                dr.knee_flexion_deg,
                ja.ankle_dorsiflexion_deg,
                dr.ankle_dorsiflexion_deg
            );
        }
    }
    #[test]
    #[ignore = "prints a summary of the kinematics"]
    fn print_summary() {
        let a = actor();
        for e in a.events() {
            eprintln!("{:?} {:?} {:.3} ({:.1} %)", e.event, e.side, e.t, 100.0 * e.t / a.cycle_s());
        }
        eprintln!("slip {} scale {}", a.mean_slip_m_s(), a.hip_scale());
        let m = a.mesh_at(0.0);
        eprintln!("verts {}", m.mesh.vertices.len());
        for i in 0..10 {
            let t = i as f64 * a.cycle_s() / 10.0;
            let kp = a.keypoints_at(t);
            eprintln!(
                "t {:.2} pelvis {:.3?} slip {:.3} clr {:.4} {:.4}",
                t,
                kp[0],
                a.stance_slip_at(t),
                a.foot_clearance_at(t, Side::Left),
                a.foot_clearance_at(t, Side::Right)
            );
        }
    }
}
