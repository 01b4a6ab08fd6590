//! Recording and replay (issue 6): round trips, other readers, crashes,
//! damage, a full disk, and the daemon's `start --record`.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use gaitrig::clock::{Clock, MockClock, MonoNs, SharedClock};
use gaitrig::daemon::Status;
use gaitrig::daemon::tap::FrameTap;
use gaitrig::publish::header::{FrameHeader, flags};
use gaitrig::record::reader::{End, IndexOptions, Recording};
use gaitrig::record::recorder::{Recorder, RecorderOptions, RecorderState, SideChannel};
use gaitrig::record::schema::{FramesetMember, FramesetRecord, TriggerRecord};
use gaitrig::record::writer::WriterOptions;
use gaitrig::source::replay::{Pace, ReplayFile, ReplayOptions};
use gaitrig::source::{FrameMeta, FrameSource, SourceError};
use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

const REALTIME_OFFSET: i64 = 1_765_000_000_000_000_000;

/// Frames of the synthetic rig (3 small cameras), taken on a mock clock.
type Frames = Vec<Vec<(FrameMeta, Vec<u8>)>>;

fn synthetic_frames(dir: &Path, per_camera: usize) -> (String, Vec<String>, Frames) {
    let config = write_rig(dir, |t| small_mode(t, 320, 180, 3));
    let text = std::fs::read_to_string(&config).unwrap();
    let cfg = gaitrig::config::load(&config).unwrap();
    let clock: SharedClock = Arc::new(MockClock::new(MonoNs(5_000_000_000), REALTIME_OFFSET + 5_000_000_000));
    let rig = gaitrig::source::synthetic::SyntheticRig::prepare(&cfg, clock).unwrap();
    let mut frames = Vec::new();
    for mut cam in rig.into_cameras() {
        cam.open().unwrap();
        cam.start().unwrap();
        let mut v = Vec::new();
        for _ in 0..per_camera {
            let f = cam.next(Duration::from_secs(1)).unwrap();
            v.push((f.meta, f.data.to_vec()));
        }
        cam.stop().unwrap();
        frames.push(v);
    }
    let ids = cfg.cameras.iter().map(|c| c.id.clone()).collect();
    (text, ids, frames)
}

fn header_of(id: &str, index: usize, m: &FrameMeta, len: usize) -> FrameHeader {
    let mut h = FrameHeader::new(id, index as u16);
    h.sequence = m.sequence;
    h.capture_mono_ns = m.capture.0;
    h.capture_realtime_ns = m.capture.0 as i64 + REALTIME_OFFSET;
    h.publish_mono_ns = m.capture.0 + 250_000;
    h.width = m.width;
    h.height = m.height;
    h.fourcc = m.fourcc;
    h.flags = m.flags;
    h.payload_len = len as u32;
    h
}

/// Records the frames through the recorder tap, interleaved in capture order,
/// plus a frameset and a trigger per 10 frames and one calibration.
fn record(
    path: &Path,
    rig_toml: &str,
    ids: &[String],
    frames: &[Vec<(FrameMeta, Vec<u8>)>],
    writer: WriterOptions,
) -> gaitrig::record::recorder::RecorderStats {
    let clock = Arc::new(MockClock::new(MonoNs(0), 0));
    let total: usize = frames.iter().map(Vec::len).sum();
    let opts = RecorderOptions { slots: total + 1, slot_bytes: 256 << 10, writer, ..RecorderOptions::default() };
    let rec = Recorder::start(path, rig_toml, ids, opts, clock.clone()).unwrap();
    let mut all: Vec<(usize, &(FrameMeta, Vec<u8>))> =
        frames.iter().enumerate().flat_map(|(c, v)| v.iter().map(move |f| (c, f))).collect();
    all.sort_by_key(|(_, (m, _))| m.capture);
    let k = [1100.0, 0.0, 159.5, 0.0, 1100.0, 89.5, 0.0, 0.0, 1.0];
    let cal = gaitrig::record::proto::camera_calibration(&k, &[0.1, -0.02, 0.0, 0.0, 0.001], 320, 180, &ids[0], 0);
    assert!(rec.record_calibration(MonoNs(all[0].1.0.capture.0), &cal));
    for (i, (c, (m, data))) in all.iter().enumerate() {
        clock.set(m.capture);
        rec.frame(&header_of(&ids[*c], *c, m, data.len()), data);
        if i % 10 == 0 {
            let f = FramesetRecord {
                version: 1,
                tick: i as u64 / 10,
                tick_ns: m.capture.0,
                members: vec![FramesetMember {
                    camera: ids[*c].clone(),
                    sequence: m.sequence,
                    capture_ns: m.capture.0,
                    exposure_ns: Some(m.capture.0 + 1),
                }],
                missing: vec![],
            };
            assert!(rec.record_frameset(&f));
            let t = TriggerRecord {
                version: 1,
                t_ns: m.capture.0,
                source: "treadmill".into(),
                kind: "rising".into(),
                value: None,
            };
            assert!(rec.record_trigger(&t));
        }
    }
    assert!(rec.record_encoded(
        SideChannel::Trigger,
        MonoNs(all[all.len() - 1].1.0.capture.0),
        br#"{"version":1,"t_ns":1,"source":"sync_flash","kind":"flash"}"#
    ));
    rec.capture_stopped();
    rec.finish()
}

