//! `analysis.mcap`: the analysis as Foxglove messages, to open beside the
//! recording.
//!
//! | topic | schema | messages |
//! |---|---|---|
//! | [`TOPIC_SKELETON`] | `foxglove.SceneUpdate` | one per trial frame: entity `skeleton` (a sphere per keypoint, a line list of [`crate::glb::BONES`]) |
//! | [`TOPIC_MESH`] | `foxglove.SceneUpdate` | one per chosen keyframe mesh ([`crate::meshes`]) at its frame: entity `mesh`, replaced by the next |
//! | [`TOPIC_FOOTPRINTS`] | `foxglove.SceneUpdate` | one per stance footprint at the stance's start, with the stance as its lifetime |
//! | [`TOPIC_TF`] | `foxglove.FrameTransform` | per trial frame, per camera: `world` -> `<camera id>` (the camera's optical frame: x right, y down, z forward) |
//! | `/cam/<id>/keypoints2d/<source>` | `foxglove.ImageAnnotations` | per camera, per trial frame it saw: the 2D keypoints ([`crate::overlay`]), on the time of that camera's frame |
//!
//! Times: the recording's. A trial frame's messages carry its frameset's
//! tick as log time; a camera's annotations carry that camera's frame's
//! capture time as log time and its image `timestamp` as theirs, which is
//! what Foxglove's image panel matches annotations to images by. Header
//! timestamps elsewhere are the log time moved to CLOCK_REALTIME
//! ([`TrialClock::header_time_ns`]). `world` is the floor frame (z up). The
//! file's metadata record [`META_ANALYSIS`] says what made it and the 2D
//! source.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use foxglove::Encode;
use foxglove::messages::{
    Color, Duration, FrameTransform, ImageAnnotations, KeyValuePair, LinePrimitive, Point2, Point3, PointsAnnotation,
    Pose, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, TextAnnotation, Timestamp, TriangleListPrimitive,
    Vector3, line_primitive, points_annotation,
};
use gaitrig_core::body::{Keypoint, Side};
use mcap::records::{MessageHeader, Metadata};

use crate::VizError;
use crate::cameras::ViewCamera;
use crate::clock::TrialClock;
use crate::footprints::FootprintPatch;
use crate::frame::camera_to_world;
use crate::glb::{BONES, LEFT_RGBA, RIGHT_RGBA};
use crate::meshes::KeyframeMesh;
use crate::overlay::{ImageKeypoints, Keypoints2dSource, foxglove_pixel};
use crate::stage::StageOutput;

/// The 3D skeleton.
pub const TOPIC_SKELETON: &str = "/analysis/skeleton";
/// The keyframe meshes.
pub const TOPIC_MESH: &str = "/analysis/mesh";
/// The footprints.
pub const TOPIC_FOOTPRINTS: &str = "/analysis/footprints";
/// Camera poses.
pub const TOPIC_TF: &str = "/tf";
/// The reference frame of the 3D messages.
pub const WORLD: &str = "world";
/// The metadata record's name.
pub const META_ANALYSIS: &str = "gaitrig.analysis";
/// Its `format_version`.
pub const ANALYSIS_VERSION: u32 = 1;

/// The topic of a camera's 2D keypoints from a source.
pub fn keypoints2d_topic(camera: &str, source: &Keypoints2dSource<'_>) -> String {
    format!("/cam/{camera}/keypoints2d/{}", source.name())
}

/// What was written.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct McapSummary {
    /// SceneUpdate messages (skeleton, meshes, footprints).
    pub scene_updates: u64,
    /// FrameTransform messages.
    pub frame_transforms: u64,
    /// ImageAnnotations messages.
    pub image_annotations: u64,
    /// The 2D source (`projected`, `detected`).
    pub keypoints2d: &'static str,
    /// Whether the times are the recording's.
    pub recording_time: bool,
}

/// What goes into the file.
#[derive(Debug, Clone, Copy)]
pub struct AnalysisScene<'a> {
    /// The stage output.
    pub stage: &'a StageOutput,
    /// The cameras.
    pub cameras: &'a [ViewCamera],
    /// The keyframe meshes.
    pub meshes: &'a [KeyframeMesh],
    /// The stance footprints.
    pub footprints: &'a [FootprintPatch],
    /// The time base.
    pub clock: &'a TrialClock,
    /// The 2D keypoints' source.
    pub keypoints2d: Keypoints2dSource<'a>,
}

