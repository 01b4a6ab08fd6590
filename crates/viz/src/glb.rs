//! `trial.glb`: the trial as one binary glTF 2.0 file.
//!
//! Contents (glTF frame, y up, metres; see [`crate::frame`]):
//!
//! | node | what | animated |
//! |---|---|---|
//! | `floor`, `treadmill` | the room floor and the treadmill deck, whose top is the floor frame's z = 0 | - |
//! | `<camera id>` | a glTF perspective camera at its calibrated pose (vertical field of view from `fy`, aspect from the image size) | - |
//! | `<camera id>_body` | a small pyramid at the same pose, so the camera shows in any viewer | - |
//! | `<keypoint>` (`pelvis`, `l_hip`, ...) | a sphere per keypoint | translation, LINEAR, at the frames where the keypoint is known |
//! | `bone_<a>_<b>` | a cylinder per skeleton segment ([`BONES`]) | translation, rotation, scale, LINEAR |
//! | `mesh_<frame>` | the keyframe meshes ([`crate::meshes`]) | scale, STEP: 1 while shown, 0 otherwise |
//! | `footprint_<L/R>_<n>` | the stance footprints ([`crate::footprints`]), just above the floor, coloured by foot | scale, STEP: 1 during the stance |
//!
//! Visibility is animated as scale 1/0 with STEP interpolation, which every
//! glTF 2.0 importer plays (`KHR_node_visibility` is not read by Blender 3.4
//! or three.js r187). Animation time 0 is the trial's first frame
//! ([`StageOutput::t0`]).
//!
//! `scene.extras.gaitrig` ([`TRIAL_FORMAT`] version [`TRIAL_VERSION`]) holds
//! what glTF has no place for: `fps`, `t0_s` (trial time of animation time
//! 0), `duration_s`, `first_frame`, `frames`; `events` (`event`, `side`,
//! `t_s` animation time, `frame`, `marker` name such as `IC_L`);
//! `event_method`; `parameters` ([`crate::stage::Parameter`] rows) and
//! `parameters_raw` (gait.json's object); `series` (`t_s` and per column of
//! angles.csv and footprint.csv its values, `null` where unknown); `keypoints`
//! and `bones`; `cameras` (id, image size, K, distortion, lens and pose
//! source); `meshes` and `footprints` (node name, frame, shown from/until).
//! Each node's `extras.gaitrig.kind` says what it is (`floor`, `treadmill`,
//! `camera`, `camera_body`, `keypoint`, `bone`, `keyframe_mesh`, `footprint`).
//!
//! ```no_run
//! # fn main() -> Result<(), gaitrig_viz::VizError> {
//! use gaitrig_viz::{glb, stage::StageOutput};
//! let stage = StageOutput::read("out/demo/stage".as_ref())?;
//! let bytes = glb::trial_glb(&glb::TrialScene { stage: &stage, cameras: &[], meshes: &[], footprints: &[] })?;
//! assert_eq!(&bytes[..4], b"glTF");
//! # Ok(()) }
//! ```

use std::collections::{BTreeMap, HashMap};

use gaitrig_core::body::{Keypoint, Side};
use gaitrig_mesh::Mesh;
use gltf::json;
use json::validation::{Checked::Valid, USize64};
use nalgebra::{Point3, UnitQuaternion, Vector3};
use serde_json::{Value, json as j};

use crate::VizError;
use crate::cameras::ViewCamera;
use crate::footprints::FootprintPatch;
use crate::frame::{continuous, gltf_camera_node, rotation_y_to, to_gltf, vec_to_gltf};
use crate::meshes::KeyframeMesh;
use crate::stage::{StageOutput, marker_name};

/// `scene.extras.gaitrig.format`.
pub const TRIAL_FORMAT: &str = "gaitrig.trial";
/// `scene.extras.gaitrig.version`.
pub const TRIAL_VERSION: u32 = 1;

/// The skeleton's segments.
pub const BONES: [(Keypoint, Keypoint); 12] = [
    (Keypoint::Pelvis, Keypoint::LHip),
    (Keypoint::Pelvis, Keypoint::RHip),
    (Keypoint::LHip, Keypoint::LKnee),
    (Keypoint::RHip, Keypoint::RKnee),
    (Keypoint::LKnee, Keypoint::LAnkle),
    (Keypoint::RKnee, Keypoint::RAnkle),
    (Keypoint::LAnkle, Keypoint::LHeel),
    (Keypoint::RAnkle, Keypoint::RHeel),
    (Keypoint::LAnkle, Keypoint::LToe),
    (Keypoint::RAnkle, Keypoint::RToe),
    (Keypoint::LHeel, Keypoint::LToe),
    (Keypoint::RHeel, Keypoint::RToe),
];