fn small_chunks() -> WriterOptions {
    WriterOptions { chunk_bytes: 64 << 10, ..WriterOptions::default() }
}

#[test]
fn record_round_trip_every_payload_timestamp_and_sequence_preserved() {
    let dir = tempfile::tempdir().unwrap();
    let (toml, ids, mut frames) = synthetic_frames(dir.path(), 80);
    // Some frames the driver flagged as erroneous: their own flags must survive.
    for i in [0, 5, 41] {
        frames[2][i].0.flags |= flags::DRIVER_ERROR;
    }
    let path = dir.path().join("trial.mcap");
    let stats = record(&path, &toml, &ids, &frames, WriterOptions::default());
    assert_eq!(stats.state, RecorderState::Finished, "{stats:?}");
    assert!(stats.error.is_none());
    for c in &stats.cameras {
        assert_eq!((c.written, c.dropped, c.not_recorded), (80, 0, 0), "{c:?}");
    }
    assert_eq!(stats.framesets, 24);
    assert_eq!(stats.triggers, 25);
    assert_eq!(stats.calibrations, 1);

    let ix = Recording::open(&path).unwrap().index().unwrap();
    assert!(ix.end.is_complete() && ix.summary, "{:?}", ix.end);
    let meta = ix.metadata_named(gaitrig::record::META_RECORDING).unwrap();
    assert_eq!(meta["rig_config"], toml);
    assert_eq!(meta["software_version"], env!("CARGO_PKG_VERSION"));

    // Replay through the FrameSource of every camera, at max speed.
    let clock: SharedClock = Arc::new(MockClock::new(MonoNs(1), 0));
    let file = ReplayFile::open(&path, ReplayOptions { pace: Pace::Max, looping: false, verify: true }, clock).unwrap();
    let mut sources = file.cameras();
    assert_eq!(sources.len(), 3);
    for (c, src) in sources.iter_mut().enumerate() {
        assert_eq!(src.camera_id(), ids[c]);
        let info = src.open().unwrap();
        assert_eq!((info.width, info.height), (320, 180));
        assert!(info.flags & flags::REPLAY != 0);
        src.start().unwrap();
        for (i, (m, data)) in frames[c].iter().enumerate() {
            let f = src.next(Duration::from_millis(10)).unwrap();
            assert_eq!(f.data, data.as_slice(), "{} frame {i}: payload differs", ids[c]);
            assert_eq!(f.meta.sequence, m.sequence, "{} frame {i}", ids[c]);
            assert_eq!(f.meta.capture, m.capture, "{} frame {i}", ids[c]);
            assert_eq!((f.meta.width, f.meta.height, f.meta.fourcc), (m.width, m.height, m.fourcc));
            assert_eq!(f.meta.flags, m.flags | flags::REPLAY);
        }
        assert!(matches!(src.next(Duration::from_millis(10)), Err(SourceError::EndOfStream { .. })));
        // The realtime stamp and publish time of every frame survive too.
        let track = file.index().camera(&ids[c]).unwrap();
        for (f, (m, _)) in track.frames.iter().zip(&frames[c]) {
            assert_eq!(f.realtime_ns, m.capture.0 as i64 + REALTIME_OFFSET);
            assert_eq!(f.publish_mono_ns, m.capture.0 + 250_000);
        }
    }
    // Side channels decode.
    let rec = file.recording();
    let framesets: Vec<_> =
        ix.messages_on("/frameset").map(|m| FramesetRecord::parse(rec.message_bytes(m)).unwrap()).collect();
    assert_eq!(framesets.len(), 24);
    assert!(framesets.windows(2).all(|w| w[1].tick == w[0].tick + 1));
    assert_eq!(ix.messages_on("/trigger").count(), 25);
    let cal_topic = format!("/cam/{}/calibration", ids[0]);
    let cal = ix.messages_on(&cal_topic).next().unwrap();
    let decoded =
        <gaitrig::record::proto::CameraCalibration as prost::Message>::decode(rec.message_bytes(cal)).unwrap();
    assert_eq!(decoded.k[0], 1100.0);

    // inspect agrees.
    let i = gaitrig::record::inspect::inspect(&path).unwrap();
    assert!(i.complete && i.indexed);
    assert_eq!(i.cameras.iter().map(|c| c.frames).collect::<Vec<_>>(), vec![80, 80, 80]);
    assert!(i.cameras.iter().all(|c| c.lost == 0 && c.recorder_dropped == Some(0)));
    assert_eq!((i.framesets, i.trigger_events), (24, 25));
    assert_eq!(i.calibrated_cameras, vec![ids[0].clone()]);
    assert_eq!(ix.messages_on(&format!("/cam/{}/frame_flags", ids[2])).count(), 3);
    assert_eq!(file.index().cameras[2].flags & flags::DRIVER_ERROR, 0, "the stream's flags are not the error's");
    assert!((i.cameras[0].fps.unwrap() - 60.0).abs() < 0.5, "{:?}", i.cameras[0].fps);
}

