//! `gaitctl demo`: the main job on the built-in synthetic rig.
//!
//! 1. Calibrates the synthetic rig from rendered board views
//!    (`gaitctl calibrate synthetic`), so that `gaitd` undistorts every frame.
//! 2. Starts `gaitd` on the embedded synthetic configuration, puts every
//!    camera's exposure phase on the rig tick (`gaitctl sync --align-phase`,
//!    which restarts streams), then records without restarting them
//!    (`gaitctl record`), watching every camera from this separate process,
//!    with live status.
//! 3. Inspects the recording and replays it through a second `gaitd` whose
//!    source is the recording, checking that the subscriber sees every frame.
//! 4. Runs the offline stage on the recording (`gaitstage run --synthetic`:
//!    the digital actor's meshes at the keyframes) to the gait report.
//! 5. With the calibration, reconstructs the start of the recording from its
//!    pixels (`gaitstage run`, markerless: BlazePose per camera,
//!    triangulation) to a second gait report, and prints the keypoints' 3D
//!    error against the digital actor's truth.
//!
//! It writes a summary (`summary.json`) of every step.

use anyhow::{Context, Result, bail};
use clap::Args;
use gaitrig::clock::{SharedClock, SystemClock};
use gaitrig::control::{Request, client};
use gaitrig::publish::monitor::{Monitor, MonitorOptions};
use gaitrig::record::recorder::RecorderState;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The embedded synthetic rig.
const SYNTHETIC_RIG: &str = include_str!("../../../firmware-config/synthetic.toml");
/// The embedded trigger-box protocol (the synthetic rig simulates the box).
const TRIGGER_BOX: &str = include_str!("../../../firmware-config/trigger.toml");

/// Options of the demo.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Where to write the configuration, logs and summary.
    #[arg(long, default_value = "gaitrig-demo")]
    out: PathBuf,
    /// How long to capture.
    #[arg(long, default_value_t = 10)]
    seconds: u64,
    /// Where the rendered synthetic cycles are cached between runs.
    #[arg(long)]
    cache_dir: Option<PathBuf>,
    /// The gaitd binary (default: next to this gaitctl).
    #[arg(long)]
    gaitd: Option<PathBuf>,
    /// Run through the real V4L2 path, against seven cameras emulated by gait-fakecam (FUSE).
    #[arg(long)]
    fakecam: bool,
    /// Also run a flash sync (`gaitctl sync`) against a simulated trigger box
    /// while recording. Off by default: at 1920x1080 the synthetic cameras
    /// re-encode every frame while the LED is lit, which a small machine may
    /// not keep up with in real time.
    #[arg(long)]
    flash_sync: bool,
    /// Skip the calibration (no undistortion).
    #[arg(long)]
    no_calibrate: bool,
    /// Board views rendered per camera for the calibration.
    #[arg(long, default_value_t = 10)]
    calibration_views: usize,
    /// Capture only: no recording, replay or gait report.
    #[arg(long)]
    no_record: bool,
    /// Framesets of the recording the stage analyses (from the start).
    #[arg(long, default_value_t = 300)]
    stage_framesets: u64,
    /// Framesets of the recording reconstructed from the pixels (BlazePose
    /// per camera, triangulation) into a second report; 0 skips it. Needs
    /// the calibration's extrinsics, so nothing is done with
    /// `--no-calibrate`.
    #[arg(long, default_value_t = 180)]
    markerless_framesets: u64,
    /// Keep the stage's keyframe images and meshes (large) after the report.
    #[arg(long)]
    keep_meshes: bool,
}

