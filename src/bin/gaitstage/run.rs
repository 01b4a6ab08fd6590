//! `gaitstage run`: the stage as a process. Framesets from a recording or the
//! running rig, keyframe images for the ARA, the ARA per keyframe (retried
//! once, with a timeout), then the gait analysis. See [`gaitrig::stage`].

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use gaitrig::clock::{SharedClock, SystemClock};
use gaitrig::gait::ara::{self, AraConfig};
use gaitrig::gait::input::{Axis, Units};
use gaitrig::stage::sweep;
use gaitrig::stage::{KeyframeWriter, Selection, input};
use indicatif::{ProgressBar, ProgressStyle};

/// Arguments of `gaitstage run`.
#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("from").required(true).args(["recording", "live", "videos", "pose_json"])))]
pub struct RunArgs {
    /// Take the framesets from this recording (`gaitctl start --record`).
    #[arg(long)]
    pub(crate) recording: Option<PathBuf>,
    /// Take the framesets from the running rig (iceoryx2).
    #[arg(long)]
    pub(crate) live: bool,
    /// Footage gaitd did not record: one video per camera (comma-separated;
    /// H.264, MJPEG, anything ffmpeg decodes; frame-aligned), with --calibration.
    #[arg(long, value_delimiter = ',', num_args = 1..)]
    videos: Vec<PathBuf>,
    /// 2D keypoints made elsewhere (OpenPose, RTMPose, MMPose, Pose2Sim): a
    /// directory with one OpenPose-JSON directory per camera (`<id>/` or
    /// `<id>_json/`), with --calibration.
    #[arg(long)]
    pose_json: Option<PathBuf>,
    /// The skeleton of --pose-json: BODY_25, HALPE_26, COCO_17 or BLAZEPOSE.
    #[arg(long, default_value = "BODY_25")]
    skeleton: gaitrig::pose::skeleton::Skeleton,
    /// Use the built-in SYNTHETIC adapter (the digital actor's mesh at each
    /// keyframe time; the images are not looked at) instead of the markerless
    /// reconstruction.
    #[arg(long, conflicts_with_all = ["videos", "pose_json"])]
    synthetic: bool,
    /// Markerless: the calibration's up axis (x, y, z, -x, ...), for a world frame that is not ours.
    #[arg(long, default_value = "z")]
    up: Axis,
    /// Markerless: the calibration's walking direction; default: the pelvis's travel overground, else x.
    #[arg(long)]
    forward: Option<Axis>,
    /// Markerless: the calibration's length units (m or mm); default m.
    #[arg(long)]
    units: Option<Units>,
    /// Markerless: reprojection error (px, for a 1920-wide image) above which a camera is voted out.
    #[arg(long, default_value_t = 20.0)]
    reproj_threshold: f64,
    /// Markerless: cameras that must agree on a keypoint.
    #[arg(long, default_value_t = 2)]
    min_cameras: usize,
    /// Markerless: low-pass cut-off (Hz) of the zero-lag Butterworth filter; 0: no filtering.
    #[arg(long, default_value_t = 6.0)]
    cutoff_hz: f64,
    /// Markerless: order of the zero-lag filter (even; 4 = a 2nd-order Butterworth forward and back).
    #[arg(long, default_value_t = 4)]
    filter_order: usize,
    /// Markerless: longest gap (frames) filled by interpolation.
    #[arg(long, default_value_t = 10)]
    max_gap: usize,
    /// --pose-json: the frame rate of the keypoint files; the detector's frame rate otherwise.
    #[arg(long, default_value_t = 60.0)]
    fps: f64,
    /// Markerless: BlazePose worker processes (0: one per core).
    #[arg(long, default_value_t = 0)]
    pose_workers: usize,
    /// Output directory: keyframe images, ARA results, the gait report in `report/`.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// The stage configuration: a TOML file with an `[ara]` table (the ARA adapter; see `gaitrig::gait::ara`) and an optional `[executor]` table; without it: the markerless reconstruction (or, with --synthetic, the built-in SYNTHETIC adapter) on this machine.
    #[arg(long)]
    pub(crate) ara_config: Option<PathBuf>,
    /// The selection framework's output (`gaitstage select --json`): its keyframe-to-camera assignment picks each keyframe's camera.
    #[arg(long)]
    pub(crate) selection: Option<PathBuf>,
    /// Gait cycle duration (s) that the assignment's keyframes span; default: the synthetic rig's.
    #[arg(long)]
    pub(crate) cycle_s: Option<f64>,
    /// The calibration (our calibration.toml or Pose2Sim's Calib.toml):
    /// markerless, the cameras' lenses and poses (default: the one the
    /// recording carries); with an ARA, the images are undistorted with it.
    #[arg(long)]
    pub(crate) calibration: Option<PathBuf>,
    /// Use every N-th frameset as a keyframe.
    #[arg(long, default_value_t = 1)]
    pub(crate) stride: u64,
    /// Live: the rig configuration (cameras, service prefix).
    #[arg(long, default_value = "/etc/gaitrig/rig.toml")]
    pub(crate) config: PathBuf,
    /// Live: the iceoryx2 service prefix (default: the configuration's).
    #[arg(long)]
    pub(crate) service_prefix: Option<String>,
    /// Use only the first N framesets (live: stop after N; default 600 live, all of a recording).
    #[arg(long)]
    pub(crate) framesets: Option<u64>,
    /// Live: stop when no frameset came for this long (s).
    #[arg(long, default_value_t = 5.0)]
    pub(crate) idle_s: f64,
    /// Treadmill belt speed (m/s); default: the rig configuration's.
    #[arg(long)]
    pub(crate) belt_speed: Option<f64>,
    /// Where the meshes come from: the ARA per keyframe, or the visual hull of each keyframe's frameset.
    #[arg(long, value_enum, default_value_t = MeshSource::Ara)]
    pub(crate) meshes: MeshSource,
    /// Hull: the background frames (`gaitctl background --out DIR`).
    #[arg(long)]
    pub(crate) background: Option<PathBuf>,
    /// Hull: voxel size (mm).
    #[arg(long, default_value_t = 5.0)]
    pub(crate) voxel_mm: f64,
    /// Hull: cameras that may see a hull point outside their silhouette (a bad mask).
    #[arg(long, default_value_t = 1)]
    pub(crate) tolerance: usize,
    /// Hull on the synthetic rig: score every N-th hull against the digital actor (0: none).
    #[arg(long, default_value_t = 1)]
    pub(crate) score_every: u64,
    /// Anterior pelvic tilt (deg) for hip flexion; default: the digital actor's with the synthetic adapter, else 0.
    #[arg(long)]
    pub(crate) pelvic_tilt: Option<f64>,
    /// Where the reconstruction jobs run (default: this machine).
    #[command(flatten)]
    pub(crate) executor: crate::executor::ExecutorArgs,
}

