//! Scratch: markerless on the prework BlazePose jsonl (not committed).
use std::collections::BTreeMap;
use std::io::BufRead;
use gaitrig::markerless::{self, FrameInput, Options, HipModel, rig::Rig};
use gaitrig::pose::{Person2d, Point2, skeleton::Skeleton};
use nalgebra::Point3;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let jsonl = &args[1];
    let rig_cfg = gaitrig::config::load("/work/prework/demo/rig.toml".as_ref())?;
    let mut cal = gaitrig::calib::store::load("/work/prework/demo/calibration.toml".as_ref())?;
    for c in &mut cal.cameras {
        let cc = rig_cfg.cameras.iter().find(|k| k.id == c.id).unwrap();
        let pose = gaitrig::calib::model::CameraPose::on_rig(cc.angle_deg, cc.height_m, cc.radius_m, rig_cfg.rig.aim_height_m);
        c.extrinsics = Some(gaitrig::calib::store::Extrinsics::from_pose(&pose, 0.0, ""));
    }
    let ids: Vec<String> = rig_cfg.cameras.iter().map(|c| c.id.clone()).collect();
    let stream_suffix = args.get(2).cloned().unwrap_or_default();
    let score_idx: usize = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(3);
    // seq -> cam -> person
    let mut by: BTreeMap<u64, BTreeMap<String, Option<Person2d>>> = BTreeMap::new();
    let f = std::io::BufReader::new(std::fs::File::open(jsonl)?);
    for line in f.lines() {
        let line = line?;
        let v: serde_json::Value = serde_json::from_str(&line)?;
        let stream = v["stream"].as_str().unwrap();
        let cam = v["cam"].as_str().unwrap().to_string();
        if stream != format!("{cam}{stream_suffix}") { continue; }
        let idx = v["idx"].as_u64().unwrap();
        let r = &v["resp"];
        let p = if r["found"].as_bool() == Some(true) {
            let lm = r["landmarks"].as_array().unwrap();
            let mut p = Person2d::empty(Skeleton::Blazepose);
            for (i, l) in lm.iter().enumerate() {
                let a = l.as_array().unwrap();
                let g = |k: usize| a[k].as_f64().unwrap_or(f64::NAN);
                p.points[i] = Point2 { x: g(0), y: g(1), score: g(score_idx) };
            }
            Some(p)
        } else { None };
        by.entry(idx).or_default().insert(cam, p);
    }
    let (params, nfr) = gaitrig::source::synthetic::actor_for(&rig_cfg, 60);
    let actor = gaitrig::sim::actor::Actor::new(params)?;
    let mut frames = Vec::new();
    let mut truth = Vec::new();
    for (seq, m) in &by {
        if m.len() < ids.len() { continue; }
        let views = ids.iter().map(|id| Some(m.get(id).cloned().flatten().into_iter().collect())).collect();
        frames.push(FrameInput { frame: *seq, t: *seq as f64 / 60.0, views });
        let t = (*seq as usize % nfr) as f64 * actor.cycle_s() / nfr as f64;
        let kp = actor.keypoints_at(t);
        truth.push(std::array::from_fn::<Point3<f64>, 11, _>(|i| kp[i]));
    }
    let thr: f64 = std::env::var("THR").ok().map(|s| s.parse().unwrap()).unwrap_or(20.0);
    let mut opts = Options { threshold_px: thr, ..Options::default() };
    if std::env::var("NOFILT").is_ok() { opts.smooth.cutoff_hz = None; }
    if std::env::var("NOSWAP").is_ok() { opts.swaps = false; }
    let rig = Rig::from_calibration(&cal, &ids);
    let t0 = std::time::Instant::now();
    let r = markerless::reconstruct(&rig, Skeleton::Blazepose, &frames, &opts)?;
    eprintln!("{} frames in {:.2} s", frames.len(), t0.elapsed().as_secs_f64());
    let got = r.keypoints(HipModel::Landmarks);
    let e = markerless::eval::errors(&got, &truth);
    print!("{}", markerless::eval::table(&e));
    for c in &r.stats.cameras {
        println!("{} subj {} swapped {}/{} outvoted {:.3} err {:?} all {:?}", c.camera, c.subject, c.swapped, c.pair_decisions, c.outvoted_share, c.median_error_px, c.median_error_all_px);
    }
    for k in &r.stats.keypoints[23..33] {
        println!("{} tri {} miss {} amb {} cams {:.2}", k.name, k.triangulated, k.missing, k.ambiguous, k.mean_cameras);
    }
    Ok(())
}
