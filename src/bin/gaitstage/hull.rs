//! `gaitstage run --meshes hull`: the visual hull of every keyframe's
//! frameset ([`gaitrig::stage::hull`]) in place of the ARA, then the gait
//! analysis on those meshes. On the synthetic rig it also scores each
//! keyframe's silhouettes against the renderer's exact masks (IoU per camera)
//! and each hull against the digital actor's true mesh (C2C per region). The
//! keypoints that assign footprints to feet are the markerless reconstruction
//! of the same framesets (in `<out>/markerless/`) when the calibration has
//! extrinsics; on the synthetic rig without one, the actor's truth, labelled
//! as such.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use gaitrig::body::Keypoint;
use gaitrig::calib::model::CameraModel;
use gaitrig::clock::{SharedClock, SystemClock};
use gaitrig::config::{RigConfig, SourceKind};
use gaitrig::hull::image::Mask;
use gaitrig::mesh::metric::{C2cStats, Region};
use gaitrig::sim::actor::Actor;
use gaitrig::stage::hull::{HullOptions, HullStage, learn_backgrounds};
use gaitrig::stage::input;

use crate::run::{RunArgs, spinner};

/// The synthetic rig's clock: the actor time a frameset at `tick` shows
/// (each synthetic camera renders the actor at its exposure time, the rig
/// tick of its frameset).
struct TruthClock {
    period_ns: u64,
    frames_per_cycle: usize,
    cycle_s: f64,
}

impl TruthClock {
    fn at(&self, tick: u64) -> f64 {
        gaitrig::source::synthetic::actor_time(
            gaitrig::clock::MonoNs(tick),
            self.period_ns,
            self.frames_per_cycle,
            self.cycle_s,
        )
    }
}

/// Camera models for the hull: from the calibration (cameras without
/// extrinsics: `None`), else the synthetic rig's true models.
fn camera_models(a: &RunArgs, rig: &RigConfig) -> Result<Vec<(String, Option<CameraModel>)>> {
    match &a.calibration {
        Some(p) => {
            let cal = gaitrig::calib::store::load(p)?;
            let list: Vec<(String, Option<CameraModel>)> = rig
                .cameras
                .iter()
                .map(|c| {
                    let m = cal.camera(&c.id).and_then(|k| {
                        let e = k.extrinsics.as_ref()?;
                        Some(CameraModel { intrinsics: k.intrinsics(), distortion: k.distortion(), pose: e.pose() })
                    });
                    (c.id.clone(), m)
                })
                .collect();
            let missing: Vec<&str> = list.iter().filter(|(_, m)| m.is_none()).map(|(id, _)| id.as_str()).collect();
            if !missing.is_empty() {
                eprintln!(
                    "warning: no extrinsics for camera(s) {} in {} (gaitctl calibrate extrinsics): the hull is carved without them",
                    missing.join(", "),
                    p.display()
                );
            }
            println!("hull cameras: calibrated models from {}", p.display());
            Ok(list)
        }
        None if rig.rig.source == SourceKind::Synthetic => {
            println!("hull cameras: the synthetic rig's TRUE camera models (no --calibration given)");
            Ok(rig
                .cameras
                .iter()
                .map(|c| (c.id.clone(), Some(gaitrig::source::synthetic::camera_model(rig, c))))
                .collect())
        }
        None => bail!("--meshes hull needs --calibration (with extrinsics) for a rig that is not synthetic"),
    }
}

#[derive(Default)]
struct IouStats {
    n: usize,
    sum: f64,
    min: f64,
}

