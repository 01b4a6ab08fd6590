//! `gaitstage run`, markerless: framesets (a recording, the live rig) or
//! video files through the 2D detector, or OpenPose-style JSON made
//! elsewhere; then triangulation, the outputs and the gait report. See
//! [`gaitrig::stage::markerless`] and [`gaitrig::markerless`].

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use gaitrig::gait::input::{Axis, Units};
use gaitrig::gait::report::ExtraPoint;
use gaitrig::markerless::rig::Rig;
use gaitrig::markerless::smooth::SmoothOptions;
use gaitrig::markerless::{HipModel, Options};
use gaitrig::pose::skeleton::Skeleton;
use gaitrig::stage::markerless::{self as ml, Collector, Detector2d, ImageRef};
use indicatif::{ProgressBar, ProgressStyle};

/// Where the 2D keypoints come from.
pub enum Source<'a> {
    /// Framesets of a recording.
    Recording(&'a gaitrig::record::reader::Recording),
    /// Framesets from the running rig: (prefix, cameras, buffer, framesets, idle).
    Live { prefix: String, cameras: Vec<String>, buffer: usize, framesets: u64, idle: std::time::Duration },
    /// One video per camera.
    Videos(&'a [PathBuf]),
    /// A directory of per-camera OpenPose JSON directories.
    PoseJson(&'a Path, Skeleton),
}

/// The settings the command line gives.
pub struct Settings {
    /// Output directory.
    pub out: PathBuf,
    /// Triangulation and smoothing.
    pub options: Options,
    /// Hip joint centres.
    pub hips: HipModel,
    /// The input's up axis etc. (for a world frame that is not ours).
    pub up: Axis,
    /// Walking direction.
    pub forward: Option<Axis>,
    /// Units of the calibration.
    pub units: Option<Units>,
    /// Treadmill belt speed.
    pub belt_speed: Option<f64>,
    /// Pelvic tilt for hip flexion.
    pub pelvic_tilt: f64,
    /// Use only the first N framesets.
    pub framesets: Option<u64>,
}

/// The settings of the smoothing and triangulation from the command line.
pub fn options(threshold_px: f64, min_cameras: usize, cutoff_hz: f64, order: usize, max_gap: usize) -> Options {
    Options {
        threshold_px,
        min_cameras,
        smooth: SmoothOptions { max_gap, cutoff_hz: (cutoff_hz > 0.0).then_some(cutoff_hz), order },
        ..Options::default()
    }
}

fn bar(len: Option<u64>, what: &str) -> ProgressBar {
    let b = match len {
        Some(n) => ProgressBar::new(n),
        None => ProgressBar::new_spinner(),
    };
    let t = match len {
        Some(_) => format!("{what} {{bar:40}} {{pos}}/{{len}} framesets {{elapsed}} (eta {{eta}})"),
        None => format!("{{spinner}} {what} {{pos}} framesets {{elapsed}}"),
    };
    if let Ok(style) = ProgressStyle::with_template(&t) {
        b.set_style(style);
    }
    b
}

/// The camera order of a source and the rig from `cal` in that order.
fn rig_for(cal: &gaitrig::calib::store::Calibration, cameras: &[String]) -> Rig {
    Rig::from_calibration(cal, cameras)
}

/// Runs the markerless stage. `detector` is needed for images (recordings,
/// live, videos), not for OpenPose JSON.
pub fn run(
    source: Source<'_>,
    cal: &gaitrig::calib::store::Calibration,
    detector: Option<&mut dyn Detector2d>,
    s: &Settings,
) -> Result<gaitrig::gait::report::Analysis> {
    std::fs::create_dir_all(&s.out).with_context(|| format!("cannot create {}", s.out.display()))?;
    let (rig, frames, problems, skeleton, label, notes) = collect(source, cal, detector, s)?;
    for n in &notes {
        println!("{n}");
    }
    for c in &rig.cameras {
        if c.model().is_none() {
            let why = match &c.state {
                gaitrig::markerless::rig::CameraState::NoCalibration => "has no calibration".to_string(),
                gaitrig::markerless::rig::CameraState::NoExtrinsics => {
                    "has no extrinsics (calibrate them: gaitctl calibrate extrinsics)".to_string()
                }
                gaitrig::markerless::rig::CameraState::SizeMismatch { calibrated, images } => format!(
                    "is calibrated for {}x{} but its images are {}x{}",
                    calibrated.0, calibrated.1, images.0, images.1
                ),
                gaitrig::markerless::rig::CameraState::Ready(_) => continue,
            };
            eprintln!("warning: camera {} {why}: left out of the triangulation", c.id);
        }
    }
    for line in ml::summarize(&problems) {
        eprintln!("warning: {line}");
    }
    if frames.is_empty() {
        bail!("no frames to reconstruct");
    }
    println!(
        "markerless: {} frames, {} of {} cameras calibrated inside and out; 2D keypoints: {label}",
        frames.len(),
        rig.ready(),
        rig.cameras.len()
    );
    let t0 = std::time::Instant::now();
    let r = gaitrig::markerless::reconstruct(&rig, skeleton, &frames, &s.options)?;
    let tri_s = t0.elapsed().as_secs_f64();
    let outs = ml::write_outputs(&s.out, &r, &rig, &label, s.hips, &problems)?;
    let table = ml::camera_table(&r);
    print!("{table}");
    let missing: Vec<String> = r
        .stats
        .keypoints
        .iter()
        .filter(|k| k.missing > 0 && skeleton.names().contains(&k.name.as_str()))
        .map(|k| format!("{} {}", k.name, k.missing))
        .collect();
    if !missing.is_empty() {
        println!("frames without an agreeing pair of cameras, per keypoint: {}", missing.join(", "));
    }
    println!("triangulation and smoothing: {tri_s:.2} s");
    let mut summary = outs.summary.clone();
    summary["triangulation_s"] = serde_json::json!(tri_s);
    let report_dir = s.out.join("report");
    let trc = outs.trc.clone();
    let analysis = crate::gait::run_with(
        crate::gait::GaitArgs {
            meshes: None,
            keypoints: outs.keypoints_csv.clone(),
            out: report_dir.clone(),
            belt_speed: s.belt_speed,
            up: s.up,
            forward: s.forward,
            units: s.units,
            fps: Some(r.stats.fps),
            normative: gaitrig::gait::normative::NormativeSource::Builtin(gaitrig::gait::normative::Band::Free),
            pelvic_tilt: s.pelvic_tilt,
            contact_height: 0.005,
        },
        |to_world| {
            let tracks = ml::landmark_tracks(&r, &|p| to_world.apply(p));
            ml::write_trc(&trc, &r, &tracks)?;
            let points = tracks
                .iter()
                .map(|(name, p)| ExtraPoint {
                    label: name.clone(),
                    description: format!("{} landmark, triangulated (mm)", r.skeleton.name()),
                    positions: r
                        .frames
                        .iter()
                        .zip(p)
                        .filter_map(|((f, _), q)| q.map(|q| (*f, [q.x, q.y, q.z])))
                        .collect(),
                })
                .collect();
            Ok(crate::gait::Extras { points, markerless: Some(summary) })
        },
    )?;
    let txt = report_dir.join("markerless.txt");
    std::fs::write(&txt, &table).with_context(|| format!("cannot write {}", txt.display()))?;
    println!(
        "wrote {}, {}, {} and the report in {}",
        outs.keypoints_csv.display(),
        outs.trc.display(),
        outs.json.display(),
        report_dir.display()
    );
    Ok(analysis)
}

type Collected = (Rig, Vec<gaitrig::markerless::FrameInput>, Vec<ml::InputProblem>, Skeleton, String, Vec<String>);

fn collect(
    source: Source<'_>,
    cal: &gaitrig::calib::store::Calibration,
    detector: Option<&mut dyn Detector2d>,
    s: &Settings,
) -> Result<Collected> {
    let mut notes = Vec::new();
    match source {
        Source::PoseJson(dir, skeleton) => {
            // One subdirectory per camera: `<id>` or Pose2Sim's `<id>_json`.
            let ids: Vec<String> = cal.cameras.iter().map(|c| c.id.clone()).collect();
            let mut per_cam = Vec::new();
            let mut problems = Vec::new();
            for id in &ids {
                let d = [dir.join(id), dir.join(format!("{id}_json"))].into_iter().find(|p| p.is_dir());
                let Some(d) = d else {
                    notes.push(format!("camera {id}: no directory {id}/ or {id}_json/ in {}", dir.display()));
                    per_cam.push(Vec::new());
                    continue;
                };
                let got = gaitrig::pose::openpose::read_dir(&d, skeleton, id)?;
                for p in got.problems {
                    notes.push(format!("warning: camera {id}: {p}"));
                }
                per_cam.push(got.frames);
            }
            let first = per_cam.iter().flatten().map(|d| d.frame).min().unwrap_or(0);
            let last = per_cam.iter().flatten().map(|d| d.frame).max().unwrap_or(0);
            let fps = s.options.fps.unwrap_or(60.0);
            let rig = rig_for(cal, &ids);
            let mut col = Collector::new(rig, s.framesets);
            let mut cursors = vec![0usize; ids.len()];
            for f in first..=last {
                if col.full() {
                    break;
                }
                let views = (0..ids.len())
                    .map(|c| {
                        let v = &per_cam[c];
                        while cursors[c] < v.len() && v[cursors[c]].frame < f {
                            cursors[c] += 1;
                        }
                        v.get(cursors[c]).filter(|d| d.frame == f).map(|d| d.people.clone())
                    })
                    .collect();
                col.detections(f, (f - first) as f64 / fps, views);
            }
            let (rig, frames, p) = col.finish();
            problems.extend(p);
            Ok((rig, frames, problems, skeleton, format!("OpenPose JSON ({skeleton}) from {}", dir.display()), notes))
        }
        Source::Recording(rec) => {
            let det = detector.context("a 2D detector is needed for a recording")?;
            let index = rec.index()?;
            let rig_cfg = gaitrig::stage::input::recorded_rig(rec)?.map(|(_, c)| c);
            let ids: Vec<String> = match &rig_cfg {
                Some(c) => c.cameras.iter().map(|k| k.id.clone()).collect(),
                None => index.cameras.iter().map(|c| c.id.clone()).collect(),
            };
            let mut col = Collector::new(rig_for(cal, &ids), s.framesets);
            let total =
                s.framesets.map(|n| n.min(index.cameras.iter().map(|c| c.frames.len() as u64).max().unwrap_or(0)));
            let pb = bar(total, "2D keypoints");
            let (skeleton, label) = (det.skeleton(), det.label());
            let input = gaitrig::stage::input::from_recording(rec, &mut |(tick, images)| {
                if !col.full() {
                    pb.inc(1);
                }
                let imgs: Vec<(&str, Option<ImageRef<'_>>)> =
                    images.iter().map(|(id, j)| (*id, j.map(ImageRef::Jpeg))).collect();
                col.frameset(det, tick, &imgs);
                Ok(())
            })?;
            pb.finish_and_clear();
            notes.push(format!(
                "recording: {} framesets ({} complete){}",
                input.framesets,
                input.complete,
                if input.file_complete { "" } else { "; the file ends early, read up to its last complete chunk" }
            ));
            let (rig, frames, problems) = col.finish();
            Ok((rig, frames, problems, skeleton, label, notes))
        }
        Source::Live { prefix, cameras, buffer, framesets, idle } => {
            let det = detector.context("a 2D detector is needed live")?;
            let mut col = Collector::new(rig_for(cal, &cameras), Some(framesets));
            let pb = bar(Some(framesets), "2D keypoints");
            let (skeleton, label) = (det.skeleton(), det.label());
            let clock: gaitrig::clock::SharedClock = std::sync::Arc::new(gaitrig::clock::SystemClock);
            let got = gaitrig::stage::input::live(
                &prefix,
                &cameras,
                buffer,
                framesets,
                idle,
                &clock,
                &mut |(tick, images)| {
                    pb.inc(1);
                    let imgs: Vec<(&str, Option<ImageRef<'_>>)> =
                        images.iter().map(|(id, j)| (*id, j.map(ImageRef::Jpeg))).collect();
                    col.frameset(det, tick, &imgs);
                    Ok(())
                },
            )
            .with_context(|| format!("live framesets on {prefix}/frameset (is gaitd running and started?)"))?;
            pb.finish_and_clear();
            notes.push(format!("live: {} framesets, {} images not found", got.framesets, got.images_not_found));
            let (rig, frames, problems) = col.finish();
            Ok((rig, frames, problems, skeleton, label, notes))
        }
        Source::Videos(paths) => {
            let det = detector.context("a 2D detector is needed for videos")?;
            let set = gaitrig::stage::video::VideoSet::open(paths)?;
            // Cameras: by file name when every video is named after a calibrated camera, else in calibration order.
            let stems: Vec<String> = paths
                .iter()
                .map(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default())
                .collect();
            let ids: Vec<String> = if stems.iter().all(|s| cal.camera(s).is_some()) {
                stems.clone()
            } else {
                if cal.cameras.len() < paths.len() {
                    bail!(
                        "{} videos but the calibration has {} cameras; name the videos after the cameras ({})",
                        paths.len(),
                        cal.cameras.len(),
                        cal.cameras.iter().map(|c| c.id.as_str()).collect::<Vec<_>>().join(", ")
                    );
                }
                cal.cameras.iter().take(paths.len()).map(|c| c.id.clone()).collect()
            };
            for (p, id) in paths.iter().zip(&ids) {
                notes.push(format!("video {} is camera {id}", p.display()));
            }
            if let Some(t) = set.trim() {
                notes.push(t);
            }
            let fps = set.fps();
            let mut col = Collector::new(rig_for(cal, &ids), s.framesets);
            let pb = bar(Some(s.framesets.map_or(set.frames, |n| n.min(set.frames))), "2D keypoints");
            let (skeleton, label) = (det.skeleton(), det.label());
            let sizes: Vec<(u32, u32)> = set.videos.iter().map(|v| (v.width, v.height)).collect();
            let mut gaps: Vec<ml::InputProblem> = Vec::new();
            set.frames(&mut |k, images| {
                pb.inc(1);
                let imgs: Vec<(&str, Option<ImageRef<'_>>)> = ids
                    .iter()
                    .zip(images)
                    .zip(&sizes)
                    .map(|((id, img), &(w, h))| {
                        (id.as_str(), img.as_deref().map(|d| ImageRef::Bgr { width: w, height: h, data: d }))
                    })
                    .collect();
                for (id, img) in &imgs {
                    if img.is_none() {
                        gaps.push(ml::InputProblem::Unreadable {
                            camera: id.to_string(),
                            frame: k,
                            source: "the decoder gave no frame at this time (corrupt or missing in the file)".into(),
                        });
                    }
                }
                let tick = (k as f64 / fps * 1e9).round() as u64;
                col.frameset(det, tick, &imgs);
                !col.full()
            })?;
            pb.finish_and_clear();
            for g in gaps {
                col.problem(g);
            }
            let (rig, mut frames, problems) = col.finish();
            // Video frames are uniform in time: frame k at k / fps.
            for f in &mut frames {
                f.t = f.frame as f64 / fps;
            }
            // A missing image in a video is already named as unreadable.
            let problems = problems.into_iter().filter(|p| !matches!(p, ml::InputProblem::Missing { .. })).collect();
            Ok((rig, frames, problems, skeleton, label, notes))
        }
    }
}
