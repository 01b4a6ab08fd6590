//! A stage output directory, read back: what `gaitstage run` (or `gaitstage
//! gait` beside a `staged/` directory) wrote, as the 3D exports need it.
//!
//! | file | what is taken |
//! |---|---|
//! | `staged/keypoints.csv` (else `report/gait.json`'s `input.keypoints`) | the 3D keypoints per frame, in the floor frame |
//! | `staged/meshes/` (else `input.meshes`) | the mesh per keyframe (PLY/OBJ), when the run has them |
//! | `report/gait.json` | the events, the event method, the spatio-temporal parameters, the contact height |
//! | `report/angles.csv` | the joint angles per frame |
//! | `report/footprint.csv` | the contact area per foot per frame, when the run has meshes |
//!
//! Keypoints are read in the floor frame of the calibration, z up and x as
//! given (no automatic walking direction), so that they, the meshes and the
//! cameras share one frame. A missing or malformed file is an error naming
//! it; a bad row of a CSV is an error naming the file and line.
//!
//! ```
//! use gaitrig_viz::stage::Parameter;
//! let p = serde_json::json!({ "cadence_steps_per_min": 110.2,
//!     "stride_time_s": { "left": { "mean": 1.09, "sd": 0.01, "n": 3 }, "right": null, "both": null, "symmetry_index_pct": null },
//!     "belt_speed_source": "given" });
//! let rows = Parameter::flatten(&p);
//! assert_eq!(rows[0].label, "cadence (steps/min)");
//! assert_eq!(rows[1].label, "stride time (s), left");
//! assert_eq!(rows[1].sd, Some(0.01));
//! assert_eq!(rows.len(), 2); // text values and missing sides are left out
//! ```

use std::path::{Path, PathBuf};

use gaitrig_core::body::{GaitEvent, Side};
use gaitrig_gait::Trial;
use gaitrig_gait::events::Event;
use gaitrig_gait::input::{self, Axis, Convention};
use gaitrig_gait::meshes::MeshDir;

use crate::VizError;

/// The gait.json format this reader knows.
pub const GAIT_JSON_FORMAT: &str = "gaitrig.gait";

/// One spatio-temporal parameter, one side (or both, or a scalar).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Parameter {
    /// The key in gait.json (`stride_time_s`).
    pub key: String,
    /// `left`, `right`, `both`, or `None` for a single value.
    pub side: Option<&'static str>,
    /// For people: `stride time (s), left`.
    pub label: String,
    /// The unit (`s`, `m`, `%`, `m/s`, `steps/min`; empty when none).
    pub unit: &'static str,
    /// The value (a mean for per-side parameters).
    pub value: f64,
    /// Its sample SD, for per-side parameters.
    pub sd: Option<f64>,
    /// Number of values behind the mean.
    pub n: Option<u64>,
}

fn unit_of(key: &str) -> (&str, &'static str) {
    for (suffix, unit) in
        [("_steps_per_min", "steps/min"), ("_m_s", "m/s"), ("_pct", "%"), ("_deg", "deg"), ("_s", "s"), ("_m", "m")]
    {
        if let Some(stem) = key.strip_suffix(suffix) {
            return (stem, unit);
        }
    }
    (key, "")
}

impl Parameter {
    /// The numeric parameters of gait.json's `parameters` object, in its
    /// order: scalars as they are, per-side statistics as one row per side
    /// present (`left`, `right`, `both`) with mean and SD, and a symmetry
    /// index as its own row.
    pub fn flatten(params: &serde_json::Value) -> Vec<Parameter> {
        let mut out = Vec::new();
        let Some(obj) = params.as_object() else { return out };
        for (key, v) in obj {
            let (stem, unit) = unit_of(key);
            let words = stem.replace('_', " ");
            let label = |side: Option<&str>| {
                let u = if unit.is_empty() { String::new() } else { format!(" ({unit})") };
                match side {
                    Some(s) => format!("{words}{u}, {s}"),
                    None => format!("{words}{u}"),
                }
            };
            if let Some(x) = v.as_f64() {
                out.push(Parameter {
                    key: key.clone(),
                    side: None,
                    label: label(None),
                    unit,
                    value: x,
                    sd: None,
                    n: None,
                });
                continue;
            }
            let Some(o) = v.as_object() else { continue };
            if let Some(mean) = o.get("mean").and_then(|m| m.as_f64()) {
                out.push(Parameter {
                    key: key.clone(),
                    side: None,
                    label: label(None),
                    unit,
                    value: mean,
                    sd: o.get("sd").and_then(|s| s.as_f64()),
                    n: o.get("n").and_then(|n| n.as_u64()),
                });
                continue;
            }
            for side in ["left", "right", "both"] {
                if let Some(mean) = o.get(side).and_then(|s| s.get("mean")).and_then(|m| m.as_f64()) {
                    let s = &o[side];
                    out.push(Parameter {
                        key: key.clone(),
                        side: Some(side),
                        label: label(Some(side)),
                        unit,
                        value: mean,
                        sd: s.get("sd").and_then(|x| x.as_f64()),
                        n: s.get("n").and_then(|x| x.as_u64()),
                    });
                }
            }
            if let Some(si) = o.get("symmetry_index_pct").and_then(|x| x.as_f64()) {
                out.push(Parameter {
                    key: key.clone(),
                    side: None,
                    label: format!("{words} symmetry index (%)"),
                    unit: "%",
                    value: si,
                    sd: None,
                    n: None,
                });
            }
        }
        out
    }
}

