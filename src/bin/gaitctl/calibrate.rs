//! `gaitctl calibrate intrinsics|extrinsics`: camera calibration with OpenCV.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use gaitrig::calib::board::BoardSpec;
use gaitrig::calib::board_render::GrayImage;
use gaitrig::calib::detect::{Detector, sharpness};
use gaitrig::calib::extrinsics::{self, ExtrinsicCamera};
use gaitrig::calib::intrinsics::{self, IntrinsicOptions, Verdict, View, ViewSelector, view_geometry};
use gaitrig::calib::model::CameraPose;
use gaitrig::calib::store::{self, CameraCalibration, Extrinsics};
use gaitrig::clock::{Clock, SystemClock};
use gaitrig::config::{self, RigConfig};
use nalgebra::Vector2;

/// Calibrate cameras: intrinsics per camera, then the rig's extrinsics.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    #[command(subcommand)]
    what: What,
}

#[derive(Debug, Subcommand)]
enum What {
    /// Intrinsics (K and distortion) of one camera from views of a board.
    Intrinsics(IntrinsicArgs),
    /// Camera poses in the floor frame from a board lying on the floor.
    Extrinsics(ExtrinsicArgs),
    /// Intrinsics of every camera of the synthetic rig (--config), from board
    /// views rendered through its simulated lenses.
    Synthetic(SyntheticArgs),
}

#[derive(Debug, Args)]
struct SyntheticArgs {
    /// Rendered views per camera.
    #[arg(long, default_value_t = 16)]
    views: usize,
    #[command(flatten)]
    output: Output,
}

#[derive(Debug, Args)]
#[group(required = true, multiple = false)]
struct Source {
    /// Take views from the running daemon's MJPEG stream.
    #[arg(long)]
    live: bool,
    /// Images (PNG/JPEG) in a directory.
    #[arg(long)]
    images: Option<PathBuf>,
    /// A gaitd recording (MCAP): intrinsics look at every 10th frame of the
    /// camera, in capture order, as `--live` does.
    #[arg(long)]
    recording: Option<PathBuf>,
}

/// Where extrinsic placements come from (a recording has no marked
/// placements, so it is not offered here).
#[derive(Debug, Args)]
#[group(required = true, multiple = false)]
struct ExtrinsicSource {
    /// Take each placement from the running daemon's MJPEG streams when Enter is pressed.
    #[arg(long)]
    live: bool,
    /// Images (PNG/JPEG) in a directory: one subdirectory per camera id, the
    /// same file name for the same board placement (sorted; the first
    /// placement defines the world frame).
    #[arg(long)]
    images: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct Output {
    /// The calibration file to update (default: calibration.toml next to --config).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also export to OpenCV FileStorage YAML.
    #[arg(long)]
    export_opencv: Option<PathBuf>,
    /// Also export to a Pose2Sim-style Calib.toml.
    #[arg(long)]
    export_pose2sim: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct IntrinsicArgs {
    /// Camera id (as in the rig configuration).
    #[arg(long)]
    camera: String,
    #[command(flatten)]
    source: Source,
    /// Board: chessboard:COLSxROWS:SQUARE_M or charuco:SXxSY:SQUARE_M:MARKER_M:DICT.
    #[arg(long)]
    board: String,
    #[command(flatten)]
    output: Output,
    /// Estimate k3 as well (default k3 = 0).
    #[arg(long)]
    k3: bool,
    /// Live: stop after keeping this many views.
    #[arg(long, default_value_t = 25)]
    views: usize,
    /// Live: give up after this many seconds.
    #[arg(long, default_value_t = 300)]
    timeout_s: u64,
}

#[derive(Debug, Args)]
struct ExtrinsicArgs {
    #[command(flatten)]
    source: ExtrinsicSource,
    /// Board (a ChArUco board for several placements).
    #[arg(long)]
    board: String,
    /// World position (x,y in m) of the board's corner-grid centre in placement 0.
    #[arg(long, value_parser = parse_xy, default_value = "0,0")]
    origin: Vector2<f64>,
    #[command(flatten)]
    output: Output,
}

fn parse_xy(s: &str) -> Result<Vector2<f64>, String> {
    let (a, b) = s.split_once(',').ok_or("expected X,Y in metres")?;
    let x: f64 = a.trim().parse().map_err(|_| format!("{a:?} is not a number"))?;
    let y: f64 = b.trim().parse().map_err(|_| format!("{b:?} is not a number"))?;
    Ok(Vector2::new(x, y))
}

/// Runs `gaitctl calibrate`.
pub fn run(args: CalibrateArgs, config_path: &Path) -> Result<()> {
    let rig = config::load(config_path).ok();
    match args.what {
        What::Intrinsics(a) => intrinsic(a, rig.as_ref(), config_path),
        What::Extrinsics(a) => extrinsic(a, rig.as_ref(), config_path),
        What::Synthetic(a) => {
            let rig = config::load(config_path)?;
            let mut cal = gaitrig::calib::synthetic::calibrate_rig(&rig, a.views, &now_utc())?;
            for c in &cal.cameras {
                println!(
                    "{}: {}x{} fx {:.2} fy {:.2} cx {:.2} cy {:.2} k1 {:.4} k2 {:.4}, RMS {:.3} px over {} views",
                    c.id, c.image_width, c.image_height, c.fx, c.fy, c.cx, c.cy, c.k1, c.k2, c.rms_px, c.views
                );
            }
            let spec: BoardSpec = gaitrig::calib::synthetic::SYNTHETIC_BOARD.parse()?;
            let path = out_path(&a.output, config_path);
            save_and_export(&mut cal, &spec, &a.output, &path)
        }
    }
}

fn out_path(o: &Output, config_path: &Path) -> PathBuf {
    o.out.clone().unwrap_or_else(|| gaitrig::calib::undistort::daemon::default_calibration_path(config_path))
}

fn image_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list images in {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg" | "bmp" | "pgm"))
        })
        .collect();
    files.sort();
    Ok(files)
}

