//! Benchmark: MJPEG decode + undistortion per core, ours against OpenCV
//! (imdecode + remap, fixed-point maps, one thread) and a GStreamer pipeline
//! (`jpegdec ! videoconvert ! cameraundistort`), on the same 1920x1080 4:2:2
//! JPEG, in the same run. Prints a table of CPU-ms per frame, frames/s per
//! core, cores needed for 7 x 1080p60 (420 frames/s) and ratios.
//!
//! "Ours" is the fused path gaitd runs (libjpeg raw decoding by iMCU rows
//! into row rings, each output row remapped as soon as its source rows are
//! in), with 4:2:0 output (gaitd's default) and with 4:2:2 output, each with
//! its decode-overhead percentage; the unfused path (TurboJPEG whole-frame decode, then remap) and both
//! decoders' decode-only costs are measured too. Our figures and OpenCV's
//! are the median of 5 rounds that interleave the methods. GStreamer runs as
//! a `gst-launch-1.0` child on the same JPEG in a file, with the settings
//! string generated from the same calibration; its figure is the child's CPU
//! time (`getrusage(RUSAGE_CHILDREN)`) of a run of N frames minus that of a
//! run of 1 frame (its start, about 0.15 s, is not a per-frame cost), over
//! N - 1, each the median of 3 runs. GStreamer's `jpegdec` decodes with
//! libjpeg's `ifast` IDCT by default, ours with `islow`, so the pipeline is
//! timed both ways (with libjpeg-turbo's AVX2 code the two cost the same).
//!
//! "Per core" is literal: the whole process, and with it the GStreamer child
//! and OpenCV, is pinned to one CPU (`--cpu N`, default the CPU it starts
//! on), so that no method can spread over the other core. Quiet-machine
//! GStreamer pipeline figures: unpinned with its start counted 25.4-26.9
//! CPU-ms a frame (the figure earlier runs reported), pinned with its start
//! counted 22.4-23.4, pinned without its start 20.3-20.4. Ours does not
//! move with pinning (7.7-7.8 ms at 4:2:0 out). Figures still move with
//! what runs on the other vCPU: compare figures of a quiet machine.
//!
//! `cargo run --release --example bench_undistort -- [--frames N] [--no-gst] [--cpu N]`;
//! `--only fused|fused422|unfused|decode|rawdecode|remap N` times just that path for N frames
//! (for profilers).

use std::process::Command;
use std::time::Instant;

use gaitrig::calib::board::{BoardPattern, BoardSpec};
use gaitrig::calib::board_render::{LensRays, RenderOptions, render_board};
use gaitrig::calib::model::{CameraModel, CameraPose, Distortion, Intrinsics};
use gaitrig::calib::undistort::jpeg::Subsampling;
use gaitrig::calib::undistort::{OutputChroma, Undistorter, optimal_new_camera_matrix};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{Mat, Scalar};
use opencv::prelude::*;

fn cpu_ns(who: i32) -> u64 {
    // SAFETY: getrusage writes into the struct we pass.
    let mut r: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(who, &mut r) };
    let t = |tv: libc::timeval| tv.tv_sec as u64 * 1_000_000_000 + tv.tv_usec as u64 * 1000;
    t(r.ru_utime) + t(r.ru_stime)
}

/// Pins this process (and the children it starts) to `cpu`, or to the CPU
/// it runs on now; returns the CPU.
fn pin_to_one_cpu(cpu: Option<usize>) -> anyhow::Result<usize> {
    // SAFETY: sched_getcpu has no arguments; cpu_set_t is plain data that
    // CPU_ZERO/CPU_SET fill and sched_setaffinity reads.
    let cpu = cpu.unwrap_or_else(|| unsafe { libc::sched_getcpu() }.max(0) as usize);
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    unsafe {
        libc::CPU_ZERO(&mut set);
        libc::CPU_SET(cpu, &mut set);
    }
    if unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) } != 0 {
        anyhow::bail!("cannot pin the benchmark to CPU {cpu}: {}", std::io::Error::last_os_error());
    }
    Ok(cpu)
}

fn measure(frames: usize, mut f: impl FnMut()) -> (f64, f64) {
    f(); // warm-up
    let (c0, w0) = (cpu_ns(libc::RUSAGE_SELF), Instant::now());
    for _ in 0..frames {
        f();
    }
    let cpu = (cpu_ns(libc::RUSAGE_SELF) - c0) as f64 / 1e6 / frames as f64;
    let wall = w0.elapsed().as_secs_f64() * 1e3 / frames as f64;
    (cpu, wall)
}

