#![allow(clippy::unwrap_used, clippy::expect_used)]
use gaitrig::hull::image::{Mask, RgbImage};
use gaitrig::hull::silhouette::{BackgroundModel, SilhouetteConfig};
use gaitrig::hull::{CameraInput, HullConfig, reconstruct};
use gaitrig::sim::actor::Actor;
use gaitrig::sim::synthetic::lab::{Drift, render_background, render_frameset, renderers};
use std::time::Instant;

fn decode(j: &[u8]) -> RgbImage {
    let img = turbojpeg::decompress(j, turbojpeg::PixelFormat::RGB).unwrap();
    RgbImage { width: img.width, height: img.height, data: img.pixels }
}

fn main() {
    let rig = gaitrig::config::load("firmware-config/synthetic.toml".as_ref()).unwrap();
    let (params, _) = gaitrig::source::synthetic::actor_for(&rig, 60);
    let actor = Actor::new(params).unwrap();
    let scfg = SilhouetteConfig::default();
    let t0 = Instant::now();
    let models: Vec<BackgroundModel> = rig
        .cameras
        .iter()
        .map(|c| {
            let frames: Vec<RgbImage> =
                render_background(&rig, c, 20, 0.1).unwrap().iter().map(|j| decode(j)).collect();
            BackgroundModel::learn(&frames, &scfg).unwrap()
        })
        .collect();
    eprintln!("background models {:.1} s", t0.elapsed().as_secs_f64());
    let mut rs = renderers(&rig);
    let drift = Drift { amplitude: 0.06, period_s: 20.0, phase: 0.0 };
    let times: Vec<f64> = std::env::args().skip(1).map(|a| a.parse().unwrap()).collect();
    for t in if times.is_empty() { vec![0.1, 0.5, 3.3] } else { times } {
        let views = render_frameset(&rig, &actor, t, Some(drift), &mut rs).unwrap();
        let t1 = Instant::now();
        let masks: Vec<Mask> =
            views.iter().zip(&models).map(|(v, m)| m.silhouette(&decode(&v.jpeg), None, &scfg).unwrap()).collect();
        let tm = t1.elapsed().as_secs_f64();
        for (v, m) in views.iter().zip(&masks) {
            let truth = Mask::from_bytes(m.width, m.height, &v.exact_mask);
            let fp = m.data.iter().zip(&truth.data).filter(|(a, b)| **a != 0 && **b == 0).count();
            let fneg = m.data.iter().zip(&truth.data).filter(|(a, b)| **a == 0 && **b != 0).count();
            eprintln!(
                "t {t}: {} gain {:.3}: IoU {:.4} (fp {fp}, fn {fneg}, truth {})",
                v.camera,
                v.gain,
                m.iou(&truth),
                truth.count()
            );
            if std::env::var("DUMP").is_ok() {
                let mut img = decode(&v.jpeg);
                for i in 0..m.data.len() {
                    let (a, b) = (m.data[i] != 0, truth.data[i] != 0);
                    if a && !b {
                        img.data[i * 3..i * 3 + 3].copy_from_slice(&[255, 0, 255]);
                    }
                    if !a && b {
                        img.data[i * 3..i * 3 + 3].copy_from_slice(&[0, 255, 0]);
                    }
                }
                let out = turbojpeg::compress(
                    turbojpeg::Image {
                        pixels: img.data.as_slice(),
                        width: img.width,
                        pitch: img.width * 3,
                        height: img.height,
                        format: turbojpeg::PixelFormat::RGB,
                    },
                    85,
                    turbojpeg::Subsamp::Sub2x2,
                )
                .unwrap();
                std::fs::write(format!("/tmp/hx/{}_{t}.jpg", v.camera), &out[..]).unwrap();
            }
        }
        for (name, tol) in [("k0", 0usize), ("k1", 1)] {
            let inputs: Vec<CameraInput> = views
                .iter()
                .zip(&masks)
                .map(|(v, m)| CameraInput { id: &v.camera, model: Some(v.model), mask: Some(m) })
                .collect();
            let mut cfg = HullConfig::default();
            cfg.carve.tolerance = tol;
            let t2 = Instant::now();
            let hull = reconstruct(0, &inputs, &cfg).unwrap();
            let th = t2.elapsed().as_secs_f64();
            let s = gaitrig::sim::score::score_mesh(&actor, t, &hull.mesh).unwrap();
            let f = |x: Option<gaitrig::mesh::metric::C2cStats>| {
                x.map(|x| format!("mean {:.1} p95 {:.1}", x.mean_mm, x.p95_mm)).unwrap_or("-".into())
            };
            eprintln!(
                "t {t} {name}: masks {tm:.2} s hull {th:.3} s ({} verts, {:?}): full {} | sub {} | foot {}",
                hull.mesh.vertices.len(),
                hull.carve,
                f(s.full),
                f(s.subischial),
                f(s.foot)
            );
            if std::env::var("DUMP").is_ok() {
                gaitrig::mesh::io::write_ply(format!("/tmp/hx/hull_{name}_{t}.ply").as_ref(), &hull.mesh).unwrap();
            }
        }
    }
}
