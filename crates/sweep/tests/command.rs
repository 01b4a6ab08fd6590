//! The external-command path of the view sweep: a real command (a shell
//! script) reconstructs each view by copying the actor's true mesh and
//! keypoints for the view's keyframe, and fails on the floor-level cameras;
//! the scores are C2C against the truth, the failed views are counted and
//! scored as the null reconstruction, and a rerun redoes nothing.

#![allow(clippy::unwrap_used)]

use gaitrig_core::body::Keypoint;
use gaitrig_exec::{ExecutorConfig, Progress, TaskCommand, execute};
use gaitrig_gait::ara::AraConfig;
use gaitrig_sim::actor::{Actor, ActorParams};
use gaitrig_sweep::sweep::{Manifest, Outcome, Reconstructor, ViewSweep};
use std::sync::atomic::AtomicBool;

fn run(s: &ViewSweep) -> gaitrig_exec::Report {
    execute(&ExecutorConfig::local(2), s, s.dir(), &TaskCommand(vec![]), &Progress::hidden(), &AtomicBool::new(false))
        .unwrap()
}

#[test]
fn an_external_command_is_scored_by_c2c_its_failures_counted_and_a_rerun_redoes_nothing() {
    let d = tempfile::tempdir().unwrap();
    let gt = d.path().join("gt");
    std::fs::create_dir_all(&gt).unwrap();
    let actor = Actor::new(ActorParams::default()).unwrap();
    let keyframes = vec![0usize, 15];
    for &k in &keyframes {
        let t = actor.keyframe_times()[k];
        gaitrig_mesh::io::write_obj(&gt.join(format!("f{}.obj", k + 1)), &actor.mesh_at(t).mesh).unwrap();
        let kp = actor.keypoints_at(t);
        let mut s = String::from("frame,time_s,name,x,y,z\n");
        for key in Keypoint::ALL {
            let p = kp[key];
            s.push_str(&format!("{},{t},{},{},{},{}\n", k + 1, key.name(), p.x, p.y, p.z));
        }
        std::fs::write(gt.join(format!("k{}.csv", k + 1)), s).unwrap();
    }
    let script = format!(
        "case \"$0\" in *h0.0*) echo 'no body at floor level' >&2; exit 3;; esac; test -s \"$0\" && cp {g}/f$1.obj \"$2/mesh.obj\" && cp {g}/k$1.csv \"$2/keypoints.csv\"",
        g = gt.display()
    );
    let ara = AraConfig {
        kind: gaitrig_gait::ara::AraKind::Command,
        command: vec!["sh".into(), "-c".into(), script, "{image}".into(), "{frame}".into(), "{out}".into()],
        timeout_s: Some(60.0),
    };
    // a000_h0.0, a090_h0.0 (the command fails), a000_h0.6, a090_h0.6.
    let m = Manifest::new(Reconstructor::Command { ara }, vec![0, 6, 72, 78], keyframes);
    let dir = d.path().join("sweep");
    let s = ViewSweep::create(&dir, m.clone()).unwrap();
    let r = run(&s);
    assert_eq!((r.done, r.resumed, r.failed.len()), (8, 0, 0), "{r:?}");
    let sum = s.collect().unwrap();
    let failed = sum.failed();
    assert_eq!(failed.len(), 4);
    for v in &sum.results {
        if v.camera.ends_with("h0.0") {
            let Outcome::Failed { message } = &v.outcome else { panic!("{v:?}") };
            assert!(message.contains("no body at floor level"), "{message}");
            // The null reconstruction: far worse than any real one.
            assert!(v.scores.subischial_mm > 300.0 && v.scores.far_leg_mm > 300.0, "{v:?}");
        } else {
            assert_eq!(v.outcome, Outcome::Ok, "{v:?}");
            // The true mesh: C2C of the surface against itself. The leg
            // scores keep the floor of labelling vertices by the nearest
            // leg segment (inner-thigh vertices nearer the other leg's
            // bones): 6.6 and 11.7 mm on the first of these views.
            assert!(v.scores.subischial_mm < 1.0, "{v:?}");
            assert!(v.scores.far_leg_mm < 20.0 && v.scores.near_leg_mm < 20.0, "{v:?}");
        }
    }
    let out = d.path().join("out");
    sum.write(&out).unwrap();
    let scores = std::fs::read_to_string(out.join("scores.csv.json")).unwrap();
    assert!(scores.contains("failed views: 4 of 8") && scores.contains("C2C"), "{scores}");
    assert!(!scores.contains("SYNTHETIC"));
    assert_eq!(std::fs::read_to_string(out.join("failed_views.csv")).unwrap().lines().count(), 5);
    for f in ["scores_far_leg.csv", "scores_near_leg.csv", "events.csv", "views.csv", "heatmaps/scores/heatmap.png"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    // Resumed: nothing is redone; a lost result is redone alone.
    let mtime = |i: usize| std::fs::metadata(s.result_path(i)).unwrap().modified().unwrap();
    let before: Vec<_> = (0..8).map(mtime).collect();
    let again = ViewSweep::create(&dir, m.clone()).unwrap();
    let r = run(&again);
    assert_eq!((r.done, r.resumed), (8, 8));
    assert_eq!((0..8).map(mtime).collect::<Vec<_>>(), before);
    std::fs::remove_file(again.result_path(5)).unwrap();
    let r = run(&again);
    assert_eq!((r.done, r.resumed), (8, 7));
    // A different sweep in the same directory is refused.
    let other = Manifest { keyframes: vec![1], ..m };
    assert!(ViewSweep::create(&dir, other).unwrap_err().to_string().contains("different sweep"));
}
