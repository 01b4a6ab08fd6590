//! Where the stage's framesets come from: a recording, or the running rig.
//!
//! From a recording the frameset assembly of the live rig is re-run: the
//! same [`Assembler`] settings, offsets and de-jittering as
//! [`gaitrig_capture::sync::tap::sync_settings`] derives from the recorded rig
//! configuration, fed each camera's frames in capture order. The JPEGs are
//! handed over straight from the memory-mapped file.
//!
//! Live, the stage subscribes to `<prefix>/frameset` and to each camera's
//! MJPEG service on one thread; it drains the cameras every 2 ms into a ring
//! of each camera's newest [`LIVE_RING`] frames (buffers reused), so the
//! frames of a frameset, which are published before it, are at hand when it
//! arrives. A frame that is not (its subscriber buffer overflowed while the
//! stage was starved of CPU) is counted in [`LiveInput::images_not_found`].

use std::collections::{HashMap, VecDeque};
use std::time::Duration;

use super::StageError;
use gaitrig_capture::publish::CameraSubscriber;
use gaitrig_capture::sync::assemble::Assembler;
use gaitrig_capture::sync::publish::{RecordSubscriber, frameset_service};
use gaitrig_core::clock::{Dejitter, MonoNs, SharedClock};
use gaitrig_core::frameset::Frameset;
use gaitrig_record::reader::Recording;

/// A frameset handed to the stage: its tick time and, per rig camera in
/// order, the camera id and its JPEG (`None`: missing).
pub type FramesetImages<'a> = (u64, &'a [(&'a str, Option<&'a [u8]>)]);

/// What reading a recording found.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RecordingInput {
    /// Camera ids, in rig order.
    pub cameras: Vec<String>,
    /// The recorded rig configuration (TOML), when present.
    #[serde(skip)]
    pub rig_config: Option<String>,
    /// Framesets assembled.
    pub framesets: u64,
    /// Framesets with every camera present.
    pub complete: u64,
    /// The recording ends cleanly (else it was read up to its last complete chunk).
    pub file_complete: bool,
}

/// The rig configuration a recording carries, parsed.
pub fn recorded_rig(rec: &Recording) -> Result<Option<(String, gaitrig_core::config::RigConfig)>, StageError> {
    let index = rec.index()?;
    let Some(text) = index.metadata_named(gaitrig_record::META_RECORDING).and_then(|m| m.get("rig_config")).cloned()
    else {
        return Ok(None);
    };
    let cfg = gaitrig_core::config::parse(&text, rec.path()).map_err(|source| StageError::RigConfig { source })?;
    Ok(Some((text, cfg)))
}

/// Assembles the framesets of a recording and hands each to `on`, in tick order.
pub fn from_recording(
    rec: &Recording,
    on: &mut dyn FnMut(FramesetImages<'_>) -> Result<(), StageError>,
) -> Result<RecordingInput, StageError> {
    let path = rec.path();
    let index = rec.index()?;
    if index.cameras.iter().all(|c| c.frames.is_empty()) {
        return Err(StageError::NoFrames { path: path.to_path_buf() });
    }
    let rig = recorded_rig(rec)?;
    // The recorded rig's settings when it matches the tracks, else a rig at
    // the tracks' own median frame period without offsets.
    let tracks: Vec<_> = match &rig {
        Some((_, cfg)) => {
            cfg.cameras.iter().map(|c| index.camera(&c.id).cloned().unwrap_or_else(|| empty_track(&c.id))).collect()
        }
        None => index.cameras.clone(),
    };
    let settings = match &rig {
        Some((_, cfg)) => gaitrig_capture::sync::tap::sync_settings(cfg),
        None => {
            let period = median_period(&tracks).unwrap_or(16_666_667);
            gaitrig_capture::sync::tap::SyncSettings::raw(
                gaitrig_capture::sync::assemble::AssemblerConfig::for_period(tracks.len(), period),
                gaitrig_core::clock::CameraOffsets::zero(tracks.len()),
            )
        }
    };
    let mut dejitter: Vec<Dejitter> =
        settings.dejitter_periods_ns.iter().map(|&p| Dejitter::new(p, 256, 16, (p / 4).max(1))).collect();
    let mut asm = Assembler::new(settings.assembler.clone())?;
    let by_seq: Vec<HashMap<u64, usize>> =
        tracks.iter().map(|t| t.frames.iter().enumerate().map(|(i, f)| (f.sequence, i)).collect()).collect();
    let ids: Vec<String> = tracks.iter().map(|t| t.id.clone()).collect();

    // Merge the tracks in capture order.
    let mut order: Vec<(u64, usize, usize)> = Vec::with_capacity(tracks.iter().map(|t| t.frames.len()).sum());
    for (c, t) in tracks.iter().enumerate() {
        order.extend(t.frames.iter().enumerate().map(|(i, f)| (f.capture.0, c, i)));
    }
    order.sort_unstable();

    let mut out = RecordingInput {
        cameras: ids.clone(),
        rig_config: rig.as_ref().map(|(t, _)| t.clone()),
        framesets: 0,
        complete: 0,
        file_complete: index.end.is_complete(),
    };
    let mut failure: Option<StageError> = None;
    let mut emit = |fs: &Frameset| {
        if failure.is_some() {
            return;
        }
        out.framesets += 1;
        out.complete += u64::from(fs.is_complete());
        let images: Vec<(&str, Option<&[u8]>)> = ids
            .iter()
            .enumerate()
            .map(|(c, id)| {
                let jpeg = fs
                    .is_present(c)
                    .then(|| by_seq[c].get(&fs.cameras[c].sequence))
                    .flatten()
                    .map(|&i| rec.frame_bytes(&tracks[c].frames[i]));
                (id.as_str(), jpeg)
            })
            .collect();
        if let Err(e) = on((fs.tick_mono_ns, &images)) {
            failure = Some(e);
        }
    };
    for (capture, c, i) in order {
        let f = &tracks[c].frames[i];
        let fitted = match dejitter.get_mut(c) {
            Some(d) => d.correct(f.sequence, f.capture),
            None => f.capture,
        };
        let exposure = settings.offsets.correct(c, fitted);
        asm.push(c, f.sequence, f.capture, exposure, MonoNs(capture));
        asm.poll(MonoNs(capture), &mut emit);
    }
    asm.flush(&mut emit);
    match failure {
        Some(e) => Err(e),
        None => Ok(out),
    }
}

fn empty_track(id: &str) -> gaitrig_record::reader::CameraTrack {
    gaitrig_record::reader::CameraTrack {
        id: id.to_string(),
        channel_id: 0,
        camera_index: 0,
        width: 0,
        height: 0,
        fourcc: 0,
        flags: 0,
        frames: Vec::new(),
    }
}

fn median_period(tracks: &[gaitrig_record::reader::CameraTrack]) -> Option<u64> {
    let mut d: Vec<u64> = tracks
        .iter()
        .flat_map(|t| t.frames.windows(2).map(|w| w[1].capture.0.saturating_sub(w[0].capture.0)))
        .collect();
    if d.is_empty() {
        return None;
    }
    let mid = d.len() / 2;
    Some(*d.select_nth_unstable(mid).1).filter(|&p| p > 0)
}

/// Frames kept per camera while waiting for their frameset.
pub const LIVE_RING: usize = 16;

/// What a live run saw.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LiveInput {
    /// Framesets received.
    pub framesets: u64,
    /// Frames of a frameset no longer (or not yet) in the ring.
    pub images_not_found: u64,
}

