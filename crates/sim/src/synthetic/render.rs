//! A small software renderer for the synthetic rig: the lab (floor tiles, the
//! treadmill, walls) ray-cast once per camera through its distorted lens, and
//! the actor's mesh rasterised per frame with a z-buffer and Gouraud shading.
//!
//! Every vertex is projected through the full Brown-Conrady model, so the
//! image carries the same lens distortion a calibration must recover. Actor
//! triangles are a few pixels across, so interpolating linearly in the
//! distorted image is exact to well under a pixel; the background is ray-cast
//! per pixel, so its straight lines bend exactly as the lens bends them.
//!
//! A real lab is not a static room, so a frame can carry its nuisances
//! ([`Scene`]): the treadmill belt moving under the subject with a grainy,
//! ribbed texture (periodic over the belt's loop, so that a rendered gait
//! cycle loops seamlessly when the loop is the distance the belt travels in
//! one cycle), the actor's shadow cast on the floor and belt by the room's
//! light, and an exposure gain on the whole frame. Every frame also comes
//! with the actor's exact mask ([`Canvas::mask`]: the pixels whose centre an
//! actor triangle covers), for scoring silhouettes; [`Renderer::actor_mask`]
//! gives it without rendering.
//!
//! ```
//! use gaitrig_sim::actor::Actor;
//! use gaitrig_sim::synthetic::render::{Renderer, Scene};
//! use gaitrig_core::camera::{CameraModel, CameraPose, Distortion, Intrinsics};
//! let cam = CameraModel { intrinsics: Intrinsics::from_hfov(160, 90, 78.0), distortion: Distortion::default(),
//!     pose: CameraPose::on_rig(90.0, 0.6, 2.5, 0.9) };
//! let actor = Actor::new(Default::default()).unwrap();
//! let mut r = Renderer::new(cam);
//! let m = actor.mesh_at(0.1);
//! let mask = r.actor_mask(&m);
//! let frame = r.render_scene(Some(&m), &Scene::lab(0.1, 1.2, 1.3), 7);
//! assert_eq!(frame.mask, mask);
//! assert!(mask.iter().filter(|&&b| b != 0).count() > 200);
//! ```

use crate::actor::{ActorMesh, BodyPart};
use gaitrig_core::camera::CameraModel;
use nalgebra::{Point3, Vector3};

/// An RGB8 image with a depth buffer.
#[derive(Debug, Clone)]
pub struct Canvas {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// RGB8, row-major, `width * 3` bytes per row.
    pub rgb: Vec<u8>,
    /// Camera-frame depth (z) per pixel, metres.
    pub depth: Vec<f32>,
    /// The actor's exact mask: 1 where the actor covers the pixel's centre.
    pub mask: Vec<u8>,
}

/// A frame's nuisances (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scene {
    /// How far the belt has run (m): the belt texture at world x is the
    /// texture's point `x + belt_offset_m` (the belt moves towards -x).
    pub belt_offset_m: f64,
    /// The belt texture's period along the belt (m), its loop length; 0: the
    /// plain ribbed belt of a static room, which does not move.
    pub belt_period_m: f64,
    /// Cast the actor's shadow on the floor and the treadmill.
    pub shadow: bool,
    /// Exposure gain of the whole frame.
    pub gain: f64,
}

impl Scene {
    /// A static room: plain belt, no shadow, unit gain.
    pub const STATIC: Scene = Scene { belt_offset_m: 0.0, belt_period_m: 0.0, shadow: false, gain: 1.0 };

    /// The lab at time `t_s`: the textured belt at `speed_m_s` with loop
    /// `period_m`, the shadow, unit gain.
    pub fn lab(t_s: f64, speed_m_s: f64, period_m: f64) -> Scene {
        Scene { belt_offset_m: speed_m_s * t_s, belt_period_m: period_m, shadow: true, gain: 1.0 }
    }
}

/// Renders one camera's view.
#[derive(Debug)]
pub struct Renderer {
    camera: CameraModel,
    background: Canvas,
    frame: Canvas,
    light: Vector3<f64>,
    /// Pixels that see the belt: (pixel index, world x, world y).
    belt: Vec<(u32, f32, f32)>,
    /// Scratch: shadow coverage.
    shadow: Vec<u8>,
}