/// Where `gaitstage run` gets its meshes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MeshSource {
    /// The avatar-reconstruction algorithm (`--ara-config`; default: the built-in synthetic adapter).
    Ara,
    /// The multi-view visual hull of each keyframe's frameset (`--background`).
    Hull,
}

pub(crate) fn spinner(what: &'static str) -> ProgressBar {
    let bar = ProgressBar::new_spinner();
    if let Ok(style) = ProgressStyle::with_template("{spinner} {msg} {pos} framesets {elapsed}") {
        bar.set_style(style);
    }
    bar.set_message(what);
    bar
}

/// The calibration for the markerless path: `--calibration`, else the
/// recording's, else (live) the one next to the rig configuration.
pub(crate) fn markerless_calibration(
    a: &RunArgs,
    recording: Option<&gaitrig::record::reader::Recording>,
) -> Result<Option<gaitrig::calib::store::Calibration>> {
    if let Some(p) = &a.calibration {
        return Ok(Some(gaitrig::markerless::rig::load_calibration(p)?));
    }
    if let Some(rec) = recording {
        return Ok(input::recorded_calibration(rec)?);
    }
    if a.live {
        let p = gaitrig::calib::undistort::daemon::default_calibration_path(&a.config);
        if p.exists() {
            return Ok(Some(gaitrig::markerless::rig::load_calibration(&p)?));
        }
    }
    Ok(None)
}

