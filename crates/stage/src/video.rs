//! Footage that gaitd did not record: one video file per camera (H.264,
//! MJPEG, anything FFmpeg decodes), frame-aligned, decoded by the `ffmpeg`
//! program (Debian's `ffmpeg` package).
//!
//! Why the FFmpeg CLI and not OpenCV's videoio: the stage's OpenCV build has
//! no videoio module (adding it regenerates the OpenCV bindings for every
//! crate that links OpenCV), and `ffprobe`/`ffmpeg -vf showinfo` give each
//! decoded frame's presentation time, so a frame the decoder drops (a
//! corrupt frame) is a gap that can be named, not a silent shift of every
//! later frame against the other cameras.
//!
//! [`VideoSet::open`] probes every file (`ffprobe`): all must have the same
//! frame rate (a different one is [`VideoError::Rate`], naming both files
//! and rates); different lengths are trimmed to the shortest, and
//! [`VideoSet::trim`] says so. [`VideoSet::frames`] then decodes all files
//! at once (one `ffmpeg` per file, each read by a named thread into a
//! bounded queue of two frames: the decoders wait for the slowest consumer)
//! and hands over frame index by frame index every camera's BGR image, or
//! `None` where that camera's decoder produced no frame at that time. A
//! frame's index is its presentation time times the rate, rounded, counted
//! from the file's first frame.
//!
//! ```no_run
//! use gaitrig_stage::video::VideoSet;
//! let set = VideoSet::open(&["cam0.mp4".into(), "cam1.mp4".into()]).unwrap();
//! set.frames(&mut |index, images| {
//!     let present = images.iter().filter(|i| i.is_some()).count();
//!     println!("frame {index}: {present} images");
//!     true
//! })
//! .unwrap();
//! ```

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// Errors of video input.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    /// `ffprobe`/`ffmpeg` cannot be run.
    #[error("cannot run {program} (install Debian's ffmpeg package): {source}")]
    Tool {
        /// The program.
        program: &'static str,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a video FFmpeg can read.
    #[error("not a readable video ({detail}): {}", path.display())]
    Probe {
        /// What ffprobe said.
        detail: String,
        /// The file.
        path: PathBuf,
    },
    /// Two videos have different frame rates.
    #[error(
        "videos have different frame rates: {} fps ({}) and {} fps ({}); frame-aligned videos must share one",
        rate_a, path_a.display(), rate_b, path_b.display()
    )]
    Rate {
        /// First rate.
        rate_a: f64,
        /// First file.
        path_a: PathBuf,
        /// Second rate.
        rate_b: f64,
        /// Second file.
        path_b: PathBuf,
    },
    /// Reading the decoder's output failed.
    #[error("decoding failed: {source}: {}", path.display())]
    Decode {
        /// Why.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
}

/// One probed video.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoInfo {
    /// The file.
    pub path: PathBuf,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Frame rate, Hz.
    pub fps: f64,
    /// Frames (from the container, or counted by ffprobe).
    pub frames: u64,
    /// The codec.
    pub codec: String,
}

/// What [`VideoSet::frames`] hands each frame to: its number and one
/// packed BGR image per video (`None`: the decoder gave none); `false` stops.
pub type FrameSink<'a> = dyn FnMut(u64, &[Option<Vec<u8>>]) -> bool + 'a;

/// Frame-aligned videos, one per camera.
#[derive(Debug, Clone)]
pub struct VideoSet {
    /// Per camera.
    pub videos: Vec<VideoInfo>,
    /// Frames used (the shortest video's).
    pub frames: u64,
}

fn rate(s: &str) -> Option<f64> {
    let (a, b) = s.split_once('/').unwrap_or((s, "1"));
    let (a, b): (f64, f64) = (a.trim().parse().ok()?, b.trim().parse().ok()?);
    (b > 0.0 && a > 0.0).then(|| a / b)
}

/// Probes one file with `ffprobe`.
pub fn probe(path: &Path) -> Result<VideoInfo, VideoError> {
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0", "-count_packets", "-show_entries"])
        .arg("stream=width,height,r_frame_rate,avg_frame_rate,nb_frames,nb_read_packets,codec_name")
        .args(["-of", "json"])
        .arg(path)
        .output()
        .map_err(|source| VideoError::Tool { program: "ffprobe", source })?;
    let probe_err = |detail: String| VideoError::Probe { detail, path: path.into() };
    if !out.status.success() {
        return Err(probe_err(String::from_utf8_lossy(&out.stderr).trim().to_string()));
    }
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).map_err(|e| probe_err(format!("ffprobe output is not JSON: {e}")))?;
    let s = v["streams"].get(0).ok_or_else(|| probe_err("no video stream".into()))?;
    let num = |k: &str| s[k].as_u64().or_else(|| s[k].as_str().and_then(|t| t.parse().ok()));
    let (Some(width), Some(height)) = (num("width"), num("height")) else {
        return Err(probe_err("no frame size".into()));
    };
    let fps = s["avg_frame_rate"]
        .as_str()
        .and_then(rate)
        .or_else(|| s["r_frame_rate"].as_str().and_then(rate))
        .ok_or_else(|| probe_err("no frame rate".into()))?;
    let frames = num("nb_read_packets").or_else(|| num("nb_frames")).unwrap_or(0);
    Ok(VideoInfo {
        path: path.into(),
        width: width as u32,
        height: height as u32,
        fps,
        frames,
        codec: s["codec_name"].as_str().unwrap_or("").to_string(),
    })
}