/// Radius of a keypoint's sphere, m.
pub const KEYPOINT_RADIUS_M: f64 = 0.02;
/// Radius of a bone's cylinder, m.
pub const BONE_RADIUS_M: f64 = 0.009;
/// Footprints lie this far above the floor (no z-fighting), m.
pub const FOOTPRINT_LIFT_M: f64 = 0.001;
/// The treadmill deck: length (x), width (y), thickness below z = 0, m.
pub const TREADMILL_M: [f64; 3] = [1.6, 0.6, 0.05];
/// The floor's side, m.
pub const FLOOR_M: f64 = 6.0;

/// RGBA of the left side.
pub const LEFT_RGBA: [f32; 4] = [0.16, 0.45, 0.95, 1.0];
/// RGBA of the right side.
pub const RIGHT_RGBA: [f32; 4] = [0.95, 0.30, 0.20, 1.0];
/// RGBA of the keyframe meshes.
pub const BODY_RGBA: [f32; 4] = [0.80, 0.76, 0.72, 0.5];

/// What goes into the file.
#[derive(Debug, Clone, Copy)]
pub struct TrialScene<'a> {
    /// The stage output.
    pub stage: &'a StageOutput,
    /// The cameras.
    pub cameras: &'a [ViewCamera],
    /// The keyframe meshes.
    pub meshes: &'a [KeyframeMesh],
    /// The stance footprints.
    pub footprints: &'a [FootprintPatch],
}

/// A triangle soup or indexed geometry in glTF coordinates.
struct Geometry {
    positions: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    indices: Vec<u32>,
}

fn f32s(p: [f64; 3]) -> [f32; 3] {
    p.map(|v| v as f32)
}

/// An axis-aligned box in the floor frame.
fn floor_box(lo: Point3<f64>, hi: Point3<f64>) -> Geometry {
    let mut g = Geometry { positions: Vec::new(), normals: Vec::new(), indices: Vec::new() };
    let c = [lo, hi];
    // (normal axis, sign): four corners counter-clockwise seen from outside.
    for axis in 0..3 {
        for (side, sign) in [(0usize, -1.0), (1, 1.0)] {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let base = g.positions.len() as u32;
            let corners = [(0, 0), (1, 0), (1, 1), (0, 1)];
            let order: Vec<(usize, usize)> =
                if sign > 0.0 { corners.to_vec() } else { corners.iter().rev().copied().collect() };
            for (a, b) in order {
                let mut p = [0.0; 3];
                p[axis] = c[side][axis];
                p[u] = c[a][u];
                p[v] = c[b][v];
                g.positions.push(f32s(to_gltf(&Point3::from(p))));
                let mut n = Vector3::zeros();
                n[axis] = sign;
                g.normals.push(f32s(vec_to_gltf(&n)));
            }
            g.indices.extend([base, base + 1, base + 2, base, base + 2, base + 3]);
        }
    }
    g
}

/// A unit sphere (glTF local coordinates).
fn sphere(rings: u32, segments: u32) -> Geometry {
    let mut g = Geometry { positions: Vec::new(), normals: Vec::new(), indices: Vec::new() };
    for r in 0..=rings {
        let th = std::f64::consts::PI * r as f64 / rings as f64;
        for s in 0..=segments {
            let ph = std::f64::consts::TAU * s as f64 / segments as f64;
            let p = [th.sin() * ph.cos(), th.cos(), -th.sin() * ph.sin()];
            g.positions.push(f32s(p));
            g.normals.push(f32s(p));
        }
    }
    let w = segments + 1;
    for r in 0..rings {
        for s in 0..segments {
            let (a, b) = (r * w + s, (r + 1) * w + s);
            g.indices.extend([a, b, a + 1, a + 1, b, b + 1]);
        }
    }
    g
}