/// Runs the stage with hull meshes.
pub fn run(a: RunArgs) -> Result<()> {
    let bg_dir = a.background.clone().context("--meshes hull needs --background DIR (gaitctl background --out DIR)")?;
    let recording = a.recording.as_deref().map(gaitrig::record::reader::Recording::open).transpose()?;
    let rig = match &recording {
        Some(rec) => input::recorded_rig(rec)?.map(|(_, cfg)| cfg),
        None => Some(gaitrig::config::load(&a.config)?),
    };
    let Some(rig) = rig else { bail!("the recording carries no rig configuration: the hull needs its cameras") };
    let synthetic = rig.rig.source == SourceKind::Synthetic;
    let fps = rig.cameras.first().map_or(60, |c| c.mode.fps);
    let (params, frames_per_cycle) = gaitrig::source::synthetic::actor_for(&rig, fps);
    let actor = if synthetic { Some(Actor::new(params)?) } else { None };
    let cameras = camera_models(&a, &rig)?;
    let mut opts = HullOptions { stride: a.stride, limit: a.framesets, ..HullOptions::default() };
    opts.hull.carve.voxel_m = a.voxel_mm * 1e-3;
    opts.hull.carve.tolerance = a.tolerance;
    let (backgrounds, bg_problems) = learn_backgrounds(&bg_dir, &opts.silhouette)?;
    for p in &bg_problems {
        eprintln!("warning: {p}");
    }
    println!("background models: {} cameras from {}", backgrounds.len(), bg_dir.display());
    // The truth of the synthetic rig: which cycle frame each tick shows.
    let truth_clock = actor.as_ref().zip(rig.cameras.first()).map(|(actor, c)| TruthClock {
        period_ns: c.mode.period_ns(),
        frames_per_cycle,
        cycle_s: actor.cycle_s(),
    });
    let truth_t = |tick: u64, t: f64| truth_clock.as_ref().map_or(t, |c| c.at(tick));
    // Exact masks for the silhouettes' IoU (synthetic only).
    let renderers: BTreeMap<String, gaitrig::source::synthetic::render::Renderer> = if synthetic {
        use rayon::prelude::*;
        rig.cameras
            .par_iter()
            .map(|c| {
                (
                    c.id.clone(),
                    gaitrig::source::synthetic::render::Renderer::new(gaitrig::source::synthetic::camera_model(
                        &rig, c,
                    )),
                )
            })
            .collect()
    } else {
        BTreeMap::new()
    };
    let iou: std::cell::RefCell<BTreeMap<String, IouStats>> = std::cell::RefCell::new(BTreeMap::new());
    // The truth time of the frameset being handled (the mask sink needs it).
    let pending: std::cell::Cell<f64> = std::cell::Cell::new(0.0);
    let mut ticks: BTreeMap<u64, u64> = BTreeMap::new();
    let mesh_dir = a.out.join("meshes");
    let _ = std::fs::remove_dir_all(&mesh_dir);
    let actor_ref = actor.as_ref();
    let sink = |_frame: u64, _t: f64, masks: &[(&str, &Mask)]| {
        let Some(actor) = actor_ref else { return };
        let mesh = actor.mesh_at(pending.get());
        let mut iou = iou.borrow_mut();
        for (id, m) in masks {
            let Some(r) = renderers.get(*id) else { continue };
            let truth = Mask::from_bytes(m.width, m.height, &r.actor_mask(&mesh));
            let v = m.iou(&truth);
            let e = iou.entry(id.to_string()).or_insert(IouStats { min: 1.0, ..IouStats::default() });
            e.n += 1;
            e.sum += v;
            e.min = e.min.min(v);
        }
    };
    let mut stage = HullStage::new(&mesh_dir, opts, cameras.clone(), backgrounds).with_mask_sink(Box::new(sink));
    let bar = spinner("framesets (hull)");
    let mut index = 0u64;
    let mut on = |(tick, images): input::FramesetImages<'_>| {
        bar.inc(1);
        let first = *ticks.entry(0).or_insert(tick);
        pending.set(truth_t(tick, tick.saturating_sub(first) as f64 * 1e-9));
        ticks.insert(index, tick);
        index += 1;
        stage.frameset(tick, images)
    };
    let input_summary = match &recording {
        Some(rec) => serde_json::to_value(input::from_recording(rec, &mut on)?)?,
        None => {
            let prefix = a.service_prefix.clone().unwrap_or_else(|| rig.publish.service_prefix.clone());
            let ids: Vec<String> = rig.cameras.iter().map(|c| c.id.clone()).collect();
            let clock: SharedClock = Arc::new(SystemClock);
            let idle = Duration::from_secs_f64(a.idle_s.max(0.1));
            let n = a.framesets.unwrap_or(600);
            serde_json::to_value(input::live(&prefix, &ids, rig.publish.subscriber_buffer, n, idle, &clock, &mut on)?)?
        }
    };
    bar.finish_and_clear();
    let (keyframes, stats) = stage.finish();
    let iou = iou_summary(&iou.borrow());
    finish(&a, &rig, recording.as_ref(), actor_ref, &keyframes, &stats, input_summary, &ticks, &truth_t, &iou)
}

fn iou_summary(iou: &BTreeMap<String, IouStats>) -> serde_json::Value {
    serde_json::Value::Object(
        iou.iter()
            .map(|(id, s)| {
                (id.clone(), serde_json::json!({"keyframes": s.n, "mean": s.sum / s.n.max(1) as f64, "min": s.min}))
            })
            .collect(),
    )
}