/// Takes framesets from the running rig until `framesets` have arrived or
/// `idle` passes without one; hands each to `on`.
pub fn live(
    prefix: &str,
    cameras: &[String],
    buffer: usize,
    framesets: u64,
    idle: Duration,
    clock: &SharedClock,
    on: &mut dyn FnMut(FramesetImages<'_>) -> Result<(), StageError>,
) -> Result<LiveInput, StageError> {
    let node = gaitrig_capture::publish::node(&format!("stage-{}", std::process::id()))?;
    let subs = cameras
        .iter()
        .map(|id| CameraSubscriber::open(&node, prefix, id, buffer.max(1)))
        .collect::<Result<Vec<_>, _>>()?;
    let fs_sub = RecordSubscriber::<Frameset>::open(
        &format!("stage-fs-{}", std::process::id()),
        &frameset_service(prefix),
        256,
    )?;
    // (sequence, jpeg) per camera, newest last; buffers are reused.
    let mut rings: Vec<VecDeque<(u64, Vec<u8>)>> = cameras.iter().map(|_| VecDeque::with_capacity(LIVE_RING)).collect();
    let mut out = LiveInput::default();
    let mut last = clock.now();
    // Drain the cameras at every turn, not only when a frameset comes, so
    // that their (small) subscriber buffers never overflow while we wait.
    let drain = |rings: &mut Vec<VecDeque<(u64, Vec<u8>)>>| -> Result<(), StageError> {
        for (sub, ring) in subs.iter().zip(rings.iter_mut()) {
            while let Some(s) = sub.receive()? {
                let mut buf = if ring.len() >= LIVE_RING {
                    ring.pop_front().map(|(_, b)| b).unwrap_or_default()
                } else {
                    Vec::new()
                };
                buf.clear();
                buf.extend_from_slice(s.payload());
                ring.push_back((s.user_header().sequence, buf));
            }
        }
        Ok(())
    };
    while out.framesets < framesets {
        drain(&mut rings)?;
        let Some(fs) = fs_sub.next(Duration::from_millis(2))? else {
            if clock.now().0.saturating_sub(last.0) > idle.as_nanos() as u64 {
                break;
            }
            continue;
        };
        last = clock.now();
        drain(&mut rings)?;
        out.framesets += 1;
        let images: Vec<(&str, Option<&[u8]>)> = cameras
            .iter()
            .enumerate()
            .map(|(c, id)| {
                let jpeg = if fs.is_present(c) {
                    let seq = fs.cameras[c].sequence;
                    let found = rings[c].iter().find(|(s, _)| *s == seq).map(|(_, b)| b.as_slice());
                    out.images_not_found += u64::from(found.is_none());
                    found
                } else {
                    None
                };
                (id.as_str(), jpeg)
            })
            .collect();
        on((fs.tick_mono_ns, &images))?;
    }
    Ok(out)
}
