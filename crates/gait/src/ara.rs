//! Avatar-reconstruction (ARA) adapters: how the stage hands a keyframe's
//! images to an external reconstruction program (ECON, or any SMPL-based ARA)
//! and takes back a mesh and keypoints.
//!
//! # The recipe an ARA command must follow
//! The adapter runs the configured command once per keyframe, with these
//! placeholders replaced in every argument:
//!
//! | placeholder | value |
//! |---|---|
//! | `{image}` | the keyframe's chosen (undistorted) image |
//! | `{images}` | all of the keyframe's images, comma-separated |
//! | `{out}` | an empty directory for this job's results |
//! | `{frame}` | the frame number |
//! | `{time}` | the frame time in seconds |
//!
//! It must exit with status 0 and leave in `{out}`:
//! - `mesh.ply` or `mesh.obj`: the body surface in the world frame (z up,
//!   floor z = 0, x the walking direction, metres);
//! - `keypoints.csv`: `frame,time_s,name,x,y,z` rows for that frame, names as
//!   in [`gaitrig_core::body::Keypoint::name`] (SMPL joints map: pelvis 0, l_hip 1,
//!   r_hip 2, l_knee 4, r_knee 5, l_ankle 7, r_ankle 8; heel and toe from the
//!   mesh's sole).
//!
//! A failed job (non-zero exit, missing or empty files, or still running after
//! the `timeout_s` of the configuration) is retried once; a
//! second failure is reported as an [`AraFailure`] and the other jobs go on.
//!
//! Configuration (TOML, e.g. in the stage's config file):
//! ```toml
//! [ara]
//! kind = "command"      # or "synthetic": the built-in digital actor
//! command = ["python3", "-m", "apps.infer", "-in_dir", "{image}", "-out_dir", "{out}"]
//! timeout_s = 600        # a job still running then is killed, and retried once
//! ```
//!
//! ```
//! use gaitrig_gait::ara::{expand, AraJob};
//! let job = AraJob { frame: 7, t: 0.25, images: vec!["a.png".into(), "b.png".into()], out: "o".into() };
//! assert_eq!(expand(&["--in".into(), "{images}".into(), "{out}/{frame}".into()], &job),
//!            vec!["--in", "a.png,b.png", "o/7"]);
//! ```

use std::path::{Path, PathBuf};

use serde::Deserialize;

use gaitrig_core::body::Keypoint;
use gaitrig_sim::actor::Actor;

/// Errors of the ARA adapters.
#[derive(Debug, thiserror::Error)]
pub enum AraError {
    /// The configuration is wrong.
    #[error("ARA config: {message}")]
    Config {
        /// What is wrong.
        message: String,
    },
    /// The command could not be started.
    #[error("frame {frame}: cannot start ARA command {program:?}: {source}")]
    Spawn {
        /// Frame number.
        frame: u64,
        /// The program.
        program: String,
        /// Why.
        source: std::io::Error,
    },
    /// The command ran past its time limit and was killed.
    #[error("frame {frame}: ARA command still running after {seconds} s, killed")]
    TimedOut {
        /// Frame number.
        frame: u64,
        /// The limit, s.
        seconds: f64,
    },
    /// The command failed.
    #[error("frame {frame}: ARA command exited with {status}; stderr: {stderr}")]
    Failed {
        /// Frame number.
        frame: u64,
        /// Exit status.
        status: String,
        /// The end of its standard error.
        stderr: String,
    },
    /// The command did not leave the files of the recipe.
    #[error("frame {frame}: ARA left no {what}: {path}")]
    MissingOutput {
        /// Frame number.
        frame: u64,
        /// Which file.
        what: &'static str,
        /// The job directory.
        path: PathBuf,
    },
    /// Writing or reading job files failed.
    #[error("frame {frame}: {source}: {path}")]
    Io {
        /// Frame number.
        frame: u64,
        /// The error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
}

/// One keyframe to reconstruct.
#[derive(Debug, Clone, PartialEq, serde::Serialize, Deserialize)]
pub struct AraJob {
    /// Frame number.
    pub frame: u64,
    /// Frame time (s).
    pub t: f64,
    /// Its images, the chosen camera's first.
    pub images: Vec<PathBuf>,
    /// The (empty) directory for the results.
    pub out: PathBuf,
}

/// What a successful job returned.
#[derive(Debug, Clone, PartialEq, serde::Serialize, Deserialize)]
pub struct AraOutput {
    /// Frame number.
    pub frame: u64,
    /// The mesh file.
    pub mesh: PathBuf,
    /// The keypoint CSV.
    pub keypoints: PathBuf,
}

/// A job that failed twice.
#[derive(Debug)]
pub struct AraFailure {
    /// The job.
    pub job: AraJob,
    /// The last error.
    pub error: AraError,
}

/// Something that turns a job's images into a mesh and keypoints.
pub trait AraAdapter: Sync {
    /// A short name for logs.
    fn name(&self) -> &str;
    /// Runs one job; on success the recipe's files are in `job.out`.
    fn run(&self, job: &AraJob) -> Result<(), AraError>;
}

/// Replaces the placeholders of the recipe in each argument.
pub fn expand(args: &[String], job: &AraJob) -> Vec<String> {
    let images: Vec<String> = job.images.iter().map(|p| p.display().to_string()).collect();
    args.iter()
        .map(|a| {
            a.replace("{images}", &images.join(","))
                .replace("{image}", images.first().map_or("", String::as_str))
                .replace("{out}", &job.out.display().to_string())
                .replace("{frame}", &job.frame.to_string())
                .replace("{time}", &format!("{:.6}", job.t))
        })
        .collect()
}

/// An external command (e.g. ECON) run per job.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandAdapter {
    /// Program and arguments, with placeholders.
    pub command: Vec<String>,
    /// A job still running after this long is killed and counts as failed
    /// (`None`: no limit).
    pub timeout: Option<std::time::Duration>,
}