/// A cylinder of radius 1 from y = 0 to y = 1, open ends (glTF local coordinates).
fn cylinder(segments: u32) -> Geometry {
    let mut g = Geometry { positions: Vec::new(), normals: Vec::new(), indices: Vec::new() };
    for s in 0..=segments {
        let ph = std::f64::consts::TAU * s as f64 / segments as f64;
        let (x, z) = (ph.cos(), -ph.sin());
        for y in [0.0, 1.0] {
            g.positions.push(f32s([x, y, z]));
            g.normals.push(f32s([x, 0.0, z]));
        }
    }
    for s in 0..segments {
        let a = 2 * s;
        g.indices.extend([a, a + 2, a + 1, a + 1, a + 2, a + 3]);
    }
    g
}

/// A pyramid with its apex at the origin opening along local -z (a camera's view).
fn camera_body(half_w: f64, half_h: f64, depth: f64) -> Geometry {
    let mut g = Geometry { positions: Vec::new(), normals: Vec::new(), indices: Vec::new() };
    let o = Vector3::zeros();
    let c = [
        Vector3::new(-half_w, -half_h, -depth),
        Vector3::new(half_w, -half_h, -depth),
        Vector3::new(half_w, half_h, -depth),
        Vector3::new(-half_w, half_h, -depth),
    ];
    let mut tri = |a: Vector3<f64>, b: Vector3<f64>, c: Vector3<f64>| {
        let n = (b - a).cross(&(c - a)).normalize();
        let base = g.positions.len() as u32;
        for p in [a, b, c] {
            g.positions.push(f32s([p.x, p.y, p.z]));
            g.normals.push(f32s([n.x, n.y, n.z]));
        }
        g.indices.extend([base, base + 1, base + 2]);
    };
    for i in 0..4 {
        tri(o, c[(i + 1) % 4], c[i]);
    }
    tri(c[0], c[1], c[2]);
    tri(c[0], c[2], c[3]);
    g
}

/// A mesh of the floor frame in glTF coordinates, with area-weighted normals.
fn mesh_geometry(m: &Mesh) -> Geometry {
    let normals = m.vertex_normals();
    Geometry {
        positions: m.vertices.iter().map(|p| f32s(to_gltf(p))).collect(),
        normals: normals
            .iter()
            .map(|n| {
                let n = if n.norm() > 0.0 { n.normalize() } else { Vector3::z() };
                f32s(vec_to_gltf(&n))
            })
            .collect(),
        indices: m.triangles.iter().flatten().copied().collect(),
    }
}

/// Floor triangles lifted just above the floor, facing up.
fn patch_geometry(tris: &[[Point3<f64>; 3]]) -> Geometry {
    let mut g = Geometry { positions: Vec::new(), normals: Vec::new(), indices: Vec::new() };
    for t in tris {
        for p in t {
            g.positions.push(f32s(to_gltf(&Point3::new(p.x, p.y, p.z + FOOTPRINT_LIFT_M))));
            g.normals.push([0.0, 1.0, 0.0]);
            g.indices.push(g.indices.len() as u32);
        }
    }
    g
}

fn extras(v: Value) -> Result<json::extras::Extras, VizError> {
    serde_json::value::to_raw_value(&v).map(Some).map_err(VizError::Encode)
}

fn side_name(s: Side) -> &'static str {
    s.name()
}

/// Builds the glTF document and its binary chunk.
struct Builder {
    root: json::Root,
    bin: Vec<u8>,
    times: HashMap<Vec<u32>, json::Index<json::Accessor>>,
    shared_indices: Option<(Vec<[u32; 3]>, json::Index<json::Accessor>)>,
}