pub(crate) fn with_extrinsics(cal: &gaitrig::calib::store::Calibration) -> usize {
    cal.cameras.iter().filter(|c| c.extrinsics.is_some()).count()
}

/// Runs the stage.
pub fn run(a: RunArgs) -> Result<()> {
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    if a.meshes == MeshSource::Hull {
        return crate::hull::run(a);
    }
    if !a.videos.is_empty() || a.pose_json.is_some() {
        let Some(p) = &a.calibration else {
            bail!("--videos and --pose-json need --calibration (calibration.toml or Pose2Sim Calib.toml)")
        };
        let cal = gaitrig::markerless::rig::load_calibration(p)?;
        return markerless_run(&a, &cal, None, &a.out);
    }
    if a.ara_config.is_none() && !a.synthetic {
        let recording = a.recording.as_deref().map(gaitrig::record::reader::Recording::open).transpose()?;
        let cal = markerless_calibration(&a, recording.as_ref())?;
        match cal {
            Some(cal) if with_extrinsics(&cal) >= 2 => return markerless_run(&a, &cal, recording.as_ref(), &a.out),
            cal => {
                let what = match &cal {
                    None => "there is no calibration (none recorded, no --calibration)".to_string(),
                    Some(c) => format!(
                        "only {} camera(s) of the calibration have extrinsics (calibrate them: gaitctl calibrate extrinsics)",
                        with_extrinsics(c)
                    ),
                };
                bail!(
                    "cannot reconstruct markerlessly: {what}; give a calibration with extrinsics (--calibration), or choose the built-in SYNTHETIC adapter (--synthetic) or an ARA (--ara-config)"
                );
            }
        }
    }
    let config_text = match &a.ara_config {
        Some(p) => Some(std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?),
        None => None,
    };
    let executor = a.executor.resolve(config_text.as_deref().zip(a.ara_config.as_deref()))?;
    // The jobs' directory: the output directory, or one on the cluster's shared filesystem.
    let work = std::path::absolute(gaitrig::stage::sweep::work_dir(&executor, &a.out)?)?;
    let keyframe_dir = work.join("keyframes");
    // The rig: recorded in the file, or the live configuration.
    let recording = a.recording.as_deref().map(gaitrig::record::reader::Recording::open).transpose()?;
    let rig = match &recording {
        Some(rec) => input::recorded_rig(rec)?.map(|(_, cfg)| cfg),
        None => Some(gaitrig::config::load(&a.config)?),
    };
    let fps = rig.as_ref().and_then(|r| r.cameras.first()).map_or(60, |c| c.mode.fps);
    let actor_params = rig.as_ref().map(|r| gaitrig::source::synthetic::actor_for(r, fps).0);
    let cycle_s = match (a.cycle_s, &actor_params) {
        (Some(c), _) => Some(c),
        (None, Some(p)) => Some(120.0 / p.cadence_steps_per_min),
        (None, None) => None,
    };
    let selection = match &a.selection {
        Some(p) => {
            let Some(cycle) = cycle_s else { bail!("--selection needs --cycle-s: the recording carries no rig") };
            Some(Selection::read(p, cycle)?)
        }
        None => None,
    };
    let live_n = a.framesets.unwrap_or(600);
    let undistort = match &a.calibration {
        Some(p) => Some(gaitrig::stage::undistort::ImageUndistorter::new(&gaitrig::calib::store::load(p)?)?),
        None => None,
    };
    let mut writer = KeyframeWriter::new(&keyframe_dir, a.stride, selection)
        .limit(if a.live { Some(live_n) } else { a.framesets })
        .undistort(undistort);

    let bar = spinner("framesets");
    let mut on = |(tick, images): input::FramesetImages<'_>| {
        bar.inc(1);
        writer.frameset(tick, images)
    };
    let input_summary = match &recording {
        Some(rec) => serde_json::to_value(input::from_recording(rec, &mut on)?)?,
        None => {
            let Some(cfg) = &rig else { bail!("no rig configuration") };
            let prefix = a.service_prefix.clone().unwrap_or_else(|| cfg.publish.service_prefix.clone());
            let cameras: Vec<String> = cfg.cameras.iter().map(|c| c.id.clone()).collect();
            let clock: SharedClock = Arc::new(SystemClock);
            let idle = Duration::from_secs_f64(a.idle_s.max(0.1));
            let got = input::live(&prefix, &cameras, cfg.publish.subscriber_buffer, live_n, idle, &clock, &mut on)
                .with_context(|| format!("live framesets on {prefix}/frameset (is gaitd running and started?)"))?;
            serde_json::to_value(got)?
        }
    };
    bar.finish_and_clear();
    let raw_cameras = writer.raw_cameras();
    if !raw_cameras.is_empty() {
        eprintln!(
            "warning: no calibration for this image size of {}: their images went to the ARA raw",
            raw_cameras.join(", ")
        );
    }
    let (jobs, kf) = writer.finish();
    println!(
        "framesets: {}; keyframes: {}; empty framesets: {}; missing images: {}",
        kf.framesets, kf.keyframes, kf.empty, kf.missing_images
    );
    if jobs.is_empty() {
        bail!("no keyframes to reconstruct (no framesets with a camera present)");
    }

    // The ARA.
    let ara_cfg = match (&config_text, &a.ara_config) {
        (Some(text), Some(p)) => AraConfig::from_toml(text, p)?,
        _ => AraConfig::default(),
    };
    let synthetic = ara_cfg.kind == ara::AraKind::Synthetic;
    let njobs = jobs.len();
    let manifest = sweep::Manifest { format_version: sweep::MANIFEST_VERSION, ara: ara_cfg, actor: actor_params, jobs };
    let sweep = sweep::AraSweep::create(&work, manifest)?;
    if synthetic {
        println!(
            "ARA: the built-in SYNTHETIC adapter, as asked (the digital actor's mesh at each keyframe time; the images are not looked at)"
        );
    } else {
        println!("ARA: {} per keyframe", sweep.adapter_name());
    }
    println!("executor: {} (jobs in {})", executor.name(), work.display());
    let exe = std::env::current_exe().context("cannot find gaitstage's own path for the array tasks")?;
    let task = gaitrig_exec::TaskCommand(vec![
        exe.display().to_string(),
        "task".into(),
        "--sweep".into(),
        sweep.dir().root().display().to_string(),
    ]);
    let cancel = crate::executor::cancel_on_signals()?;
    let progress = gaitrig_exec::Progress::bar("ARA keyframes");
    let exec_report = gaitrig_exec::execute(&executor, &sweep, sweep.dir(), &task, &progress, &cancel)?;
    let exec_path = a.out.join("executor.json");
    std::fs::write(&exec_path, serde_json::to_string_pretty(&exec_report)?)
        .with_context(|| format!("cannot write {}", exec_path.display()))?;
    let messages: Vec<(usize, String)> = exec_report
        .failed
        .iter()
        .map(|f| {
            let slurm = f.slurm_job_id.map_or(String::new(), |id| {
                format!("Slurm job {id}, {}, exit {}: ", f.state, f.exit_code.as_deref().unwrap_or("?"))
            });
            (f.job, format!("{slurm}{}", f.message))
        })
        .collect();
    let (ok, failed) = sweep.collect(&messages);
    for f in &failed {
        eprintln!("warning: keyframe {} not reconstructed (after one retry): {}", f.job.frame, f.error);
    }
    println!("reconstructed {} of {njobs} keyframes ({} failed)", ok.len(), failed.len());
    if ok.is_empty() {
        bail!(
            "every ARA job failed; the first error: {}",
            failed.first().map(|f| f.error.to_string()).unwrap_or_default()
        );
    }
    let (meshes, keypoints) = ara::stage(&ok, &a.out.join("staged"))?;

    // The gait analysis, as `gaitstage gait` does it.
    let report_dir = a.out.join("report");
    let belt_speed = a.belt_speed.or(rig.as_ref().map(|r| r.rig.belt_speed_m_s));
    let pelvic_tilt = a.pelvic_tilt.unwrap_or(if synthetic { gaitrig::sim::actor::PELVIS_TILT_DEG } else { 0.0 });
    let summary = serde_json::json!({
        "input": input_summary,
        "keyframes": kf,
        "undistorted": a.calibration.is_some(),
        "raw_cameras": raw_cameras,
        "executor": exec_report.executor,
        "ara": { "adapter": sweep.adapter_name(), "synthetic": synthetic, "ok": ok.len(),
                 "failed": failed.iter().map(|f| serde_json::json!({"frame": f.job.frame, "error": f.error.to_string()})).collect::<Vec<_>>() },
        "report": report_dir,
    });
    let summary_path = a.out.join("run.json");
    std::fs::write(&summary_path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("cannot write {}", summary_path.display()))?;
    crate::gait::run(crate::gait::GaitArgs {
        meshes: Some(meshes),
        keypoints,
        out: report_dir,
        belt_speed,
        up: gaitrig::gait::input::Axis::Z,
        forward: None,
        units: None,
        fps: None,
        normative: gaitrig::gait::normative::NormativeSource::Builtin(gaitrig::gait::normative::Band::Free),
        pelvic_tilt,
        contact_height: 0.005,
    })?;
    // The trial in 3D: report/trial.glb, report/index.html, analysis.mcap.
    crate::viz::export(&a.out, recording.as_ref(), rig.as_ref(), a.calibration.as_deref()).map(|_| ())
}

