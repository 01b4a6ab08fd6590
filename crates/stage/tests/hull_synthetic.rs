#![allow(clippy::unwrap_used)]
//! The hull stage on the synthetic rig, against the digital actor's truth:
//! background frames of the empty lab (moving belt), framesets rendered in
//! the lab (moving belt, the actor's shadow, a per-camera exposure drift,
//! JPEG), silhouettes by background subtraction ([`HullStage`]), a hull per
//! frameset, and from the hull meshes the footprints and their events.
//!
//! Figures and their bounds (the rig's seven cameras at 640x360, so that the
//! test stays within a couple of minutes; 10 mm voxels, k = 1):
//! - silhouette IoU per camera against the renderer's exact mask;
//! - hull C2C against the actor's true mesh, whole body and subischial;
//! - footprint events (IC, FF, HR, TO) from the hull meshes against the
//!   actor's true events, at 60 fps;
//! - the footprint contact-area curve (% of full contact) against the one
//!   from the true meshes;
//! - one camera's mask corrupted (half of it erased): the k = 1 hull stays
//!   close to the truth;
//! - the best 4, 5 and 6 of the seven cameras (the selection framework's
//!   forward step on the SYNTHETIC matrix of the rig's cameras) against all
//!   seven, with k = 1 and k = 0, on every 8th frameset.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::path::Path;

use gaitrig_core::body::{GaitEvent, Side};
use gaitrig_core::config::RigConfig;
use gaitrig_gait::report::{self, Options};
use gaitrig_gait::{Trial, TrialFrame};
use gaitrig_hull::image::Mask;
use gaitrig_hull::{CameraInput, reconstruct};
use gaitrig_sim::actor::{Actor, PELVIS_TILT_DEG};
use gaitrig_sim::synthetic::lab::{Drift, render_background, render_frameset, renderers};
use gaitrig_sim::synthetic::{actor_for, camera_model};
use gaitrig_stage::hull::{HullOptions, HullStage, decode_rgb, learn_backgrounds, write_background};

const FPS: f64 = 60.0;

/// A frameset's time and its cameras' JPEGs.
type Sampled = (f64, Vec<(String, Vec<u8>)>);

fn rig() -> RigConfig {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../firmware-config/synthetic.toml");
    let mut cfg = gaitrig_core::config::load(&p).unwrap();
    for c in &mut cfg.cameras {
        c.mode.width = 640;
        c.mode.height = 360;
    }
    cfg
}