/// Per-frame series of a report CSV (`frame,time_s,<columns>...`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Series {
    /// Frame numbers.
    pub frames: Vec<u64>,
    /// Times, s.
    pub t_s: Vec<f64>,
    /// Column name and its values (`None` where empty).
    pub columns: Vec<(String, Vec<Option<f64>>)>,
}

impl Series {
    /// Parses the CSV text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Series, VizError> {
        let bad = |line: u64, message: String| VizError::Csv { line, message, path: path.to_path_buf() };
        let mut rdr = csv::ReaderBuilder::new().trim(csv::Trim::All).from_reader(text.as_bytes());
        let headers = rdr.headers().map_err(|e| bad(1, e.to_string()))?.clone();
        if headers.get(0) != Some("frame") || headers.get(1) != Some("time_s") {
            return Err(bad(1, "the header must start with frame,time_s".into()));
        }
        let mut s = Series {
            columns: headers.iter().skip(2).map(|h| (h.to_string(), Vec::new())).collect(),
            ..Series::default()
        };
        for (i, rec) in rdr.records().enumerate() {
            let line = i as u64 + 2;
            let rec = rec.map_err(|e| bad(line, e.to_string()))?;
            let frame = rec.get(0).and_then(|v| v.parse().ok()).ok_or_else(|| bad(line, "bad frame".into()))?;
            let t: f64 = rec.get(1).and_then(|v| v.parse().ok()).ok_or_else(|| bad(line, "bad time_s".into()))?;
            s.frames.push(frame);
            s.t_s.push(t);
            for (j, (name, col)) in s.columns.iter_mut().enumerate() {
                let v = match rec.get(j + 2).unwrap_or("") {
                    "" => None,
                    x => Some(x.parse::<f64>().map_err(|_| bad(line, format!("{name}: {x:?} is not a number")))?),
                };
                col.push(v);
            }
        }
        Ok(s)
    }

    /// A column by name.
    pub fn column(&self, name: &str) -> Option<&[Option<f64>]> {
        self.columns.iter().find(|(n, _)| n == name).map(|(_, v)| v.as_slice())
    }
}

/// A stage output directory, read back.
#[derive(Debug, Clone)]
pub struct StageOutput {
    /// The directory.
    pub dir: PathBuf,
    /// The keypoint file read.
    pub keypoints_csv: PathBuf,
    /// The keypoints, floor frame, metres.
    pub trial: Trial,
    /// The mesh directory, when the run has meshes.
    pub meshes: Option<MeshDir>,
    /// The gait events.
    pub events: Vec<Event>,
    /// How they were found (`footprint`, `zeni2008`).
    pub event_method: String,
    /// gait.json's `parameters`, as written.
    pub parameters_json: serde_json::Value,
    /// The numeric parameters, flattened.
    pub parameters: Vec<Parameter>,
    /// Joint angles per frame (angles.csv).
    pub angles: Series,
    /// Contact area per foot per frame (footprint.csv), when the run has meshes.
    pub footprint: Option<Series>,
    /// Surface within this height of the floor was contact (m).
    pub contact_height_m: f64,
}

#[derive(serde::Deserialize)]
struct GaitJson {
    format: String,
    version: u32,
    input: GaitJsonInput,
    event_method: String,
    events: Vec<Event>,
    parameters: serde_json::Value,
    footprint: Option<GaitJsonFootprint>,
}

#[derive(serde::Deserialize)]
struct GaitJsonInput {
    keypoints: PathBuf,
    meshes: Option<PathBuf>,
}

#[derive(serde::Deserialize)]
struct GaitJsonFootprint {
    contact_height_m: f64,
}

fn read_text(path: &Path) -> Result<String, VizError> {
    std::fs::read_to_string(path).map_err(|source| VizError::Io { action: "read", source, path: path.to_path_buf() })
}