pub(crate) fn markerless_run(
    a: &RunArgs,
    cal: &gaitrig::calib::store::Calibration,
    recording: Option<&gaitrig::record::reader::Recording>,
    out: &std::path::Path,
) -> Result<()> {
    let rig = match recording {
        Some(rec) => input::recorded_rig(rec)?.map(|(_, cfg)| cfg),
        None if a.live => Some(gaitrig::config::load(&a.config)?),
        None => None,
    };
    let mut options =
        crate::markerless::options(a.reproj_threshold, a.min_cameras, a.cutoff_hz, a.filter_order, a.max_gap);
    if a.pose_json.is_some() {
        options.fps = Some(a.fps);
    }
    let settings = crate::markerless::Settings {
        out: out.to_path_buf(),
        options,
        hips: gaitrig::markerless::HipModel::Landmarks,
        up: a.up,
        forward: a.forward,
        units: a.units,
        belt_speed: a.belt_speed.or(rig.as_ref().map(|r| r.rig.belt_speed_m_s)),
        pelvic_tilt: a.pelvic_tilt.unwrap_or(0.0),
        framesets: if a.live { Some(a.framesets.unwrap_or(600)) } else { a.framesets },
    };
    println!("reconstruction: markerless (2D keypoints per camera, triangulated)");
    let source = if let Some(dir) = &a.pose_json {
        crate::markerless::Source::PoseJson(dir, a.skeleton)
    } else if !a.videos.is_empty() {
        crate::markerless::Source::Videos(&a.videos)
    } else if let Some(rec) = recording {
        crate::markerless::Source::Recording(rec)
    } else {
        let Some(cfg) = &rig else { bail!("no rig configuration") };
        crate::markerless::Source::Live {
            prefix: a.service_prefix.clone().unwrap_or_else(|| cfg.publish.service_prefix.clone()),
            cameras: cfg.cameras.iter().map(|c| c.id.clone()).collect(),
            buffer: cfg.publish.subscriber_buffer,
            framesets: a.framesets.unwrap_or(600),
            idle: Duration::from_secs_f64(a.idle_s.max(0.1)),
        }
    };
    let mut detector =
        if a.pose_json.is_some() { None } else { Some(crate::detector::blazepose(a.pose_workers, a.fps)?) };
    crate::markerless::run(
        source,
        cal,
        detector.as_deref_mut().map(|d| d as &mut dyn gaitrig::stage::markerless::Detector2d),
        &settings,
    )?;
    Ok(())
}