#[allow(clippy::too_many_arguments)]
fn finish(
    a: &RunArgs,
    rig: &RigConfig,
    recording: Option<&gaitrig::record::reader::Recording>,
    actor: Option<&Actor>,
    keyframes: &[gaitrig::stage::hull::HullKeyframe],
    stats: &gaitrig::stage::hull::HullStats,
    input_summary: serde_json::Value,
    ticks: &BTreeMap<u64, u64>,
    truth_t: &dyn Fn(u64, f64) -> f64,
    iou: &serde_json::Value,
) -> Result<()> {
    println!(
        "framesets: {}; keyframes: {}; hull meshes: {}; camera problems: {}",
        stats.framesets, stats.keyframes, stats.meshes, stats.camera_problems
    );
    // The first few problems, then a count.
    let mut shown = 0;
    for k in keyframes {
        for p in &k.problems {
            if shown < 10 {
                eprintln!("warning: {p}");
            }
            shown += 1;
        }
        if let Some(e) = &k.error {
            eprintln!("warning: {e}");
        }
    }
    if shown > 10 {
        eprintln!("warning: ... and {} more camera problems (run.json lists them)", shown - 10);
    }
    if stats.meshes == 0 {
        bail!(
            "no hull meshes (every keyframe failed; the first error: {})",
            keyframes.iter().find_map(|k| k.error.clone()).unwrap_or_default()
        );
    }
    if let Some(obj) = iou.as_object()
        && !obj.is_empty()
    {
        println!("silhouette IoU against the renderer's exact masks (mean, min over keyframes):");
        for (id, v) in obj {
            println!("  {id}: {:.4}, {:.4}", v["mean"].as_f64().unwrap_or(0.0), v["min"].as_f64().unwrap_or(0.0));
        }
    }
    let mesh_dir = a.out.join("meshes");
    let staged = a.out.join("staged");
    std::fs::create_dir_all(&staged)?;
    // The truth time of every keyframe (synthetic rig), for the scores.
    let tick_of = |frame: u64| ticks.get(&frame).copied();
    let first_tick = ticks.get(&0).copied().unwrap_or(0);
    let truth_times: BTreeMap<u64, f64> = keyframes
        .iter()
        .map(|k| {
            (k.frame, tick_of(k.frame).map_or(k.t, |tick| truth_t(tick, tick.saturating_sub(first_tick) as f64 * 1e-9)))
        })
        .collect();
    // The keypoints that assign footprints to feet: the markerless
    // reconstruction of the same framesets when the calibration has
    // extrinsics, else (the synthetic rig only) the actor's truth.
    let cal = if recording.is_some() { crate::run::markerless_calibration(a, recording)? } else { None };
    let kp_path = staged.join("keypoints.csv");
    let mut csv = String::from("frame,time_s,name,x,y,z\n");
    let mut push = |frame: u64, t: f64, key: Keypoint, [x, y, z]: [f64; 3]| {
        csv.push_str(&format!("{frame},{t:.9},{},{x:.9},{y:.9},{z:.9}\n", key.name()));
    };
    let keypoints_label = match cal {
        Some(cal) if crate::run::with_extrinsics(&cal) >= 2 => {
            let dir = a.out.join("markerless");
            crate::run::markerless_run(a, &cal, recording, &dir)?;
            // The hull's keyframes only.
            let from = dir.join("keypoints.csv");
            let file = std::fs::File::open(&from).with_context(|| format!("cannot read {}", from.display()))?;
            let rows = gaitrig::csvfile::read_keypoint_rows(file).with_context(|| from.display().to_string())?;
            let keep: BTreeMap<u64, f64> = keyframes.iter().map(|k| (k.frame, k.t)).collect();
            for r in &rows.rows {
                if let (Some(&t), Some(xyz)) = (keep.get(&r.frame), r.xyz) {
                    push(r.frame, r.t.unwrap_or(t), r.keypoint, xyz);
                }
            }
            println!("keypoints: markerless, from the same framesets ({})", dir.display());
            format!("markerless: BlazePose per camera, triangulated ({})", dir.display())
        }
        _ => {
            let Some(actor) = actor else {
                bail!(
                    "hull meshes need keypoints to assign footprints to feet: give a recording and a calibration with extrinsics (--calibration), for the markerless keypoints"
                )
            };
            println!(
                "keypoints: the digital actor's TRUE keypoints (no calibration with extrinsics for markerless ones)"
            );
            for k in keyframes {
                let kp = actor.keypoints_at(truth_times[&k.frame]);
                for key in Keypoint::ALL {
                    let p = kp[key.index()];
                    push(k.frame, k.t, key, [p.x, p.y, p.z]);
                }
            }
            "the digital actor's true keypoints".to_string()
        }
    };
    std::fs::write(&kp_path, csv).with_context(|| format!("cannot write {}", kp_path.display()))?;
    // Scores against the truth.
    let scores = match actor {
        Some(actor) if a.score_every > 0 => score(a, actor, keyframes, &truth_times)?,
        _ => serde_json::Value::Null,
    };
    let report_dir = a.out.join("report");
    let summary = serde_json::json!({
        "input": input_summary,
        "meshes": "hull",
        "hull": stats,
        "keyframes": keyframes,
        "keypoints": keypoints_label,
        "silhouette_iou": iou,
        "scores": scores,
        "report": report_dir,
    });
    let summary_path = a.out.join("run.json");
    std::fs::write(&summary_path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("cannot write {}", summary_path.display()))?;
    crate::gait::run(crate::gait::GaitArgs {
        meshes: Some(mesh_dir),
        keypoints: kp_path,
        out: report_dir,
        belt_speed: a.belt_speed.or(Some(rig.rig.belt_speed_m_s)),
        up: gaitrig::gait::input::Axis::Z,
        forward: None,
        units: None,
        fps: None,
        normative: gaitrig::gait::normative::NormativeSource::Builtin(gaitrig::gait::normative::Band::Free),
        pelvic_tilt: a.pelvic_tilt.unwrap_or(gaitrig::sim::actor::PELVIS_TILT_DEG),
        contact_height: 0.005,
    })
}

