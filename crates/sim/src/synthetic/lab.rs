//! Frames of the synthetic lab beyond the rig's looped cycle: background
//! frames of the empty lab (the treadmill running, no actor), as `gaitctl
//! background` captures them from a real rig before a trial, for the
//! silhouettes' background model; and single framesets at any time, with a
//! slow exposure drift and the actor's exact masks ([`render_frameset`]), for
//! evaluations longer than one cycle.
//!
//! The belt's texture loops over the distance the belt runs in one rendered
//! gait cycle ([`belt_loop_m`]), so the rig's looped cycle is seamless; the
//! background frames are spread over that loop ([`render_background`]'s
//! `spacing_s`), so that the model sees the whole belt pass.
//!
//! ```no_run
//! use gaitrig_sim::synthetic::lab::render_background;
//! let cfg = gaitrig_core::config::load("firmware-config/synthetic.toml".as_ref()).unwrap();
//! let frames = render_background(&cfg, &cfg.cameras[0], 20, 0.1).unwrap();
//! assert_eq!(frames.len(), 20);
//! ```

use super::render::{Renderer, Scene, encode_jpeg};
use super::{SyntheticError, actor_for, camera_model};
use crate::actor::Actor;
use gaitrig_core::camera::CameraModel;
use gaitrig_core::config::{CameraConfig, RigConfig};
use rayon::prelude::*;

/// The belt's loop length (m): the distance it runs in one gait cycle of the actor.
pub fn belt_loop_m(rig: &RigConfig, actor: &Actor) -> f64 {
    (rig.rig.belt_speed_m_s * actor.cycle_s()).max(0.1)
}

/// `frames` JPEG frames of the empty lab from one camera, `spacing_s` apart
/// (the belt running), at the rig's JPEG quality.
pub fn render_background(
    rig: &RigConfig,
    cam: &CameraConfig,
    frames: usize,
    spacing_s: f64,
) -> Result<Vec<Vec<u8>>, SyntheticError> {
    let (params, _) = actor_for(rig, cam.mode.fps);
    let actor = Actor::new(params)?;
    let belt_loop = belt_loop_m(rig, &actor);
    let mut r = Renderer::new(camera_model(rig, cam));
    (0..frames)
        .map(|k| {
            // Start a little way into the loop, away from the trial's first frame.
            let t = 0.37 + k as f64 * spacing_s;
            let scene = Scene::lab(t, rig.rig.belt_speed_m_s, belt_loop);
            let canvas = r.render_scene(None, &scene, rig.synthetic.seed ^ 0xB6 ^ ((k as u64) << 24));
            encode_jpeg(canvas, rig.synthetic.jpeg_quality)
                .map_err(|source| SyntheticError::Encode { camera: cam.id.clone(), source })
        })
        .collect()
}

/// A slow exposure drift: the gain at `t_s`, `1 + amplitude sin(2π t / period + phase)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drift {
    /// Relative amplitude (0.06: ±6 %).
    pub amplitude: f64,
    /// Period, s.
    pub period_s: f64,
    /// Phase, rad (per camera: auto exposure does not drift in step).
    pub phase: f64,
}

impl Drift {
    /// The gain at a time.
    pub fn gain(&self, t_s: f64) -> f64 {
        1.0 + self.amplitude * (std::f64::consts::TAU * t_s / self.period_s.max(1e-3) + self.phase).sin()
    }
}

/// One camera's view of a rendered frameset.
#[derive(Debug, Clone)]
pub struct View {
    /// Camera id.
    pub camera: String,
    /// The camera's true model.
    pub model: CameraModel,
    /// The frame as the camera sends it (JPEG at the rig's quality).
    pub jpeg: Vec<u8>,
    /// The actor's exact mask (1: actor), for scoring only.
    pub exact_mask: Vec<u8>,
    /// The exposure gain the frame was rendered with.
    pub gain: f64,
}

/// Renders every camera of the rig at actor time `t_s` in the lab (moving
/// belt, shadow), each with exposure gain `drift.gain(t_s)` shifted by a
/// phase per camera (`None`: unit gain).
pub fn render_frameset(
    rig: &RigConfig,
    actor: &Actor,
    t_s: f64,
    drift: Option<Drift>,
    renderers: &mut [Renderer],
) -> Result<Vec<View>, SyntheticError> {
    let belt_loop = belt_loop_m(rig, actor);
    let mesh = actor.mesh_at(t_s);
    let frame = (t_s * rig.cameras.first().map_or(60.0, |c| c.mode.fps as f64)).round() as u64;
    renderers
        .par_iter_mut()
        .zip(&rig.cameras)
        .enumerate()
        .map(|(i, (r, cam))| {
            let gain = drift.map_or(1.0, |d| Drift { phase: d.phase + i as f64 * 0.9, ..d }.gain(t_s));
            let scene = Scene { gain, ..Scene::lab(t_s, rig.rig.belt_speed_m_s, belt_loop) };
            let model = *r.camera();
            let canvas = r.render_scene(Some(&mesh), &scene, rig.synthetic.seed ^ (frame << 20) ^ ((i as u64) << 8));
            let jpeg = encode_jpeg(canvas, rig.synthetic.jpeg_quality)
                .map_err(|source| SyntheticError::Encode { camera: cam.id.clone(), source })?;
            Ok(View { camera: cam.id.clone(), model, jpeg, exact_mask: canvas.mask.clone(), gain })
        })
        .collect()
}

/// One renderer per rig camera (the lab ray-cast through each lens), for [`render_frameset`].
pub fn renderers(rig: &RigConfig) -> Vec<Renderer> {
    rig.cameras.par_iter().map(|c| Renderer::new(camera_model(rig, c))).collect()
}
