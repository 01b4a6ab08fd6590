//! `gaitstage run` with the Slurm executor, against a real single-node Slurm
//! (Debian's slurmctld, slurmd, slurm-client and munge) started by the test
//! itself with `tools/slurm/cluster.sh` and stopped at its end: the same
//! report as the local executor, a task that fails once is resubmitted, a
//! task that always fails is reported with its job id and log, a restarted
//! stage attaches to its array, cancelling the stage cancels the array, and
//! the errors a lab meets (no sbatch, no partition, a directory that is not
//! shared) say what is wrong. `gaitstage simulate`'s reduced view sweep
//! through BlazePose gives the same matrices on Slurm as locally.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// A Slurm cluster whose whole state lives in a temporary directory.
struct Cluster {
    dir: tempfile::TempDir,
    conf: String,
}

impl Cluster {
    fn up() -> Option<Cluster> {
        if !nix::unistd::Uid::effective().is_root() {
            eprintln!("SKIP: a Slurm cluster needs root (slurmd runs jobs as their submitter)");
            return None;
        }
        // Unix socket paths under the state directory must stay short.
        let dir = tempfile::Builder::new().prefix("slurm").tempdir_in("/tmp").unwrap();
        let o = Command::new(repo("tools/slurm/cluster.sh")).arg("up").arg(dir.path()).output().unwrap();
        assert!(o.status.success(), "cluster.sh up: {}", text(&o));
        let conf = String::from_utf8_lossy(&o.stdout)
            .lines()
            .find_map(|l| l.strip_prefix("SLURM_CONF=").map(str::to_string))
            .unwrap_or_else(|| panic!("no SLURM_CONF from cluster.sh: {}", text(&o)));
        Some(Cluster { dir, conf })
    }

    fn squeue(&self, job: u64) -> String {
        let o = Command::new("squeue")
            .env("SLURM_CONF", &self.conf)
            .args(["-h", "-r", "-t", "all", "-j", &job.to_string(), "-o", "%K|%T"])
            .output()
            .unwrap();
        String::from_utf8_lossy(&o.stdout).into_owned()
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = Command::new(repo("tools/slurm/cluster.sh")).arg("down").arg(self.dir.path()).output();
    }
}

/// A short recording of the three-camera synthetic rig.
fn recording(dir: &Path) -> PathBuf {
    let config = write_rig(dir, |t| small_mode(t, 320, 180, 3));
    let d = Gaitd::spawn(dir, &config, &prefix("cluster"));
    let file = dir.join("trial.mcap");
    let o = d.ctl(&["start", "--record", file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    std::thread::sleep(Duration::from_millis(2500));
    assert!(d.ctl(&["stop"]).status.success());
    assert_eq!(d.shutdown().code(), Some(0));
    file
}

fn gaitstage(args: &[&str], conf: Option<&str>) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gaitstage"));
    c.args(args);
    if let Some(conf) = conf {
        c.env("SLURM_CONF", conf);
    }
    c
}

fn run_stage(rec: &Path, out: &Path, extra: &[&str], conf: Option<&str>) -> Output {
    let mut args = vec!["run", "--recording", rec.to_str().unwrap(), "--out", out.to_str().unwrap()];
    if !extra.contains(&"--ara-config") {
        args.push("--synthetic");
    }
    args.extend(["--framesets", "40", "--stride", "4"]);
    args.extend(extra);
    gaitstage(&args, conf).output().unwrap()
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{e}: {}", p.display()))).unwrap()
}

/// A command ARA that fails its first `fail` attempts per keyframe (the
/// adapter's own retry included), then serves the keyframe from a finished
/// run (`from`): its mesh and its keypoints rows.
fn flaky_ara(dir: &Path, name: &str, fail: u32, from: &Path, sleep_s: u32) -> PathBuf {
    let script = dir.join(format!("{name}.sh"));
    let body = format!(
        "#!/bin/sh\nset -e\nout=\"$1\"; frame=\"$2\"\nmkdir -p \"$out\"\nsleep {sleep_s}\nn=$(cat \"$out/attempts\" 2>/dev/null || echo 0)\nn=$((n + 1)); echo $n > \"$out/attempts\"\nif [ $n -le {fail} ]; then echo \"attempt $n of frame $frame fails on purpose\" >&2; exit 3; fi\nf=$(printf %06d \"$frame\")\ncp \"{from}/staged/meshes/frame_$f.obj\" \"$out/mesh.obj\"\n(head -n1 \"{from}/staged/keypoints.csv\"; grep \"^$frame,\" \"{from}/staged/keypoints.csv\") > \"$out/keypoints.csv\"\n",
        from = from.display()
    );
    std::fs::write(&script, body).unwrap();
    Command::new("chmod").arg("755").arg(&script).status().unwrap();
    let cfg = dir.join(format!("{name}.toml"));
    std::fs::write(
        &cfg,
        format!(
            "[ara]\nkind = \"command\"\ncommand = [\"{}\", \"{{out}}\", \"{{frame}}\"]\ntimeout_s = 120\n\n\
             [executor]\nkind = \"slurm\"\nshared_dir = \"{}\"\npoll_interval_s = 1\n",
            script.display(),
            dir.join("shared").display()
        ),
    )
    .unwrap();
    cfg
}

/// What the report says, with the run's own directory written as `OUT`.
fn report(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("report/gait.json")).unwrap();
    serde_json::from_str(&text.replace(out.to_str().unwrap(), "OUT")).unwrap()
}

