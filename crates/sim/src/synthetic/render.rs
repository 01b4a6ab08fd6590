//! A small software renderer for the synthetic rig: the lab (floor tiles, the
//! treadmill, walls) ray-cast once per camera through its distorted lens, and
//! the actor's mesh rasterised per frame with a z-buffer and Gouraud shading.
//!
//! Every vertex is projected through the full Brown-Conrady model, so the
//! image carries the same lens distortion a calibration must recover. Actor
//! triangles are a few pixels across, so interpolating linearly in the
//! distorted image is exact to well under a pixel; the background is ray-cast
//! per pixel, so its straight lines bend exactly as the lens bends them.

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
}

/// Renders one camera's view.
#[derive(Debug)]
pub struct Renderer {
    camera: CameraModel,
    background: Canvas,
    frame: Canvas,
    light: Vector3<f64>,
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
        let background = Canvas { width: w, height: h, rgb, depth };
        let frame = background.clone();
        let light = Vector3::new(0.4, 0.3, 1.0).normalize();
        Renderer { camera, background, frame, light }
    }

    /// The camera.
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// Renders the actor over the lab and returns the frame (valid until the
    /// next call). `noise_seed` varies the sensor noise per frame.
    pub fn render(&mut self, actor: &ActorMesh, noise_seed: u64) -> &Canvas {
        self.frame.rgb.copy_from_slice(&self.background.rgb);
        self.frame.depth.copy_from_slice(&self.background.depth);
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
        add_noise(&mut self.frame.rgb, noise_seed);
        &self.frame
    }
}

/// Fills one triangle with z-buffering, interpolating 1/z and colour.
fn raster_triangle(canvas: &mut Canvas, p: [(f64, f64, f64); 3], col: [[f64; 3]; 3]) {
    let w = canvas.width as i64;
    let h = canvas.height as i64;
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
            let i = (y * w + x) as usize;
            if (z as f32) >= canvas.depth[i] {
                continue;
            }
            canvas.depth[i] = z as f32;
            for (k, out) in canvas.rgb[i * 3..i * 3 + 3].iter_mut().enumerate() {
                let v = w0 * col[0][k] + w1 * col[1][k] + w2 * col[2][k];
                *out = v.clamp(0.0, 255.0) as u8;
            }
        }
    }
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
