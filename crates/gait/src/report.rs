//! The whole analysis of a trial and its result files.
//!
//! [`analyse`] runs the pipeline on a [`Trial`] and, when meshes exist, on the
//! footprint curves ([`FootprintCurves`], from [`footprint_curves`]). [`write_all`]
//! writes into an output directory:
//!
//! | file | content |
//! |---|---|
//! | `gait.json` | format `gaitrig.gait` version [`GAIT_JSON_VERSION`]: input, events (time and frame), phases, parameters, cycles, normative comparison, problems |
//! | `footprint.csv` | `frame,time_s,left_area_cm2,left_pct,right_area_cm2,right_pct` (empty = unknown) |
//! | `angles.csv` | `frame,time_s,l_hip_flexion_deg,l_knee_flexion_deg,l_ankle_dorsiflexion_deg,r_...` |
//! | `cycles.csv` | `side,cycle,start_s,end_s,cycle_pct,hip_flexion_deg,knee_flexion_deg,ankle_dorsiflexion_deg`; `cycle` is the cycle number, or `mean` / `sd` |
//! | `footprint.svg/png`, `angles.svg/png` | the plots of [`crate::plots`] |
//! | `gait.c3d` | see [`crate::c3d`] |
//! | `angles.mot` | OpenSim motion (degrees; `hip_flexion_l`, `knee_angle_l`, `ankle_angle_l`, ... with clinical signs as in the Rajagopal 2016 model; only frames where all six angles are known) |
//!
//! ```
//! use gaitrig_gait::report::GAIT_JSON_VERSION;
//! assert_eq!(GAIT_JSON_VERSION, 1);
//! ```

use std::io::Write;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;

use crate::angles::{self, Sagittal, SagittalAngles};
use crate::c3d::{C3dEvent, C3dWriter};
use crate::cycles::{self, Cycle, NormComparison, SideStats};
use crate::events::{self, EventConfig, Events, PhaseSpan};
use crate::footprint::{self, FootprintConfig};
use crate::normative::Normative;
use crate::params::{self, Params};
use crate::plots;
use crate::{GaitError, Trial};
use gaitrig_core::body::{GaitEvent, Keypoint, Side};
use gaitrig_mesh::Mesh;

/// Version of `gait.json`.
pub const GAIT_JSON_VERSION: u32 = 1;

/// Options of the analysis.
#[derive(Debug, Clone)]
pub struct Options {
    /// Treadmill belt speed (m/s), if known.
    pub belt_speed: Option<f64>,
    /// Footprint parameters.
    pub footprint: FootprintConfig,
    /// Event detector thresholds.
    pub events: EventConfig,
    /// Normative band.
    pub normative: Normative,
    /// Anterior pelvic tilt to add to the keypoint pelvis frame (degrees).
    pub pelvic_tilt_deg: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            belt_speed: None,
            footprint: FootprintConfig::default(),
            events: EventConfig::default(),
            normative: Normative::builtin_default(),
            pelvic_tilt_deg: 0.0,
        }
    }
}

/// Footprint area curves of a trial (m², per trial frame; `None` = unknown).
#[derive(Debug, Clone, PartialEq)]
pub struct FootprintCurves {
    /// Left and right footprints per frame.
    pub contact: [Vec<Option<footprint::FootContact>>; 2],
    /// Left and right areas per frame.
    pub area_m2: [Vec<Option<f64>>; 2],
    /// Full contact per foot (m²).
    pub full_m2: [f64; 2],
}

impl FootprintCurves {
    /// % of full contact per frame.
    pub fn pct(&self) -> [Vec<Option<f64>>; 2] {
        [0, 1].map(|s| {
            self.area_m2[s]
                .iter()
                .map(|a| a.map(|a| if self.full_m2[s] > 0.0 { 100.0 * a / self.full_m2[s] } else { 0.0 }))
                .collect()
        })
    }
}