fn frame(cam: &CameraModel) -> Vec<u8> {
    let (w, h) = (cam.intrinsics.width as usize, cam.intrinsics.height as usize);
    let spec: BoardSpec = "chessboard:15x9:0.05".parse().expect("spec");
    let cam0 =
        CameraModel { pose: CameraPose { rotation: Default::default(), translation: Default::default() }, ..*cam };
    let rot = nalgebra::Rotation3::from_euler_angles(0.2, -0.15, 0.05);
    let pose = Isometry3::from_parts(
        Translation3::from(Vector3::new(-0.4, -0.25, 1.2)),
        UnitQuaternion::from_rotation_matrix(&rot),
    );
    // Sensor-like noise; the JPEG quality is then chosen so that the frame is
    // about the size of a real 1080p webcam frame (375 KB).
    let opts = RenderOptions { supersample: 1, noise_sigma: 2.5, ..Default::default() };
    let img = render_board(&cam0, &LensRays::new(&cam0), &BoardPattern::new(&spec).expect("board"), &pose, &opts);
    let mut rgb = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let g = img.data[y * w + x] as f64;
            let i = (y * w + x) * 3;
            rgb[i] = (g * (0.5 + 0.5 * x as f64 / w as f64)).min(255.0) as u8;
            rgb[i + 1] = g as u8;
            rgb[i + 2] = (g * (0.5 + 0.5 * y as f64 / h as f64)).min(255.0) as u8;
        }
    }
    let image = turbojpeg::Image {
        pixels: rgb.as_slice(),
        width: w,
        pitch: w * 3,
        height: h,
        format: turbojpeg::PixelFormat::RGB,
    };
    let mut best: Vec<u8> = Vec::new();
    for q in (60..=98).rev() {
        let j = turbojpeg::compress(image, q, turbojpeg::Subsamp::Sub2x1).expect("jpeg").to_vec();
        let better = best.is_empty() || (j.len() as i64 - 375_000).abs() < (best.len() as i64 - 375_000).abs();
        if better {
            best = j;
        }
        if best.len() < 375_000 {
            break;
        }
    }
    best
}

fn k_mat(m: &nalgebra::Matrix3<f64>) -> Mat {
    Mat::from_slice_2d(&[
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ])
    .expect("mat")
}

/// GStreamer's CPU-ms per frame: `jpegdec` with `idct-method` `idct` (its
/// default is `ifast`; ours decodes with libjpeg's `islow`), then with
/// `settings` `videoconvert ! cameraundistort`. The child's CPU time
/// includes its start (plugin registry, OpenCV, the undistortion maps:
/// about 0.15 s, 0.75 ms a frame over 200 frames), so a run of 1 frame is
/// subtracted from a run of `frames`; each is the median of 3.
fn gst(frames: usize, file: &std::path::Path, settings: Option<&str>, alpha: f64, idct: &str) -> Option<f64> {
    let median = |n: usize| -> Option<f64> {
        let mut runs = Vec::new();
        for _ in 0..3 {
            runs.push(gst_once(n, file, settings, alpha, idct)?);
        }
        runs.sort_by(f64::total_cmp);
        Some(runs[1])
    };
    let (one, all) = (median(1)?, median(frames.max(2))?);
    Some((all - one) / (frames.max(2) - 1) as f64)
}