/// Darkening of the floor in the actor's shadow (the direct light's share).
const SHADOW_FACTOR: f64 = 0.55;

fn hash2(i: i64, j: i64, salt: u64) -> f64 {
    let mut z = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F) ^ salt;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

/// Bilinear value noise, periodic over `nu` cells along u.
fn value_noise(u: f64, v: f64, cell: f64, nu: i64, salt: u64) -> f64 {
    let (x, y) = (u / cell, v / cell);
    let (fx, fy) = (x.floor(), y.floor());
    let (tx, ty) = (x - fx, y - fy);
    let (i, j) = (fx as i64, fy as i64);
    let g = |a: i64, b: i64| hash2(a.rem_euclid(nu), b, salt);
    let top = g(i, j) * (1.0 - tx) + g(i + 1, j) * tx;
    let bot = g(i, j + 1) * (1.0 - tx) + g(i + 1, j + 1) * tx;
    top * (1.0 - ty) + bot * ty
}

/// The textured belt's colour at belt coordinates (`u` along it, `v` across).
fn belt_colour(u: f64, v: f64, period: f64) -> [f64; 3] {
    let u = u.rem_euclid(period);
    // Ribs about every 4 cm, a whole number per loop.
    let ribs = (period * 25.0).round().max(1.0);
    let rib = ((u / period * ribs).rem_euclid(1.0) < 0.12) as u8 as f64;
    let cells = |size: f64| ((period / size).round() as i64).max(1);
    let fine = period / cells(0.004) as f64;
    let coarse = period / cells(0.03) as f64;
    let grain = 5.0 * value_noise(u, v, fine, cells(0.004), 11) + 4.0 * value_noise(u, v, coarse, cells(0.03), 23);
    let g = 40.0 + 8.0 * rib + grain;
    [g - 2.0, g, g + 4.0]
}

const TREADMILL_HALF_WIDTH: f64 = 0.32;
const TREADMILL_HALF_LENGTH: f64 = 1.0;
const ROOM_HALF: f64 = 4.5;
const ROOM_HEIGHT: f64 = 3.0;

fn part_colour(p: BodyPart) -> [f64; 3] {
    match p {
        BodyPart::Head => [224.0, 172.0, 140.0],
        BodyPart::Arm(_) => [214.0, 160.0, 128.0],
        BodyPart::Torso => [40.0, 96.0, 170.0],
        BodyPart::Pelvis => [52.0, 52.0, 60.0],
        BodyPart::Thigh(s) | BodyPart::Shank(s) => match s {
            gaitrig_core::body::Side::Left => [70.0, 70.0, 84.0],
            gaitrig_core::body::Side::Right => [60.0, 60.0, 72.0],
        },
        BodyPart::Foot(s) => match s {
            gaitrig_core::body::Side::Left => [235.0, 235.0, 235.0],
            gaitrig_core::body::Side::Right => [200.0, 70.0, 50.0],
        },
    }
}