impl AraAdapter for CommandAdapter {
    fn name(&self) -> &str {
        self.command.first().map_or("command", String::as_str)
    }
    fn run(&self, job: &AraJob) -> Result<(), AraError> {
        use wait_timeout::ChildExt;
        let argv = expand(&self.command, job);
        let (prog, args) = argv.split_first().ok_or_else(|| AraError::Config { message: "empty command".into() })?;
        // Its output goes to files in the job's directory (no pipe to fill up).
        let io = |source, path: &Path| AraError::Io { frame: job.frame, source, path: path.into() };
        let (out_log, err_log) = (job.out.join("ara-stdout.log"), job.out.join("ara-stderr.log"));
        let stdout = std::fs::File::create(&out_log).map_err(|e| io(e, &out_log))?;
        let stderr = std::fs::File::create(&err_log).map_err(|e| io(e, &err_log))?;
        let mut child = std::process::Command::new(prog)
            .args(args)
            .stdin(std::process::Stdio::null())
            .stdout(stdout)
            .stderr(stderr)
            .spawn()
            .map_err(|source| AraError::Spawn { frame: job.frame, program: prog.clone(), source })?;
        let status = match self.timeout {
            Some(limit) => match child.wait_timeout(limit).map_err(|e| io(e, Path::new(prog)))? {
                Some(status) => status,
                None => {
                    let _ = child.kill();
                    let _ = child.wait();
                    return Err(AraError::TimedOut { frame: job.frame, seconds: limit.as_secs_f64() });
                }
            },
            None => child.wait().map_err(|e| io(e, Path::new(prog)))?,
        };
        if !status.success() {
            let err = std::fs::read_to_string(&err_log).unwrap_or_default();
            let tail: String = err.chars().rev().take(400).collect::<Vec<_>>().into_iter().rev().collect();
            return Err(AraError::Failed {
                frame: job.frame,
                status: status.to_string(),
                stderr: tail.trim().to_string(),
            });
        }
        Ok(())
    }
}

/// The built-in adapter: the digital actor's mesh and keypoints at the job's
/// time (no images needed); the embedded default of the synthetic rig.
#[derive(Debug)]
pub struct SyntheticAdapter {
    /// The actor.
    pub actor: Actor,
}

