//! Benchmarks of recording and replay (issue 6).
//!
//! 1. Recording: 7 capture threads offer real 1920x1080 MJPEG frames
//!    (300-400 KB, made with libjpeg-turbo) at 60 fps each, paced on the
//!    system clock, to one `Recorder` for `--seconds`. Reports frames written
//!    and dropped (goal: zero loss) and the `recorder` thread's CPU time (from
//!    /proc/self/task/<tid>/stat) as a share of one core, next to a baseline
//!    measured in the same run: one thread writing the same bytes with a plain
//!    `BufWriter<File>` (CPU per MB, ratio).
//! 2. Replay: max-speed replay of that file through iceoryx2
//!    (`gaitrig::record::publish::publish_recording`: index, CRC check, loan,
//!    copy, send), in frames/s and MB/s, as a ratio to a plain sequential
//!    `read()` of the same file in the same run (goal > 0.8), with and without
//!    the CRC check. The `mcap` crate's own `MessageStream` over the same map
//!    is timed too, for comparison with the zero-copy walker.
//!
//! Run: `cargo run --release --example bench_record -- [--seconds 10] [--dir DIR] [--json]`.

use gaitrig::clock::{SharedClock, SystemClock};
use gaitrig::daemon::tap::FrameTap;
use gaitrig::publish::ServiceSizing;
use gaitrig::publish::header::{FOURCC_MJPG, FrameHeader};
use gaitrig::record::recorder::{Recorder, RecorderOptions};
use gaitrig::source::replay::{Pace, ReplayFile, ReplayOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

const CAMERAS: usize = 7;
const FPS: u64 = 60;

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

/// Real JPEGs of 300-400 KB: a textured 1080p image at quality 90.
fn make_frames(n: usize) -> Vec<Vec<u8>> {
    let (w, h) = (1920usize, 1080usize);
    let mut out = Vec::new();
    let mut seed = 0x1234_5678u32;
    for k in 0..n {
        let mut rgb = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                seed ^= seed << 13;
                seed ^= seed >> 17;
                seed ^= seed << 5;
                let noise = (seed & 0x1F) as usize;
                let i = (y * w + x) * 3;
                rgb[i] = ((x + k * 7) % 256) as u8 ^ noise as u8;
                rgb[i + 1] = ((y * 3 + x / 5) % 256) as u8;
                rgb[i + 2] = (((x ^ y) + noise * 2) % 256) as u8;
            }
        }
        let img = turbojpeg::Image {
            pixels: rgb.as_slice(),
            width: w,
            pitch: w * 3,
            height: h,
            format: turbojpeg::PixelFormat::RGB,
        };
        let mut q = 90;
        loop {
            let jpeg = turbojpeg::compress(img, q, turbojpeg::Subsamp::Sub2x1).map(|b| b.to_vec()).unwrap_or_default();
            if jpeg.len() > 400_000 && q > 40 {
                q -= 5;
                continue;
            }
            out.push(jpeg);
            break;
        }
    }
    out
}

/// (utime + stime) in seconds of a thread of this process, by name.
fn thread_cpu_s(name: &str) -> Option<f64> {
    let tick = 100.0; // USER_HZ on Linux
    for entry in std::fs::read_dir("/proc/self/task").ok()?.flatten() {
        let comm = std::fs::read_to_string(entry.path().join("comm")).unwrap_or_default();
        if comm.trim() == name {
            let stat = std::fs::read_to_string(entry.path().join("stat")).ok()?;
            let after = stat.rsplit_once(") ")?.1;
            let f: Vec<&str> = after.split_whitespace().collect();
            let ut: f64 = f.get(11)?.parse().ok()?;
            let st: f64 = f.get(12)?.parse().ok()?;
            return Some((ut + st) / tick);
        }
    }
    None
}

