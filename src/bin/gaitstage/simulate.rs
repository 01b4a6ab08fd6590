//! `gaitstage simulate --out DIR [--seed S] [--meshes]`: the SYNTHETIC score
//! matrix; `--ara blazepose` or `--ara-config FILE`: the same matrices from
//! a real single-view reconstructor on rendered views (the view sweep, as
//! resumable executor jobs).

use anyhow::Context;
use gaitrig::sim::simulate::{SimOptions, run as sim_run};
use gaitrig::sweep::sweep::{Manifest, Reconstructor, ViewSweep};
use std::path::PathBuf;

/// Which reconstructor scores the views.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Ara {
    /// The SYNTHETIC reconstruction model (an error model, for quick runs).
    Synthetic,
    /// BlazePose's 3D world landmarks on each rendered view.
    Blazepose,
}

/// Arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// The reconstructor (default synthetic; `--ara-config` implies an external command).
    #[arg(long, value_enum)]
    ara: Option<Ara>,
    /// An `[ara]` configuration (as `gaitstage run` takes): each view's image
    /// goes to that reconstructor, its mesh is scored by C2C.
    #[arg(long, conflicts_with = "ara")]
    ara_config: Option<PathBuf>,
    /// View sweep: grid camera indices (0..167, height-major); all when absent.
    #[arg(long, value_delimiter = ',')]
    cameras: Vec<usize>,
    /// View sweep: keyframes, 0-based (0..29); all when absent.
    #[arg(long, value_delimiter = ',')]
    keyframes: Vec<usize>,
    /// View sweep: BlazePose worker processes per process that runs views.
    #[arg(long, default_value_t = 2)]
    pose_workers: usize,
    /// Where the view sweep's jobs run.
    #[command(flatten)]
    executor: crate::executor::ExecutorArgs,
    /// Seed of the synthetic reconstruction model.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also write the synthetic reconstructed meshes (of --mesh-cameras).
    #[arg(long)]
    meshes: bool,
    /// Cameras whose reconstructed meshes --meshes writes.
    #[arg(long, value_delimiter = ',', default_value = "a000_h0.4,a090_h0.4,a180_h0.4,a270_h0.4")]
    mesh_cameras: Vec<String>,
}

fn view_sweep(a: &Args, reconstructor: Reconstructor, config: Option<(&str, &std::path::Path)>) -> anyhow::Result<()> {
    let full = Manifest::full(reconstructor.clone());
    let cameras = if a.cameras.is_empty() { full.cameras } else { a.cameras.clone() };
    let keyframes = if a.keyframes.is_empty() { full.keyframes } else { a.keyframes.clone() };
    let manifest = Manifest::new(reconstructor, cameras, keyframes);
    let executor = a.executor.resolve(config)?;
    let work = std::path::absolute(gaitrig::stage::sweep::work_dir(&executor, &a.out)?)?;
    let sweep = ViewSweep::create(&work, manifest)?;
    let exe = std::env::current_exe().context("cannot find gaitstage's own path for the array tasks")?;
    let task = gaitrig_exec::TaskCommand(vec![
        exe.display().to_string(),
        "task".into(),
        "--sweep".into(),
        sweep.dir().root().display().to_string(),
    ]);
    let cancel = crate::executor::cancel_on_signals()?;
    let progress = gaitrig_exec::Progress::bar("views");
    let report = gaitrig_exec::execute(&executor, &sweep, sweep.dir(), &task, &progress, &cancel)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let exec_path = a.out.join("executor.json");
    std::fs::write(&exec_path, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("cannot write {}", exec_path.display()))?;
    for f in &report.failed {
        eprintln!("view job {} did not finish: {}", f.job, f.message);
    }
    let summary = sweep.collect()?;
    summary.write(&a.out)?;
    let failed = summary.failed();
    println!(
        "view sweep ({}): {} cameras x {} keyframes, {} views run now, {} resumed, in {:.1} s; {} failed views (scored as the null reconstruction, listed in failed_views.csv); wrote {}",
        summary.provenance.get(1).map_or("", String::as_str),
        summary.subischial.cameras.len(),
        summary.subischial.frames(),
        report.done - report.resumed,
        report.resumed,
        report.seconds,
        failed.len(),
        a.out.display()
    );
    Ok(())
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if let Some(p) = &a.ara_config {
        let text = std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
        let ara = gaitrig::gait::ara::AraConfig::from_toml(&text, p)?;
        return view_sweep(&a, Reconstructor::Command { ara }, Some((&text, p)));
    }
    if a.ara == Some(Ara::Blazepose) {
        return view_sweep(&a, Reconstructor::Blazepose { workers: a.pose_workers }, None);
    }
    let opt = SimOptions {
        seed: a.seed,
        mesh_cameras: if a.meshes { a.mesh_cameras } else { Vec::new() },
        ..SimOptions::default()
    };
    let t0 = std::time::Instant::now();
    let m = sim_run(&a.out, &opt)?;
    println!(
        "SYNTHETIC simulation: {} cameras x {} keyframes scored in {:.1} s; wrote {}",
        m.cameras.len(),
        m.frames(),
        t0.elapsed().as_secs_f64(),
        a.out.display()
    );
    Ok(())
}