impl AraAdapter for SyntheticAdapter {
    fn name(&self) -> &str {
        "synthetic"
    }
    fn run(&self, job: &AraJob) -> Result<(), AraError> {
        let io = |source, path: &Path| AraError::Io { frame: job.frame, source, path: path.into() };
        let mesh = self.actor.mesh_at(job.t).mesh;
        let mp = job.out.join("mesh.obj");
        gaitrig_mesh::io::write_obj(&mp, &mesh).map_err(|e| io(std::io::Error::other(e.to_string()), &mp))?;
        let kp = self.actor.keypoints_at(job.t);
        let mut s = String::from("frame,time_s,name,x,y,z\n");
        for k in Keypoint::ALL {
            let p = kp[k.index()];
            s.push_str(&format!("{},{:.9},{},{:.9},{:.9},{:.9}\n", job.frame, job.t, k.name(), p.x, p.y, p.z));
        }
        let kpath = job.out.join("keypoints.csv");
        std::fs::write(&kpath, s).map_err(|e| io(e, &kpath))
    }
}

/// The `[ara]` table of a configuration.
#[derive(Debug, Clone, PartialEq, serde::Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AraConfig {
    /// `command` or `synthetic`.
    pub kind: String,
    /// For `command`: program and arguments with placeholders.
    #[serde(default)]
    pub command: Vec<String>,
    /// For `command`: seconds after which a job is killed and counts as
    /// failed (then retried once). Default 600; 0 means no limit.
    #[serde(default)]
    pub timeout_s: Option<f64>,
}

impl AraConfig {
    /// The adapter this configuration describes (`actor` serves `synthetic`).
    pub fn adapter(&self, actor: impl FnOnce() -> Result<Actor, AraError>) -> Result<Box<dyn AraAdapter>, AraError> {
        match self.kind.as_str() {
            "synthetic" => Ok(Box::new(SyntheticAdapter { actor: actor()? })),
            _ => {
                let secs = self.timeout_s.unwrap_or(600.0);
                if !(secs.is_finite() && secs >= 0.0) {
                    return Err(AraError::Config { message: format!("ara.timeout_s must be >= 0, got {secs}") });
                }
                let timeout = (secs > 0.0).then(|| std::time::Duration::from_secs_f64(secs));
                Ok(Box::new(CommandAdapter { command: self.command.clone(), timeout }))
            }
        }
    }
}

impl AraConfig {
    /// Parses the `[ara]` table out of a TOML document.
    pub fn from_toml(text: &str) -> Result<AraConfig, AraError> {
        #[derive(Deserialize)]
        struct Doc {
            ara: AraConfig,
        }
        let d: Doc = toml::from_str(text).map_err(|e| AraError::Config { message: e.to_string() })?;
        match d.ara.kind.as_str() {
            "synthetic" => Ok(d.ara),
            "command" if !d.ara.command.is_empty() => Ok(d.ara),
            "command" => Err(AraError::Config { message: "ara.command is empty".into() }),
            k => Err(AraError::Config { message: format!("ara.kind {k:?} is neither \"command\" nor \"synthetic\"") }),
        }
    }
}

/// Checks that a job left the recipe's files; returns them.
pub fn collect(job: &AraJob) -> Result<AraOutput, AraError> {
    let nonempty = |p: &Path| std::fs::metadata(p).is_ok_and(|m| m.len() > 0);
    let mesh = ["mesh.ply", "mesh.obj"].iter().map(|n| job.out.join(n)).find(|p| nonempty(p));
    let mesh = mesh.ok_or_else(|| AraError::MissingOutput {
        frame: job.frame,
        what: "mesh.ply or mesh.obj",
        path: job.out.clone(),
    })?;
    let keypoints = job.out.join("keypoints.csv");
    if !nonempty(&keypoints) {
        return Err(AraError::MissingOutput { frame: job.frame, what: "keypoints.csv", path: job.out.clone() });
    }
    Ok(AraOutput { frame: job.frame, mesh, keypoints })
}

/// Runs one job, retrying it once when it fails: what every executor (this
/// machine's threads, a Slurm array task) does with a job.
pub fn run_job(adapter: &dyn AraAdapter, job: &AraJob) -> Result<AraOutput, AraError> {
    let attempt = || -> Result<AraOutput, AraError> {
        std::fs::create_dir_all(&job.out).map_err(|source| AraError::Io {
            frame: job.frame,
            source,
            path: job.out.clone(),
        })?;
        adapter.run(job)?;
        collect(job)
    };
    attempt().or_else(|first| {
        tracing::debug!(frame = job.frame, "ARA job failed once, retrying: {first}");
        attempt()
    })
}