impl Builder {
    fn view(&mut self, bytes: &[u8], target: Option<json::buffer::Target>) -> json::Index<json::buffer::View> {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        self.root.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: USize64(bytes.len() as u64),
            byte_offset: Some(USize64(offset as u64)),
            byte_stride: None,
            name: None,
            target: target.map(Valid),
            extensions: None,
            extras: None,
        })
    }

    fn accessor(
        &mut self,
        view: json::Index<json::buffer::View>,
        count: usize,
        component: json::accessor::ComponentType,
        ty: json::accessor::Type,
        minmax: Option<(Value, Value)>,
    ) -> json::Index<json::Accessor> {
        let (min, max) = match minmax {
            Some((a, b)) => (Some(a), Some(b)),
            None => (None, None),
        };
        self.root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64(count as u64),
            component_type: Valid(json::accessor::GenericComponentType(component)),
            extensions: None,
            extras: None,
            type_: Valid(ty),
            min,
            max,
            name: None,
            normalized: false,
            sparse: None,
        })
    }

    /// A float accessor of `N` components per element.
    fn floats<const N: usize>(
        &mut self,
        data: &[[f32; N]],
        target: Option<json::buffer::Target>,
        with_minmax: bool,
    ) -> json::Index<json::Accessor> {
        use json::accessor::Type;
        let bytes: Vec<u8> = data.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, target);
        let minmax = with_minmax.then(|| {
            let mut lo = [f32::INFINITY; N];
            let mut hi = [f32::NEG_INFINITY; N];
            for e in data {
                for k in 0..N {
                    lo[k] = lo[k].min(e[k]);
                    hi[k] = hi[k].max(e[k]);
                }
            }
            (j!(lo.to_vec()), j!(hi.to_vec()))
        });
        let ty = match N {
            1 => Type::Scalar,
            2 => Type::Vec2,
            3 => Type::Vec3,
            _ => Type::Vec4,
        };
        self.accessor(view, data.len(), json::accessor::ComponentType::F32, ty, minmax)
    }

    /// Animation times (s), shared between channels with the same times.
    fn times(&mut self, t: &[f32]) -> json::Index<json::Accessor> {
        let key: Vec<u32> = t.iter().map(|v| v.to_bits()).collect();
        if let Some(&i) = self.times.get(&key) {
            return i;
        }
        let data: Vec<[f32; 1]> = t.iter().map(|&v| [v]).collect();
        let i = self.floats(&data, None, true);
        self.times.insert(key, i);
        i
    }

    fn indices(&mut self, idx: &[u32], vertices: usize) -> json::Index<json::Accessor> {
        use json::accessor::{ComponentType, Type};
        let target = Some(json::buffer::Target::ElementArrayBuffer);
        if vertices <= usize::from(u16::MAX) {
            let bytes: Vec<u8> = idx.iter().flat_map(|&i| (i as u16).to_le_bytes()).collect();
            let view = self.view(&bytes, target);
            self.accessor(view, idx.len(), ComponentType::U16, Type::Scalar, None)
        } else {
            let bytes: Vec<u8> = idx.iter().flat_map(|&i| i.to_le_bytes()).collect();
            let view = self.view(&bytes, target);
            self.accessor(view, idx.len(), ComponentType::U32, Type::Scalar, None)
        }
    }

    fn material(&mut self, name: &str, rgba: [f32; 4], double_sided: bool) -> json::Index<json::Material> {
        self.root.push(json::Material {
            name: Some(name.into()),
            double_sided,
            alpha_mode: Valid(if rgba[3] < 1.0 {
                json::material::AlphaMode::Blend
            } else {
                json::material::AlphaMode::Opaque
            }),
            pbr_metallic_roughness: json::material::PbrMetallicRoughness {
                base_color_factor: json::material::PbrBaseColorFactor(rgba),
                metallic_factor: json::material::StrengthFactor(0.0),
                roughness_factor: json::material::StrengthFactor(0.8),
                ..Default::default()
            },
            ..Default::default()
        })
    }

    fn mesh(
        &mut self,
        name: &str,
        g: &Geometry,
        material: json::Index<json::Material>,
        indices: Option<json::Index<json::Accessor>>,
    ) -> json::Index<json::Mesh> {
        let pos = self.floats(&g.positions, Some(json::buffer::Target::ArrayBuffer), true);
        let nrm = self.floats(&g.normals, Some(json::buffer::Target::ArrayBuffer), false);
        let idx = match indices {
            Some(i) => i,
            None => self.indices(&g.indices, g.positions.len()),
        };
        let attributes = BTreeMap::from([
            (Valid(json::mesh::Semantic::Positions), pos),
            (Valid(json::mesh::Semantic::Normals), nrm),
        ]);
        self.root.push(json::Mesh {
            extensions: None,
            extras: None,
            name: Some(name.into()),
            primitives: vec![json::mesh::Primitive {
                attributes,
                extensions: None,
                extras: None,
                indices: Some(idx),
                material: Some(material),
                mode: Valid(json::mesh::Mode::Triangles),
                targets: None,
            }],
            weights: None,
        })
    }

    fn node(&mut self, node: json::Node) -> json::Index<json::Node> {
        self.root.push(node)
    }
}