/// The colour and depth of the static lab along a world ray from `origin`.
fn shade_lab(origin: &Point3<f64>, dir: &Vector3<f64>) -> ([f64; 3], f64) {
    let mut best = (f64::INFINITY, [30.0, 30.0, 30.0]);
    // Floor.
    if dir.z < -1e-9 {
        let t = -origin.z / dir.z;
        let p = origin + dir * t;
        let c = if p.x.abs() <= TREADMILL_HALF_LENGTH && p.y.abs() <= TREADMILL_HALF_WIDTH {
            // Belt with faint cross ribs.
            let rib = ((p.x * 25.0).rem_euclid(1.0) < 0.12) as u8 as f64;
            [38.0 + 8.0 * rib, 40.0 + 8.0 * rib, 44.0 + 8.0 * rib]
        } else if p.x.abs() <= TREADMILL_HALF_LENGTH + 0.15 && p.y.abs() <= TREADMILL_HALF_WIDTH + 0.12 {
            [150.0, 152.0, 158.0]
        } else {
            // 0.5 m floor tiles with dark joints.
            let fx = (p.x / 0.5).rem_euclid(1.0);
            let fy = (p.y / 0.5).rem_euclid(1.0);
            let joint = fx < 0.02 || fy < 0.02;
            let checker = (((p.x / 0.5).floor() + (p.y / 0.5).floor()) as i64).rem_euclid(2) == 0;
            if joint {
                [70.0, 72.0, 76.0]
            } else if checker {
                [176.0, 170.0, 160.0]
            } else {
                [160.0, 154.0, 146.0]
            }
        };
        best = (t, c);
    }
    // Ceiling.
    if dir.z > 1e-9 {
        let t = (ROOM_HEIGHT - origin.z) / dir.z;
        if t < best.0 {
            best = (t, [210.0, 210.0, 205.0]);
        }
    }
    // Walls at x = ±ROOM_HALF, y = ±ROOM_HALF.
    for (axis, sign) in [(0usize, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)] {
        let d = dir[axis];
        if d * sign <= 1e-9 {
            continue;
        }
        let t = (sign * ROOM_HALF - origin[axis]) / d;
        if t >= best.0 || t <= 0.0 {
            continue;
        }
        let p = origin + dir * t;
        let along = if axis == 0 { p.y } else { p.x };
        let panel = (along / 1.2).rem_euclid(1.0) < 0.015;
        let skirting = p.z < 0.12;
        let stripe = (0.95..1.05).contains(&p.z);
        let base = if axis == 0 { [196.0, 204.0, 212.0] } else { [212.0, 206.0, 194.0] };
        let c = if skirting {
            [90.0, 90.0, 96.0]
        } else if stripe {
            [60.0, 120.0, 110.0]
        } else if panel {
            [150.0, 150.0, 150.0]
        } else {
            let g = 1.0 - 0.12 * (p.z / ROOM_HEIGHT);
            [base[0] * g, base[1] * g, base[2] * g]
        };
        best = (t, c);
    }
    (best.1, best.0)
}

impl Renderer {
    /// Ray-casts the static lab for this camera.
    pub fn new(camera: CameraModel) -> Renderer {
        let w = camera.intrinsics.width as usize;
        let h = camera.intrinsics.height as usize;
        let mut rgb = vec![0u8; w * h * 3];
        let mut depth = vec![f32::INFINITY; w * h];
        let origin = camera.pose.center();
        let rot_inv = camera.pose.rotation.inverse();
        for v in 0..h {
            for u in 0..w {
                let (xn, yn) = camera.pixel_to_normalized(u as f64, v as f64);
                let dir = rot_inv * Vector3::new(xn, yn, 1.0);
                let (c, t) = shade_lab(&origin, &dir);
                let i = v * w + u;
                rgb[i * 3] = c[0].clamp(0.0, 255.0) as u8;
                rgb[i * 3 + 1] = c[1].clamp(0.0, 255.0) as u8;
                rgb[i * 3 + 2] = c[2].clamp(0.0, 255.0) as u8;
                depth[i] = t as f32;
            }
        }
        let mut belt = Vec::new();
        for v in 0..h {
            for u in 0..w {
                let (xn, yn) = camera.pixel_to_normalized(u as f64, v as f64);
                let dir = rot_inv * Vector3::new(xn, yn, 1.0);
                if dir.z < -1e-9 {
                    let t = -origin.z / dir.z;
                    let p = origin + dir * t;
                    if (t as f32) <= depth[v * w + u]
                        && p.x.abs() <= TREADMILL_HALF_LENGTH
                        && p.y.abs() <= TREADMILL_HALF_WIDTH
                    {
                        belt.push(((v * w + u) as u32, p.x as f32, p.y as f32));
                    }
                }
            }
        }
        let background = Canvas { width: w, height: h, rgb, depth, mask: vec![0; w * h] };
        let frame = background.clone();
        let light = Vector3::new(0.4, 0.3, 1.0).normalize();
        Renderer { camera, background, frame, light, belt, shadow: vec![0; w * h] }
    }

    /// The camera.
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// Renders the actor over the static lab and returns the frame (valid
    /// until the next call). `noise_seed` varies the sensor noise per frame.
    pub fn render(&mut self, actor: &ActorMesh, noise_seed: u64) -> &Canvas {
        self.render_scene(Some(actor), &Scene::STATIC, noise_seed)
    }