impl VideoSet {
    /// Probes every file and checks that they can be aligned.
    pub fn open(paths: &[PathBuf]) -> Result<VideoSet, VideoError> {
        let videos = paths.iter().map(|p| probe(p)).collect::<Result<Vec<_>, _>>()?;
        if let Some(a) = videos.first() {
            for b in &videos[1..] {
                if (a.fps - b.fps).abs() > 1e-3 * a.fps {
                    return Err(VideoError::Rate {
                        rate_a: a.fps,
                        path_a: a.path.clone(),
                        rate_b: b.fps,
                        path_b: b.path.clone(),
                    });
                }
            }
        }
        let frames = videos.iter().map(|v| v.frames).min().unwrap_or(0);
        Ok(VideoSet { videos, frames })
    }

    /// The trim, when the videos differ in length: a sentence for the report.
    pub fn trim(&self) -> Option<String> {
        let longest = self.videos.iter().map(|v| v.frames).max()?;
        (longest != self.frames).then(|| {
            let lens: Vec<String> = self
                .videos
                .iter()
                .map(|v| {
                    format!("{} ({} frames)", v.path.file_name().map_or("?".into(), |n| n.to_string_lossy()), v.frames)
                })
                .collect();
            format!(
                "videos differ in length ({}); all are trimmed to the first {} frames",
                lens.join(", "),
                self.frames
            )
        })
    }

    /// The frame rate.
    pub fn fps(&self) -> f64 {
        self.videos.first().map_or(0.0, |v| v.fps)
    }

    /// Decodes every video and calls `on(index, images)` for each frame
    /// index `0..frames` in order, `images[c]` camera `c`'s packed BGR
    /// frame or `None`; `on` returns false to stop early.
    pub fn frames(&self, on: &mut FrameSink<'_>) -> Result<(), VideoError> {
        let n = self.videos.len();
        let mut rx = Vec::with_capacity(n);
        let mut children = Vec::with_capacity(n);
        for (c, v) in self.videos.iter().enumerate() {
            let (tx, r) = crossbeam_channel::bounded::<Result<(u64, Vec<u8>), VideoError>>(2);
            let mut child = Command::new("ffmpeg")
                .args(["-hide_banner", "-nostdin", "-v", "info", "-i"])
                .arg(&v.path)
                .args([
                    "-map",
                    "0:v:0",
                    "-fps_mode",
                    "passthrough",
                    "-vf",
                    "showinfo",
                    "-f",
                    "rawvideo",
                    "-pix_fmt",
                    "bgr24",
                    "-",
                ])
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .map_err(|source| VideoError::Tool { program: "ffmpeg", source })?;
            let (Some(mut stdout), Some(stderr)) = (child.stdout.take(), child.stderr.take()) else {
                return Err(VideoError::Tool { program: "ffmpeg", source: std::io::Error::other("no pipes") });
            };
            let (ptx, prx) = crossbeam_channel::unbounded::<f64>();
            let path = v.path.clone();
            let _ = std::thread::Builder::new().name(format!("ffmpeg-log-{c}")).spawn(move || {
                // showinfo: "... n:  12 pts:  12288 pts_time:0.2 ..." per decoded frame.
                for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                    if let Some(t) = line.split("pts_time:").nth(1).and_then(|r| r.split_whitespace().next())
                        && let Ok(t) = t.parse::<f64>()
                    {
                        let _ = ptx.send(t);
                    }
                }
            });
            let (w, h, fps) = (v.width as usize, v.height as usize, v.fps);
            let spawned = std::thread::Builder::new().name(format!("ffmpeg-{c}")).spawn(move || {
                let mut first: Option<f64> = None;
                loop {
                    let mut buf = vec![0u8; w * h * 3];
                    match stdout.read_exact(&mut buf) {
                        Ok(()) => {}
                        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => break,
                        Err(source) => {
                            let _ = tx.send(Err(VideoError::Decode { source, path: path.clone() }));
                            break;
                        }
                    }
                    // The frame's time comes on the log; if it never does, count on.
                    let t = prx.recv_timeout(std::time::Duration::from_secs(10)).ok();
                    let t0 = *first.get_or_insert(t.unwrap_or(0.0));
                    let index = t.map(|t| ((t - t0) * fps).round().max(0.0) as u64);
                    let Some(index) = index else { break };
                    if tx.send(Ok((index, buf))).is_err() {
                        break;
                    }
                }
            });
            if let Err(source) = spawned {
                return Err(VideoError::Tool { program: "ffmpeg", source });
            }
            rx.push(r);
            children.push(child);
        }
        let mut pending: Vec<Option<(u64, Vec<u8>)>> = vec![None; n];
        let mut done = vec![false; n];
        let mut result = Ok(());
        'frames: for k in 0..self.frames {
            let mut images: Vec<Option<Vec<u8>>> = vec![None; n];
            for c in 0..n {
                loop {
                    if pending[c].is_none() && !done[c] {
                        match rx[c].recv() {
                            Ok(Ok(f)) => pending[c] = Some(f),
                            Ok(Err(e)) => {
                                result = Err(e);
                                break 'frames;
                            }
                            Err(_) => done[c] = true,
                        }
                    }
                    match pending[c].take() {
                        Some((i, _)) if i < k => continue, // a duplicate time: dropped
                        Some((i, buf)) if i == k => {
                            images[c] = Some(buf);
                            break;
                        }
                        other => {
                            pending[c] = other;
                            break;
                        }
                    }
                }
            }
            if !on(k, &images) {
                break;
            }
        }
        drop(rx);
        for mut c in children {
            let _ = c.kill();
            let _ = c.wait();
        }
        result
    }
}
