//! `gaitstage gait`: thin wiring around [`gaitrig::gait`].

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use gaitrig::gait::input::{self, Axis, Convention, Units};
use gaitrig::gait::normative::NormativeSource;
use gaitrig::gait::report::{self, Options, Sources};

/// Arguments of `gaitstage gait`.
#[derive(Debug, Args)]
pub struct GaitArgs {
    /// Directory of meshes, one PLY or OBJ per frame (frame number = last digits of the name).
    #[arg(long)]
    pub(crate) meshes: Option<PathBuf>,
    /// Keypoints: CSV `frame,time_s,name,x,y,z`, or a C3D with named markers (by extension).
    #[arg(long)]
    pub(crate) keypoints: PathBuf,
    /// Output directory.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Treadmill belt speed (m/s); without it a treadmill's is estimated from the stance feet.
    #[arg(long)]
    pub(crate) belt_speed: Option<f64>,
    /// The input's up axis (x, y, z, -x, ...).
    #[arg(long, default_value = "z")]
    pub(crate) up: Axis,
    /// The input's walking direction; default: the pelvis's travel overground, else x.
    #[arg(long)]
    pub(crate) forward: Option<Axis>,
    /// Units of the input (m or mm); default m for CSV, POINT:UNITS for C3D.
    #[arg(long)]
    pub(crate) units: Option<Units>,
    /// Frame rate (Hz); default from time_s (CSV) or POINT:RATE (C3D).
    #[arg(long)]
    pub(crate) fps: Option<f64>,
    /// Normative band: free, slow, fast (Schwartz 2008) or a CSV file.
    #[arg(long, default_value = "free")]
    pub(crate) normative: NormativeSource,
    /// Anterior pelvic tilt (deg) for hip flexion; keypoints do not show it.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) pelvic_tilt: f64,
    /// Surface within this height of the floor is contact (m).
    #[arg(long, default_value_t = 0.005)]
    pub(crate) contact_height: f64,
}

/// Runs the analysis and writes the report.
pub fn run(a: GaitArgs) -> anyhow::Result<()> {
    let conv = Convention { up: a.up, forward: a.forward, units: a.units, fps: a.fps };
    let is_c3d = a.keypoints.extension().is_some_and(|e| e.eq_ignore_ascii_case("c3d"));
    let loaded =
        if is_c3d { input::read_c3d(&a.keypoints, &conv)? } else { input::read_keypoints_csv(&a.keypoints, &conv)? };
    let normative = a.normative.load()?;
    let mut opts =
        Options { belt_speed: a.belt_speed, normative, pelvic_tilt_deg: a.pelvic_tilt, ..Options::default() };
    opts.footprint.contact_height_m = a.contact_height;
    let mut problems = loaded.problems;
    let footprints = match &a.meshes {
        Some(dir) => {
            let (fp, p) = gait_meshes::footprints(dir, &loaded.trial, &opts, &loaded.to_world)?;
            problems.extend(p);
            Some(fp)
        }
        None => None,
    };
    let analysis = report::analyse(loaded.trial, footprints, &opts, problems);
    // The problems are part of the command's output (and of gait.json).
    for p in &analysis.problems {
        eprintln!("warning: {p}");
    }
    let written =
        report::write_all(&analysis, Sources { keypoints: &a.keypoints, meshes: a.meshes.as_deref() }, &a.out)
            .with_context(|| format!("writing the report into {}", a.out.display()))?;
    let pr = &analysis.params;
    println!(
        "events: {} ({:?}); cycles: {}; cadence: {}; step length: {}; belt speed {:.3} m/s ({:?})",
        analysis.events.events.len(),
        analysis.events.method,
        analysis.cycles.len(),
        pr.cadence_steps_per_min.map_or("-".into(), |c| format!("{c:.1} steps/min")),
        pr.step_length_m.both.map_or("-".into(), |s| format!("{:.3} m", s.mean)),
        pr.belt_speed_m_s,
        pr.belt_speed_source
    );
    println!("problems: {}; wrote {} files into {}", analysis.problems.len(), written.len(), a.out.display());
    Ok(())
}

mod gait_meshes {
    use std::path::Path;

    use gaitrig::gait::input::WorldTransform;
    use gaitrig::gait::meshes::{self, MeshDir};
    use gaitrig::gait::report::{self, FootprintCurves, Options};
    use gaitrig::gait::{GaitError, Trial};
    use indicatif::{ProgressBar, ProgressStyle};

    /// Footprints from a mesh directory, with a progress bar.
    pub fn footprints(
        dir: &Path,
        trial: &Trial,
        opts: &Options,
        to_world: &WorldTransform,
    ) -> Result<(FootprintCurves, Vec<GaitError>), GaitError> {
        let (md, mut problems) = MeshDir::open(dir)?;
        let (files, p) = md.match_trial(trial);
        problems.extend(p);
        let bar = ProgressBar::new(trial.frames.len() as u64);
        if let Ok(style) = ProgressStyle::with_template("footprints {bar:40} {pos}/{len} meshes {elapsed}") {
            bar.set_style(style);
        }
        let (fp, p) = report::footprint_curves(trial, &opts.footprint, |i| {
            bar.inc(1);
            match &files[i] {
                Some(path) => meshes::load_mesh(path, trial.frames[i].frame, to_world).map(|m| Some((m, path.clone()))),
                None => Ok(None),
            }
        });
        bar.finish_and_clear();
        problems.extend(p);
        Ok((fp, problems))
    }
}