fn read_gray(path: &Path) -> Result<GrayImage> {
    use opencv::prelude::*;
    let name = path.to_str().with_context(|| format!("path is not UTF-8: {}", path.display()))?;
    let m = opencv::imgcodecs::imread(name, opencv::imgcodecs::IMREAD_GRAYSCALE)
        .with_context(|| format!("cannot read image {}", path.display()))?;
    if m.empty() {
        bail!("cannot decode image {}", path.display());
    }
    let (w, h) = (m.cols() as usize, m.rows() as usize);
    let data = m.data_bytes().with_context(|| format!("image {} is not contiguous", path.display()))?.to_vec();
    Ok(GrayImage { width: w, height: h, data })
}

fn gray_from_jpeg(jpeg: &[u8]) -> Result<GrayImage> {
    let img = turbojpeg::decompress(jpeg, turbojpeg::PixelFormat::GRAY).context("corrupt JPEG frame")?;
    Ok(GrayImage { width: img.width, height: img.height, data: img.pixels })
}

fn now_utc() -> String {
    store::utc_string(SystemClock.realtime_ns())
}

fn load_or_new(path: &Path) -> Result<store::Calibration> {
    if path.exists() { Ok(store::load(path)?) } else { Ok(store::Calibration::default()) }
}

fn save_and_export(cal: &mut store::Calibration, board: &BoardSpec, o: &Output, path: &Path) -> Result<()> {
    cal.created = now_utc();
    cal.board = board.to_string();
    store::save(cal, path)?;
    println!("wrote {}", path.display());
    if let Some(p) = &o.export_opencv {
        gaitrig::calib::export::export_opencv(cal, p)?;
        println!("exported OpenCV FileStorage YAML to {}", p.display());
    }
    if let Some(p) = &o.export_pose2sim {
        store::export_pose2sim(cal, p)?;
        println!("exported Pose2Sim TOML to {}", p.display());
    }
    Ok(())
}

fn offer(sel: &mut ViewSelector, det: &Detector, spec: &BoardSpec, name: String, img: &GrayImage) -> Result<String> {
    let Some(d) = det.detect(img)? else {
        sel.note(name.clone(), Verdict::NoBoard);
        return Ok(format!("{name}: {}", Verdict::NoBoard));
    };
    let s = sharpness(img, &d)?;
    let Some(g) = view_geometry(spec, &d, img.width, img.height) else {
        sel.note(name.clone(), Verdict::Unusable);
        return Ok(format!("{name}: {}", Verdict::Unusable));
    };
    let n = d.ids.len();
    Ok(match sel.offer(View { name: name.clone(), detection: d, sharpness: s, geometry: g }) {
        Verdict::Kept => format!("{name}: kept ({n} corners, {s})"),
        v => format!("{name}: {v}"),
    })
}