/// Runs every job (in parallel) with [`run_job`]; `progress` is called after
/// each job. Returns the outputs in job order and the failures.
pub fn run_jobs<F: Fn() + Sync>(
    adapter: &dyn AraAdapter,
    jobs: &[AraJob],
    progress: F,
) -> (Vec<AraOutput>, Vec<AraFailure>) {
    use rayon::prelude::*;
    let results: Vec<Result<AraOutput, AraFailure>> = jobs
        .par_iter()
        .map(|job| {
            let r = run_job(adapter, job);
            progress();
            r.map_err(|error| AraFailure { job: job.clone(), error })
        })
        .collect();
    let mut ok = Vec::new();
    let mut failed = Vec::new();
    for r in results {
        match r {
            Ok(o) => ok.push(o),
            Err(f) => failed.push(f),
        }
    }
    (ok, failed)
}

/// Gathers the outputs into one mesh directory (`frame_<n>.<ext>`, moved there) and
/// one keypoint CSV, the inputs of `gaitstage gait`.
pub fn stage(outputs: &[AraOutput], dir: &Path) -> Result<(PathBuf, PathBuf), AraError> {
    let meshes = dir.join("meshes");
    std::fs::create_dir_all(&meshes).map_err(|source| AraError::Io { frame: 0, source, path: meshes.clone() })?;
    let mut csv = String::from("frame,time_s,name,x,y,z\n");
    for o in outputs {
        let ext = o.mesh.extension().and_then(|e| e.to_str()).unwrap_or("ply");
        let dst = meshes.join(format!("frame_{:06}.{ext}", o.frame));
        // Moved, not copied (meshes are large); a copy across filesystems.
        std::fs::rename(&o.mesh, &dst)
            .or_else(|_| std::fs::copy(&o.mesh, &dst).map(|_| ()))
            .map_err(|source| AraError::Io { frame: o.frame, source, path: o.mesh.clone() })?;
        // Read by the project's keypoint CSV reader: any column order, `#`
        // lines and other columns are fine; rows are written back as ours.
        let file = std::fs::File::open(&o.keypoints).map_err(|source| AraError::Io {
            frame: o.frame,
            source,
            path: o.keypoints.clone(),
        })?;
        let rows = gaitrig_core::csvfile::read_keypoint_rows(std::io::BufReader::new(file)).map_err(|e| {
            AraError::Io { frame: o.frame, source: std::io::Error::other(e), path: o.keypoints.clone() }
        })?;
        for r in &rows.rows {
            let t = r.t.map_or(String::new(), |t| format!("{t:.9}"));
            match r.xyz {
                Some([x, y, z]) => {
                    csv.push_str(&format!("{},{t},{},{x:.9},{y:.9},{z:.9}\n", r.frame, r.keypoint.name()))
                }
                None => csv.push_str(&format!("{},{t},{},NaN,NaN,NaN\n", r.frame, r.keypoint.name())),
            }
        }
    }
    let kp = dir.join("keypoints.csv");
    std::fs::write(&kp, csv).map_err(|source| AraError::Io { frame: 0, source, path: kp.clone() })?;
    Ok((meshes, kp))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn jobs(dir: &Path, n: u64) -> Vec<AraJob> {
        (0..n)
            .map(|k| AraJob { frame: k, t: k as f64 / 60.0, images: vec![], out: dir.join(format!("job{k}")) })
            .collect()
    }

    #[test]
    fn a_flaky_command_is_retried_and_a_broken_one_reported_while_the_rest_go_on() {
        let dir = tempfile::tempdir().unwrap();
        // Fails on the first try of every job (no marker yet), then writes the files;
        // frame 2 always fails.
        let script = r#"out="$1"; f="$2"
if [ "$f" = 2 ]; then echo "no person found" >&2; exit 3; fi
if [ ! -e "$out/tried" ]; then touch "$out/tried"; exit 1; fi
printf 'o\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n' > "$out/mesh.obj"
printf 'frame,time_s,name,x,y,z\n%s,0,pelvis,0,0,1\n' "$f" > "$out/keypoints.csv""#;
        let cmd = CommandAdapter {
            command: vec!["sh".into(), "-c".into(), script.into(), "ara".into(), "{out}".into(), "{frame}".into()],
            timeout: None,
        };
        let js = jobs(dir.path(), 4);
        let count = std::sync::atomic::AtomicUsize::new(0);
        let (ok, failed) = run_jobs(&cmd, &js, || {
            count.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        });
        assert_eq!(count.into_inner(), 4);
        assert_eq!(ok.iter().map(|o| o.frame).collect::<Vec<_>>(), vec![0, 1, 3]);
        assert_eq!(failed.len(), 1);
        let msg = failed[0].error.to_string();
        assert!(msg.contains("frame 2") && msg.contains("no person found"), "{msg}");
        let (meshes, kp) = stage(&ok, &dir.path().join("staged")).unwrap();
        assert!(meshes.join("frame_000003.obj").exists());
        assert_eq!(std::fs::read_to_string(kp).unwrap().lines().count(), 4);
    }

    #[test]
    fn a_command_that_writes_nothing_is_a_missing_output() {
        let dir = tempfile::tempdir().unwrap();
        let cmd = CommandAdapter { command: vec!["true".into()], timeout: None };
        let (ok, failed) = run_jobs(&cmd, &jobs(dir.path(), 1), || {});
        assert!(ok.is_empty());
        assert!(failed[0].error.to_string().contains("no mesh.ply or mesh.obj"), "{}", failed[0].error);
    }

    #[test]
    fn a_hung_command_is_killed_at_its_timeout_and_the_other_jobs_go_on() {
        let dir = tempfile::tempdir().unwrap();
        // Frame 1 hangs; the others write their files at once.
        let script = r#"out="$1"; f="$2"
if [ "$f" = 1 ]; then exec sleep 600; fi
printf 'o\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n' > "$out/mesh.obj"
printf 'frame,time_s,name,x,y,z\n%s,0,pelvis,0,0,1\n' "$f" > "$out/keypoints.csv""#;
        let cfg = AraConfig {
            kind: "command".into(),
            command: vec!["sh".into(), "-c".into(), script.into(), "ara".into(), "{out}".into(), "{frame}".into()],
            timeout_s: Some(0.3),
        };
        let adapter = cfg.adapter(|| Err(AraError::Config { message: "no actor".into() })).unwrap();
        let (ok, failed) = run_jobs(adapter.as_ref(), &jobs(dir.path(), 3), || {});
        assert_eq!(ok.iter().map(|o| o.frame).collect::<Vec<_>>(), vec![0, 2]);
        assert_eq!(failed.len(), 1);
        let msg = failed[0].error.to_string();
        assert!(msg.contains("frame 1") && msg.contains("still running after 0.3 s"), "{msg}");
    }

    #[test]
    fn a_negative_timeout_is_a_config_error() {
        let c = AraConfig { kind: "command".into(), command: vec!["x".into()], timeout_s: Some(-1.0) };
        let e = c.adapter(|| Err(AraError::Config { message: "no actor".into() })).err().unwrap();
        assert!(e.to_string().contains("ara.timeout_s"), "{e}");
    }

    #[test]
    fn config_parses_and_rejects() {
        let c = AraConfig::from_toml("[ara]\nkind = \"command\"\ncommand = [\"econ\", \"{image}\"]\n").unwrap();
        assert_eq!(c.command, vec!["econ", "{image}"]);
        assert!(AraConfig::from_toml("[ara]\nkind = \"synthetic\"\n").is_ok());
        assert!(AraConfig::from_toml("[ara]\nkind = \"command\"\n").is_err());
        assert!(AraConfig::from_toml("[ara]\nkind = \"gpu\"\n").unwrap_err().to_string().contains("gpu"));
    }

    #[test]
    fn synthetic_adapter_follows_the_recipe() {
        let dir = tempfile::tempdir().unwrap();
        let a = SyntheticAdapter { actor: Actor::new(gaitrig_sim::actor::ActorParams::default()).unwrap() };
        let (ok, failed) = run_jobs(&a, &jobs(dir.path(), 2), || {});
        assert!(failed.is_empty());
        let m = gaitrig_mesh::io::read_mesh(&ok[1].mesh).unwrap();
        assert!(m.vertices.len() > 1000);
        let l = crate::input::read_keypoints_csv(
            &ok[1].keypoints,
            &crate::input::Convention { fps: Some(60.0), ..Default::default() },
        )
        .unwrap();
        assert_eq!(l.trial.frames.len(), 1);
        assert!(l.trial.frames[0].keypoints.iter().all(Option::is_some));
    }
}
