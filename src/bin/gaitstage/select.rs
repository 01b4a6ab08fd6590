//! `gaitstage select --scores F --events F [--reverse-scores F] [--aii-step X] [--adi-max X] [--json] [--out DIR]`.

use anyhow::Context;
use gaitrig::selection::exact::Limits;
use gaitrig::selection::report::{layout_toml, run as select_run, write_curves, write_heatmap};
use gaitrig::selection::{ScoreMatrix, read_events_csv};
use std::path::PathBuf;

/// Arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scores CSV (camera,height_m,angle_deg,f1..fN).
    #[arg(long)]
    scores: PathBuf,
    /// Events CSV (event,foot,keyframe).
    #[arg(long)]
    events: PathBuf,
    /// Scores after mesh repair, for the reverse pass.
    #[arg(long)]
    reverse_scores: Option<PathBuf>,
    /// Forward pass stops at the first addition gaining less AII than this.
    #[arg(long, default_value_t = 0.05)]
    aii_step: f64,
    /// Reverse pass keeps the smallest set with ADI at most this.
    #[arg(long, default_value_t = 0.5)]
    adi_max: f64,
    /// Branch-and-bound node limit per k.
    #[arg(long, default_value_t = 20_000_000)]
    max_nodes: u64,
    /// Print the JSON report.
    #[arg(long)]
    json: bool,
    /// Write pictures, report and layout here.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// The scores file's provenance statements (its sidecar's, or an old file's `#` lines).
fn comments(path: &std::path::Path) -> Vec<String> {
    gaitrig::csvfile::read_provenance(path).ok().flatten().map(|p| p.lines()).unwrap_or_default()
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let m = ScoreMatrix::read_csv(&a.scores)?;
    let events = read_events_csv(&a.events, m.frames())?;
    let rev = a.reverse_scores.as_ref().map(|p| ScoreMatrix::read_csv(p)).transpose()?;
    let prov = comments(&a.scores);
    let label = if prov.iter().any(|c| c.contains("SYNTHETIC")) { "SYNTHETIC scores" } else { "measured scores" };
    let r =
        select_run(&m, &events, rev.as_ref(), a.aii_step, a.adi_max, &Limits { max_nodes: a.max_nodes }, prov.clone())?;
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        write_heatmap(dir, &m, &events, label)?;
        write_curves(dir, &r, label)?;
        let radius = 2.5;
        std::fs::write(dir.join("layout.toml"), layout_toml(&m, &r.reverse_stop.cameras, radius, &prov))
            .with_context(|| format!("writing {}", dir.join("layout.toml").display()))?;
        std::fs::write(dir.join("select.json"), serde_json::to_string_pretty(&r)?)
            .with_context(|| format!("writing {}", dir.join("select.json").display()))?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!("({label})");
        println!("minimum set ({}): {}", r.min_set.len(), r.min_set.join(" "));
        println!("maximum set ({}): {}", r.max_set.len(), r.max_set.join(" "));
        for s in &r.forward {
            println!(
                "forward {:2} cameras  +{:12} MSE {:10.1} mm^2  AII {:5.1} %",
                s.cameras.len(),
                s.added.clone().unwrap_or_default(),
                s.mse,
                100.0 * s.aii
            );
        }
        println!("forward stop: {} cameras", r.forward_stop.cameras.len());
        for s in &r.reverse {
            println!(
                "reverse {:2} cameras  -{:12} MSE {:10.1} mm^2  ADI {:5.1} %",
                s.cameras.len(),
                s.removed.clone().unwrap_or_default(),
                s.mse,
                100.0 * s.adi
            );
        }
        println!("reverse stop: {} cameras: {}", r.reverse_stop.cameras.len(), r.reverse_stop.cameras.join(" "));
        for o in &r.optimal {
            println!(
                "optimal k={:2} MSE {:10.1} mm^2 proven {} greedy gap {} ({} nodes, {:.2} s)",
                o.k,
                o.mse,
                o.proven,
                o.greedy_gap.map_or("-".to_string(), |g| format!("{:.2} %", 100.0 * g)),
                o.nodes,
                o.seconds
            );
        }
    }
    Ok(())
}