fn intrinsic(a: IntrinsicArgs, rig: Option<&RigConfig>, config_path: &Path) -> Result<()> {
    let spec: BoardSpec = a.board.parse()?;
    let det = Detector::new(&spec)?;
    let mut sel = if a.source.images.is_some() { ViewSelector::for_photos() } else { ViewSelector::new() };
    let mut size: Option<(usize, usize)> = None;
    if let Some(dir) = &a.source.images {
        let files = image_files(dir)?;
        if files.is_empty() {
            bail!("no images (png, jpg, bmp, pgm) in {}", dir.display());
        }
        for f in files {
            let img = read_gray(&f)?;
            match size {
                None => size = Some((img.width, img.height)),
                Some(s) if s != (img.width, img.height) => {
                    bail!("image is {}x{}, the others are {}x{}: {}", img.width, img.height, s.0, s.1, f.display())
                }
                _ => {}
            }
            let name = f.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            println!("{}", offer(&mut sel, &det, &spec, name, &img)?);
        }
    } else if let Some(file) = &a.source.recording {
        let rec = gaitrig::record::reader::Recording::open(file)?;
        let index = rec.index()?;
        if !index.end.is_complete() {
            println!("the recording ends early; using its complete part: {}", file.display());
        }
        let Some(track) = index.camera(&a.camera) else {
            let ids: Vec<&str> = index.cameras.iter().map(|c| c.id.as_str()).collect();
            bail!("camera {} is not in the recording (it has {}): {}", a.camera, ids.join(", "), file.display());
        };
        let mut checked = std::collections::HashSet::new();
        for (i, f) in track.frames.iter().enumerate() {
            if sel.kept().len() >= a.views {
                break;
            }
            // Look at every 10th frame: consecutive frames are near-identical.
            if i % 10 != 0 {
                continue;
            }
            if let Some(c) = index.chunk_table.get(f.chunk as usize)
                && checked.insert(f.chunk)
            {
                c.verify(rec.bytes(), file)?;
            }
            let img = gray_from_jpeg(rec.frame_bytes(f))
                .with_context(|| format!("frame {} of camera {} in {}", f.sequence, a.camera, file.display()))?;
            size = Some((img.width, img.height));
            println!("{}", offer(&mut sel, &det, &spec, format!("frame {}", f.sequence), &img)?);
        }
    } else {
        let rig = rig.context("--live needs the rig configuration (--config) for the service prefix")?;
        let node = gaitrig::publish::node("gaitctl-calibrate")?;
        let sub = gaitrig::publish::CameraSubscriber::open(&node, &rig.publish.service_prefix, &a.camera, 2)
            .context("is gaitd capturing? (gaitctl start)")?;
        let clock = SystemClock;
        let end = clock.now().add_ns(a.timeout_s * 1_000_000_000);
        let mut n = 0u64;
        println!("move the board over the whole image and tilt it; {} views wanted", a.views);
        while sel.kept().len() < a.views && clock.now().0 < end.0 {
            let _ = sub.wait(Duration::from_millis(200));
            let Some(sample) = sub.receive()? else { continue };
            n += 1;
            // Look at every 10th frame: consecutive frames are near-identical.
            if !n.is_multiple_of(10) {
                continue;
            }
            let img = gray_from_jpeg(sample.payload())?;
            size = Some((img.width, img.height));
            let before = sel.kept().len();
            let line = offer(&mut sel, &det, &spec, format!("frame {}", sample.user_header().sequence), &img)?;
            if sel.kept().len() > before {
                let missing = sel.missing();
                println!(
                    "{line}; {} views; still no views in: {}",
                    sel.kept().len(),
                    if missing.is_empty() { "-" } else { &missing }
                );
            }
        }
    }
    let Some((w, h)) = size else { bail!("no frames received") };
    if sel.policy() == gaitrig::calib::intrinsics::Policy::Photos {
        println!("{}", sel.summary());
    }
    let missing = sel.missing();
    if !missing.is_empty() {
        println!("image parts without views: {missing}");
    }
    if let Some(cam) = rig.and_then(|r| r.cameras.iter().find(|c| c.id == a.camera))
        && (cam.mode.width as usize, cam.mode.height as usize) != (w, h)
    {
        bail!(
            "images are {w}x{h} but camera {} runs at {}x{}; gaitd would refuse this calibration: {}",
            a.camera,
            cam.mode.width,
            cam.mode.height,
            config_path.display()
        );
    }
    let views = sel.into_views();
    let r =
        intrinsics::calibrate(&a.camera, &spec, &views, w as u32, h as u32, IntrinsicOptions { estimate_k3: a.k3 })?;
    println!("camera {}: {} views, reprojection RMS {:.3} px", a.camera, views.len(), r.rms_px);
    for (name, e) in &r.per_view {
        println!("  {name}: {e:.3} px");
    }
    let k = &r.intrinsics;
    let d = &r.distortion;
    println!("  fx {:.2} fy {:.2} cx {:.2} cy {:.2}", k.fx, k.fy, k.cx, k.cy);
    println!("  k1 {:.5} k2 {:.5} p1 {:.6} p2 {:.6} k3 {:.5}", d.k1, d.k2, d.p1, d.p2, d.k3);
    let path = out_path(&a.output, config_path);
    let mut cal = load_or_new(&path)?;
    cal.upsert(CameraCalibration::new(&a.camera, k, d, r.rms_px, views.len() as u32, &now_utc()));
    save_and_export(&mut cal, &spec, &a.output, &path)
}