/// C2C of every `score_every`-th hull against the actor; writes
/// `hull_scores.csv` and the per-region table `hull_scores.md`.
fn score(
    a: &RunArgs,
    actor: &Actor,
    keyframes: &[gaitrig::stage::hull::HullKeyframe],
    truth_times: &BTreeMap<u64, f64>,
) -> Result<serde_json::Value> {
    let picked: Vec<&gaitrig::stage::hull::HullKeyframe> =
        keyframes.iter().filter(|k| k.mesh.is_some()).step_by(a.score_every.max(1) as usize).collect();
    let bar = indicatif::ProgressBar::new(picked.len() as u64);
    let mut rows = String::from("frame,t_s,truth_t_s,region,points,mean_mm,p50_mm,p95_mm,max_mm\n");
    let mut per_region: BTreeMap<&'static str, Vec<C2cStats>> = BTreeMap::new();
    for k in picked {
        bar.inc(1);
        let Some(path) = &k.mesh else { continue };
        let mesh = gaitrig::mesh::io::read_mesh(path)?;
        let tt = truth_times.get(&k.frame).copied().unwrap_or(k.t);
        let s =
            gaitrig::sim::score::score_mesh(actor, tt, &mesh).with_context(|| format!("scoring {}", path.display()))?;
        for r in [Region::Full, Region::Subischial, Region::Foot] {
            if let Some(st) = s.get(r) {
                rows.push_str(&format!(
                    "{},{:.6},{:.6},{},{},{:.3},{:.3},{:.3},{:.3}\n",
                    k.frame,
                    k.t,
                    tt,
                    r.name(),
                    st.points,
                    st.mean_mm,
                    st.p50_mm,
                    st.p95_mm,
                    st.max_mm
                ));
                per_region.entry(r.name()).or_default().push(st);
            }
        }
    }
    bar.finish_and_clear();
    let p = a.out.join("hull_scores.csv");
    std::fs::write(&p, rows).with_context(|| format!("cannot write {}", p.display()))?;
    let mut md = String::from(
        "| region | meshes | mean (mm) | p50 (mm) | p95 (mm) | worst mesh mean (mm) |\n|---|---|---|---|---|---|\n",
    );
    let mut json = serde_json::Map::new();
    for (r, v) in &per_region {
        let n = v.len() as f64;
        let mean = v.iter().map(|s| s.mean_mm).sum::<f64>() / n;
        let p50 = v.iter().map(|s| s.p50_mm).sum::<f64>() / n;
        let p95 = v.iter().map(|s| s.p95_mm).sum::<f64>() / n;
        let worst = v.iter().map(|s| s.mean_mm).fold(0.0, f64::max);
        md.push_str(&format!("| {r} | {} | {mean:.2} | {p50:.2} | {p95:.2} | {worst:.2} |\n", v.len()));
        json.insert((*r).into(), serde_json::json!({"meshes": v.len(), "mean_mm": mean, "p50_mm": p50, "p95_mm": p95, "worst_mean_mm": worst}));
    }
    let p = a.out.join("hull_scores.md");
    std::fs::write(
        &p,
        format!("Hull against the digital actor's true mesh, C2C HF (k = 12), per keyframe, averaged\n\n{md}"),
    )
    .with_context(|| format!("cannot write {}", p.display()))?;
    println!("hull C2C against the truth (mean over meshes of each mesh's mean / p95):\n{md}");
    Ok(serde_json::Value::Object(json))
}