    /// Renders a frame of `scene`, with the actor (or the empty lab: a
    /// background frame), and returns it (valid until the next call).
    pub fn render_scene(&mut self, actor: Option<&ActorMesh>, scene: &Scene, noise_seed: u64) -> &Canvas {
        self.frame.rgb.copy_from_slice(&self.background.rgb);
        self.frame.depth.copy_from_slice(&self.background.depth);
        self.frame.mask.fill(0);
        if scene.belt_period_m > 0.0 {
            for &(i, x, y) in &self.belt {
                let c = belt_colour(x as f64 + scene.belt_offset_m, y as f64, scene.belt_period_m);
                let i = i as usize * 3;
                for (out, ck) in self.frame.rgb[i..i + 3].iter_mut().zip(c) {
                    *out = ck.clamp(0.0, 255.0) as u8;
                }
            }
        }
        if let Some(actor) = actor {
            if scene.shadow {
                self.cast_shadow(actor);
            }
            self.draw_actor(actor);
        }
        if scene.gain != 1.0 {
            for p in self.frame.rgb.iter_mut() {
                *p = (*p as f64 * scene.gain).round().clamp(0.0, 255.0) as u8;
            }
        }
        add_noise(&mut self.frame.rgb, noise_seed);
        &self.frame
    }

    /// The actor's exact mask alone (as [`Canvas::mask`] of a rendered frame).
    pub fn actor_mask(&self, actor: &ActorMesh) -> Vec<u8> {
        let cam = self.camera;
        let mut depth = self.background.depth.clone();
        let mut mask = vec![0u8; depth.len()];
        let proj: Vec<Option<(f64, f64, f64)>> = actor
            .mesh
            .vertices
            .iter()
            .map(|p| {
                let c = cam.pose.to_camera(p);
                cam.project_camera(&c).map(|(u, v)| (u, v, c.z))
            })
            .collect();
        let (w, h) = (self.background.width, self.background.height);
        for tri in &actor.mesh.triangles {
            let [a, b, c] = tri.map(|i| i as usize);
            let (Some(pa), Some(pb), Some(pc)) = (proj[a], proj[b], proj[c]) else {
                continue;
            };
            raster(w, h, [pa, pb, pc], |i, z, _| {
                if (z as f32) < depth[i] {
                    depth[i] = z as f32;
                    mask[i] = 1;
                }
            });
        }
        mask
    }

    fn draw_actor(&mut self, actor: &ActorMesh) {
        let cam = self.camera;
        let eye = cam.pose.center();
        let normals = actor.mesh.vertex_normals();
        // Project and shade every vertex once.
        let mut proj: Vec<Option<(f64, f64, f64)>> = Vec::with_capacity(actor.mesh.vertices.len());
        let mut shade: Vec<[f64; 3]> = Vec::with_capacity(actor.mesh.vertices.len());
        for (i, p) in actor.mesh.vertices.iter().enumerate() {
            let c = cam.pose.to_camera(p);
            proj.push(cam.project_camera(&c).map(|(u, v)| (u, v, c.z)));
            let mut n = normals[i];
            if n.dot(&(eye - p)) < 0.0 {
                n = -n;
            }
            let diffuse = n.dot(&self.light).max(0.0);
            let facing = n.dot(&(eye - p).normalize()).max(0.0);
            let k = 0.30 + 0.55 * diffuse + 0.20 * facing;
            let base = part_colour(actor.parts[i]);
            shade.push([base[0] * k, base[1] * k, base[2] * k]);
        }
        for tri in &actor.mesh.triangles {
            let [a, b, c] = tri.map(|i| i as usize);
            let (Some(pa), Some(pb), Some(pc)) = (proj[a], proj[b], proj[c]) else {
                continue;
            };
            raster_triangle(&mut self.frame, [pa, pb, pc], [shade[a], shade[b], shade[c]]);
        }
    }