/// Footprint curves from a mesh per trial frame. `mesh_of(i)` gives trial
/// frame `i`'s mesh (and its file, for messages), `Ok(None)` when that frame
/// has no mesh; errors become problems and leave the frame unknown.
pub fn footprint_curves<F>(trial: &Trial, cfg: &FootprintConfig, mesh_of: F) -> (FootprintCurves, Vec<GaitError>)
where
    F: Fn(usize) -> Result<Option<(Mesh, PathBuf)>, GaitError> + Sync,
{
    let per_frame: Vec<([Option<footprint::FootContact>; 2], Vec<GaitError>)> = (0..trial.frames.len())
        .into_par_iter()
        .map(|i| {
            let fr = &trial.frames[i];
            match mesh_of(i) {
                Ok(Some((mesh, path))) => {
                    let a = footprint::foot_contacts(&mesh, &fr.keypoints, cfg);
                    let mut probs = Vec::new();
                    for (s, side) in [Side::Left, Side::Right].into_iter().enumerate() {
                        let has_kp = fr.kp(gaitrig_core::body::heel(side)).is_some()
                            && fr.kp(gaitrig_core::body::toe(side)).is_some();
                        if a[s].is_none() && has_kp {
                            probs.push(GaitError::NoFoot { frame: fr.frame, side: side.name(), path: path.clone() });
                        }
                    }
                    (a, probs)
                }
                Ok(None) => ([None, None], Vec::new()),
                Err(e) => ([None, None], vec![e]),
            }
        })
        .collect();
    let mut contact: [Vec<Option<footprint::FootContact>>; 2] = [Vec::new(), Vec::new()];
    let mut problems = Vec::new();
    for (a, p) in per_frame {
        contact[0].push(a[0]);
        contact[1].push(a[1]);
        problems.extend(p);
    }
    let area_m2 = [0, 1].map(|s| contact[s].iter().map(|c| c.map(|c| c.area_m2)).collect::<Vec<_>>());
    let full_m2 = [footprint::full_contact(&area_m2[0]), footprint::full_contact(&area_m2[1])];
    (FootprintCurves { contact, area_m2, full_m2 }, problems)
}

/// Everything the analysis found.
#[derive(Debug, Clone)]
pub struct Analysis {
    /// The trial.
    pub trial: Trial,
    /// Footprints, when meshes were given.
    pub footprints: Option<FootprintCurves>,
    /// Events.
    pub events: Events,
    /// Phases.
    pub phases: Vec<PhaseSpan>,
    /// Per-frame angles, `[left, right]`.
    pub angles: [Vec<Option<SagittalAngles>>; 2],
    /// Normalised cycles.
    pub cycles: Vec<Cycle>,
    /// Mean and SD per side.
    pub stats: Vec<SideStats>,
    /// Against the normative band.
    pub comparison: Vec<NormComparison>,
    /// Spatio-temporal parameters.
    pub params: Params,
    /// Normative band used.
    pub normative: Normative,
    /// Problems met (input and analysis), as messages.
    pub problems: Vec<String>,
    /// Contact height used (m).
    pub contact_height_m: f64,
}

/// Runs the analysis. Events come from the footprints when given and usable
/// (both feet have contact), else from the keypoints
/// ([`events::keypoint_events`]).
pub fn analyse(
    trial: Trial,
    footprints: Option<FootprintCurves>,
    opts: &Options,
    problems: Vec<GaitError>,
) -> Analysis {
    let s = Sagittal { pelvic_tilt_deg: opts.pelvic_tilt_deg, ..Sagittal::default() };
    let mut problems: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
    let usable = footprints.as_ref().filter(|f| f.full_m2.iter().all(|&a| a > 0.0));
    let events = match usable {
        Some(f) => events::footprint_events(&trial, &f.contact, f.full_m2, &s, &opts.events),
        None => {
            let ev = events::keypoint_events(&trial, &s, &opts.events);
            if footprints.is_some() {
                problems.push(format!(
                    "footprints show no contact for at least one foot: events from {} instead",
                    ev.method.describe()
                ));
            }
            ev
        }
    };
    let phases = events::phases(&events);
    let angles = angles::trial_angles(&trial, &s);
    let cycles = cycles::cut_cycles(&trial, &angles, &events);
    let stats = cycles::side_stats(&cycles);
    let comparison = cycles::compare(&stats, &opts.normative);
    let params = params::compute(&trial, &events, &s, opts.belt_speed);
    Analysis {
        trial,
        footprints,
        events,
        phases,
        angles,
        cycles,
        stats,
        comparison,
        params,
        normative: opts.normative.clone(),
        problems,
        contact_height_m: opts.footprint.contact_height_m,
    }
}

#[derive(Serialize)]
struct JsonReport<'a> {
    format: &'static str,
    version: u32,
    input: JsonInput<'a>,
    event_method: events::EventMethod,
    events: &'a [events::Event],
    phases: &'a [PhaseSpan],
    parameters: &'a Params,
    cycles: Vec<JsonCycle>,
    normative: JsonNorm<'a>,
    footprint: Option<JsonFootprint>,
    problems: &'a [String],
}

#[derive(Serialize)]
struct JsonInput<'a> {
    keypoints: &'a str,
    meshes: Option<&'a str>,
    frames: usize,
    fps: f64,
    duration_s: f64,
}

#[derive(Serialize)]
struct JsonCycle {
    side: Side,
    start_s: f64,
    end_s: f64,
}