#[test]
fn hull_meshes_footprints_and_events_match_the_truth() {
    let rig = rig();
    let (params, _) = actor_for(&rig, FPS as u32);
    let actor = Actor::new(params).unwrap();
    let dir = tempfile::tempdir().unwrap();
    // The empty lab, as `gaitctl background` renders it.
    let bg: Vec<(String, Vec<Vec<u8>>)> =
        rig.cameras.iter().map(|c| (c.id.clone(), render_background(&rig, c, 8, 0.15).unwrap())).collect();
    write_background(&dir.path().join("bg"), &bg, "test").unwrap();
    let mut opts = HullOptions::default();
    opts.hull.carve.voxel_m = 0.010;
    let (models, problems) = learn_backgrounds(&dir.path().join("bg"), &opts.silhouette).unwrap();
    assert!(problems.is_empty(), "{problems:?}");
    assert_eq!(models.len(), 7);
    let cams: Vec<_> = rig.cameras.iter().map(|c| (c.id.clone(), Some(camera_model(&rig, c)))).collect();

    // Frames over a little more than one gait cycle, with exposure drift.
    let drift = Drift { amplitude: 0.05, period_s: 4.0, phase: 0.0 };
    let t0 = 0.05;
    let n = (actor.cycle_s() * 1.15 * FPS) as usize;
    let exact: RefCell<BTreeMap<String, Vec<u8>>> = RefCell::new(BTreeMap::new());
    let iou: RefCell<BTreeMap<String, Vec<f64>>> = RefCell::new(BTreeMap::new());
    let sink = |_f: u64, _t: f64, masks: &[(&str, &Mask)]| {
        let exact = exact.borrow();
        for (id, m) in masks {
            let truth = Mask::from_bytes(m.width, m.height, &exact[*id]);
            iou.borrow_mut().entry(id.to_string()).or_default().push(m.iou(&truth));
        }
    };
    let mesh_dir = dir.path().join("meshes");
    let mut stage = HullStage::new(&mesh_dir, opts, cams.clone(), models).with_mask_sink(Box::new(sink));
    let mut rs = renderers(&rig);
    let mut last_views = Vec::new();
    // Every 8th frameset's images, for the layouts of fewer cameras.
    let mut sampled: Vec<Sampled> = Vec::new();
    for k in 0..n {
        let t = t0 + k as f64 / FPS;
        let views = render_frameset(&rig, &actor, t, Some(drift), &mut rs).unwrap();
        *exact.borrow_mut() = views.iter().map(|v| (v.camera.clone(), v.exact_mask.clone())).collect();
        let images: Vec<(&str, Option<&[u8]>)> =
            views.iter().map(|v| (v.camera.as_str(), Some(v.jpeg.as_slice()))).collect();
        stage.frameset((t * 1e9) as u64, &images).unwrap();
        if k % 8 == 0 {
            sampled.push((t, views.iter().map(|v| (v.camera.clone(), v.jpeg.clone())).collect()));
        }
        last_views = views;
    }
    let (keyframes, stats) = stage.finish();
    assert_eq!(stats.meshes as usize, n, "{:?}", keyframes.iter().find_map(|k| k.error.clone()));

    // Silhouettes. Every figure is printed, then the bounds are checked.
    let mut fails: Vec<String> = Vec::new();
    let iou = iou.into_inner();
    assert_eq!(iou.len(), 7);
    for (id, v) in &iou {
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let min = v.iter().copied().fold(1.0, f64::min);
        eprintln!("silhouette IoU {id}: mean {mean:.4} min {min:.4}");
        check(&mut fails, mean >= 0.93 && min >= 0.90, format!("{id}: IoU mean {mean} min {min}"));
    }

    // C2C of every 8th hull against the truth.
    let (mut full, mut sub, mut full95, mut sub95) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for k in keyframes.iter().step_by(8) {
        let mesh = gaitrig_mesh::io::read_mesh(k.mesh.as_ref().unwrap()).unwrap();
        let s = gaitrig_sim::score::score_mesh(&actor, t0 + k.frame as f64 / FPS, &mesh).unwrap();
        let (f, b) = (s.full.unwrap(), s.subischial.unwrap());
        full.push(f.mean_mm);
        full95.push(f.p95_mm);
        sub.push(b.mean_mm);
        sub95.push(b.p95_mm);
    }
    let avg = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    eprintln!(
        "hull C2C over {} meshes: full mean {:.2} p95 {:.2} mm; subischial mean {:.2} p95 {:.2} mm",
        full.len(),
        avg(&full),
        avg(&full95),
        avg(&sub),
        avg(&sub95)
    );
    check(&mut fails, avg(&sub) < 22.0 && avg(&full) < 28.0, format!("C2C {full:?} {sub:?}"));
    check(&mut fails, avg(&sub95) < 75.0, format!("subischial p95 {sub95:?}"));

    // Footprints and events from the hull meshes (keypoints: the actor's, to
    // assign the footprints to feet), and from the true meshes.
    let frames: Vec<TrialFrame> = (0..n)
        .map(|k| {
            let t = t0 + k as f64 / FPS;
            TrialFrame { frame: k as u64, t, keypoints: actor.keypoints_at(t).map(Some) }
        })
        .collect();
    let trial = Trial::new(FPS, frames);
    let opts =
        Options { belt_speed: Some(rig.rig.belt_speed_m_s), pelvic_tilt_deg: PELVIS_TILT_DEG, ..Options::default() };
    let (fp, fp_problems) = report::footprint_curves(&trial, &opts.footprint, |i| {
        let p = keyframes[i].mesh.clone().unwrap();
        Ok(Some((gaitrig_mesh::io::read_mesh(&p).unwrap(), p)))
    });
    // A swinging foot the hull lost (no surface near its heel-toe segment) is a named problem per frame.
    eprintln!("footprints: {} of {n} frames with a foot missing from the hull", fp_problems.len());
    check(&mut fails, fp_problems.len() * 4 <= n, format!("{} frames lost a foot: {fp_problems:?}", fp_problems.len()));
    let (fp_truth, _) = report::footprint_curves(&trial, &opts.footprint, |i| {
        let t = trial.frames[i].t;
        Ok(Some((actor.mesh_at(t).mesh, format!("actor t={t}").into())))
    });
    let (pct, pct_truth) = (fp.pct(), fp_truth.pct());
    let mut se = 0.0;
    let mut m = 0usize;
    for s in 0..2 {
        for (a, b) in pct[s].iter().zip(&pct_truth[s]) {
            if let (Some(a), Some(b)) = (a, b) {
                se += (a - b).powi(2);
                m += 1;
            }
        }
    }
    let rms = (se / m.max(1) as f64).sqrt();
    eprintln!("contact area: RMS difference {rms:.2} % of full contact over {m} foot-frames");
    assert!(m > n, "{m} foot-frames with a footprint");
    check(&mut fails, rms < 15.0, format!("contact area RMS {rms} %"));

    let t1 = trial.frames[n - 1].t;
    let a = report::analyse(trial, Some(fp), &opts, Vec::new());
    let c = actor.cycle_s();
    let truth: Vec<(Side, GaitEvent, f64)> = actor
        .events()
        .iter()
        .filter(|e| matches!(e.event, GaitEvent::IC | GaitEvent::FF | GaitEvent::HR | GaitEvent::TO))
        .flat_map(|e| (-1..3).map(move |m| (e.side, e.event, e.t + m as f64 * c)))
        .collect();
    let mut worst: f64 = 0.0;
    let mut found = 0;
    for &(side, ev, t) in &truth {
        // A toe-off needs frames after it to be seen: events within 5 frames of the ends are left out.
        if t < t0 + 5.0 / FPS || t > t1 - 5.0 / FPS {
            continue;
        }
        let best = a
            .events
            .events
            .iter()
            .filter(|e| e.side == side && e.event == ev)
            .map(|e| (e.t - t).abs() * FPS)
            .fold(f64::INFINITY, f64::min);
        eprintln!("truth {} {} at {t:.4}: hull's nearest {best:.2} frames", side.name(), ev.name());
        worst = worst.max(best);
        found += 1;
    }
    assert!(found >= 6, "{found} true events inside the trial");
    check(&mut fails, worst <= 2.5, format!("worst footprint event error {worst} frames at 60 fps"));

    // One camera's mask corrupted (its lower half erased): k = 1 keeps the hull.
    let scfg = gaitrig_hull::silhouette::SilhouetteConfig::default();
    let (bg_models, _) = learn_backgrounds(&dir.path().join("bg"), &scfg).unwrap();
    let mut masks: Vec<Mask> = last_views
        .iter()
        .map(|v| bg_models[&v.camera].silhouette(&decode_rgb(&v.jpeg).unwrap(), None, &scfg).unwrap())
        .collect();
    let h = masks[2].height;
    for y in h / 2..h {
        for x in 0..masks[2].width {
            masks[2].set(x, y, false);
        }
    }
    let inputs: Vec<CameraInput> = last_views
        .iter()
        .zip(&masks)
        .zip(&cams)
        .map(|((v, m), (_, model))| CameraInput { id: &v.camera, model: *model, mask: Some(m) })
        .collect();
    let mut cfg = HullOptions::default().hull;
    cfg.carve.voxel_m = 0.010;
    let hull = reconstruct(0, &inputs, &cfg).unwrap();
    let s = gaitrig_sim::score::score_mesh(&actor, t0 + (n - 1) as f64 / FPS, &hull.mesh).unwrap();
    let sub_bad = s.subischial.unwrap().mean_mm;
    eprintln!("one mask corrupted, k = 1: subischial mean {sub_bad:.2} mm");
    check(&mut fails, sub_bad < 25.0, format!("corrupted camera: subischial mean {sub_bad} mm"));

    // The layout: the best 4, 5 and 6 of the rig's cameras by the selection
    // framework's forward step (Algorithm 2, from no camera, on the SYNTHETIC
    // score matrix of the rig's cameras, which are candidates of the grid),
    // against all seven, on the sampled framesets.
    let grid = gaitrig_sim::grid::candidate_grid();
    let on_grid: Vec<usize> = rig
        .cameras
        .iter()
        .map(|c| {
            let name = format!("a{:03.0}_h{:.1}", c.angle_deg, c.height_m);
            grid.iter().position(|g| g.name == name).unwrap_or_else(|| panic!("{} ({name}) is not on the grid", c.id))
        })
        .collect();
    let sim =
        gaitrig_sim::simulate::SimOptions { params: *actor.params(), cameras: on_grid.clone(), ..Default::default() };
    let m = gaitrig_sim::simulate::score_matrix(&actor, &grid, &sim).unwrap();
    let mut order: Vec<usize> = Vec::new();
    while let Some((c, _)) = gaitrig_select::best_addition(&m, &order) {
        order.push(c);
    }
    let rig_index = |c: usize| on_grid.iter().position(|&g| m.cameras[c] == grid[g].name).unwrap();
    let order: Vec<usize> = order.into_iter().map(rig_index).collect();
    let ids: Vec<&str> = order.iter().map(|&i| rig.cameras[i].id.as_str()).collect();
    eprintln!("forward order of the rig's cameras: {ids:?}");
    // by_k[tolerance][layout]: subischial C2C means.
    let mut by_k = [Vec::new(), Vec::new()];
    for k in [4usize, 5, 6, 7] {
        let keep = &order[..k];
        let mut subs = [Vec::new(), Vec::new()];
        for (t, views) in &sampled {
            let masks: Vec<(usize, Mask)> = keep
                .iter()
                .map(|&i| {
                    let (id, jpeg) = &views[i];
                    (i, bg_models[id].silhouette(&decode_rgb(jpeg).unwrap(), None, &scfg).unwrap())
                })
                .collect();
            let inputs: Vec<CameraInput> = masks
                .iter()
                .map(|(i, mask)| CameraInput { id: &cams[*i].0, model: cams[*i].1, mask: Some(mask) })
                .collect();
            for (tol, sub) in subs.iter_mut().enumerate() {
                cfg.carve.tolerance = tol;
                let hull = reconstruct(0, &inputs, &cfg).unwrap();
                let s = gaitrig_sim::score::score_mesh(&actor, *t, &hull.mesh).unwrap();
                sub.push(s.subischial.unwrap().mean_mm);
            }
        }
        for tol in 0..2 {
            let mean = avg(&subs[tol]);
            eprintln!(
                "best {k} cameras {:?}, k = {tol}: subischial mean {mean:.2} mm over {} framesets",
                &ids[..k],
                subs[tol].len()
            );
            by_k[tol].push(mean);
        }
    }
    check(&mut fails, by_k[1][3] < 22.0, format!("seven cameras, k = 1, on the sampled framesets: {by_k:?}"));
    // Without the tolerance (k = 0), the best 4, 5, 6 and 7 cameras; the
    // seven meet the 10 mm goal.
    for (m, bound) in by_k[0].iter().zip([30.0, 15.0, 12.5, 10.0]) {
        check(&mut fails, *m < bound, format!("k = 0 layouts of 4-7 cameras: {by_k:?}"));
    }
    assert!(fails.is_empty(), "{fails:#?}");
}

fn check(fails: &mut Vec<String>, ok: bool, what: String) {
    if !ok {
        fails.push(what);
    }
}
