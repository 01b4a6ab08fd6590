//! The 2D detector of `gaitstage run`: the BlazePose worker pool
//! ([`gaitrig::pose::blazepose`]) behind the stage's [`Detector2d`].
//!
//! Each frameset's images are submitted together (tracking mode: every
//! camera is its own stream, always on the same worker) and then waited
//! for, so the workers share a frameset between them. Timestamps are the
//! frame's time at the source's rate, so mediapipe's tracking filters see
//! the real spacing of the frames.

use std::sync::Arc;

use anyhow::{Context, Result};
use gaitrig::pose::Person2d;
use gaitrig::pose::blazepose::{BlazePose, BlazeposeConfig, Image, PoseRequest};
use gaitrig::pose::skeleton::Skeleton;
use gaitrig::stage::markerless::{DetectError, Detector2d, ImageRef};

/// The BlazePose pool as a [`Detector2d`].
pub struct Blaze {
    pool: Option<BlazePose>,
    workers: usize,
    fps: f64,
}

impl Detector2d for Blaze {
    fn skeleton(&self) -> Skeleton {
        Skeleton::Blazepose
    }

    fn label(&self) -> String {
        format!("BlazePose GHUM full (mediapipe 0.10.14), {} worker process(es), tracking", self.workers)
    }

    fn detect(
        &mut self,
        frame: u64,
        images: &[(&str, Option<ImageRef<'_>>)],
    ) -> Vec<Option<Result<Vec<Person2d>, DetectError>>> {
        let Some(pool) = &self.pool else {
            return images.iter().map(|(_, i)| i.map(|_| Err("the BlazePose pool is shut down".into()))).collect();
        };
        // The tracker's clock: frame 0 at one frame period (the worker takes positive times only).
        let timestamp_us = Some(((frame + 1) as f64 * 1e6 / self.fps).round() as u64);
        let tickets: Vec<_> = images
            .iter()
            .map(|(camera, img)| {
                img.map(|img| {
                    let image = match img {
                        ImageRef::Jpeg(j) => Image::Jpeg(j.to_vec()),
                        ImageRef::Bgr { width, height, data } => Image::Rgb8 {
                            width,
                            height,
                            data: data.chunks_exact(3).flat_map(|p| [p[2], p[1], p[0]]).collect(),
                        },
                    };
                    pool.submit(PoseRequest { camera: camera.to_string(), frame, timestamp_us, image })
                })
            })
            .collect();
        tickets
            .into_iter()
            .map(|t| t.map(|t| t.wait().map(|r| r.detections.people).map_err(|e| Box::new(e) as DetectError)))
            .collect()
    }
}

impl Drop for Blaze {
    fn drop(&mut self) {
        if let Some(p) = self.pool.take() {
            p.shutdown();
        }
    }
}

/// Starts the BlazePose pool (`workers` processes, 0: one per core) for
/// frames at `fps`; a missing install is an error that says how to install it.
pub fn blazepose(workers: usize, fps: f64) -> Result<Box<dyn Detector2d>> {
    let mut cfg = BlazeposeConfig::default();
    if workers > 0 {
        cfg.workers = workers;
    }
    let workers = cfg.workers;
    let clock: gaitrig::clock::SharedClock = Arc::new(gaitrig::clock::SystemClock);
    let pool = BlazePose::start(cfg, clock).context("cannot start the BlazePose detector")?;
    Ok(Box::new(Blaze { pool: Some(pool), workers, fps: if fps > 0.0 { fps } else { 60.0 } }))
}
