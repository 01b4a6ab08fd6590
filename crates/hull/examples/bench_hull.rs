//! Benchmark (`tools/bench hull`): carving one frameset's visual hull coarse
//! to fine ([`gaitrig_hull::carve::carve`] + sparse Surface Nets) against a
//! plain dense-grid carving of the same masks ([`gaitrig_hull::carve::dense_field`]
//! and `fast-surface-nets` on the whole grid), in the same run, interleaved, at
//! 10 mm and 5 mm voxels; with each mesh's C2C against the digital actor's
//! true mesh (whole body and subischial), so that the speed is compared at
//! the same accuracy.
//!
//! The masks are the renderer's exact masks of the actor from the synthetic
//! rig's seven cameras (1920x1080, true models): this measures the carving,
//! not the silhouettes.
//!
//! `bench_hull [--runs N] [--t SECONDS]`

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::time::Instant;

use gaitrig_hull::carve::{CarveConfig, HullCamera, carve, dense_field};
use gaitrig_hull::image::Mask;
use gaitrig_hull::surface::{extract, extract_dense};
use gaitrig_sim::actor::Actor;
use gaitrig_sim::synthetic::render::Renderer;
use gaitrig_sim::synthetic::{actor_for, camera_model};

fn median_spread(v: &[f64]) -> (f64, f64, f64) {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    (s[s.len() / 2], s[0], s[s.len() - 1])
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str| {
        args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).map(|s| s.parse::<f64>().unwrap())
    };
    let runs = arg("--runs").unwrap_or(3.0) as usize;
    let t = arg("--t").unwrap_or(0.3);
    let cfg_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../firmware-config/synthetic.toml");
    let rig = gaitrig_core::config::load(&cfg_path).unwrap();
    let (params, _) = actor_for(&rig, 60);
    let actor = Actor::new(params).unwrap();
    let mesh = actor.mesh_at(t);
    let models: Vec<_> = rig.cameras.iter().map(|c| camera_model(&rig, c)).collect();
    let masks: Vec<Mask> = models
        .iter()
        .map(|m| {
            let r = Renderer::new(*m);
            Mask::from_bytes(m.intrinsics.width as usize, m.intrinsics.height as usize, &r.actor_mask(&mesh))
        })
        .collect();
    println!(
        "frameset of {} cameras {}x{} at actor t = {t} s, exact masks; {runs} runs each, interleaved; {} threads",
        models.len(),
        models[0].intrinsics.width,
        models[0].intrinsics.height,
        rayon::current_num_threads()
    );
    println!(
        "| voxel | method | time per frameset (median, min-max) | vertices | C2C full mean / p95 (mm) | subischial mean / p95 (mm) |"
    );
    println!("|---|---|---|---|---|---|");
    for voxel in [0.010, 0.005] {
        let cfg = CarveConfig { voxel_m: voxel, ..CarveConfig::default() };
        let (mut ours, mut dense) = (Vec::new(), Vec::new());
        let (mut m_ours, mut m_dense) = (None, None);
        for _ in 0..runs {
            // Each timed run includes the cameras' signed-distance images, as a frameset would.
            let t0 = Instant::now();
            let cams: Vec<HullCamera> = rig
                .cameras
                .iter()
                .zip(&models)
                .zip(&masks)
                .map(|((c, m), k)| HullCamera::with_margin(&c.id, *m, k, cfg.sdf_margin))
                .collect();
            let field = carve(&cams, &cfg);
            let m = extract(&field);
            ours.push(t0.elapsed().as_secs_f64());
            m_ours = Some(m);
            let t0 = Instant::now();
            let cams: Vec<HullCamera> = rig
                .cameras
                .iter()
                .zip(&models)
                .zip(&masks)
                .map(|((c, m), k)| HullCamera::with_margin(&c.id, *m, k, cfg.sdf_margin))
                .collect();
            let (grid, values) = dense_field(&cams, &cfg);
            let m = extract_dense(&grid, &values);
            dense.push(t0.elapsed().as_secs_f64());
            m_dense = Some(m);
        }
        let row = |name: &str, times: &[f64], m: &gaitrig_mesh::Mesh| {
            let (med, lo, hi) = median_spread(times);
            let s = gaitrig_sim::score::score_mesh(&actor, t, m).unwrap();
            let (f, b) = (s.full.unwrap(), s.subischial.unwrap());
            println!(
                "| {:.0} mm | {name} | {med:.3} s ({lo:.3}-{hi:.3}) | {} | {:.2} / {:.2} | {:.2} / {:.2} |",
                voxel * 1e3,
                m.vertices.len(),
                f.mean_mm,
                f.p95_mm,
                b.mean_mm,
                b.p95_mm
            );
            med
        };
        let a = row("coarse to fine", &ours, m_ours.as_ref().unwrap());
        let b = row("dense grid", &dense, m_dense.as_ref().unwrap());
        println!("|   | speed-up | {:.1}x |   |   |   |", b / a);
    }
}