/// Total CPU-ms of one `gst-launch-1.0` run of `frames` frames.
fn gst_once(frames: usize, file: &std::path::Path, settings: Option<&str>, alpha: f64, idct: &str) -> Option<f64> {
    let mut args: Vec<String> = vec![
        "-q".into(),
        "multifilesrc".into(),
        format!("location={}", file.display()),
        "loop=true".into(),
        format!("num-buffers={frames}"),
        "caps=image/jpeg,framerate=1000/1".into(),
        "!".into(),
        "jpegdec".into(),
        format!("idct-method={idct}"),
    ];
    if let Some(s) = settings {
        args.extend(["!", "videoconvert", "!", "cameraundistort"].map(String::from));
        args.push(format!("alpha={alpha}"));
        args.push(format!("settings=\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\"")));
    }
    args.extend(["!", "fakesink", "sync=false"].map(String::from));
    let c0 = cpu_ns(libc::RUSAGE_CHILDREN);
    let st = Command::new("gst-launch-1.0").args(&args).env("OPENCV_FOR_THREADS_NUM", "1").status().ok()?;
    if !st.success() {
        eprintln!("gst-launch-1.0 failed ({st}); is gstreamer1.0-opencv installed?");
        return None;
    }
    Some((cpu_ns(libc::RUSAGE_CHILDREN) - c0) as f64 / 1e6)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let frames: usize = args
        .iter()
        .position(|a| a == "--frames")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    let no_gst = args.iter().any(|a| a == "--no-gst");
    let cpu = pin_to_one_cpu(
        args.iter().position(|a| a == "--cpu").and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()),
    )?;
    let (w, h) = (1920u32, 1080u32);
    let k = Intrinsics { cx: 963.0, cy: 537.0, ..Intrinsics::from_hfov(w, h, 78.0) };
    let d = Distortion { k1: -0.12, k2: 0.03, p1: 0.0005, p2: -0.0003, k3: 0.0 };
    let cam = CameraModel { intrinsics: k, distortion: d, pose: CameraPose::on_rig(0.0, 1.0, 2.5, 1.0) };
    let jpeg = frame(&cam);
    let alpha = 0.5;
    let nk = optimal_new_camera_matrix(&k, &d, alpha)?;
    println!(
        "frame: {w}x{h} 4:2:2 JPEG, {} bytes; lens k1 {} k2 {}; alpha {alpha}; {frames} frames per method; all on CPU {cpu}",
        jpeg.len(),
        d.k1,
        d.k2
    );
    opencv::core::set_num_threads(1)?;

    // OpenCV: imdecode to BGR + remap with fixed-point maps, one thread.
    let darr = d.as_array();
    let (mut m1, mut m2) = (Mat::default(), Mat::default());
    opencv::calib3d::init_undistort_rectify_map(
        &k_mat(&k.matrix()),
        &Mat::from_slice(&darr)?,
        &Mat::default(),
        &k_mat(&nk),
        opencv::core::Size::new(w as i32, h as i32),
        opencv::core::CV_16SC2,
        &mut m1,
        &mut m2,
    )?;
    let buf = opencv::core::Vector::<u8>::from_slice(&jpeg);
    let gray = opencv::imgcodecs::imdecode(&buf, opencv::imgcodecs::IMREAD_GRAYSCALE)?;
    let mut dst = Mat::default();
    let mut dst_y = Mat::default();
    let cv_remap = |src: &Mat, dst: &mut Mat| {
        let _ = opencv::imgproc::remap(
            src,
            dst,
            &m1,
            &m2,
            opencv::imgproc::INTER_LINEAR,
            opencv::core::BORDER_CONSTANT,
            Scalar::all(0.0),
        );
    };

    // Ours: the same JPEG to 4:2:0 output (the default) and to 4:2:2 output.
    let kernel = gaitrig::calib::undistort::remap::Kernel::best();
    let mut u = Undistorter::with_chroma(&k, &d, nk, OutputChroma::S420);
    let mut u422 = Undistorter::with_chroma(&k, &d, nk, OutputChroma::S422);
    // The output as a loaned shared-memory sample would be: page-aligned.
    let len422 = u422.output_len(Subsampling::S422);
    let mut out_store = vec![0u8; len422 + 4096];
    let skip = out_store.as_ptr().align_offset(4096);
    let out = &mut out_store[skip..][..len422];
    let mut remap_out = vec![0u8; len422];
    let mut check = vec![0u8; len422];

    // Rounds interleave the methods, so that load from elsewhere on the
    // machine hits all of them alike; each figure is the median over rounds.
    let rounds = 5usize;
    let per = frames.div_ceil(rounds).max(2);
    let cv_per = per.min(40);
    // `--only fused|fused422|unfused|decode|rawdecode|remap N`: just that, N frames (for profilers).
    if let Some(i) = args.iter().position(|a| a == "--only") {
        let what = args.get(i + 1).map(String::as_str).unwrap_or("fused");
        let n: usize = args.get(i + 2).and_then(|v| v.parse().ok()).unwrap_or(500);
        if what == "remap" {
            u.decode_only(&jpeg)?;
        }
        let (c, _) = measure(n, || {
            let _ = match what {
                "unfused" => u.process_unfused(&jpeg, out).map(|_| ()),
                "decode" => u.decode_only(&jpeg).map(|_| ()),
                "rawdecode" => u.decode_fused_only(&jpeg).map(|_| ()),
                "fused422" => u422.process_fused(&jpeg, out).map(|_| ()),
                // The planes of a decode_only() before the timed loop stay decoded.
                "remap" => u.remap_decoded(Subsampling::S422, &mut remap_out).map(|_| ()),
                _ => u.process_fused(&jpeg, out).map(|_| ()),
            };
        });
        println!("{what}: {c:.2} CPU ms/frame over {n} frames");
        return Ok(());
    }
    let mut t: Vec<Vec<f64>> = vec![Vec::new(); 12];
    let mut ours_wall = Vec::new();
    // Both paths must succeed on the frame (and agree), or the figures mean nothing.
    for (name, un) in [("4:2:0", &mut u), ("4:2:2", &mut u422)] {
        let n = un.output_len(Subsampling::S422);
        un.process_fused(&jpeg, &mut out[..n])?;
        un.process_unfused(&jpeg, &mut check[..n])?;
        anyhow::ensure!(out[..n] == check[..n], "{name} out: fused and unfused outputs differ");
    }
    let len420 = u.output_len(Subsampling::S422);
    for _ in 0..rounds {
        t[0].push(
            measure(per, || {
                let _ = u.decode_only(&jpeg);
            })
            .0,
        );
        t[6].push(
            measure(per, || {
                let _ = u.decode_fused_only(&jpeg);
            })
            .0,
        );
        t[7].push(
            measure(per, || {
                let _ = u.process_unfused(&jpeg, &mut out[..len420]);
            })
            .0,
        );
        let (c, wl) = measure(per, || {
            let _ = u.process_fused(&jpeg, &mut out[..len420]);
        });
        t[1].push(c);
        ours_wall.push(wl);
        t[8].push(
            measure(per, || {
                let _ = u422.process_fused(&jpeg, out);
            })
            .0,
        );
        t[9].push(
            measure(per, || {
                let _ = u422.process_unfused(&jpeg, out);
            })
            .0,
        );
        // The planes of the last decode_only() stay decoded for the remap-only figures.
        let _ = u.decode_only(&jpeg);
        t[2].push(
            measure(per, || {
                let _ = u.remap_decoded(Subsampling::S422, &mut remap_out);
            })
            .0,
        );
        let _ = u422.decode_only(&jpeg);
        t[10].push(
            measure(per, || {
                let _ = u422.remap_decoded(Subsampling::S422, &mut remap_out);
            })
            .0,
        );
        t[3].push(
            measure(cv_per, || {
                let _ = opencv::imgcodecs::imdecode(&buf, opencv::imgcodecs::IMREAD_COLOR);
            })
            .0,
        );
        t[4].push(
            measure(cv_per, || {
                if let Ok(img) = opencv::imgcodecs::imdecode(&buf, opencv::imgcodecs::IMREAD_COLOR) {
                    cv_remap(&img, &mut dst);
                }
            })
            .0,
        );
        t[5].push(measure(per, || cv_remap(&gray, &mut dst_y)).0);
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    let dec_cpu = med(&mut t[0]);
    let ours_cpu = med(&mut t[1]);
    let remap_cpu = med(&mut t[2]);
    let cv_dec_cpu = med(&mut t[3]);
    let cv_cpu = med(&mut t[4]);
    let cv_y_cpu = med(&mut t[5]);
    let raw_dec_cpu = med(&mut t[6]);
    let unfused_cpu = med(&mut t[7]);
    let ours422_cpu = med(&mut t[8]);
    let unfused422_cpu = med(&mut t[9]);
    let remap422_cpu = med(&mut t[10]);
    let ours_wall = med(&mut ours_wall);
    let rings = u.ring_rows(Subsampling::S422);
    let steps420: Vec<usize> = u.maps(Subsampling::S422).iter().map(|m| m.step).collect();
    let steps422: Vec<usize> = u422.maps(Subsampling::S422).iter().map(|m| m.step).collect();

    // GStreamer, fed the same JPEG from a file.
    let dir = std::env::temp_dir().join(format!("gaitrig-bench-undistort-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let file = dir.join("frame.jpg");
    std::fs::write(&file, &jpeg)?;
    let settings = {
        let mut fs = opencv::core::FileStorage::new(
            ".xml",
            opencv::core::FileStorage_WRITE | opencv::core::FileStorage_MEMORY,
            "",
        )?;
        fs.write_mat("cameraMatrix", &k_mat(&k.matrix()))?;
        fs.write_mat("distCoeffs", &Mat::from_slice(&darr)?.try_clone()?)?;
        fs.release_and_get_string()?
    };
    // [default ifast IDCT, islow as ours] x [decode only, full pipeline].
    let gst_runs: Option<[[Option<f64>; 2]; 2]> = (!no_gst).then(|| {
        ["ifast", "islow"]
            .map(|idct| [gst(frames, &file, None, alpha, idct), gst(frames, &file, Some(&settings), alpha, idct)])
    });
    let [[gst_dec, gst_full], [gst_dec_islow, gst_full_islow]] = gst_runs.unwrap_or_default();
    let _ = std::fs::remove_dir_all(&dir);

    let row = |name: &str, ms: f64| {
        println!(
            "| {name:<58} | {ms:>8.2} | {:>8.1} | {:>6.2} | {:>6.2}x |",
            1000.0 / ms,
            420.0 * ms / 1000.0,
            ms / ours_cpu
        );
    };
    println!(
        "| {:<58} | {:>8} | {:>8} | {:>6} | {:>7} |",
        "method (one core)", "CPU ms", "fps/core", "cores", "vs ours"
    );
    println!("|{:-<60}|{:-<10}|{:-<10}|{:-<8}|{:-<9}|", "", "", "", "", "");
    row("ours: TurboJPEG decode to planar YUV only (whole frame)", dec_cpu);
    row("ours: libjpeg raw decode only (iMCU rows into row rings)", raw_dec_cpu);
    row(&format!("ours: remap only, 4:2:2 out (Y; U+V in one pass; {kernel:?})"), remap422_cpu);
    row(&format!("ours: remap only, 4:2:0 out (Y; U+V in one pass; {kernel:?})"), remap_cpu);
    row("ours: unfused, 4:2:2 out: TurboJPEG decode, then remap", unfused422_cpu);
    row("ours: unfused, 4:2:0 out: TurboJPEG decode, then remap", unfused_cpu);
    row("ours: fused decode + undistort, band by band, 4:2:2 out", ours422_cpu);
    row("ours: fused decode + undistort, band by band, 4:2:0 out", ours_cpu);
    row("OpenCV 4.6: imdecode to BGR only", cv_dec_cpu);
    row("OpenCV 4.6: Y-plane remap only (16SC2 maps)", cv_y_cpu);
    row("OpenCV 4.6: imdecode + BGR remap (16SC2 maps, 1 thread)", cv_cpu);
    if let Some(g) = gst_dec {
        row("GStreamer: jpegdec only (its default ifast IDCT)", g);
    }
    if let Some(g) = gst_full {
        row("GStreamer: jpegdec ! videoconvert ! cameraundistort", g);
    }
    if let Some(g) = gst_dec_islow {
        row("GStreamer: jpegdec idct-method=islow (our IDCT) only", g);
    }
    if let Some(g) = gst_full_islow {
        row("GStreamer: the same pipeline, jpegdec idct-method=islow", g);
    }
    println!();
    println!(
        "\"ours\" is the fused path with 4:2:0 output (what gaitd runs by default, `[undistort] chroma = \"420\"`); \
         row rings (padded rows, Y U V): {rings:?} of {} rows",
        h + 3
    );
    println!("map grid steps (Y U V): 4:2:2 out {steps422:?}, 4:2:0 out {steps420:?}");
    let best_dec = dec_cpu.min(raw_dec_cpu);
    for (name, fused) in [("4:2:2 out", ours422_cpu), ("4:2:0 out", ours_cpu)] {
        println!(
            "{name}: undistortion adds {:.0}% to the decode-only cost of the same decoder (libjpeg raw, {:.2} ms), \
             {:.0}% to the faster decode-only figure ({:.2} ms) (goal <= 40%)",
            (fused / raw_dec_cpu - 1.0) * 100.0,
            raw_dec_cpu,
            (fused / best_dec - 1.0) * 100.0,
            best_dec
        );
    }
    println!(
        "fused vs unfused: {:.2}x (4:2:0 out), {:.2}x (4:2:2 out)",
        unfused_cpu / ours_cpu,
        unfused422_cpu / ours422_cpu
    );
    println!(
        "ours vs OpenCV per core: {:.2}x (4:2:0 out), {:.2}x (4:2:2 out) (goal >= 3x)",
        cv_cpu / ours_cpu,
        cv_cpu / ours422_cpu
    );
    for (what, g) in [("its default ifast IDCT", gst_full), ("islow, the IDCT ours uses", gst_full_islow)] {
        if let Some(g) = g {
            println!(
                "ours vs GStreamer per core ({what}): {:.2}x (4:2:0 out), {:.2}x (4:2:2 out) (goal >= 3x)",
                g / ours_cpu,
                g / ours422_cpu
            );
        }
    }
    println!(
        "ours wall ms/frame {ours_wall:.2}; 7x1080p60 needs {:.2} cores (4:2:0 out), {:.2} cores (4:2:2 out)",
        420.0 * ours_cpu / 1000.0,
        420.0 * ours422_cpu / 1000.0
    );
    Ok(())
}