fn extrinsic(a: ExtrinsicArgs, rig: Option<&RigConfig>, config_path: &Path) -> Result<()> {
    let spec: BoardSpec = a.board.parse()?;
    let det = Detector::new(&spec)?;
    let path = out_path(&a.output, config_path);
    let mut cal = store::load(&path).context("extrinsics need the intrinsics first (gaitctl calibrate intrinsics)")?;
    let ids: Vec<String> = match rig {
        Some(r) => r.cameras.iter().map(|c| c.id.clone()).filter(|id| cal.camera(id).is_some()).collect(),
        None => cal.cameras.iter().map(|c| c.id.clone()).collect(),
    };
    if ids.is_empty() {
        bail!("no camera has intrinsics in {}", path.display());
    }
    let cams: Vec<ExtrinsicCamera> = ids
        .iter()
        .filter_map(|id| {
            let c = cal.camera(id)?;
            let configured = rig.and_then(|r| {
                r.cameras
                    .iter()
                    .find(|k| &k.id == id)
                    .map(|k| CameraPose::on_rig(k.angle_deg, k.height_m, k.radius_m, r.rig.aim_height_m).center())
            });
            Some(ExtrinsicCamera {
                id: id.clone(),
                intrinsics: c.intrinsics(),
                distortion: c.distortion(),
                configured_position: configured,
            })
        })
        .collect();
    let mut views: Vec<Vec<Option<gaitrig::calib::detect::Detection>>> = Vec::new();
    if let Some(dir) = &a.source.images {
        let mut names: Vec<std::ffi::OsString> = Vec::new();
        for c in &cams {
            for f in image_files(&dir.join(&c.id)).unwrap_or_default() {
                if let Some(n) = f.file_name()
                    && !names.contains(&n.to_os_string())
                {
                    names.push(n.to_os_string());
                }
            }
        }
        names.sort();
        for n in &names {
            let mut row = Vec::new();
            for c in &cams {
                let f = dir.join(&c.id).join(n);
                let d = if f.exists() { det.detect(&read_gray(&f)?)? } else { None };
                println!(
                    "placement {:?} camera {}: {}",
                    n,
                    c.id,
                    d.as_ref().map(|d| format!("{} corners", d.ids.len())).unwrap_or("no board".into())
                );
                row.push(d);
            }
            views.push(row);
        }
    } else {
        let rig = rig.context("--live needs the rig configuration (--config)")?;
        let node = gaitrig::publish::node("gaitctl-calibrate")?;
        let subs: Vec<_> = cams
            .iter()
            .map(|c| gaitrig::publish::CameraSubscriber::open(&node, &rig.publish.service_prefix, &c.id, 2))
            .collect::<Result<_, _>>()
            .context("is gaitd capturing? (gaitctl start)")?;
        let stdin = std::io::stdin();
        loop {
            println!(
                "lay the board flat (placement {}; the first defines the world frame) and press Enter, or type q and Enter to finish",
                views.len()
            );
            let mut line = String::new();
            if stdin.read_line(&mut line)? == 0 || line.trim() == "q" {
                break;
            }
            let mut row = Vec::new();
            for (c, sub) in cams.iter().zip(&subs) {
                // Drain to the newest frame.
                let mut last = None;
                for _ in 0..20 {
                    let _ = sub.wait(Duration::from_millis(100));
                    match sub.receive()? {
                        Some(s) => last = Some(gray_from_jpeg(s.payload())?),
                        None if last.is_some() => break,
                        None => {}
                    }
                }
                let d = match &last {
                    Some(img) => det.detect(img)?,
                    None => None,
                };
                println!(
                    "camera {}: {}",
                    c.id,
                    d.as_ref().map(|d| format!("{} corners", d.ids.len())).unwrap_or("no board".into())
                );
                row.push(d);
            }
            views.push(row);
        }
    }
    let r = extrinsics::calibrate(&spec, &cams, &views, a.origin)?;
    println!("reprojection RMS {:.3} px before joint refinement, {:.3} px after", r.initial_rms_px, r.rms_px);
    let date = now_utc();
    for c in &r.cameras {
        let p = c.pose.center();
        let conf = c
            .offset_from_configured_m
            .map(|d| format!(", {:.0} mm from the configured position", d * 1e3))
            .unwrap_or_default();
        println!(
            "  {}: at ({:.3}, {:.3}, {:.3}) m, RMS {:.3} px over {} views{conf}",
            c.id, p.x, p.y, p.z, c.rms_px, c.views
        );
        if let Some(entry) = cal.cameras.iter_mut().find(|k| k.id == c.id) {
            entry.extrinsics = Some(Extrinsics::from_pose(&c.pose, c.rms_px, &date));
        }
    }
    save_and_export(&mut cal, &spec, &a.output, &path)
}