/// Samplers and channels of the one animation.
#[derive(Default)]
struct Anim {
    samplers: Vec<json::animation::Sampler>,
    channels: Vec<json::animation::Channel>,
}

impl Anim {
    fn add(
        &mut self,
        node: json::Index<json::Node>,
        path: json::animation::Property,
        input: json::Index<json::Accessor>,
        output: json::Index<json::Accessor>,
        interpolation: json::animation::Interpolation,
    ) {
        let s = json::Index::new(self.samplers.len() as u32);
        self.samplers.push(json::animation::Sampler {
            extensions: None,
            extras: None,
            input,
            interpolation: Valid(interpolation),
            output,
        });
        self.channels.push(json::animation::Channel {
            sampler: s,
            target: json::animation::Target { extensions: None, extras: None, node, path: Valid(path) },
            extensions: None,
            extras: None,
        });
    }
}

/// Keys of a node shown on `[from, until)` (animation times), hidden
/// elsewhere: STEP scale times and values, and the initial scale.
fn visibility_keys(from: f64, until: Option<f64>) -> (Vec<f32>, Vec<[f32; 3]>, f32) {
    let (mut t, mut v) = (Vec::new(), Vec::new());
    let from = from.max(0.0);
    if from > 0.0 {
        t.push(0.0);
        v.push([0.0; 3]);
    }
    t.push(from as f32);
    v.push([1.0; 3]);
    if let Some(u) = until.filter(|&u| u as f32 > from as f32) {
        t.push(u as f32);
        v.push([0.0; 3]);
    }
    let first = v[0][0];
    (t, v, first)
}

fn node(name: String, kind: Value) -> Result<json::Node, VizError> {
    Ok(json::Node { name: Some(name), extras: extras(j!({ "gaitrig": kind }))?, ..Default::default() })
}

