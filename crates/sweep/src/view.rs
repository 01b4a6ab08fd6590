//! The image of one candidate view: the actor at a keyframe, seen from a
//! candidate camera of `sim::grid` (its height, angle and radius, looking
//! horizontally at the subject's axis) through a lens (by default the
//! synthetic rig's Brown-Conrady distortion), rendered by the synthetic
//! renderer and encoded as the rig's cameras send it (baseline JPEG, 4:2:2).
//!
//! A [`ViewRenderer`] keeps the lab background of the camera it last drew
//! (ray-casting it costs about as much as a few dozen actor frames), so the
//! jobs of one camera share it.
//!
//! ```no_run
//! use gaitrig_sim::{actor::{Actor, ActorParams}, grid::candidate_grid};
//! use gaitrig_sweep::view::ViewRenderer;
//! let actor = Actor::new(ActorParams::default()).unwrap();
//! let cam = candidate_grid()[30].camera;
//! let mut r = ViewRenderer::new(90);
//! let jpeg = r.jpeg(&cam, &actor.mesh_at(0.1), 7).unwrap();
//! assert_eq!(&jpeg[..2], &[0xff, 0xd8]);
//! ```

use gaitrig_core::camera::{CameraModel, Distortion};
use gaitrig_sim::actor::ActorMesh;
use gaitrig_sim::grid::Candidate;
use gaitrig_sim::synthetic::render::{Renderer, encode_jpeg};

/// A candidate's camera with a lens.
pub fn camera_of(c: &Candidate, lens: Distortion) -> CameraModel {
    CameraModel { distortion: lens, ..c.camera }
}

/// Draws views, keeping the last camera's background.
#[derive(Debug)]
pub struct ViewRenderer {
    quality: u8,
    current: Option<Renderer>,
}

/// The encoder failed.
#[derive(Debug, thiserror::Error)]
#[error("JPEG encoding failed: {0}")]
pub struct EncodeError(pub String);

impl ViewRenderer {
    /// A renderer encoding at JPEG `quality`.
    pub fn new(quality: u8) -> ViewRenderer {
        ViewRenderer { quality, current: None }
    }

    fn renderer(&mut self, cam: &CameraModel) -> &mut Renderer {
        if self.current.as_ref().is_none_or(|r| r.camera() != cam) {
            self.current = Some(Renderer::new(*cam));
        }
        self.current.get_or_insert_with(|| Renderer::new(*cam))
    }

    /// Renders the RGB8 image of `mesh` from `cam` (`seed`: sensor noise).
    pub fn rgb(&mut self, cam: &CameraModel, mesh: &ActorMesh, seed: u64) -> (u32, u32, Vec<u8>) {
        let c = self.renderer(cam).render(mesh, seed);
        (c.width as u32, c.height as u32, c.rgb.clone())
    }

    /// Renders and encodes one view.
    pub fn jpeg(&mut self, cam: &CameraModel, mesh: &ActorMesh, seed: u64) -> Result<Vec<u8>, EncodeError> {
        let q = self.quality;
        let c = self.renderer(cam).render(mesh, seed);
        encode_jpeg(c, q).map_err(|e| EncodeError(e.to_string()))
    }
}