#[derive(Serialize)]
struct JsonNorm<'a> {
    source: &'a str,
    comparison: &'a [NormComparison],
}

#[derive(Serialize)]
struct JsonFootprint {
    full_contact_cm2_left: f64,
    full_contact_cm2_right: f64,
    contact_height_m: f64,
}

/// Names of the inputs, for the report.
#[derive(Debug, Clone, Copy)]
pub struct Sources<'a> {
    /// Keypoint file.
    pub keypoints: &'a Path,
    /// Mesh directory.
    pub meshes: Option<&'a Path>,
}

fn io_err<'a>(action: &'static str, path: &'a Path) -> impl Fn(std::io::Error) -> GaitError + 'a {
    move |source| GaitError::Io { action, source, path: path.into() }
}

fn opt(v: Option<f64>) -> String {
    v.map(|v| format!("{v:.6}")).unwrap_or_default()
}

/// Writes every result file into `out`; returns the paths written.
pub fn write_all(a: &Analysis, src: Sources<'_>, out: &Path) -> Result<Vec<PathBuf>, GaitError> {
    std::fs::create_dir_all(out).map_err(io_err("create directory", out))?;
    let mut written = Vec::new();
    // gait.json
    let kp_name = src.keypoints.display().to_string();
    let mesh_name = src.meshes.map(|m| m.display().to_string());
    let rep = JsonReport {
        format: "gaitrig.gait",
        version: GAIT_JSON_VERSION,
        input: JsonInput {
            keypoints: &kp_name,
            meshes: mesh_name.as_deref(),
            frames: a.trial.frames.len(),
            fps: a.trial.fps,
            duration_s: a.trial.duration(),
        },
        event_method: a.events.method,
        events: &a.events.events,
        phases: &a.phases,
        parameters: &a.params,
        cycles: a.cycles.iter().map(|c| JsonCycle { side: c.side, start_s: c.start, end_s: c.end }).collect(),
        normative: JsonNorm { source: &a.normative.source, comparison: &a.comparison },
        footprint: a.footprints.as_ref().map(|f| JsonFootprint {
            full_contact_cm2_left: f.full_m2[0] * 1e4,
            full_contact_cm2_right: f.full_m2[1] * 1e4,
            contact_height_m: a.contact_height_m,
        }),
        problems: &a.problems,
    };
    let p = out.join("gait.json");
    let text = serde_json::to_string_pretty(&rep)
        .map_err(|e| GaitError::Unusable { message: e.to_string(), path: p.clone() })?;
    std::fs::write(&p, text).map_err(io_err("write", &p))?;
    written.push(p);

    // footprint.csv + plot
    if let Some(f) = &a.footprints {
        let p = out.join("footprint.csv");
        let mut s = String::from("frame,time_s,left_area_cm2,left_pct,right_area_cm2,right_pct\n");
        let pct = f.pct();
        for (i, fr) in a.trial.frames.iter().enumerate() {
            s.push_str(&format!(
                "{},{:.6},{},{},{},{}\n",
                fr.frame,
                fr.t,
                opt(f.area_m2[0][i].map(|v| v * 1e4)),
                opt(pct[0][i]),
                opt(f.area_m2[1][i].map(|v| v * 1e4)),
                opt(pct[1][i])
            ));
        }
        std::fs::write(&p, s).map_err(io_err("write", &p))?;
        written.push(p);
        let series = plots::FootprintSeries { t: a.trial.times(), pct };
        written.extend(plots::plot_footprints(&series, &a.events.events, &out.join("footprint"))?);
    }

    // angles.csv
    let p = out.join("angles.csv");
    let mut s = String::from("frame,time_s");
    for side in ["l", "r"] {
        for j in angles::JOINTS {
            s.push_str(&format!(",{side}_{j}_deg"));
        }
    }
    s.push('\n');
    for (i, fr) in a.trial.frames.iter().enumerate() {
        s.push_str(&format!("{},{:.6}", fr.frame, fr.t));
        for side in 0..2 {
            let v = a.angles[side][i].map(|x| x.to_array());
            for j in 0..3 {
                s.push(',');
                s.push_str(&opt(v.map(|v| v[j])));
            }
        }
        s.push('\n');
    }
    std::fs::write(&p, s).map_err(io_err("write", &p))?;
    written.push(p);

    // cycles.csv
    let p = out.join("cycles.csv");
    let mut s =
        String::from("side,cycle,start_s,end_s,cycle_pct,hip_flexion_deg,knee_flexion_deg,ankle_dorsiflexion_deg\n");
    for side in [Side::Left, Side::Right] {
        for (k, c) in a.cycles.iter().filter(|c| c.side == side).enumerate() {
            for i in 0..cycles::CYCLE_POINTS {
                s.push_str(&format!(
                    "{},{},{:.6},{:.6},{},{:.4},{:.4},{:.4}\n",
                    side.name(),
                    k,
                    c.start,
                    c.end,
                    i,
                    c.angles[0][i],
                    c.angles[1][i],
                    c.angles[2][i]
                ));
            }
        }
        for st in a.stats.iter().filter(|st| st.side == side) {
            for (label, v) in [("mean", &st.mean), ("sd", &st.sd)] {
                for (i, ((h, k), an)) in v[0].iter().zip(&v[1]).zip(&v[2]).enumerate() {
                    s.push_str(&format!("{},{},,,{},{:.4},{:.4},{:.4}\n", side.name(), label, i, h, k, an));
                }
            }
        }
    }
    std::fs::write(&p, s).map_err(io_err("write", &p))?;
    written.push(p);
    written.extend(plots::plot_angles(&a.stats, &a.normative, &out.join("angles"))?);

    let p = out.join("gait.c3d");
    write_c3d(a, &p)?;
    written.push(p);
    let p = out.join("angles.mot");
    write_mot(a, &p)?;
    written.push(p);
    Ok(written)
}