/// Writes the file (see the module docs).
pub fn trial_glb(scene: &TrialScene<'_>) -> Result<Vec<u8>, VizError> {
    use json::animation::{Interpolation, Property};
    let stage = scene.stage;
    let t0 = stage.t0();
    let anim_t = |t: f64| (t - t0).max(0.0);
    let mut b = Builder { root: json::Root::default(), bin: Vec::new(), times: HashMap::new(), shared_indices: None };
    b.root.asset = json::Asset {
        generator: Some(format!("gaitrig-viz {}", env!("CARGO_PKG_VERSION"))),
        version: "2.0".into(),
        copyright: None,
        extensions: None,
        extras: None,
        min_version: None,
    };
    let mut anim = Anim::default();
    let mut roots = Vec::new();

    // Floor and treadmill.
    let m_floor = b.material("floor", [0.20, 0.21, 0.23, 1.0], false);
    let m_tread = b.material("treadmill", [0.07, 0.07, 0.08, 1.0], false);
    let [tl, tw, th] = TREADMILL_M;
    let h = FLOOR_M / 2.0;
    let floor = b.mesh("floor", &floor_box(Point3::new(-h, -h, -th - 0.02), Point3::new(h, h, -th)), m_floor, None);
    let mut n = node("floor".into(), j!({ "kind": "floor", "top_z_m": -th }))?;
    n.mesh = Some(floor);
    roots.push(b.node(n));
    let deck = b.mesh(
        "treadmill",
        &floor_box(Point3::new(-tl / 2.0, -tw / 2.0, -th), Point3::new(tl / 2.0, tw / 2.0, 0.0)),
        m_tread,
        None,
    );
    let mut n = node("treadmill".into(), j!({ "kind": "treadmill", "length_m": tl, "width_m": tw, "top_z_m": 0.0 }))?;
    n.mesh = Some(deck);
    roots.push(b.node(n));

    // Cameras.
    let m_cam = b.material("camera", [0.30, 0.32, 0.36, 1.0], false);
    let mut cam_extras = Vec::new();
    for c in scene.cameras {
        let k = &c.model.intrinsics;
        let yfov = 2.0 * ((k.height as f64 / 2.0) / k.fy).atan();
        let aspect = k.width as f64 / k.height as f64;
        let cam = b.root.push(json::Camera {
            name: Some(c.id.clone()),
            orthographic: None,
            perspective: Some(json::camera::Perspective {
                aspect_ratio: Some(aspect as f32),
                yfov: yfov as f32,
                zfar: Some(50.0),
                znear: 0.05,
                extensions: None,
                extras: None,
            }),
            type_: Valid(json::camera::Type::Perspective),
            extensions: None,
            extras: None,
        });
        let (t, q) = gltf_camera_node(&c.model.pose);
        let rot = json::scene::UnitQuaternion([q.i as f32, q.j as f32, q.k as f32, q.w as f32]);
        let d = c.model.distortion;
        let info = j!({
            "kind": "camera", "id": c.id, "width": k.width, "height": k.height,
            "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
            "distortion": [d.k1, d.k2, d.p1, d.p2, d.k3], "lens": c.lens, "pose": c.pose,
        });
        let mut n = node(c.id.clone(), info.clone())?;
        n.camera = Some(cam);
        n.translation = Some(f32s(t));
        n.rotation = Some(rot);
        roots.push(b.node(n));
        let depth = 0.18;
        let body = b.mesh(
            &format!("{}_body", c.id),
            &camera_body(depth * (k.width as f64 / 2.0) / k.fx, depth * (k.height as f64 / 2.0) / k.fy, depth),
            m_cam,
            None,
        );
        let mut n = node(format!("{}_body", c.id), j!({ "kind": "camera_body", "camera": c.id }))?;
        n.mesh = Some(body);
        n.translation = Some(f32s(t));
        n.rotation = Some(rot);
        roots.push(b.node(n));
        cam_extras.push(info);
    }

    // Keypoints.
    let m_left = b.material("left", LEFT_RGBA, false);
    let m_right = b.material("right", RIGHT_RGBA, false);
    let m_mid = b.material("centre", [0.92, 0.92, 0.88, 1.0], false);
    let ball = sphere(8, 12);
    let mut ball_meshes: [Option<json::Index<json::Mesh>>; 3] = [None; 3];
    let frames = &stage.trial.frames;
    let r = KEYPOINT_RADIUS_M as f32;
    let mut keypoint_names = Vec::new();
    for k in Keypoint::ALL {
        let present: Vec<(f32, [f32; 3])> =
            frames.iter().filter_map(|f| f.kp(k).map(|p| (anim_t(f.t) as f32, f32s(to_gltf(&p))))).collect();
        let Some(&(_, p0)) = present.first() else { continue };
        let s = match k.side() {
            Some(Side::Left) => 0,
            Some(Side::Right) => 1,
            None => 2,
        };
        let mesh = match ball_meshes[s] {
            Some(m) => m,
            None => {
                let (name, mat) =
                    [("keypoint_left", m_left), ("keypoint_right", m_right), ("keypoint_centre", m_mid)][s];
                let m = b.mesh(name, &ball, mat, None);
                ball_meshes[s] = Some(m);
                m
            }
        };
        let mut n = node(k.name().into(), j!({ "kind": "keypoint", "keypoint": k.name() }))?;
        n.mesh = Some(mesh);
        n.translation = Some(p0);
        n.scale = Some([r; 3]);
        let idx = b.node(n);
        roots.push(idx);
        let t: Vec<f32> = present.iter().map(|p| p.0).collect();
        let v: Vec<[f32; 3]> = present.iter().map(|p| p.1).collect();
        let input = b.times(&t);
        let output = b.floats(&v, None, false);
        anim.add(idx, Property::Translation, input, output, Interpolation::Linear);
        keypoint_names.push(k.name());
    }

    // Bones.
    let tube = cylinder(10);
    // Made when first used (an unused mesh is a validator notice).
    let mut tube_meshes: [Option<json::Index<json::Mesh>>; 3] = [None; 3];
    let mut bone_names = Vec::new();
    for (a, c) in BONES {
        let mut t = Vec::new();
        let mut tr = Vec::new();
        let mut rot: Vec<[f32; 4]> = Vec::new();
        let mut sc = Vec::new();
        let mut prev: Option<UnitQuaternion<f64>> = None;
        for f in frames {
            let (Some(pa), Some(pc)) = (f.kp(a), f.kp(c)) else { continue };
            let d = Vector3::from(to_gltf(&pc)) - Vector3::from(to_gltf(&pa));
            let len = d.norm();
            if len < 1e-6 {
                continue;
            }
            let q = continuous(prev.as_ref(), rotation_y_to(&(d / len)));
            prev = Some(q);
            t.push(anim_t(f.t) as f32);
            tr.push(f32s(to_gltf(&pa)));
            let qv = [q.i as f32, q.j as f32, q.k as f32, q.w as f32];
            let norm = qv.iter().map(|x| x * x).sum::<f32>().sqrt();
            rot.push(qv.map(|x| x / norm));
            sc.push([BONE_RADIUS_M as f32, len as f32, BONE_RADIUS_M as f32]);
        }
        if t.is_empty() {
            continue;
        }
        let name = format!("bone_{}_{}", a.name(), c.name());
        let s = match a.side().or(c.side()) {
            Some(Side::Left) => 0,
            Some(Side::Right) => 1,
            None => 2,
        };
        let mesh = match tube_meshes[s] {
            Some(m) => m,
            None => {
                let (name, mat) = [("bone_left", m_left), ("bone_right", m_right), ("bone_centre", m_mid)][s];
                let m = b.mesh(name, &tube, mat, None);
                tube_meshes[s] = Some(m);
                m
            }
        };
        let mut n = node(name.clone(), j!({ "kind": "bone", "from": a.name(), "to": c.name() }))?;
        n.mesh = Some(mesh);
        n.translation = Some(tr[0]);
        n.rotation = Some(json::scene::UnitQuaternion(rot[0]));
        n.scale = Some(sc[0]);
        let idx = b.node(n);
        roots.push(idx);
        let input = b.times(&t);
        let o_t = b.floats(&tr, None, false);
        let o_r = b.floats(&rot, None, false);
        let o_s = b.floats(&sc, None, false);
        anim.add(idx, Property::Translation, input, o_t, Interpolation::Linear);
        anim.add(idx, Property::Rotation, input, o_r, Interpolation::Linear);
        anim.add(idx, Property::Scale, input, o_s, Interpolation::Linear);
        bone_names.push([a.name(), c.name()]);
    }

    // Keyframe meshes, one shown at a time.
    // Translucent, so that the skeleton shows through.
    let m_body = b.material("body", BODY_RGBA, false);
    let mut mesh_extras = Vec::new();
    for km in scene.meshes {
        let g = mesh_geometry(&km.mesh);
        // Meshes of one topology (an ARA's template) share their indices.
        let shared = match &b.shared_indices {
            Some((tris, idx)) if *tris == km.mesh.triangles => Some(*idx),
            _ => None,
        };
        let idx = match shared {
            Some(i) => i,
            None => {
                let i = b.indices(&g.indices, g.positions.len());
                b.shared_indices = Some((km.mesh.triangles.clone(), i));
                i
            }
        };
        let name = format!("mesh_{:06}", km.frame);
        let mesh = b.mesh(&name, &g, m_body, Some(idx));
        let (from, until) = (anim_t(km.t_s), km.until_s.map(anim_t));
        let info = j!({ "kind": "keyframe_mesh", "frame": km.frame, "visible_from_s": from, "visible_until_s": until });
        let (t, v, first) = visibility_keys(from, until);
        let mut n = node(name.clone(), info.clone())?;
        n.mesh = Some(mesh);
        n.scale = Some([first; 3]);
        let ni = b.node(n);
        roots.push(ni);
        let input = b.times(&t);
        let output = b.floats(&v, None, false);
        anim.add(ni, Property::Scale, input, output, Interpolation::Step);
        let mut e = info;
        e["node"] = j!(name);
        e["file"] = j!(km.path.file_name().map(|f| f.to_string_lossy().into_owned()));
        mesh_extras.push(e);
    }

    // Footprints.
    let m_fp = [b.material("footprint_left", LEFT_RGBA, true), b.material("footprint_right", RIGHT_RGBA, true)];
    let mut fp_extras = Vec::new();
    let mut count = [0usize; 2];
    for fp in scene.footprints {
        let s = usize::from(fp.side == Side::Right);
        let name = format!("footprint_{}_{:02}", ["L", "R"][s], count[s]);
        count[s] += 1;
        let mesh = b.mesh(&name, &patch_geometry(&fp.triangles), m_fp[s], None);
        let (from, until) = (anim_t(fp.from_s), anim_t(fp.until_s));
        let info = j!({ "kind": "footprint", "side": side_name(fp.side), "frame": fp.frame,
                        "area_cm2": fp.area_m2 * 1e4, "visible_from_s": from, "visible_until_s": until });
        let (t, v, first) = visibility_keys(from, Some(until));
        let mut n = node(name.clone(), info.clone())?;
        n.mesh = Some(mesh);
        n.scale = Some([first; 3]);
        let ni = b.node(n);
        roots.push(ni);
        let input = b.times(&t);
        let output = b.floats(&v, None, false);
        anim.add(ni, Property::Scale, input, output, Interpolation::Step);
        let mut e = info;
        e["node"] = j!(name);
        fp_extras.push(e);
    }

    if !anim.channels.is_empty() {
        b.root.push(json::Animation {
            extensions: None,
            extras: None,
            channels: anim.channels,
            name: Some("trial".into()),
            samplers: anim.samplers,
        });
    }

    // The scene and its extras.
    let events: Vec<Value> = stage
        .events
        .iter()
        .map(|e| {
            j!({ "event": e.event.name(), "side": side_name(e.side), "t_s": anim_t(e.t), "frame": e.frame,
                 "marker": marker_name(e) })
        })
        .collect();
    let mut series = serde_json::Map::new();
    series.insert("t_s".into(), j!(stage.angles.t_s.iter().map(|&t| anim_t(t)).collect::<Vec<_>>()));
    for (name, v) in &stage.angles.columns {
        series.insert(name.clone(), j!(v));
    }
    if let Some(fp) = &stage.footprint
        && fp.frames == stage.angles.frames
    {
        for name in ["left_pct", "right_pct"] {
            if let Some(v) = fp.column(name) {
                series.insert(format!("footprint_{name}"), j!(v));
            }
        }
    }
    let (first_frame, last) = (frames.first(), frames.last());
    let info = j!({
        "format": TRIAL_FORMAT, "version": TRIAL_VERSION,
        "units": "m",
        "frame": "glTF y up; the floor frame's (x, y, z) is glTF (x, z, -y): x walking direction, z up, y the subject's left",
        "fps": stage.trial.fps,
        "t0_s": t0,
        "duration_s": stage.trial.duration(),
        "first_frame": first_frame.map(|f| f.frame),
        "last_frame": last.map(|f| f.frame),
        "frames": frames.len(),
        "keypoints": keypoint_names,
        "bones": bone_names,
        "events": events,
        "event_method": stage.event_method,
        "parameters": stage.parameters,
        "parameters_raw": stage.parameters_json,
        "series": Value::Object(series),
        "cameras": cam_extras,
        "meshes": mesh_extras,
        "footprints": fp_extras,
    });
    let scene_idx = b.root.push(json::Scene {
        extensions: None,
        extras: extras(j!({ "gaitrig": info }))?,
        name: Some("trial".into()),
        nodes: roots,
    });
    b.root.scene = Some(scene_idx);
    while !b.bin.len().is_multiple_of(4) {
        b.bin.push(0);
    }
    b.root.push(json::Buffer {
        byte_length: USize64(b.bin.len() as u64),
        name: None,
        uri: None,
        extensions: None,
        extras: None,
    });
    let text = serde_json::to_vec(&b.root).map_err(VizError::Encode)?;
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
        json: text.into(),
        bin: Some(b.bin.into()),
    };
    glb.to_vec().map_err(VizError::Gltf)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn visibility_keys_show_the_node_on_its_span_only() {
        assert_eq!(visibility_keys(0.0, Some(0.5)), (vec![0.0, 0.5], vec![[1.0; 3], [0.0; 3]], 1.0));
        assert_eq!(visibility_keys(0.25, None), (vec![0.0, 0.25], vec![[0.0; 3], [1.0; 3]], 0.0));
        assert_eq!(visibility_keys(0.25, Some(0.5)).0, vec![0.0, 0.25, 0.5]);
    }

    #[test]
    fn the_box_faces_point_out() {
        let g = floor_box(Point3::new(-1.0, -2.0, -3.0), Point3::new(1.0, 2.0, 0.0));
        for t in g.indices.chunks(3) {
            let [a, b, c] = [t[0], t[1], t[2]].map(|i| Vector3::from(g.positions[i as usize].map(f64::from)));
            let n = (b - a).cross(&(c - a));
            let given = Vector3::from(g.normals[t[0] as usize].map(f64::from));
            assert!(n.dot(&given) > 0.0, "{n} vs {given}");
        }
    }
}