fn ts(ns: i64) -> Timestamp {
    let ns = ns.max(0);
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn color(c: [f32; 4]) -> Color {
    Color { r: f64::from(c[0]), g: f64::from(c[1]), b: f64::from(c[2]), a: f64::from(c[3]) }
}

fn side_color(s: Option<Side>) -> Color {
    match s {
        Some(Side::Left) => color(LEFT_RGBA),
        Some(Side::Right) => color(RIGHT_RGBA),
        None => color([0.92, 0.92, 0.88, 1.0]),
    }
}

fn p3(p: &nalgebra::Point3<f64>) -> Point3 {
    Point3 { x: p.x, y: p.y, z: p.z }
}

fn identity_pose() -> Pose {
    Pose {
        position: Some(Vector3 { x: 0.0, y: 0.0, z: 0.0 }),
        orientation: Some(Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
    }
}

struct Out {
    w: mcap::Writer<BufWriter<File>>,
    path: std::path::PathBuf,
    buf: Vec<u8>,
}

impl Out {
    fn err(&self) -> impl Fn(mcap::McapError) -> VizError + '_ {
        |source| VizError::Mcap { source, path: self.path.clone() }
    }

    fn channel<T: Encode>(&mut self, topic: &str, meta: BTreeMap<String, String>) -> Result<u16, VizError> {
        let s = T::get_schema().ok_or_else(|| VizError::Format {
            detail: format!("no schema for topic {topic}"),
            path: self.path.clone(),
        })?;
        let schema = self.w.add_schema(&s.name, &s.encoding, &s.data).map_err(|e| (self.err())(e))?;
        self.w.add_channel(schema, topic, &T::get_message_encoding(), &meta).map_err(|e| (self.err())(e))
    }

    fn write<T: prost::Message>(&mut self, channel: u16, log_time: u64, msg: &T) -> Result<(), VizError> {
        self.buf.clear();
        msg.encode(&mut self.buf).map_err(|e| VizError::Protobuf { source: e, path: self.path.clone() })?;
        let h = MessageHeader { channel_id: channel, sequence: 0, log_time, publish_time: log_time };
        let Out { w, buf, path } = self;
        w.write_to_known_channel(&h, buf).map_err(|source| VizError::Mcap { source, path: path.clone() })
    }
}

fn skeleton_entity(stage: &StageOutput, i: usize, stamp: Timestamp) -> SceneEntity {
    let f = &stage.trial.frames[i];
    let spheres = Keypoint::ALL
        .iter()
        .filter_map(|&k| {
            let p = f.kp(k)?;
            Some(SpherePrimitive {
                pose: Some(Pose {
                    position: Some(Vector3 { x: p.x, y: p.y, z: p.z }),
                    orientation: Some(Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
                }),
                size: Some(Vector3 { x: 0.04, y: 0.04, z: 0.04 }),
                color: Some(side_color(k.side())),
            })
        })
        .collect();
    let mut points = Vec::new();
    let mut colors = Vec::new();
    for (a, b) in BONES {
        if let (Some(pa), Some(pb)) = (f.kp(a), f.kp(b)) {
            let c = side_color(a.side().or(b.side()));
            points.extend([p3(&pa), p3(&pb)]);
            colors.extend([c, c]);
        }
    }
    SceneEntity {
        timestamp: Some(stamp),
        frame_id: WORLD.into(),
        id: "skeleton".into(),
        metadata: vec![KeyValuePair { key: "frame".into(), value: f.frame.to_string() }],
        spheres,
        lines: vec![LinePrimitive {
            r#type: line_primitive::Type::LineList as i32,
            pose: Some(identity_pose()),
            thickness: 4.0,
            scale_invariant: true,
            points,
            colors,
            ..Default::default()
        }],
        ..Default::default()
    }
}

fn annotations(k: &ImageKeypoints, stamp: Timestamp, label: &str) -> ImageAnnotations {
    let px = |p: [f64; 2]| {
        let (x, y) = foxglove_pixel(p[0], p[1]);
        Point2 { x, y }
    };
    let points = PointsAnnotation {
        timestamp: Some(stamp),
        r#type: points_annotation::Type::Points as i32,
        points: k.points.iter().map(|p| px(p.2)).collect(),
        outline_colors: k.points.iter().map(|p| side_color(p.1)).collect(),
        thickness: 6.0,
        metadata: vec![KeyValuePair {
            key: "names".into(),
            value: k.points.iter().map(|p| p.0).collect::<Vec<_>>().join(","),
        }],
        ..Default::default()
    };
    let lines = PointsAnnotation {
        timestamp: Some(stamp),
        r#type: points_annotation::Type::LineList as i32,
        points: k.segments.iter().flat_map(|s| [px(k.points[s[0]].2), px(k.points[s[1]].2)]).collect(),
        outline_colors: k.segments.iter().map(|s| side_color(k.points[s[0]].1.or(k.points[s[1]].1))).collect(),
        thickness: 2.0,
        ..Default::default()
    };
    ImageAnnotations {
        timestamp: Some(stamp),
        circles: Vec::new(),
        points: vec![lines, points],
        texts: vec![TextAnnotation {
            timestamp: Some(stamp),
            position: Some(Point2 { x: 8.0, y: 20.0 }),
            text: format!("{label}, frame {}", k.frame),
            font_size: 14.0,
            text_color: Some(color([1.0, 1.0, 1.0, 1.0])),
            background_color: Some(color([0.0, 0.0, 0.0, 0.6])),
            metadata: Vec::new(),
        }],
        metadata: vec![KeyValuePair { key: "source".into(), value: label.into() }],
    }
}

/// Writes `analysis.mcap` at `path` (see the module docs).
pub fn write_analysis_mcap(path: &Path, scene: &AnalysisScene<'_>) -> Result<McapSummary, VizError> {
    let stage = scene.stage;
    let clock = scene.clock;
    let file =
        File::create(path).map_err(|source| VizError::Io { action: "create", source, path: path.to_path_buf() })?;
    let w = mcap::WriteOptions::new()
        .compression(None)
        .library(format!("gaitrig-viz {}; mcap-rust {}", env!("CARGO_PKG_VERSION"), mcap::VERSION))
        .create(BufWriter::new(file))
        .map_err(|source| VizError::Mcap { source, path: path.to_path_buf() })?;
    let mut out = Out { w, path: path.to_path_buf(), buf: Vec::new() };
    let source = scene.keypoints2d;
    let meta = out.w.write_metadata(&Metadata {
        name: META_ANALYSIS.into(),
        metadata: BTreeMap::from([
            ("format_version".into(), ANALYSIS_VERSION.to_string()),
            ("software".into(), format!("gaitrig-viz {}", env!("CARGO_PKG_VERSION"))),
            ("stage".into(), stage.dir.display().to_string()),
            ("keypoints2d".into(), source.name().into()),
            ("keypoints2d_source".into(), source.describe().into()),
            ("time_base".into(), if clock.is_recorded() { "recording" } else { "trial (no recording)" }.into()),
        ]),
    });
    meta.map_err(|source| VizError::Mcap { source, path: path.to_path_buf() })?;
    let none = BTreeMap::new;
    let ch_skel = out.channel::<SceneUpdate>(TOPIC_SKELETON, none())?;
    let ch_mesh = out.channel::<SceneUpdate>(TOPIC_MESH, none())?;
    let ch_fp = out.channel::<SceneUpdate>(TOPIC_FOOTPRINTS, none())?;
    let ch_tf = out.channel::<FrameTransform>(TOPIC_TF, none())?;
    let mut summary =
        McapSummary { keypoints2d: source.name(), recording_time: clock.is_recorded(), ..McapSummary::default() };

    // Every message of the trial, sorted by log time.
    enum Msg<'a> {
        Skeleton(usize),
        Tf(usize),
        Mesh(&'a KeyframeMesh),
        Footprint(usize, &'a FootprintPatch),
        Image(u16, &'a ImageKeypoints, i64),
    }
    let mut msgs: Vec<(u64, Msg<'_>)> = Vec::new();
    for (i, f) in stage.trial.frames.iter().enumerate() {
        let t = clock.log_time_ns(f.frame, f.t - stage.t0());
        msgs.push((t, Msg::Skeleton(i)));
        for c in 0..scene.cameras.len() {
            msgs.push((t, Msg::Tf(c)));
        }
    }
    for m in scene.meshes {
        msgs.push((clock.log_time_ns(m.frame, m.t_s - stage.t0()), Msg::Mesh(m)));
    }
    for (k, fp) in scene.footprints.iter().enumerate() {
        // The stance starts between frames: the log time of its time.
        let frame = stage.trial.frames.iter().find(|f| f.t >= fp.from_s).map_or(fp.frame, |f| f.frame);
        msgs.push((clock.log_time_ns(frame, fp.from_s - stage.t0()), Msg::Footprint(k, fp)));
    }
    let overlays = crate::overlay::overlays(source, &stage.trial, scene.cameras);
    let mut image_channels: BTreeMap<String, u16> = BTreeMap::new();
    for o in &overlays {
        if !image_channels.contains_key(&o.camera) {
            let meta = BTreeMap::from([
                ("camera".to_string(), o.camera.clone()),
                ("source".to_string(), source.describe().to_string()),
                ("image_topic".to_string(), gaitrig_record::camera_topic(&o.camera)),
            ]);
            let ch = out.channel::<ImageAnnotations>(&keypoints2d_topic(&o.camera, &source), meta)?;
            image_channels.insert(o.camera.clone(), ch);
        }
        let stamp = clock.camera_index(&o.camera).and_then(|c| clock.camera_frame(o.frame, c));
        let (log, header) = match stamp {
            Some(s) => (s.log_time_ns, s.timestamp_ns),
            None if clock.is_recorded() => continue, // that camera has no frame in this frameset
            None => {
                let l = clock.log_time_ns(o.frame, o.t_s - stage.t0());
                (l, clock.header_time_ns(l))
            }
        };
        msgs.push((log, Msg::Image(image_channels[&o.camera], o, header)));
    }
    msgs.sort_by_key(|m| m.0);

    let label = match source {
        Keypoints2dSource::Projected => "projected 3D keypoints",
        Keypoints2dSource::Detected(_) => "2D detections",
    };
    for (log, m) in msgs {
        let stamp = ts(clock.header_time_ns(log));
        match m {
            Msg::Skeleton(i) => {
                let u = SceneUpdate { deletions: Vec::new(), entities: vec![skeleton_entity(stage, i, stamp)] };
                out.write(ch_skel, log, &u)?;
                summary.scene_updates += 1;
            }
            Msg::Tf(c) => {
                let cam = &scene.cameras[c];
                let q = nalgebra::UnitQuaternion::from_rotation_matrix(&camera_to_world(&cam.model.pose));
                let centre = cam.model.pose.center();
                let tf = FrameTransform {
                    timestamp: Some(stamp),
                    parent_frame_id: WORLD.into(),
                    child_frame_id: cam.id.clone(),
                    translation: Some(Vector3 { x: centre.x, y: centre.y, z: centre.z }),
                    rotation: Some(Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }),
                };
                out.write(ch_tf, log, &tf)?;
                summary.frame_transforms += 1;
            }
            Msg::Mesh(km) => {
                let tri = TriangleListPrimitive {
                    pose: Some(identity_pose()),
                    points: km.mesh.vertices.iter().map(p3).collect(),
                    color: Some(color(crate::glb::BODY_RGBA)),
                    colors: Vec::new(),
                    indices: km.mesh.triangles.iter().flatten().copied().collect(),
                };
                let e = SceneEntity {
                    timestamp: Some(stamp),
                    frame_id: WORLD.into(),
                    id: "mesh".into(),
                    metadata: vec![KeyValuePair { key: "frame".into(), value: km.frame.to_string() }],
                    triangles: vec![tri],
                    ..Default::default()
                };
                out.write(ch_mesh, log, &SceneUpdate { deletions: Vec::new(), entities: vec![e] })?;
                summary.scene_updates += 1;
            }
            Msg::Footprint(k, fp) => {
                let c = side_color(Some(fp.side));
                let life = (fp.until_s - fp.from_s).max(0.0);
                let e = SceneEntity {
                    timestamp: Some(stamp),
                    frame_id: WORLD.into(),
                    id: format!("footprint_{k}"),
                    lifetime: Some(Duration::new(life.trunc() as i32, ((life.fract()) * 1e9) as u32)),
                    metadata: vec![
                        KeyValuePair { key: "side".into(), value: fp.side.name().into() },
                        KeyValuePair { key: "area_cm2".into(), value: format!("{:.2}", fp.area_m2 * 1e4) },
                    ],
                    triangles: vec![TriangleListPrimitive {
                        pose: Some(identity_pose()),
                        points: fp
                            .triangles
                            .iter()
                            .flatten()
                            .map(|p| Point3 { x: p.x, y: p.y, z: p.z + crate::glb::FOOTPRINT_LIFT_M })
                            .collect(),
                        color: Some(c),
                        colors: Vec::new(),
                        indices: Vec::new(),
                    }],
                    ..Default::default()
                };
                out.write(ch_fp, log, &SceneUpdate { deletions: Vec::new(), entities: vec![e] })?;
                summary.scene_updates += 1;
            }
            Msg::Image(ch, k, header) => {
                out.write(ch, log, &annotations(k, ts(header), label))?;
                summary.image_annotations += 1;
            }
        }
    }
    let Out { mut w, path, .. } = out;
    w.finish().map_err(|source| VizError::Mcap { source, path: path.clone() })?;
    Ok(summary)
}