    /// Darkens the floor and treadmill where the actor's shadow falls (the
    /// actor's triangles projected onto z = 0 along the light), where the
    /// floor is what the pixel sees.
    fn cast_shadow(&mut self, actor: &ActorMesh) {
        let cam = self.camera;
        let l = self.light;
        let proj: Vec<Option<(f64, f64, f64)>> = actor
            .mesh
            .vertices
            .iter()
            .map(|p| {
                let s = Point3::new(p.x - l.x * p.z / l.z, p.y - l.y * p.z / l.z, 0.0);
                let c = cam.pose.to_camera(&s);
                cam.project_camera(&c).map(|(u, v)| (u, v, c.z))
            })
            .collect();
        let (w, h) = (self.frame.width, self.frame.height);
        self.shadow.fill(0);
        let depth = &self.background.depth;
        let shadow = &mut self.shadow;
        for tri in &actor.mesh.triangles {
            let [a, b, c] = tri.map(|i| i as usize);
            let (Some(pa), Some(pb), Some(pc)) = (proj[a], proj[b], proj[c]) else {
                continue;
            };
            raster(w, h, [pa, pb, pc], |i, z, _| {
                let d = depth[i] as f64;
                if (z - d).abs() < 0.01 + 0.005 * d {
                    shadow[i] = 1;
                }
            });
        }
        for (i, &s) in self.shadow.iter().enumerate() {
            if s != 0 {
                for k in 0..3 {
                    let v = &mut self.frame.rgb[i * 3 + k];
                    *v = (*v as f64 * SHADOW_FACTOR).round() as u8;
                }
            }
        }
    }
}

/// Visits the pixels whose centres one projected triangle covers, with the
/// perspective-correct depth and the barycentric weights.
fn raster(w: usize, h: usize, p: [(f64, f64, f64); 3], mut visit: impl FnMut(usize, f64, [f64; 3])) {
    let (w, h) = (w as i64, h as i64);
    let min_x = p.iter().map(|q| q.0).fold(f64::INFINITY, f64::min).floor().max(0.0) as i64;
    let max_x = p.iter().map(|q| q.0).fold(f64::NEG_INFINITY, f64::max).ceil().min((w - 1) as f64) as i64;
    let min_y = p.iter().map(|q| q.1).fold(f64::INFINITY, f64::min).floor().max(0.0) as i64;
    let max_y = p.iter().map(|q| q.1).fold(f64::NEG_INFINITY, f64::max).ceil().min((h - 1) as f64) as i64;
    if min_x > max_x || min_y > max_y {
        return;
    }
    let area = (p[1].0 - p[0].0) * (p[2].1 - p[0].1) - (p[2].0 - p[0].0) * (p[1].1 - p[0].1);
    if area.abs() < 1e-12 {
        return;
    }
    let inv_area = 1.0 / area;
    let iz = [1.0 / p[0].2, 1.0 / p[1].2, 1.0 / p[2].2];
    for y in min_y..=max_y {
        let py = y as f64;
        for x in min_x..=max_x {
            let px = x as f64;
            let w0 = ((p[1].0 - px) * (p[2].1 - py) - (p[2].0 - px) * (p[1].1 - py)) * inv_area;
            let w1 = ((p[2].0 - px) * (p[0].1 - py) - (p[0].0 - px) * (p[2].1 - py)) * inv_area;
            let w2 = 1.0 - w0 - w1;
            if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                continue;
            }
            let z = 1.0 / (w0 * iz[0] + w1 * iz[1] + w2 * iz[2]);
            visit((y * w + x) as usize, z, [w0, w1, w2]);
        }
    }
}

/// Fills one triangle with z-buffering, interpolating 1/z and colour, and
/// marks its pixels in the mask.
fn raster_triangle(canvas: &mut Canvas, p: [(f64, f64, f64); 3], col: [[f64; 3]; 3]) {
    let (w, h) = (canvas.width, canvas.height);
    let Canvas { rgb, depth, mask, .. } = canvas;
    raster(w, h, p, |i, z, [w0, w1, w2]| {
        if (z as f32) >= depth[i] {
            return;
        }
        depth[i] = z as f32;
        mask[i] = 1;
        for (k, out) in rgb[i * 3..i * 3 + 3].iter_mut().enumerate() {
            let v = w0 * col[0][k] + w1 * col[1][k] + w2 * col[2][k];
            *out = v.clamp(0.0, 255.0) as u8;
        }
    });
}

/// Deterministic sensor noise of about ±3 levels (a splitmix hash per pixel).
fn add_noise(rgb: &mut [u8], seed: u64) {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    for chunk in rgb.chunks_mut(8) {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        for (j, px) in chunk.iter_mut().enumerate() {
            let r = ((z >> (j * 8)) & 0xFF) as i32;
            // Triangular-ish noise in -3..=3.
            let n = (r % 7) - 3;
            *px = (*px as i32 + n).clamp(0, 255) as u8;
        }
    }
}