#[test]
fn slurm_gives_the_local_report_resubmits_a_failing_task_and_reports_one_that_always_fails() {
    let Some(cl) = Cluster::up() else { return };
    let dir = tempfile::tempdir().unwrap();
    let rec = recording(dir.path());
    let shared = dir.path().join("shared");
    let shared_s = shared.to_str().unwrap();
    let slurm = ["--executor", "slurm", "--shared-dir", shared_s, "--jobs-per-task", "2", "--throttle", "3"];

    let local = dir.path().join("local");
    let o = run_stage(&rec, &local, &["--executor", "local", "--workers", "2"], None);
    assert!(o.status.success(), "{}", text(&o));
    let on_slurm = dir.path().join("slurm");
    let o = run_stage(&rec, &on_slurm, &slurm, Some(&cl.conf));
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(report(&on_slurm), report(&local), "the Slurm run's report differs from the local one");
    let ex = json(&on_slurm.join("executor.json"));
    assert_eq!(ex["executor"], "slurm", "{ex}");
    assert_eq!((ex["jobs"].as_u64(), ex["done"].as_u64()), (Some(10), Some(10)), "{ex}");
    assert_eq!(ex["submitted"].as_array().unwrap().len(), 1, "{ex}");
    // The batch script carries the settings; the array ran 5 tasks of 2 jobs.
    let sweeps: Vec<_> = std::fs::read_dir(&shared).unwrap().map(|e| e.unwrap().path()).collect();
    let script = std::fs::read_to_string(sweeps[0].join("slurm/task.sbatch")).unwrap();
    assert!(script.contains("--task \"$SLURM_ARRAY_TASK_ID\""), "{script}");
    let id = ex["submitted"][0].as_u64().unwrap();
    let states = cl.squeue(id);
    assert_eq!(states.lines().filter(|l| l.ends_with("|COMPLETED")).count(), 5, "{states}");

    // Each keyframe fails twice (the adapter retries once): every task fails
    // once and its resubmission completes.
    let flaky = flaky_ara(dir.path(), "flaky", 2, &local, 0);
    let out = dir.path().join("flaky");
    let o = run_stage(&rec, &out, &[&slurm[..], &["--ara-config", flaky.to_str().unwrap()]].concat(), Some(&cl.conf));
    assert!(o.status.success(), "{}", text(&o));
    let ex = json(&out.join("executor.json"));
    assert_eq!(ex["done"].as_u64(), Some(10), "{ex}");
    assert_eq!(ex["resubmitted_tasks"].as_u64(), Some(5), "{ex}");
    assert_eq!(ex["submitted"].as_array().unwrap().len(), 2, "{ex}");
    assert_eq!(ex["failed"].as_array().unwrap().len(), 0, "{ex}");

    // A keyframe that always fails: reported with its Slurm job id, state, exit code and log.
    let broken = flaky_ara(dir.path(), "broken", 1000, &local, 0);
    let out = dir.path().join("broken");
    let o = run_stage(&rec, &out, &[&slurm[..], &["--ara-config", broken.to_str().unwrap()]].concat(), Some(&cl.conf));
    assert!(!o.status.success(), "every job failing is an error: {}", text(&o));
    let err = text(&o);
    assert!(err.contains("Slurm job ") && err.contains("FAILED") && err.contains("fails on purpose"), "{err}");
    let ex = json(&out.join("executor.json"));
    assert_eq!(ex["failed"].as_array().unwrap().len(), 10, "{ex}");
    assert_eq!(ex["submitted"].as_array().unwrap().len(), 3, "first submission and max_resubmits = 2: {ex}");
    let f = &ex["failed"][0];
    assert!(f["slurm_job_id"].as_u64().is_some() && f["exit_code"].as_str() == Some("1:0"), "{f}");
}

