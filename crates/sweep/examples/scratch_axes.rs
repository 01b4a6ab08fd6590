use gaitrig_core::body::{Keypoint, Keypoints};
use gaitrig_core::clock::SystemClock;
use gaitrig_pose::blazepose::*;
use gaitrig_sim::{actor::{Actor, ActorParams}, grid::candidate_grid, recon::far_leg, synthetic::DEFAULT_DISTORTION};
use gaitrig_sweep::{score::*, view::*};
use std::sync::Arc;
fn main() {
    let a = Actor::new(ActorParams::default()).unwrap();
    let g = candidate_grid();
    let times = a.keyframe_times();
    let pool = BlazePose::start(BlazeposeConfig { workers: 2, options: PoseOptions { mode: Mode::Static, ..Default::default() }, ..Default::default() }, Arc::new(SystemClock)).unwrap();
    let mut vr = ViewRenderer::new(90);
    let flips: [[f64;3];4] = [[1.,1.,1.],[1.,1.,-1.],[-1.,1.,-1.],[-1.,1.,1.]];
    let mut tot = [0.0f64;4]; let mut n=0;
    for ci in (0..168).filter(|c| c % 24 % 3 == 0 && (c / 24) % 3 == 1) {
        let cam = camera_of(&g[ci], DEFAULT_DISTORTION);
        for f in [0usize, 10, 20] {
            let t = times[f];
            let jpeg = vr.jpeg(&cam, &a.mesh_at(t), 1).unwrap();
            let r = pool.detect(PoseRequest { camera: g[ci].name.clone(), frame: f as u64, timestamp_us: None, image: Image::Jpeg(jpeg) }).unwrap();
            let kp = a.keypoints_at(t);
            let mut kc = kp.clone();
            for k in Keypoint::ALL { kc.0[k.index()] = cam.pose.to_camera(&kp[k.index()]); }
            let truth = Truth::new(Keypoints(kc.0), far_leg(&kp, &cam.pose.center()));
            let Some(p) = r.detections.people.first() else { println!("{} f{f}: nobody", g[ci].name); continue };
            let w = p.world.as_ref().unwrap();
            let mut line = format!("{} f{f}:", g[ci].name);
            for (j, fl) in flips.iter().enumerate() {
                let ww: Vec<[f64;3]> = w.iter().map(|q| [q[0]*fl[0], q[1]*fl[1], q[2]*fl[2]]).collect();
                let s = score_landmarks(&ww, &truth).unwrap();
                line += &format!("  flip{j} {:.0} (pro {:.0} sw {:.0})", s.scores.subischial_mm, s.procrustes_subischial_mm, s.swapped_subischial_mm);
                tot[j] += s.scores.subischial_mm;
            }
            n+=1;
            println!("{line}");
        }
    }
    println!("mean: {:?}", tot.map(|t| t / n as f64));
}