/// Writes the C3D (uniform frames from the first to the last frame number;
/// frames missing from the trial are invalid points).
pub fn write_c3d(a: &Analysis, path: &Path) -> Result<(), GaitError> {
    let (Some(first), Some(last)) = (a.trial.frames.first(), a.trial.frames.last()) else {
        return Err(GaitError::Unusable { message: "no frames to write".into(), path: path.into() });
    };
    let span = last.frame - first.frame + 1;
    if span > u64::from(u16::MAX) {
        return Err(GaitError::C3d {
            message: format!("frames {}..={} span more than a C3D file holds (65535)", first.frame, last.frame),
            path: path.into(),
        });
    }
    let n = span as usize;
    let mut idx = vec![None; n];
    for (i, f) in a.trial.frames.iter().enumerate() {
        idx[(f.frame - first.frame) as usize] = Some(i);
    }
    let mut w = C3dWriter::new(a.trial.fps, n);
    for k in Keypoint::ALL {
        let data = idx
            .iter()
            .map(|i| i.and_then(|i| a.trial.frames[i].kp(k)).map(|p| [p.x * 1e3, p.y * 1e3, p.z * 1e3]))
            .collect();
        w.add_point(k.name(), "keypoint (mm)", data);
    }
    for (si, pre) in ["L", "R"].into_iter().enumerate() {
        for (j, name) in ["HipAngles", "KneeAngles", "AnkleAngles"].into_iter().enumerate() {
            let data =
                idx.iter().map(|i| i.and_then(|i| a.angles[si][i]).map(|v| [v.to_array()[j], 0.0, 0.0])).collect();
            w.add_angle(&format!("{pre}{name}"), "sagittal (X) angle, deg, clinical sign", data);
        }
    }
    for e in &a.events.events {
        let label = match e.event {
            GaitEvent::IC => "Foot Strike",
            GaitEvent::TO => "Foot Off",
            _ => continue,
        };
        let context = match e.side {
            Side::Left => "Left",
            Side::Right => "Right",
        };
        w.add_event(C3dEvent { label: label.into(), context: context.into(), time_s: e.t - first.t });
    }
    w.write(path)
}

/// Writes the OpenSim `.mot`.
pub fn write_mot(a: &Analysis, path: &Path) -> Result<(), GaitError> {
    let rows: Vec<(f64, [f64; 6])> = a
        .trial
        .frames
        .iter()
        .enumerate()
        .filter_map(|(i, f)| {
            let l = a.angles[0][i]?.to_array();
            let r = a.angles[1][i]?.to_array();
            Some((f.t, [l[0], l[1], l[2], r[0], r[1], r[2]]))
        })
        .collect();
    let mut s = Vec::new();
    let e = io_err("write", path);
    (|| -> std::io::Result<()> {
        writeln!(s, "angles\nversion=1\nnRows={}\nnColumns=7\ninDegrees=yes\nendheader", rows.len())?;
        writeln!(s, "time\thip_flexion_l\tknee_angle_l\tankle_angle_l\thip_flexion_r\tknee_angle_r\tankle_angle_r")?;
        for (t, v) in &rows {
            write!(s, "{t:.6}")?;
            for x in v {
                write!(s, "\t{x:.6}")?;
            }
            writeln!(s)?;
        }
        Ok(())
    })()
    .map_err(&e)?;
    std::fs::write(path, s).map_err(e)
}