#[test]
fn a_restarted_stage_attaches_to_its_array_and_cancelling_it_cancels_the_array() {
    let Some(cl) = Cluster::up() else { return };
    let dir = tempfile::tempdir().unwrap();
    let rec = recording(dir.path());
    let shared = dir.path().join("shared");
    let local = dir.path().join("local");
    assert!(run_stage(&rec, &local, &[], None).status.success());
    let slow = flaky_ara(dir.path(), "slow", 0, &local, 60);
    let out = dir.path().join("slow");
    let args: Vec<String> = [
        "run",
        "--recording",
        rec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--framesets",
        "40",
        "--stride",
        "4",
        "--executor",
        "slurm",
        "--shared-dir",
        shared.to_str().unwrap(),
        "--ara-config",
        slow.to_str().unwrap(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let state_of = |shared: &Path| -> Option<serde_json::Value> {
        let d = std::fs::read_dir(shared).ok()?.next()?.ok()?.path();
        std::fs::read(d.join("slurm/state.json")).ok().map(|b| serde_json::from_slice(&b).unwrap())
    };
    let wait_for = |what: &str, f: &dyn Fn() -> bool| {
        let t0 = Instant::now();
        while !f() {
            assert!(t0.elapsed() < Duration::from_secs(60), "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(200));
        }
    };
    // Killed hard after submitting: the restart attaches, and does not submit again.
    let mut first = gaitstage(&args, Some(&cl.conf)).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    wait_for("the first submission", &|| state_of(&shared).is_some());
    first.kill().unwrap();
    first.wait().unwrap();
    let id = state_of(&shared).unwrap()["submissions"][0]["job_id"].as_u64().unwrap();
    let log = dir.path().join("restart.log");
    let mut second = gaitstage(&args, Some(&cl.conf))
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    wait_for("a running task", &|| cl.squeue(id).contains("|RUNNING"));
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(state_of(&shared).unwrap()["submissions"].as_array().unwrap().len(), 1, "submitted twice");
    // Ctrl-C: the stage cancels the array and stops.
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(second.id() as i32), nix::sys::signal::Signal::SIGINT).unwrap();
    let st = second.wait().unwrap();
    assert!(!st.success());
    let msg = std::fs::read_to_string(&log).unwrap();
    assert!(msg.contains("attaching") && msg.contains("cancelled"), "{msg}");
    wait_for("every task cancelled", &|| {
        let s = cl.squeue(id);
        !s.is_empty() && s.lines().all(|l| l.ends_with("|CANCELLED"))
    });
}

#[test]
fn no_sbatch_no_partition_and_a_directory_that_is_not_shared_are_clear_errors() {
    let Some(cl) = Cluster::up() else { return };
    let dir = tempfile::tempdir().unwrap();
    let rec = recording(dir.path());
    let shared = dir.path().join("shared");
    let shared_s = shared.to_str().unwrap();
    // No Slurm on the PATH.
    let o = gaitstage(
        &[
            "run",
            "--synthetic",
            "--recording",
            rec.to_str().unwrap(),
            "--out",
            dir.path().join("a").to_str().unwrap(),
            "--framesets",
            "12",
            "--stride",
            "4",
            "--executor",
            "slurm",
            "--shared-dir",
            shared_s,
        ],
        Some(&cl.conf),
    )
    .env("PATH", "/nonexistent")
    .output()
    .unwrap();
    assert!(!o.status.success());
    assert!(text(&o).contains("sbatch not found"), "{}", text(&o));
    // A partition the cluster does not have.
    let o = run_stage(
        &rec,
        &dir.path().join("b"),
        &["--executor", "slurm", "--shared-dir", shared_s, "--partition", "gpu-nope"],
        Some(&cl.conf),
    );
    assert!(!o.status.success());
    assert!(text(&o).contains("no partition \"gpu-nope\""), "{}", text(&o));
    // A shared directory only this process sees (a tmpfs in its own mount
    // namespace): the tasks cannot find their sweep.
    if !have("unshare") {
        eprintln!("SKIP part: unshare missing");
        return;
    }
    let private = dir.path().join("private");
    std::fs::create_dir_all(&private).unwrap();
    let out = dir.path().join("c");
    let script = format!("mount -t tmpfs gaitrig-private \"{p}\" && exec \"$@\"", p = private.display());
    let o = Command::new("unshare")
        .args(["--mount", "--propagation", "private", "sh", "-c", &script, "sh"])
        .arg(env!("CARGO_BIN_EXE_gaitstage"))
        .args(["run", "--synthetic", "--recording", rec.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .args(["--framesets", "12", "--stride", "4", "--executor", "slurm", "--shared-dir", private.to_str().unwrap()])
        .env("SLURM_CONF", &cl.conf)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(text(&o).contains("cannot see the sweep directory"), "{}", text(&o));
}

/// `gaitstage simulate` with the given extra arguments, in `out`.
fn simulate(out: &Path, extra: &[&str], conf: Option<&str>) -> Output {
    let mut args = vec!["simulate", "--ara", "blazepose", "--out", out.to_str().unwrap()];
    // a000, a090, a180 and a270 at 0.6 m, at the first and the middle keyframe.
    args.extend(["--cameras", "72,78,84,90", "--keyframes", "0,15", "--pose-workers", "1"]);
    args.extend(extra);
    gaitstage(&args, conf).env("RUST_LOG", "warn").output().unwrap()
}

#[test]
fn the_reduced_view_sweep_on_slurm_gives_the_local_matrices_and_a_private_directory_is_named() {
    let Some(cl) = Cluster::up() else { return };
    let dir = tempfile::tempdir().unwrap();
    let shared = dir.path().join("shared");
    let local = dir.path().join("local");
    let o = simulate(&local, &["--executor", "local", "--workers", "2"], None);
    assert!(o.status.success(), "{}", text(&o));
    let on_slurm = dir.path().join("slurm");
    let slurm = ["--executor", "slurm", "--shared-dir", shared.to_str().unwrap(), "--jobs-per-task", "3"];
    let o =
        simulate(&on_slurm, &[&slurm[..], &["--throttle", "2", "--poll-interval-s", "0.5"]].concat(), Some(&cl.conf));
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("4 cameras x 2 keyframes, 8 views run now"), "{}", text(&o));
    // The same network on the same rendered images: the same matrices.
    let read = |d: &Path, f: &str| std::fs::read_to_string(d.join(f)).unwrap_or_else(|e| panic!("{e}: {f}"));
    for f in ["scores.csv", "scores_far_leg.csv", "scores_near_leg.csv", "events.csv"] {
        assert_eq!(read(&on_slurm, f), read(&local, f), "{f} differs between the Slurm and the local sweep");
    }
    // Every view's outcome and errors; its step times are the machine's.
    let without_times = |t: String| -> Vec<String> {
        t.lines().map(|l| l.rsplitn(4, ',').nth(3).unwrap_or_default().to_string()).collect()
    };
    let views = without_times(read(&local, "views.csv"));
    assert_eq!(
        views[0],
        "camera,keyframe,status,far_leg,subischial_mm,far_leg_mm,near_leg_mm,procrustes_subischial_mm,swapped_subischial_mm"
    );
    assert_eq!(without_times(read(&on_slurm, "views.csv")), views, "views.csv differs beyond the step times");
    // 8 views in tasks of 3: an array of 3 tasks, all completed.
    let sweeps: Vec<_> = std::fs::read_dir(&shared).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(sweeps.len(), 1, "{sweeps:?}");
    let state: serde_json::Value = json(&sweeps[0].join("slurm/state.json"));
    let id = state["submissions"][0]["job_id"].as_u64().unwrap();
    let states = cl.squeue(id);
    assert_eq!(states.lines().filter(|l| l.ends_with("|COMPLETED")).count(), 3, "{states}");

    // A shared directory only this process sees: the view sweep's tasks say
    // that they cannot see it, and the stage names the directory.
    if !have("unshare") {
        eprintln!("SKIP part: unshare missing");
        return;
    }
    let private = dir.path().join("private");
    std::fs::create_dir_all(&private).unwrap();
    let script = format!("mount -t tmpfs gaitrig-private \"{p}\" && exec \"$@\"", p = private.display());
    let o = Command::new("unshare")
        .args(["--mount", "--propagation", "private", "sh", "-c", &script, "sh"])
        .arg(env!("CARGO_BIN_EXE_gaitstage"))
        .args(["simulate", "--ara", "blazepose", "--out", dir.path().join("p").to_str().unwrap()])
        .args(["--cameras", "72", "--keyframes", "0", "--executor", "slurm", "--shared-dir", private.to_str().unwrap()])
        .env("SLURM_CONF", &cl.conf)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = text(&o);
    assert!(err.contains("cannot see the sweep directory") && err.contains(private.to_str().unwrap()), "{err}");
}

fn have(prog: &str) -> bool {
    Command::new("sh").args(["-c", &format!("command -v {prog}")]).output().is_ok_and(|o| o.status.success())
}