#[test]
fn replay_paces_with_the_original_timing_on_the_clock() {
    let dir = tempfile::tempdir().unwrap();
    let (toml, ids, frames) = synthetic_frames(dir.path(), 20);
    let path = dir.path().join("trial.mcap");
    record(&path, &toml, &ids, &frames, WriterOptions::default());
    let mock = Arc::new(MockClock::new(MonoNs(42_000_000_000), 0));
    let clock: SharedClock = mock.clone();
    let file =
        ReplayFile::open(&path, ReplayOptions { pace: Pace::Speed(2.0), looping: true, verify: true }, clock).unwrap();
    let t0 = frames.iter().map(|f| f[0].0.capture).min().unwrap();
    let mut cam = file.camera(&ids[1]).unwrap();
    cam.open().unwrap();
    cam.start().unwrap();
    let span = frames[1].last().unwrap().0.sequence - frames[1][0].0.sequence + 1;
    for pass in 0..2u64 {
        for (m, data) in &frames[1] {
            let f = cam.next(Duration::from_secs(5)).unwrap();
            assert_eq!(f.data, data.as_slice());
            assert_eq!(f.meta.sequence, m.sequence + pass * span, "sequences keep increasing across loops");
            // At double speed the frame goes out at half its recorded offset.
            let due = file.pacer().due(MonoNs(42_000_000_000), pass, m.capture).unwrap();
            assert_eq!(mock.now(), due);
            if pass == 0 {
                assert_eq!(due.0 - 42_000_000_000, ((m.capture.0 - t0.0) as f64 / 2.0).round() as u64);
            }
        }
    }
    // A timeout shorter than the wait gives Timeout after waiting the timeout, not a frame.
    let mock = Arc::new(MockClock::new(MonoNs(7_000_000_000), 0));
    let clock: SharedClock = mock.clone();
    let file = ReplayFile::open(&path, ReplayOptions::default(), clock).unwrap();
    let mut cam = file.camera(&ids[0]).unwrap();
    cam.open().unwrap();
    cam.start().unwrap();
    let first = cam.next(Duration::from_secs(1)).unwrap().meta;
    let before = mock.now();
    let e = cam.next(Duration::from_millis(1)).unwrap_err();
    assert!(matches!(e, SourceError::Timeout { waited_ms: 1, .. }), "{e}");
    assert_eq!(mock.now().since(before), 1_000_000);
    let second = cam.next(Duration::from_millis(100)).unwrap().meta;
    assert_eq!(mock.now().since(MonoNs(7_000_000_000)), second.capture.since(t0));
    assert!(second.sequence == first.sequence + 1);
}