struct DaemonGuard(Child);
impl Drop for DaemonGuard {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn gaitd_path(explicit: &Option<PathBuf>) -> Result<PathBuf> {
    if let Some(p) = explicit {
        return Ok(p.clone());
    }
    let exe = std::env::current_exe().context("cannot find this program's path")?;
    Ok(exe.with_file_name("gaitd"))
}

/// Runs the demo.
pub fn run(args: DemoArgs) -> Result<()> {
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let out = args.out.canonicalize()?;
    let socket = out.join("gaitd.sock");
    let prefix = format!("gaitrig-demo-{}", std::process::id());
    let cache = args.cache_dir.clone().unwrap_or_else(|| PathBuf::from("/var/tmp/gaitrig/synthetic-cache"));
    let mut rig: toml::Table =
        if args.fakecam { crate::fakecam::v4l2_rig(&out)? } else { toml::from_str(SYNTHETIC_RIG)? };
    if let Some(toml::Value::Table(s)) = rig.get_mut("synthetic") {
        s.insert("cache_dir".into(), toml::Value::String(cache.display().to_string()));
    }
    let flash_sync = args.flash_sync && !args.fakecam;
    if flash_sync {
        // A simulated trigger box on a pty inside gaitd, whose LED the
        // synthetic cameras see; its input toggles once a second.
        if let Some(toml::Value::Table(s)) = rig.get_mut("synthetic") {
            s.insert("simulate_trigger".into(), toml::Value::Boolean(true));
            s.insert("trigger_edge_ms".into(), toml::Value::Integer(1000));
        }
        std::fs::write(out.join("trigger.toml"), TRIGGER_BOX)?;
        let sync = rig.entry("sync").or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let toml::Value::Table(s) = sync {
            s.insert("trigger".into(), toml::Value::String("trigger.toml".into()));
        }
    }
    let config_path = out.join("rig.toml");
    std::fs::write(&config_path, toml::to_string(&rig)?)?;
    let cfg = gaitrig::config::load(&config_path)?;
    let _fakecam = if args.fakecam { Some(crate::fakecam::spawn(&config_path, &out)?) } else { None };
    let cameras: Vec<String> = cfg.cameras.iter().map(|c| c.id.clone()).collect();

    // 1. Calibration: written next to rig.toml, where gaitd looks for it.
    let calibration = gaitrig::calib::undistort::daemon::default_calibration_path(&config_path);
    let _ = std::fs::remove_file(&calibration);
    let calibrated = !args.no_calibrate && !args.fakecam;
    if calibrated {
        println!("== calibrating the synthetic rig ({} rendered board views per camera)", args.calibration_views);
        let st = Command::new(std::env::current_exe()?)
            .arg("--config")
            .arg(&config_path)
            .args(["calibrate", "synthetic", "--views", &args.calibration_views.to_string()])
            .status()
            .context("cannot run gaitctl calibrate")?;
        if !st.success() {
            bail!("calibration of the synthetic rig failed ({st})");
        }
    }

    let log_path = out.join("gaitd.log");
    println!("== capture: gaitd on the synthetic rig ({} cameras); log: {}", cameras.len(), log_path.display());
    let (mut daemon, monitor) =
        start_watched(&args.gaitd, &config_path, &prefix, &log_path, &cameras, cfg.publish.subscriber_buffer)?;
    let recording = out.join("demo.mcap");
    let _ = std::fs::remove_file(&recording);
    let record = (!args.no_record).then(|| recording.clone());
    let started = crate::simple_quiet(&socket, Request::Start { record: None })?;
    println!("{started}");
    // Free-running cameras start at random exposure phases: align them
    // before recording, then record without restarting a stream.
    std::thread::sleep(Duration::from_millis(800));
    println!("== phase alignment: gaitctl sync --align-phase");
    let aligned = Command::new(std::env::current_exe()?)
        .arg("--socket")
        .arg(&socket)
        .args(["sync", "--align-phase"])
        .status()
        .context("cannot run gaitctl sync --align-phase")?
        .success();
    if let Some(r) = &record {
        println!("{}", crate::simple_quiet(&socket, Request::Record { record: Some(r.clone()) })?);
    }
    let t0 = Instant::now();
    let mut synced = None;
    while t0.elapsed() < Duration::from_secs(args.seconds) {
        if flash_sync && synced.is_none() && t0.elapsed() > Duration::from_secs(2) {
            // Flashes while recording: the offsets go into rig.toml and the
            // running frameset assembly, the flashes into the recording.
            println!("== flash sync: gaitctl sync (simulated trigger box)");
            let st = Command::new(std::env::current_exe()?)
                .arg("--socket")
                .arg(&socket)
                .arg("--config")
                .arg(&config_path)
                .arg("sync")
                .status()
                .context("cannot run gaitctl sync")?;
            synced = Some(st.success());
        }
        std::thread::sleep(Duration::from_secs(1));
        let s = crate::fetch_status(&socket)?;
        let frames: u64 = s.cameras.iter().map(|c| c.frames).sum();
        let lost: u64 = s.cameras.iter().map(|c| c.lost + c.publish_dropped).sum();
        let fps: Vec<String> = s.cameras.iter().map(|c| format!("{:.1}", c.fps)).collect();
        println!("{:>4.0} s  frames {frames:>6}  lost {lost}  fps [{}]", t0.elapsed().as_secs_f64(), fps.join(" "));
    }
    println!("{}", crate::simple_quiet(&socket, Request::Stop)?);
    std::thread::sleep(Duration::from_millis(200));
    let reports = monitor.finish()?;
    if record.is_some() {
        wait_recorder_done(&socket)?;
    }
    let status = crate::fetch_status(&socket)?;
    let _ = client::request(&socket, &Request::Shutdown, Duration::from_secs(10));
    let _ = daemon.0.wait();

    print!("{}", status.to_text());
    let mut ok = synced.unwrap_or(true) && aligned;
    println!("\nseen by a separate subscriber process:");
    for r in &reports {
        let clean =
            r.sequence_gaps == 0 && r.bad_headers == 0 && r.bad_payloads == 0 && r.non_increasing_timestamps == 0;
        ok &= clean && r.frames > 0;
        println!(
            "  {:<8} {:>6} frames, seq {}..{}, gaps {}, bad headers {}, bad payloads {}, non-increasing timestamps {}",
            r.camera,
            r.frames,
            r.first_sequence.unwrap_or(0),
            r.last_sequence.unwrap_or(0),
            r.sequence_gaps,
            r.bad_headers,
            r.bad_payloads,
            r.non_increasing_timestamps
        );
    }
    let published: Vec<u64> = status.cameras.iter().map(|c| c.frames).collect();

    let mut replay = serde_json::Value::Null;
    let mut stage = serde_json::Value::Null;
    let mut markerless = serde_json::Value::Null;
    if record.is_some() {
        // 3. The recording: inspect it, then replay it through gaitd.
        println!("\n== the recording");
        let i = gaitrig::record::inspect::inspect(&recording)?;
        print!("{}", i.to_text());
        let in_file: Vec<u64> = i.cameras.iter().map(|c| c.frames).collect();
        if in_file != published {
            ok = false;
            println!("MISMATCH: published {published:?} frames per camera, the recording holds {in_file:?}");
        }
        println!("\n== replay: gaitd with the recording as its source");
        let (rr, clean) = replay_through_gaitd(&args, &out, &rig, &recording, &in_file)?;
        ok &= clean;
        replay = rr;

        // 4. The offline stage on the recording, to the gait report.
        println!("\n== gaitstage run on the recording (first {} framesets)", args.stage_framesets);
        let stage_dir = out.join("stage");
        let gaitstage = gaitd_path(&args.gaitd)?.with_file_name("gaitstage");
        let st = Command::new(&gaitstage)
            .args(["run", "--synthetic", "--recording"])
            .arg(&recording)
            .arg("--out")
            .arg(&stage_dir)
            .args(["--framesets", &args.stage_framesets.to_string()])
            .status()
            .with_context(|| format!("cannot run {}", gaitstage.display()))?;
        ok &= st.success();
        if !args.keep_meshes {
            for d in ["keyframes", "staged/meshes"] {
                let _ = std::fs::remove_dir_all(stage_dir.join(d));
            }
        }
        println!("gait report: {}", stage_dir.join("report").display());
        stage = serde_json::json!({ "ok": st.success(), "report": stage_dir.join("report") });

        // 5. The same recording from its pixels: 2D pose per camera, triangulated
        // with the calibration gaitd recorded.
        if calibrated && args.markerless_framesets > 0 {
            println!("\n== gaitstage run from the pixels (markerless, first {} framesets)", args.markerless_framesets);
            let dir = out.join("markerless");
            let st = Command::new(&gaitstage)
                .args(["run", "--recording"])
                .arg(&recording)
                .arg("--out")
                .arg(&dir)
                .args(["--framesets", &args.markerless_framesets.to_string()])
                .status()
                .with_context(|| format!("cannot run {}", gaitstage.display()))?;
            ok &= st.success();
            println!("gait report from the pixels: {}", dir.join("report").display());
            let errors = if st.success() {
                match markerless_errors(&config_path, &recording, &dir.join("keypoints.csv")) {
                    Ok(table) => {
                        println!("\nmarkerless keypoints against the digital actor's truth (3D error, mm):");
                        println!("  {:<8} {:>7} {:>7} {:>7}", "keypoint", "median", "p95", "frames");
                        for r in &table {
                            println!("  {:<8} {:>7.1} {:>7.1} {:>7}", r.keypoint, r.median_mm, r.p95_mm, r.frames);
                        }
                        serde_json::to_value(&table)?
                    }
                    Err(e) => {
                        ok = false;
                        println!("cannot compare the markerless keypoints with the truth: {e:#}");
                        serde_json::Value::Null
                    }
                }
            } else {
                serde_json::Value::Null
            };
            markerless = serde_json::json!({ "ok": st.success(), "report": dir.join("report"), "error_mm": errors });
        }
    }

    let summary = serde_json::json!({
        "what": "gaitctl demo on the synthetic rig (rendered digital actor, simulated cameras)",
        "seconds": args.seconds,
        "calibrated": calibrated,
        "flash_sync_ok": synced,
        "phase_aligned": aligned,
        "daemon_status": status,
        "subscriber": reports,
        "recording": record,
        "replay": replay,
        "stage": stage,
        "markerless": markerless,
        "clean": ok,
    });
    let summary_path = out.join("summary.json");
    std::fs::write(&summary_path, serde_json::to_string_pretty(&summary)?)?;
    println!("\nsummary: {}", summary_path.display());
    if !ok {
        bail!(
            "a step of the demo was not clean (gaps, bad frames, a mismatch or a failed step); see {}",
            summary_path.display()
        );
    }
    Ok(())
}

fn spawn_gaitd(
    explicit: &Option<PathBuf>,
    config: &Path,
    socket: &Path,
    prefix: &str,
    log_path: &Path,
) -> Result<DaemonGuard> {
    let log = std::fs::File::create(log_path)?;
    let child = Command::new(gaitd_path(explicit)?)
        .arg("--config")
        .arg(config)
        .arg("--socket")
        .arg(socket)
        .arg("--service-prefix")
        .arg(prefix)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .context("cannot start gaitd")?;
    let mut daemon = DaemonGuard(child);
    wait_ready(socket, &mut daemon, log_path)?;
    Ok(daemon)
}

/// Starts gaitd on `config` (its socket next to the log) and a monitor of
/// every camera in this process.
fn start_watched(
    gaitd: &Option<PathBuf>,
    config: &Path,
    prefix: &str,
    log_path: &Path,
    cameras: &[String],
    buffer: usize,
) -> Result<(DaemonGuard, Monitor)> {
    let socket = log_path.with_file_name("gaitd.sock");
    let daemon = spawn_gaitd(gaitd, config, &socket, prefix, log_path)?;
    let clock: SharedClock = Arc::new(SystemClock);
    let monitor = Monitor::start(prefix, cameras, MonitorOptions { buffer, ..Default::default() }, clock)?;
    Ok((daemon, monitor))
}

/// Waits until the recorder has closed its file.
fn wait_recorder_done(socket: &Path) -> Result<()> {
    let t0 = Instant::now();
    loop {
        let s = crate::fetch_status(socket)?;
        match s.recorder() {
            Some(r) if r.state == RecorderState::Finished => return Ok(()),
            None => return Ok(()),
            Some(r) if r.state == RecorderState::Failed => bail!("the recorder failed: {}", r.to_text()),
            _ if t0.elapsed() > Duration::from_secs(60) => bail!("the recorder did not finish within 60 s"),
            _ => std::thread::sleep(Duration::from_millis(100)),
        }
    }
}

/// Replays `recording` through a second gaitd (source `replay`) and checks
/// that a subscriber sees every recorded frame, in order, without gaps.
fn replay_through_gaitd(
    args: &DemoArgs,
    out: &Path,
    rig: &toml::Table,
    recording: &Path,
    in_file: &[u64],
) -> Result<(serde_json::Value, bool)> {
    let mut t = rig.clone();
    if let Some(toml::Value::Table(r)) = t.get_mut("rig") {
        r.insert("source".into(), "replay".into());
    }
    let mut replay = toml::Table::new();
    replay.insert("file".into(), toml::Value::String(recording.display().to_string()));
    t.insert("replay".into(), toml::Value::Table(replay));
    if let Some(toml::Value::Array(cams)) = t.get_mut("camera") {
        for c in cams.iter_mut() {
            if let toml::Value::Table(c) = c
                && let Some(id) = c.get("id").cloned()
            {
                c.insert("selector".into(), id);
            }
        }
    }
    let dir = out.join("replay");
    std::fs::create_dir_all(&dir)?;
    let config = dir.join("rig.toml");
    std::fs::write(&config, toml::to_string(&t)?)?;
    let cfg = gaitrig::config::load(&config)?;
    let cameras: Vec<String> = cfg.cameras.iter().map(|c| c.id.clone()).collect();
    let socket = dir.join("gaitd.sock");
    let prefix = format!("gaitrig-demo-replay-{}", std::process::id());
    let (mut daemon, monitor) =
        start_watched(&args.gaitd, &config, &prefix, &dir.join("gaitd.log"), &cameras, cfg.publish.subscriber_buffer)?;
    crate::simple_quiet(&socket, Request::Start { record: None })?;
    let t0 = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(500));
        let s = crate::fetch_status(&socket)?;
        let frames: u64 = s.cameras.iter().map(|c| c.frames).sum();
        println!("{:>4.0} s  replayed {frames:>6} frames", t0.elapsed().as_secs_f64());
        if s.cameras.iter().all(|c| c.state == gaitrig::daemon::stats::CameraState::Ended) {
            break;
        }
        if t0.elapsed() > Duration::from_secs(args.seconds * 3 + 30) {
            bail!("the replay did not end");
        }
    }
    std::thread::sleep(Duration::from_millis(200));
    let reports = monitor.finish()?;
    let _ = crate::simple_quiet(&socket, Request::Stop);
    let _ = client::request(&socket, &Request::Shutdown, Duration::from_secs(10));
    let _ = daemon.0.wait();
    let mut clean = true;
    for (r, &n) in reports.iter().zip(in_file) {
        let ok = r.frames == n && r.sequence_gaps == 0 && r.bad_payloads == 0 && r.non_increasing_timestamps == 0;
        clean &= ok;
        println!(
            "  {:<8} {:>6} of {n} recorded frames, gaps {}, bad payloads {}, non-increasing timestamps {}{}",
            r.camera,
            r.frames,
            r.sequence_gaps,
            r.bad_payloads,
            r.non_increasing_timestamps,
            if ok { "" } else { "  <- NOT CLEAN" }
        );
    }
    Ok((serde_json::json!({ "subscriber": reports, "clean": clean }), clean))
}