/// Encodes an RGB canvas as a baseline JPEG with 4:2:2 chroma, as UVC
/// webcams send MJPEG.
pub fn encode_jpeg(canvas: &Canvas, quality: u8) -> Result<Vec<u8>, turbojpeg::Error> {
    let image = turbojpeg::Image {
        pixels: canvas.rgb.as_slice(),
        width: canvas.width,
        pitch: canvas.width * 3,
        height: canvas.height,
        format: turbojpeg::PixelFormat::RGB,
    };
    turbojpeg::compress(image, quality as i32, turbojpeg::Subsamp::Sub2x1).map(|buf| buf.to_vec())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::actor::Actor;
    use gaitrig_core::camera::{CameraPose, Distortion, Intrinsics};

    fn renderer() -> Renderer {
        // High and close enough to see the belt around the feet.
        let cam = CameraModel {
            intrinsics: Intrinsics::from_hfov(240, 135, 78.0),
            distortion: Distortion { k1: -0.12, k2: 0.03, p1: 0.0005, p2: -0.0003, k3: 0.0 },
            pose: CameraPose::on_rig(330.0, 1.0, 2.5, 0.9),
        };
        Renderer::new(cam)
    }

    /// The belt moves with its offset, loops over its period, and is the
    /// only thing that changes in an empty frame.
    #[test]
    fn the_belt_runs_and_loops() {
        let mut r = renderer();
        assert!(r.belt.len() > 500, "{} belt pixels", r.belt.len());
        let scene = |off: f64| Scene { belt_offset_m: off, belt_period_m: 1.3, shadow: true, gain: 1.0 };
        let a = r.render_scene(None, &scene(0.2), 1).rgb.clone();
        let b = r.render_scene(None, &scene(0.22), 1).rgb.clone();
        let c = r.render_scene(None, &scene(0.2 + 1.3), 1).rgb.clone();
        let belt: std::collections::HashSet<usize> = r.belt.iter().map(|&(i, _, _)| i as usize).collect();
        let changed: Vec<usize> = (0..a.len() / 3).filter(|&i| a[i * 3..i * 3 + 3] != b[i * 3..i * 3 + 3]).collect();
        assert!(changed.len() > belt.len() / 3, "{} of {} belt pixels changed", changed.len(), belt.len());
        assert!(changed.iter().all(|i| belt.contains(i)), "only the belt changes");
        // One loop later it looks the same (to rounding of the belt coordinates).
        let diff = a.iter().zip(&c).filter(|(x, y)| (**x as i32 - **y as i32).abs() > 1).count();
        assert!(diff < a.len() / 1000, "{diff}");
    }

    /// The shadow darkens only floor pixels near the actor's feet, the mask is
    /// exactly what the actor covers, and the gain scales the frame.
    #[test]
    fn shadow_mask_and_gain() {
        let mut r = renderer();
        let actor = Actor::new(Default::default()).unwrap();
        let m = actor.mesh_at(0.3);
        let plain = Scene { shadow: false, ..Scene::lab(0.3, 1.2, 1.3) };
        let lit = r.render_scene(Some(&m), &plain, 5).clone();
        let shaded = r.render_scene(Some(&m), &Scene::lab(0.3, 1.2, 1.3), 5).clone();
        assert_eq!(lit.mask, r.actor_mask(&m));
        assert_eq!(lit.mask, shaded.mask);
        let n = lit.mask.len();
        let mut darker = 0;
        for i in 0..n {
            let (a, b) = (&lit.rgb[i * 3..i * 3 + 3], &shaded.rgb[i * 3..i * 3 + 3]);
            if a != b {
                assert_eq!(lit.mask[i], 0, "the actor is not in its own shadow");
                assert!(b.iter().zip(a).all(|(x, y)| *x <= *y), "a shadow only darkens");
                darker += 1;
            }
        }
        assert!(darker > 50, "{darker} shadow pixels");
        let bright = r.render_scene(Some(&m), &Scene { gain: 1.1, ..plain }, 5).clone();
        let mean = |c: &Canvas| c.rgb.iter().map(|&v| v as f64).sum::<f64>() / c.rgb.len() as f64;
        assert!((mean(&bright) / mean(&lit) - 1.1).abs() < 0.01);
    }
}