impl StageOutput {
    /// Reads a stage output directory (see the module docs).
    pub fn read(dir: &Path) -> Result<StageOutput, VizError> {
        let report = dir.join("report");
        let gj = report.join("gait.json");
        let g: GaitJson =
            serde_json::from_str(&read_text(&gj)?).map_err(|source| VizError::Json { source, path: gj.clone() })?;
        if g.format != GAIT_JSON_FORMAT || g.version != gaitrig_gait::report::GAIT_JSON_VERSION {
            return Err(VizError::Format {
                detail: format!(
                    "format {:?} version {}, this build reads {GAIT_JSON_FORMAT:?} version {}",
                    g.format,
                    g.version,
                    gaitrig_gait::report::GAIT_JSON_VERSION
                ),
                path: gj,
            });
        }
        let staged = dir.join("staged");
        let keypoints_csv = Some(staged.join("keypoints.csv")).filter(|p| p.is_file()).unwrap_or(g.input.keypoints);
        let conv = Convention { up: Axis::Z, forward: Some(Axis::X), units: None, fps: None };
        let loaded = input::read_keypoints_csv(&keypoints_csv, &conv).map_err(VizError::Gait)?;
        let mesh_dir = Some(staged.join("meshes")).filter(|p| p.is_dir()).or(g.input.meshes);
        let meshes = match mesh_dir {
            Some(d) if d.is_dir() => Some(MeshDir::open(&d).map_err(VizError::Gait)?.0),
            _ => None,
        };
        let ap = report.join("angles.csv");
        let angles = Series::parse(&read_text(&ap)?, &ap)?;
        let fp = report.join("footprint.csv");
        let footprint = if fp.is_file() { Some(Series::parse(&read_text(&fp)?, &fp)?) } else { None };
        Ok(StageOutput {
            dir: dir.to_path_buf(),
            keypoints_csv,
            trial: loaded.trial,
            meshes,
            events: g.events,
            event_method: g.event_method,
            parameters: Parameter::flatten(&g.parameters),
            parameters_json: g.parameters,
            angles,
            footprint,
            contact_height_m: g.footprint.map_or(0.005, |f| f.contact_height_m),
        })
    }

    /// The time of the first frame: glTF and the timeline count from it.
    pub fn t0(&self) -> f64 {
        self.trial.frames.first().map_or(0.0, |f| f.t)
    }

    /// The stance phases of a foot: from each IC to the next TO of that foot
    /// (from the trial's start when it starts in stance, to its end when it
    /// ends in stance), as `(start, end)` times.
    pub fn stances(&self, side: Side) -> Vec<(f64, f64)> {
        let (Some(first), Some(last)) = (self.trial.frames.first(), self.trial.frames.last()) else {
            return Vec::new();
        };
        let mut ev: Vec<&Event> =
            self.events.iter().filter(|e| e.side == side && matches!(e.event, GaitEvent::IC | GaitEvent::TO)).collect();
        ev.sort_by(|a, b| a.t.total_cmp(&b.t));
        let mut out = Vec::new();
        let mut open: Option<f64> = match ev.first() {
            Some(e) if e.event == GaitEvent::TO => Some(first.t),
            _ => None,
        };
        for e in ev {
            match (e.event, open) {
                (GaitEvent::IC, None) => open = Some(e.t),
                (GaitEvent::TO, Some(s)) => {
                    if e.t > s {
                        out.push((s, e.t));
                    }
                    open = None;
                }
                _ => {}
            }
        }
        if let Some(s) = open
            && last.t > s
        {
            out.push((s, last.t));
        }
        out
    }
}

/// The timeline marker name of an event: `IC_L`, `TO_R`, ...
pub fn marker_name(e: &Event) -> String {
    let foot = match e.side {
        Side::Left => "L",
        Side::Right => "R",
    };
    format!("{}_{foot}", e.event.name())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_number_names_the_file_line_and_column() {
        let e = Series::parse("frame,time_s,a\n0,0.0,1\n1,0.1,x\n", "angles.csv".as_ref()).unwrap_err();
        assert_eq!(e.to_string(), "line 3: a: \"x\" is not a number: angles.csv");
        let s = Series::parse("frame,time_s,a,b\n0,0.0,1,\n", "a.csv".as_ref()).unwrap();
        assert_eq!(s.column("b").unwrap(), &[None]);
        assert_eq!(s.column("a").unwrap(), &[Some(1.0)]);
    }

    #[test]
    fn parameter_units_and_symmetry() {
        let p = serde_json::json!({
            "speed_m_s": 1.1,
            "step_length_m": {"left": {"mean": 0.6, "sd": 0.0, "n": 2}, "right": {"mean": 0.62, "sd": 0.01, "n": 2},
                              "both": {"mean": 0.61, "sd": 0.01, "n": 4}, "symmetry_index_pct": -3.2},
            "step_width_m": {"mean": 0.1, "sd": 0.01, "n": 4},
        });
        let rows = Parameter::flatten(&p);
        let labels: Vec<&str> = rows.iter().map(|r| r.label.as_str()).collect();
        assert_eq!(
            labels,
            [
                "speed (m/s)",
                "step length (m), left",
                "step length (m), right",
                "step length (m), both",
                "step length symmetry index (%)",
                "step width (m)"
            ]
        );
        assert_eq!(rows[5].n, Some(4));
    }
}