fn wait_ready(socket: &Path, daemon: &mut DaemonGuard, log: &Path) -> Result<()> {
    let t0 = Instant::now();
    let mut said = false;
    loop {
        if let Some(status) = daemon.0.try_wait()? {
            let tail = std::fs::read_to_string(log).unwrap_or_default();
            let tail: Vec<&str> = tail.lines().rev().take(5).collect();
            bail!(
                "gaitd exited ({status}) before it was ready:\n{}",
                tail.into_iter().rev().collect::<Vec<_>>().join("\n")
            );
        }
        if socket.exists()
            && let Ok(s) = crate::fetch_status(socket)
            && !s.cameras.is_empty()
        {
            return Ok(());
        }
        if !said && t0.elapsed() > Duration::from_secs(3) {
            println!("rendering one gait cycle per camera (first run only; cached afterwards)...");
            said = true;
        }
        if t0.elapsed() > Duration::from_secs(1800) {
            bail!("gaitd did not become ready within 30 minutes; see {}", log.display());
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// One keypoint's 3D error against the actor's truth.
#[derive(serde::Serialize)]
struct KeypointError {
    keypoint: &'static str,
    median_mm: f64,
    p95_mm: f64,
    frames: usize,
}

/// The markerless keypoints (`keypoints.csv`, frame = frameset index of the
/// recording) against the digital actor's truth at each frameset's tick.
fn markerless_errors(config: &Path, recording: &Path, keypoints: &Path) -> Result<Vec<KeypointError>> {
    use gaitrig::body::Keypoint;
    let rig = gaitrig::config::load(config)?;
    let cam = rig.cameras.first().context("the rig has no camera")?;
    let (params, frames_per_cycle) = gaitrig::source::synthetic::actor_for(&rig, cam.mode.fps);
    let actor = gaitrig::sim::actor::Actor::new(params)?;
    let rec = gaitrig::record::reader::Recording::open(recording)?;
    let mut ticks = Vec::new();
    gaitrig::stage::input::from_recording(&rec, &mut |(tick, _)| {
        ticks.push(tick);
        Ok(())
    })?;
    let mut errors: Vec<Vec<f64>> = vec![Vec::new(); Keypoint::ALL.len()];
    let file = std::fs::File::open(keypoints).with_context(|| format!("cannot read {}", keypoints.display()))?;
    let rows = gaitrig::csvfile::read_keypoint_rows(file).with_context(|| keypoints.display().to_string())?;
    for r in &rows.rows {
        let (Some([x, y, z]), Some(&tick)) = (r.xyz, ticks.get(r.frame as usize)) else { continue };
        let t = gaitrig::source::synthetic::actor_time(
            gaitrig::clock::MonoNs(tick),
            cam.mode.period_ns(),
            frames_per_cycle,
            actor.cycle_s(),
        );
        errors[r.keypoint.index()]
            .push((nalgebra::Point3::new(x, y, z) - actor.keypoints_at(t)[r.keypoint]).norm() * 1e3);
    }
    Ok(Keypoint::ALL
        .iter()
        .map(|k| {
            let e = &mut errors[k.index()];
            e.sort_by(f64::total_cmp);
            let q = |x: f64| if e.is_empty() { f64::NAN } else { e[((e.len() - 1) as f64 * x).round() as usize] };
            KeypointError { keypoint: k.name(), median_mm: q(0.5), p95_mm: q(0.95), frames: e.len() }
        })
        .collect())
}