/// CPU seconds of the calling thread.
fn self_cpu_s() -> f64 {
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: getrusage writes the struct we own; RUSAGE_THREAD is valid on Linux.
    unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut ru) };
    ru.ru_utime.tv_sec as f64
        + ru.ru_utime.tv_usec as f64 / 1e6
        + ru.ru_stime.tv_sec as f64
        + ru.ru_stime.tv_usec as f64 / 1e6
}

fn plain_read(path: &Path) -> (f64, u64) {
    let mut f = std::fs::File::open(path).expect("open");
    let mut buf = vec![0u8; 1 << 20];
    let t = Instant::now();
    let mut n = 0u64;
    let mut sum = 0u64;
    loop {
        let k = f.read(&mut buf).expect("read");
        if k == 0 {
            break;
        }
        sum = sum.wrapping_add(u64::from(buf[k - 1]));
        n += k as u64;
    }
    std::hint::black_box(sum);
    (t.elapsed().as_secs_f64(), n)
}

fn main() {
    let seconds: u64 = arg("--seconds").and_then(|s| s.parse().ok()).unwrap_or(10);
    let dir = arg("--dir").map(PathBuf::from).unwrap_or_else(std::env::temp_dir);
    let json = std::env::args().any(|a| a == "--json");
    gaitrig::publish::quiet_iceoryx2();
    let frames = Arc::new(make_frames(16));
    let sizes: Vec<usize> = frames.iter().map(Vec::len).collect();
    let mean_kb = sizes.iter().sum::<usize>() as f64 / sizes.len() as f64 / 1e3;
    eprintln!(
        "frames: 16 real 1920x1080 JPEGs, {:.0}-{:.0} KB (mean {mean_kb:.0} KB)",
        *sizes.iter().min().unwrap_or(&0) as f64 / 1e3,
        *sizes.iter().max().unwrap_or(&0) as f64 / 1e3
    );

    // 1. Recording.
    let path = dir.join(format!("bench_record-{}.mcap", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let clock: SharedClock = Arc::new(SystemClock);
    let ids: Vec<String> = (0..CAMERAS).map(|i| format!("cam{i}")).collect();
    let opts = RecorderOptions::for_rig((CAMERAS as u64 * FPS) as u32, 1 << 20);
    let rec = Recorder::start(&path, "version = 1 # bench", &ids, opts, clock.clone()).expect("recorder");
    let start = clock.now().add_ns(50_000_000);
    let per_camera = seconds * FPS;
    let t_wall = Instant::now();
    let threads: Vec<_> = (0..CAMERAS)
        .map(|c| {
            let rec = rec.clone();
            let frames = frames.clone();
            let clock = clock.clone();
            let id = ids[c].clone();
            std::thread::Builder::new()
                .name(format!("cap-{id}"))
                .spawn(move || {
                    let mut max_tap_ns = 0u64;
                    for k in 0..per_camera {
                        let due = start.add_ns(k * 1_000_000_000 / FPS + c as u64 * 2_000_000);
                        clock.sleep_until(due);
                        let data = &frames[(k as usize + c * 3) % frames.len()];
                        let mut h = FrameHeader::new(&id, c as u16);
                        h.sequence = k;
                        h.capture_mono_ns = due.0;
                        h.capture_realtime_ns = due.0 as i64;
                        h.publish_mono_ns = due.0;
                        h.width = 1920;
                        h.height = 1080;
                        h.fourcc = FOURCC_MJPG;
                        h.payload_len = data.len() as u32;
                        let t0 = clock.now();
                        rec.frame(&h, data);
                        max_tap_ns = max_tap_ns.max(clock.now().since(t0));
                    }
                    max_tap_ns
                })
                .expect("spawn")
        })
        .collect();
    let max_tap_ns = threads.into_iter().map(|t| t.join().unwrap_or(0)).max().unwrap_or(0);
    let recorder_cpu = thread_cpu_s("recorder").unwrap_or(f64::NAN);
    let stats = rec.finish();
    let wall = t_wall.elapsed().as_secs_f64();
    let written: u64 = stats.cameras.iter().map(|c| c.written).sum();
    let dropped: u64 = stats.cameras.iter().map(|c| c.dropped).sum();
    let mb = stats.bytes as f64 / 1e6;

    // Baseline: the same bytes through a plain BufWriter<File>, on this thread.
    let base_path = dir.join(format!("bench_record-plain-{}.bin", std::process::id()));
    let cpu0 = self_cpu_s();
    let t0 = Instant::now();
    {
        let mut w = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(&base_path).expect("create"));
        for k in 0..per_camera * CAMERAS as u64 {
            w.write_all(&frames[k as usize % frames.len()]).expect("write");
        }
        w.flush().expect("flush");
    }
    let plain_cpu = self_cpu_s() - cpu0;
    let plain_wall = t0.elapsed().as_secs_f64();
    let _ = std::fs::remove_file(&base_path);

    // 2. Replay at max speed vs a plain sequential read, best of 3 each.
    let mut best_read = (f64::MAX, 0u64);
    let mut best_replay: Option<(gaitrig::record::publish::ReplayReport, f64)> = None;
    let mut best_replay_noverify: Option<(gaitrig::record::publish::ReplayReport, f64)> = None;
    let mut best_stream = f64::MAX;
    let sizing = ServiceSizing {
        max_payload_bytes: 1 << 20,
        max_subscribers: 2,
        subscriber_buffer: 4,
        subscriber_max_borrowed: 2,
    };
    for round in 0..3 {
        let r = plain_read(&path);
        if r.0 < best_read.0 {
            best_read = r;
        }
        // Timed from the open: map + index (+ CRC checks) + publishing every frame.
        for verify in [true, false] {
            let t = Instant::now();
            let opts = ReplayOptions { pace: Pace::Max, looping: false, verify };
            let file = ReplayFile::open(&path, opts, clock.clone()).expect("replay open");
            let prefix = format!("bench-replay-{}-{round}-{verify}", std::process::id());
            let rep = gaitrig::record::publish::publish_recording(&file, &prefix, sizing, &AtomicBool::new(false))
                .expect("replay");
            // rep.elapsed_ns runs from the first frame to the last; the total adds
            // the map, the index and creating the 7 services.
            let total_s = t.elapsed().as_secs_f64();
            drop(file);
            let best = if verify { &mut best_replay } else { &mut best_replay_noverify };
            if best.as_ref().is_none_or(|(b, _)| rep.elapsed_ns < b.elapsed_ns) {
                *best = Some((rep, total_s));
            }
        }
        let map = gaitrig::record::reader::Recording::open(&path).expect("open");
        let t = Instant::now();
        let mut n = 0u64;
        if let Ok(stream) = mcap::MessageStream::new(map.bytes()) {
            for m in stream.flatten() {
                n += m.data.len() as u64;
            }
        }
        std::hint::black_box(n);
        best_stream = best_stream.min(t.elapsed().as_secs_f64());
    }
    // Breakdown: the replay's two passes over the data, alone.
    let (crc_s, copy_s) = {
        let rec = gaitrig::record::reader::Recording::open(&path).expect("open");
        let ix =
            rec.index_with(gaitrig::record::reader::IndexOptions { verify_crc: false, salvage: false }).expect("index");
        let t = Instant::now();
        for c in &ix.chunk_table {
            c.verify(rec.bytes(), &path).expect("crc");
        }
        let crc_s = t.elapsed().as_secs_f64();
        let mut buf = vec![0u8; 1 << 20];
        let t = Instant::now();
        for cam in &ix.cameras {
            for f in &cam.frames {
                let d = rec.frame_bytes(f);
                buf[..d.len()].copy_from_slice(d);
                std::hint::black_box(&buf);
            }
        }
        (crc_s, t.elapsed().as_secs_f64())
    };
    let (rep, total_s) = best_replay.expect("a replay ran");
    let (rep_nv, _) = best_replay_noverify.expect("a replay ran");
    let file_bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    let read_mb_s = best_read.1 as f64 / 1e6 / best_read.0;
    let replay_file_mb_s = file_bytes as f64 / 1e6 / (rep.elapsed_ns as f64 / 1e9);
    let ratio = replay_file_mb_s / read_mb_s;
    let nv_mb_s = file_bytes as f64 / 1e6 / (rep_nv.elapsed_ns as f64 / 1e9);
    let ratio_nv = nv_mb_s / read_mb_s;
    let stream_mb_s = file_bytes as f64 / 1e6 / best_stream;
    let _ = std::fs::remove_file(&path);

    let report = serde_json::json!({
        "recording": {
            "cameras": CAMERAS, "fps": FPS, "seconds": seconds, "mean_frame_kb": mean_kb,
            "offered": per_camera * CAMERAS as u64, "written": written, "dropped": dropped,
            "zero_loss": dropped == 0 && written == per_camera * CAMERAS as u64,
            "mb_written": mb, "wall_s": wall,
            "recorder_cpu_s": recorder_cpu, "recorder_cpu_share_of_one_core": recorder_cpu / wall,
            "recorder_cpu_ms_per_mb": recorder_cpu * 1e3 / mb,
            "plain_write_cpu_ms_per_mb": plain_cpu * 1e3 / mb, "plain_write_wall_s": plain_wall,
            "recorder_cpu_vs_plain_write": recorder_cpu / plain_cpu.max(1e-9),
            "max_tap_call_us": max_tap_ns as f64 / 1e3,
        },
        "replay": {
            "file_mb": file_bytes as f64 / 1e6, "frames": rep.frames, "not_published": rep.dropped,
            "frames_per_s": rep.frames as f64 / (rep.elapsed_ns as f64 / 1e9),
            "mb_per_s": replay_file_mb_s, "plain_read_mb_per_s": read_mb_s,
            "ratio_to_plain_read": ratio, "goal": 0.8,
            "no_verify_mb_per_s": nv_mb_s, "no_verify_ratio_to_plain_read": ratio_nv,
            "total_with_open_and_setup_s": total_s,
            "breakdown_crc_s": crc_s, "breakdown_copy_s": copy_s,
            "mcap_crate_message_stream_mb_per_s": stream_mb_s,
        }
    });
    if json {
        println!("{}", serde_json::to_string_pretty(&report).unwrap_or_default());
    } else {
        println!(
            "recording: {CAMERAS} cameras x {FPS} fps x {seconds} s of {mean_kb:.0} KB MJPEG: {written}/{} written, {dropped} dropped ({})",
            per_camera * CAMERAS as u64,
            if dropped == 0 { "zero loss" } else { "LOSS" }
        );
        println!(
            "  recorder thread: {recorder_cpu:.2} CPU s in {wall:.2} s = {:.1}% of one core; {:.2} ms CPU/MB vs plain BufWriter write {:.2} ms CPU/MB (ratio {:.2}); slowest tap call {:.0} us",
            100.0 * recorder_cpu / wall,
            recorder_cpu * 1e3 / mb,
            plain_cpu * 1e3 / mb,
            recorder_cpu / plain_cpu.max(1e-9),
            max_tap_ns as f64 / 1e3
        );
        println!(
            "replay --max-speed: {} frames in {:.3} s = {:.0} frames/s, {:.0} MB/s; plain sequential read {:.0} MB/s; ratio {:.2} (goal > 0.8); with map, index and service setup {total_s:.3} s; mcap crate MessageStream {:.0} MB/s",
            rep.frames,
            rep.elapsed_ns as f64 / 1e9,
            rep.frames as f64 / (rep.elapsed_ns as f64 / 1e9),
            replay_file_mb_s,
            read_mb_s,
            ratio,
            stream_mb_s
        );
        println!(
            "replay --max-speed --no-verify: {:.0} frames/s, {nv_mb_s:.0} MB/s; ratio {ratio_nv:.2}; breakdown: chunk CRCs alone {crc_s:.3} s, copying every frame out of the map alone {copy_s:.3} s",
            rep_nv.frames as f64 / (rep_nv.elapsed_ns as f64 / 1e9)
        );
    }
}