fn python_has(modules: &str) -> bool {
    std::process::Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

#[test]
fn python_mcap_library_reads_the_file_with_foxglove_schemas_and_the_jpegs_decode() {
    if !python_has("mcap, mcap_protobuf, google.protobuf, PIL") {
        eprintln!(
            "SKIPPED: python3 packages missing; install them with: pip install mcap mcap-protobuf-support protobuf pillow"
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (toml, ids, frames) = synthetic_frames(dir.path(), 30);
    let path = dir.path().join("trial.mcap");
    record(&path, &toml, &ids, &frames, small_chunks());
    let script = r#"
import io, json, sys
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from PIL import Image
class JsonDecoderFactory:
    def decoder_for(self, message_encoding, schema):
        return (lambda data: json.loads(data)) if message_encoding == "json" else None
counts, seqs, sizes, cal, side = {}, {}, set(), None, {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
    summary = reader.get_summary()
    assert summary is not None and summary.statistics.message_count > 0
    for schema, channel, message, decoded in reader.iter_decoded_messages():
        if schema.name == "foxglove.CompressedImage":
            assert decoded.format == "jpeg", decoded.format
            img = Image.open(io.BytesIO(decoded.data)); img.load()
            sizes.add(img.size)
            counts[decoded.frame_id] = counts.get(decoded.frame_id, 0) + 1
            seqs.setdefault(decoded.frame_id, []).append(message.sequence)
            assert decoded.timestamp.seconds > 1_700_000_000
        elif schema.name == "foxglove.CameraCalibration":
            cal = [list(decoded.K), decoded.distortion_model, decoded.width]
        else:
            assert decoded["version"] == 1
            side[channel.topic] = side.get(channel.topic, 0) + 1
    meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
print(json.dumps({"counts": counts, "sizes": sorted(sizes), "cal": cal, "side": side,
                  "seqs_increase": all(all(b > a for a, b in zip(s, s[1:])) for s in seqs.values()),
                  "software": meta["gaitrig.recording"]["software"]}))
"#;
    let out = std::process::Command::new("python3").arg("-c").arg(script).arg(&path).output().unwrap();
    assert!(out.status.success(), "python reader failed: {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for id in &ids {
        assert_eq!(v["counts"][id], 30, "{v}");
    }
    assert_eq!(v["sizes"], serde_json::json!([[320, 180]]));
    assert_eq!(v["cal"][0][0], 1100.0);
    assert_eq!(v["cal"][1], "plumb_bob");
    assert_eq!(v["side"]["/frameset"], 9);
    assert_eq!(v["seqs_increase"], true);
    assert_eq!(v["software"], "gaitrig");
}

#[test]
fn truncated_files_read_up_to_the_last_chunk_and_recover_makes_them_complete() {
    let dir = tempfile::tempdir().unwrap();
    let (toml, ids, frames) = synthetic_frames(dir.path(), 60);
    let path = dir.path().join("full.mcap");
    record(&path, &toml, &ids, &frames, small_chunks());
    let full_bytes = std::fs::read(&path).unwrap();
    let full = Recording::open(&path).unwrap().index().unwrap();
    let largest = full.messages.iter().map(|m| m.len).max().unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
    for round in 0..12 {
        let cut = rng.random_range(8..full_bytes.len());
        let p = dir.path().join(format!("cut{round}.mcap"));
        std::fs::write(&p, &full_bytes[..cut]).unwrap();
        let ix = Recording::open(&p).unwrap().index().unwrap();
        let End::Truncated { good_len, reason } = &ix.end else { panic!("cut at {cut} reads as complete") };
        assert!(*good_len as usize <= cut);
        assert!(reason.contains("interrupted") || reason.contains("summary"), "{reason}");
        // What is read is exactly the beginning of the full file.
        assert!(ix.messages.len() <= full.messages.len());
        assert_eq!(ix.messages[..], full.messages[..ix.messages.len()]);
        // Nothing that ended more than one chunk before the cut is lost.
        let must_have = full.messages.iter().filter(|m| m.offset + m.len + (64 << 10) + largest + 4096 < cut).count();
        assert!(ix.messages.len() >= must_have, "cut {cut}: read {} of {must_have} messages", ix.messages.len());
        // recover: complete, indexed, with everything read and maybe more (salvaged).
        let out = dir.path().join(format!("rec{round}.mcap"));
        let report = gaitrig::record::recover::recover(&p, Some(&out)).unwrap();
        let rx = Recording::open(&out).unwrap().index().unwrap();
        assert!(rx.end.is_complete() && rx.summary, "cut {cut}: {:?}", rx.end);
        assert_eq!(rx.messages.len() as u64, report.messages);
        assert!(rx.messages.len() >= ix.messages.len());
        let rrec = Recording::open(&out).unwrap();
        let frec = Recording::open(&path).unwrap();
        for (a, b) in rx.cameras.iter().zip(&full.cameras) {
            assert_eq!(a.id, b.id);
            for (fa, fb) in a.frames.iter().zip(&b.frames) {
                assert_eq!((fa.sequence, fa.capture), (fb.sequence, fb.capture));
                assert_eq!(rrec.frame_bytes(fa), frec.frame_bytes(fb));
            }
        }
        // The metadata (rig config) survives.
        assert!(rx.metadata_named(gaitrig::record::META_RECORDING).is_some() || cut < 2000);
    }
    // In place, through gaitctl.
    let p = dir.path().join("inplace.mcap");
    std::fs::write(&p, &full_bytes[..full_bytes.len() * 2 / 3]).unwrap();
    let o = gaitctl(&["inspect", p.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("TRUNCATED"), "{}", text(&o));
    let o = gaitctl(&["recover", p.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let o = gaitctl(&["inspect", "--json", p.to_str().unwrap()]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["complete"], true);
    assert_eq!(v["indexed"], true);
}

#[test]
fn flipped_bytes_and_garbage_give_clear_errors_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let (toml, ids, frames) = synthetic_frames(dir.path(), 20);
    let path = dir.path().join("good.mcap");
    record(&path, &toml, &ids, &frames, small_chunks());
    let good = std::fs::read(&path).unwrap();
    let full = Recording::open(&path).unwrap().index().unwrap();

    // A flipped bit inside a JPEG is caught by the chunk CRC.
    let f = full.cameras[1].frames[5];
    let mut bad = good.clone();
    bad[f.offset + f.len / 2] ^= 0x10;
    let p = dir.path().join("flipped.mcap");
    std::fs::write(&p, &bad).unwrap();
    let e = Recording::open(&p).unwrap().index().unwrap_err().to_string();
    assert!(e.contains("CRC") && e.ends_with("flipped.mcap"), "{e}");
    let o = gaitctl(&["inspect", p.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(text(&o).contains("damaged") && text(&o).contains("flipped.mcap"), "{}", text(&o));

    // Replay checks the CRC too, lazily: frames before the damaged chunk go out, then a clear error.
    let clock: SharedClock = Arc::new(MockClock::new(MonoNs(1), 0));
    let opts = ReplayOptions { pace: Pace::Max, looping: false, verify: true };
    let file = ReplayFile::open(&p, opts, clock).unwrap();
    let mut cam = file.camera(&ids[1]).unwrap();
    cam.open().unwrap();
    cam.start().unwrap();
    let mut served = 0;
    let err = loop {
        match cam.next(Duration::from_millis(10)) {
            Ok(_) => served += 1,
            Err(e) => break e.to_string(),
        }
    };
    assert!(served <= 5 && err.contains("CRC") && err.ends_with("flipped.mcap"), "{served}: {err}");

    // Garbage.
    let p = dir.path().join("garbage.mcap");
    std::fs::write(&p, b"this is a text file, not a recording\n").unwrap();
    let e = Recording::open(&p).unwrap().index().unwrap_err().to_string();
    assert!(e.contains("not an MCAP") && e.ends_with("garbage.mcap"), "{e}");
    let p = dir.path().join("empty.mcap");
    std::fs::write(&p, b"").unwrap();
    assert!(Recording::open(&p).and_then(|r| r.index()).is_err());
    let e = gaitctl(&["inspect", dir.path().join("missing.mcap").to_str().unwrap()]);
    assert!(!e.status.success() && text(&e).contains("missing.mcap"), "{}", text(&e));

    // Random mutations anywhere (headers, lengths, chunk records, summary): Ok or a clear error.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xF1);
    let p = dir.path().join("mutant.mcap");
    for _ in 0..300 {
        let mut m = good.clone();
        for _ in 0..rng.random_range(1..4) {
            let i = rng.random_range(0..m.len());
            m[i] = rng.random();
        }
        if rng.random_bool(0.2) {
            let cut = rng.random_range(0..m.len());
            m.truncate(cut);
        }
        std::fs::write(&p, &m).unwrap();
        let r = Recording::open(&p).unwrap();
        for opts in [IndexOptions::default(), IndexOptions { verify_crc: false, salvage: true }] {
            if let Err(e) = r.index_with(opts) {
                assert!(e.to_string().ends_with("mutant.mcap"), "{e}");
            }
        }
    }
}

/// A 2 MiB tmpfs under `dir`, unmounted on drop; `None` (the test is
/// skipped) where mounting is not allowed.
struct SmallDisk(PathBuf);
impl SmallDisk {
    fn mount(dir: &Path) -> Option<SmallDisk> {
        let mnt = dir.join("small");
        std::fs::create_dir(&mnt).ok()?;
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=2m", "tmpfs"])
            .arg(&mnt)
            .output()
            .is_ok_and(|o| o.status.success());
        if !ok {
            eprintln!("SKIPPED: cannot mount a 2 MiB tmpfs here (needs root and mount permission)");
            return None;
        }
        Some(SmallDisk(mnt))
    }
}
impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg("-l").arg(&self.0).output();
    }
}

#[test]
fn disk_full_ends_the_recording_cleanly_reports_it_and_capture_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let Some(small) = SmallDisk::mount(dir.path()) else { return };
    let mnt = small.0.clone();
    let (toml, ids, frames) = synthetic_frames(dir.path(), 200);
    let path = mnt.join("full.mcap");
    let clock = Arc::new(MockClock::new(MonoNs(0), 0));
    let opts = RecorderOptions { slots: 8, slot_bytes: 256 << 10, writer: small_chunks(), ..Default::default() };
    let rec = Recorder::start(&path, &toml, &ids, opts, clock.clone()).unwrap();
    let mut offered = 0u64;
    'feed: for round in 0..20u64 {
        for i in 0..frames[0].len() {
            for (c, cam) in frames.iter().enumerate() {
                let (m, data) = &cam[i];
                let mut m = *m;
                m.sequence += round * 200;
                m.capture = m.capture.add_ns(round * 4_000_000_000);
                clock.set(m.capture);
                // The tap returns at once whatever the disk does.
                rec.frame(&header_of(&ids[c], c, &m, data.len()), data);
                offered += 1;
            }
            // Pace like a camera, so the recorder keeps up until the disk is full.
            std::thread::sleep(Duration::from_micros(300));
            if rec.stats().state == RecorderState::Failed && offered > 200 {
                // Capture goes on: keep offering frames for a while after the failure.
                for (c, cam) in frames.iter().enumerate() {
                    for (m, data) in cam.iter().take(20) {
                        rec.frame(&header_of(&ids[c], c, m, data.len()), data);
                    }
                }
                break 'feed;
            }
        }
    }
    let s = rec.stats();
    assert_eq!(s.state, RecorderState::Failed, "2 MiB must fill up: {s:?}");
    let err = s.error.clone().unwrap();
    assert!(err.contains("disk full") && err.contains("capture continues") && err.ends_with("full.mcap"), "{err}");
    assert!(s.cameras.iter().all(|c| c.not_recorded >= 20), "frames after the end are counted: {s:?}");
    let fin = rec.finish();
    assert_eq!(fin.state, RecorderState::Failed);
    // The file is a complete MCAP up to its last chunk, and readable.
    let ix = Recording::open(&path).unwrap().index().unwrap();
    assert!(ix.end.is_complete(), "{:?}", ix.end);
    let in_file: u64 = ix.cameras.iter().map(|c| c.frames.len() as u64).sum();
    let written: u64 = fin.cameras.iter().map(|c| c.written).sum();
    assert!(in_file > 0 && in_file <= written, "{in_file} in the file, {written} written");
}

fn wait_recorder(d: &Gaitd, state: RecorderState) -> Status {
    for _ in 0..300 {
        let v = d.status_json();
        if v.recorder().map(|r| r.state) == Some(state) {
            return v;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("recorder never reached {state:?}");
}

#[test]
fn gaitd_records_with_start_record_and_survives_kill_9() {
    let dir = tempfile::tempdir().unwrap();
    let config = write_rig(dir.path(), |t| small_mode(t, 320, 180, 3));
    let d = Gaitd::spawn(dir.path(), &config, &prefix("record"));
    let file = dir.path().join("run1.mcap");
    let o = d.ctl(&["start", "--record", file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    std::thread::sleep(Duration::from_millis(1500));
    let o = d.ctl(&["status"]);
    assert!(text(&o).contains("recorder"), "{}", text(&o));
    assert!(d.ctl(&["stop"]).status.success());
    let status = wait_recorder(&d, RecorderState::Finished);
    // Zero loss: every published frame is in the file.
    let i: serde_json::Value =
        serde_json::from_slice(&gaitctl(&["inspect", "--json", file.to_str().unwrap()]).stdout).unwrap();
    assert_eq!(i["complete"], true);
    for (cam, st) in i["cameras"].as_array().unwrap().iter().zip(&status.cameras) {
        assert_eq!(cam["frames"], st.frames, "{cam} vs {st:?}");
        assert_eq!(cam["lost"], 0);
        assert!(cam["frames"].as_u64().unwrap() >= 60);
    }
    // A second start with the same file refuses to overwrite it.
    let o = d.ctl(&["start", "--record", file.to_str().unwrap()]);
    assert!(!o.status.success() && text(&o).contains("already exists"), "{}", text(&o));

    assert_eq!(d.shutdown().code(), Some(0));

    // kill -9 while recording: the file reads up to its last chunk, about a second at most is lost.
    // (A fresh daemon: a second run in one daemon is covered by the spine's tests.)
    let sub = dir.path().join("second");
    std::fs::create_dir(&sub).unwrap();
    let d = Gaitd::spawn(&sub, &config, &prefix("record-kill"));
    let file2 = dir.path().join("run2.mcap");
    let o = d.ctl(&["start", "--record", file2.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    std::thread::sleep(Duration::from_millis(2200));
    let v = d.status_json();
    let pid = d.child.id() as i32;
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), nix::sys::signal::Signal::SIGKILL).unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let ix = Recording::open(&file2).unwrap().index().unwrap();
    assert!(!ix.end.is_complete());
    for (cam, st) in ix.cameras.iter().zip(&v.cameras) {
        let published = st.frames;
        assert!(
            cam.frames.len() as u64 + 60 >= published,
            "{}: {} frames in the file, {published} published before the kill",
            cam.id,
            cam.frames.len()
        );
    }
    let o = gaitctl(&["recover", file2.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(Recording::open(&file2).unwrap().index().unwrap().end.is_complete());
}

#[test]
fn gaitctl_replay_publishes_like_live_with_the_replay_flag() {
    let dir = tempfile::tempdir().unwrap();
    let (toml, ids, frames) = synthetic_frames(dir.path(), 40);
    let path = dir.path().join("trial.mcap");
    record(&path, &toml, &ids, &frames, WriterOptions::default());
    let prefix = prefix("replay");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_gaitctl"))
        .args(["replay", "--loop", "--speed", "1", "--service-prefix", &prefix])
        .arg(&path)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    struct Kill<'a>(&'a mut std::process::Child);
    impl Drop for Kill<'_> {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let guard = Kill(&mut child);
    gaitrig::publish::quiet_iceoryx2();
    let node = gaitrig::publish::node("test-replay").unwrap();
    let buffer = gaitrig::config::PublishSection::default().subscriber_buffer;
    let mut subs = Vec::new();
    for id in &ids {
        let t0 = std::time::Instant::now();
        let sub = loop {
            match gaitrig::publish::CameraSubscriber::open(&node, &prefix, id, buffer) {
                Ok(s) => break s,
                Err(_) if t0.elapsed() < Duration::from_secs(20) => std::thread::sleep(Duration::from_millis(20)),
                Err(e) => panic!("replay never created its services: {e}"),
            }
        };
        subs.push(sub);
    }
    let span = frames[0].len() as u64;
    let mut got = vec![0usize; ids.len()];
    let t0 = std::time::Instant::now();
    while got.iter().any(|&n| n < 50) {
        assert!(t0.elapsed() < Duration::from_secs(30), "too few frames: {got:?}");
        for (c, sub) in subs.iter().enumerate() {
            let _ = sub.wait(Duration::from_millis(5));
            while let Some(s) = sub.receive().unwrap() {
                let h = *s.user_header();
                h.validate().unwrap();
                assert_eq!(h.camera_id_str(), ids[c]);
                assert!(h.flags & flags::REPLAY != 0);
                // Which recorded frame it is: sequences repeat shifted by one span per pass.
                let first = frames[c][0].0.sequence;
                let k = ((h.sequence - first) % span) as usize;
                let (m, data) = &frames[c][k];
                assert_eq!(s.payload(), data.as_slice(), "{} seq {}", ids[c], h.sequence);
                assert_eq!(h.flags, m.flags | flags::REPLAY);
                assert_eq!((h.width, h.height, h.payload_len as usize), (m.width, m.height, data.len()));
                if h.sequence < first + span {
                    assert_eq!(h.capture_mono_ns, m.capture.0);
                    assert_eq!(h.capture_realtime_ns, m.capture.0 as i64 + REALTIME_OFFSET);
                }
                got[c] += 1;
            }
        }
    }
    drop(guard);
}

#[test]
fn gaitd_disk_full_shows_in_status_and_capture_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let Some(small) = SmallDisk::mount(dir.path()) else { return };
    let mnt = small.0.clone();
    let config = write_rig(dir.path(), |t| small_mode(t, 640, 360, 3));
    let d = Gaitd::spawn(dir.path(), &config, &prefix("diskfull"));
    let file = mnt.join("run.mcap");
    let o = d.ctl(&["start", "--record", file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let failed = wait_recorder(&d, RecorderState::Failed);
    let err = failed.recorder().unwrap().error.clone().unwrap();
    assert!(err.contains("disk full") && err.ends_with("run.mcap"), "{err}");
    // Capture goes on: every camera keeps publishing after the recording ended.
    let before: Vec<u64> = failed.cameras.iter().map(|c| c.frames).collect();
    std::thread::sleep(Duration::from_millis(700));
    let o = d.ctl(&["status"]);
    assert!(text(&o).contains("disk full"), "gaitctl status shows the error: {}", text(&o));
    let v = d.status_json();
    assert!(v.capturing);
    for (c, b) in v.cameras.iter().zip(&before) {
        assert!(c.frames >= b + 30, "{}: capture stalled after disk full", c.id);
        assert_eq!(c.lost, 0, "{}", c.id);
    }
    assert!(v.recorder().unwrap().cameras[0].not_recorded > 0);
    assert!(d.ctl(&["stop"]).status.success());
    // The file is closed and readable.
    let ix = Recording::open(&file).unwrap().index().unwrap();
    assert!(ix.end.is_complete(), "{:?}", ix.end);
    assert!(ix.cameras.iter().all(|c| !c.frames.is_empty()));
    assert_eq!(d.shutdown().code(), Some(0));
}

mod fuzz_style {
    //! Property test: any mutation of a valid recording (bytes overwritten,
    //! inserted, removed, or the file cut) reads as Ok or as an error that names
    //! the file; the reader never panics and never reads out of bounds.
    use super::*;
    use proptest::prelude::*;
    use std::sync::OnceLock;

    fn sample() -> &'static (tempfile::TempDir, Vec<u8>) {
        static S: OnceLock<(tempfile::TempDir, Vec<u8>)> = OnceLock::new();
        S.get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let (toml, ids, frames) = synthetic_frames(dir.path(), 6);
            let path = dir.path().join("seed.mcap");
            record(&path, &toml, &ids, &frames, WriterOptions { chunk_bytes: 16 << 10, ..WriterOptions::default() });
            let bytes = std::fs::read(&path).unwrap();
            (dir, bytes)
        })
    }

    #[derive(Debug, Clone)]
    enum Edit {
        Set(usize, u8),
        Insert(usize, Vec<u8>),
        Remove(usize, usize),
        Cut(usize),
    }

    fn edit() -> impl Strategy<Value = Edit> {
        prop_oneof![
            (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Set(i, b)),
            (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..16)).prop_map(|(i, v)| Edit::Insert(i, v)),
            (any::<usize>(), 1usize..64).prop_map(|(i, n)| Edit::Remove(i, n)),
            any::<usize>().prop_map(Edit::Cut),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]
        #[test]
        fn mutated_recordings_never_panic_the_reader(edits in proptest::collection::vec(edit(), 1..5)) {
            let (dir, good) = sample();
            let mut m = good.clone();
            for e in edits {
                let n = m.len().max(1);
                match e {
                    Edit::Set(i, b) => { if let Some(x) = m.get_mut(i % n) { *x = b; } }
                    Edit::Insert(i, v) => { let at = (i % n).min(m.len()); m.splice(at..at, v); }
                    Edit::Remove(i, k) => { let at = (i % n).min(m.len()); let end = (at + k).min(m.len()); m.drain(at..end); }
                    Edit::Cut(i) => m.truncate(i % n),
                }
            }
            let p = dir.path().join(format!("mutant-{}.mcap", std::process::id()));
            std::fs::write(&p, &m).unwrap();
            let rec = Recording::open(&p).unwrap();
            for opts in [IndexOptions::default(), IndexOptions { verify_crc: false, salvage: true }] {
                match rec.index_with(opts) {
                    Ok(ix) => {
                        for c in &ix.cameras {
                            for f in &c.frames {
                                prop_assert!(f.offset + f.len <= m.len());
                                prop_assert_eq!(rec.frame_bytes(f).len(), f.len);
                            }
                        }
                        let _ = gaitrig::record::inspect::summarise(p.clone(), &rec, &ix).to_text();
                    }
                    Err(e) => prop_assert!(e.to_string().ends_with(".mcap"), "{}", e),
                }
            }
        }
    }
}

#[test]
fn framesets_of_the_sync_engine_are_recorded_through_the_sink() {
    use gaitrig::daemon::tap::FramesetSink;
    use gaitrig::sync::frameset::{Frameset, camera_flags};
    use gaitrig::sync::tap::ChannelSink;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fs.mcap");
    let ids: Vec<String> = ["a", "b", "c"].iter().map(|s| s.to_string()).collect();
    let clock = Arc::new(MockClock::new(MonoNs(0), 0));
    let opts = RecorderOptions { slots: 4, slot_bytes: 4096, ..RecorderOptions::default() };
    let rec = Recorder::start(&path, "", &ids, opts, clock).unwrap();
    let (tx, rx) = crossbeam_channel::bounded::<Frameset>(8);
    let mut sink = gaitrig::record::recorder::RecordingFramesetSink::new(
        rec.clone(),
        ids.clone(),
        Some(Box::new(ChannelSink(tx))),
    );
    let mut fs = Frameset::empty(3, 16_666_667, 4_000_000);
    fs.tick_id = 9;
    fs.tick_mono_ns = 1_000_000_000;
    for (i, seq) in [(0usize, 41u64), (2, 40)] {
        fs.cameras[i].sequence = seq;
        fs.cameras[i].capture_mono_ns = 999_000_000 + i as u64;
        fs.cameras[i].exposure_mono_ns = 998_000_000 + i as u64;
        fs.cameras[i].flags |= camera_flags::PRESENT;
    }
    fs.present = 2;
    sink.publish(&fs).unwrap();
    assert_eq!(rx.try_recv().unwrap().tick_id, 9, "the frameset is passed on");
    drop(sink);
    rec.capture_stopped();
    assert_eq!(rec.finish().framesets, 1);
    let r = Recording::open(&path).unwrap();
    let ix = r.index().unwrap();
    let m = ix.messages_on("/frameset").next().unwrap();
    assert_eq!(m.log_time, 1_000_000_000);
    let f = FramesetRecord::parse(r.message_bytes(m)).unwrap();
    assert_eq!(f.tick, 9);
    assert_eq!(
        f.members.iter().map(|m| (m.camera.as_str(), m.sequence)).collect::<Vec<_>>(),
        vec![("a", 41), ("c", 40)]
    );
    assert_eq!(f.members[1].exposure_ns, Some(998_000_002));
    assert_eq!(f.missing, vec!["b".to_string()]);
}
