//! The project's CSV files and their provenance.
//!
//! Every CSV gaitrig writes is one header line followed by rows, so that
//! `pandas.read_csv`, R's `read.csv` and spreadsheets read it with their
//! defaults. What used to sit in `#` lines above the header (format version,
//! seed, model, units, what the numbers mean) goes into a JSON sidecar next
//! to it, `<name>.csv.json` ([`Provenance`], format [`PROVENANCE_FORMAT`]
//! version [`PROVENANCE_VERSION`]). Readers of our CSVs still accept files
//! written before, with `#` lines first: [`read_provenance`] falls back to
//! them, and every reader skips them.
//!
//! The keypoint CSV (`frame,time_s,name,x,y,z`, [`KEYPOINT_HEADER`]) has one
//! reader for the whole project, [`read_keypoint_rows`], on the `csv` crate:
//! columns in any order (matched without case), other columns and unknown
//! keypoint names ignored, `#` lines skipped; a bad row is a
//! [`RowProblem`] naming its line, and the rest is kept.
//!
//! ```
//! use gaitrig_core::csvfile::{read_keypoint_rows, Provenance};
//! let csv = "# old provenance line\nframe,time_s,name,x,y,z\n0,0.0,l_heel,1,2,3\n1,,l_heel,1,2,oops\n";
//! let k = read_keypoint_rows(csv.as_bytes()).unwrap();
//! assert_eq!(k.rows.len(), 2);
//! assert_eq!(k.rows[1].xyz, None); // not a number: the row is kept, its point is not
//! let p = Provenance::new("scores", 1).seed(7).note("SYNTHETIC reconstruction model");
//! assert_eq!(Provenance::from_json(&p.to_json()).unwrap(), p);
//! ```

use std::io::Read;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::body::Keypoint;

/// The `format` of a provenance sidecar.
pub const PROVENANCE_FORMAT: &str = "gaitrig.csv-provenance";
/// Version of the sidecar format.
pub const PROVENANCE_VERSION: u32 = 1;
/// The keypoint CSV's header as gaitrig writes it.
pub const KEYPOINT_HEADER: &str = "frame,time_s,name,x,y,z";

/// Errors of the CSV helpers.
#[derive(Debug, thiserror::Error)]
pub enum CsvFileError {
    /// Reading or writing failed.
    #[error("cannot {action}: {source}: {path}")]
    Io {
        /// "read" or "write".
        action: &'static str,
        /// The I/O error.
        source: std::io::Error,
        /// The file.
        path: PathBuf,
    },
    /// A sidecar is not valid JSON of the format.
    #[error("not a {PROVENANCE_FORMAT} file: {source}: {path}")]
    Sidecar {
        /// Why.
        source: serde_json::Error,
        /// The file.
        path: PathBuf,
    },
    /// A keypoint CSV's header lacks a needed column (or is unreadable).
    #[error("{message} (need {KEYPOINT_HEADER})")]
    Header {
        /// What is wrong.
        message: String,
    },
}

/// What a CSV holds and where it came from (the sidecar's content).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// [`PROVENANCE_FORMAT`].
    pub format: String,
    /// [`PROVENANCE_VERSION`].
    pub version: u32,
    /// What the CSV is (`"scores"`, `"repair"`, ...).
    pub kind: String,
    /// Version of that CSV's columns.
    pub kind_version: u32,
    /// Random seed of the model that made the numbers, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// The model or program that made them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// Units of the values.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub units: Option<String>,
    /// Further plain statements (what a score means, parameters).
    #[serde(default)]
    pub notes: Vec<String>,
}

impl Provenance {
    /// A record for a CSV of `kind`, columns version `kind_version`.
    pub fn new(kind: &str, kind_version: u32) -> Provenance {
        Provenance {
            format: PROVENANCE_FORMAT.to_string(),
            version: PROVENANCE_VERSION,
            kind: kind.to_string(),
            kind_version,
            seed: None,
            model: None,
            units: None,
            notes: Vec::new(),
        }
    }

    /// With a seed.
    pub fn seed(mut self, seed: u64) -> Provenance {
        self.seed = Some(seed);
        self
    }

    /// With a model.
    pub fn model(mut self, model: impl Into<String>) -> Provenance {
        self.model = Some(model.into());
        self
    }

    /// With units.
    pub fn units(mut self, units: impl Into<String>) -> Provenance {
        self.units = Some(units.into());
        self
    }

    /// With a note.
    pub fn note(mut self, note: impl Into<String>) -> Provenance {
        self.notes.push(note.into());
        self
    }

    /// Every statement, one per line, as the `#` lines of old files had them.
    pub fn lines(&self) -> Vec<String> {
        let mut out = vec![format!("gaitrig {} v{}", self.kind, self.kind_version)];
        match (&self.model, self.seed) {
            (Some(m), Some(s)) => out.push(format!("{m}; seed {s}")),
            (Some(m), None) => out.push(m.clone()),
            (None, Some(s)) => out.push(format!("seed {s}")),
            (None, None) => {}
        }
        if let Some(u) = &self.units {
            out.push(format!("units: {u}"));
        }
        out.extend(self.notes.iter().cloned());
        out
    }

    /// The sidecar's JSON text.
    pub fn to_json(&self) -> String {
        // A struct of strings and numbers always serialises.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Parses a sidecar's JSON text.
    pub fn from_json(text: &str) -> Result<Provenance, serde_json::Error> {
        serde_json::from_str(text)
    }

    /// The provenance of an old file from its `#` lines (the seed read from
    /// a `seed N` in them).
    pub fn from_comment_lines(lines: &[String]) -> Provenance {
        let seed = lines.iter().find_map(|l| l.split("seed ").nth(1)?.split_whitespace().next()?.parse().ok());
        Provenance { seed, notes: lines.to_vec(), ..Provenance::new("legacy", 0) }
    }
}

/// The sidecar of `csv`: `<csv>.json` (`scores.csv` -> `scores.csv.json`).
pub fn sidecar_path(csv: &Path) -> PathBuf {
    let mut s = csv.as_os_str().to_os_string();
    s.push(".json");
    PathBuf::from(s)
}

/// Writes `csv` (its text: a header and rows) and its sidecar.
pub fn write_with_provenance(csv: &Path, text: &str, prov: &Provenance) -> Result<(), CsvFileError> {
    std::fs::write(csv, text).map_err(|source| CsvFileError::Io { action: "write", source, path: csv.into() })?;
    let side = sidecar_path(csv);
    std::fs::write(&side, prov.to_json()).map_err(|source| CsvFileError::Io { action: "write", source, path: side })
}

/// The `#` lines at the top of an old CSV, without the `#` and trimmed.
pub fn leading_comments(text: &str) -> Vec<String> {
    text.lines()
        .map(str::trim_start)
        .take_while(|l| l.is_empty() || l.starts_with('#'))
        .filter_map(|l| l.strip_prefix('#').map(|c| c.trim().to_string()))
        .collect()
}

/// The provenance of `csv`: its sidecar when there is one, else (a file
/// written before sidecars) its leading `#` lines; `None` when it has
/// neither.
pub fn read_provenance(csv: &Path) -> Result<Option<Provenance>, CsvFileError> {
    let side = sidecar_path(csv);
    match std::fs::read_to_string(&side) {
        Ok(t) => {
            return Provenance::from_json(&t).map(Some).map_err(|source| CsvFileError::Sidecar { source, path: side });
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(source) => return Err(CsvFileError::Io { action: "read", source, path: side }),
    }
    let text =
        std::fs::read_to_string(csv).map_err(|source| CsvFileError::Io { action: "read", source, path: csv.into() })?;
    let lines = leading_comments(&text);
    Ok((!lines.is_empty()).then(|| Provenance::from_comment_lines(&lines)))
}

/// One row of a keypoint CSV.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeypointRow {
    /// Line in the file (1 = the header).
    pub line: u64,
    /// Frame number.
    pub frame: u64,
    /// `time_s`, when given.
    pub t: Option<f64>,
    /// The keypoint.
    pub keypoint: Keypoint,
    /// Its coordinates; `None` when one is not a finite number.
    pub xyz: Option<[f64; 3]>,
}

/// A row of a keypoint CSV that could not be read.
#[derive(Debug, Clone, PartialEq)]
pub enum RowProblem {
    /// The CSV layer failed on the row.
    Csv {
        /// Line.
        line: u64,
        /// The parser's message.
        message: String,
    },
    /// `frame` is not a non-negative integer.
    Frame {
        /// Line.
        line: u64,
        /// The field.
        value: String,
    },
    /// `time_s` is not a number.
    Time {
        /// Line.
        line: u64,
        /// The row's frame.
        frame: u64,
        /// The field.
        value: String,
    },
}

/// A keypoint CSV as read.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct KeypointRows {
    /// The rows with a known keypoint name, in file order.
    pub rows: Vec<KeypointRow>,
    /// Rows that could not be read.
    pub problems: Vec<RowProblem>,
    /// Whether the header has a `time_s` column.
    pub has_time: bool,
}

/// Reads a keypoint CSV (see the module docs). Only a header without the
/// needed columns is an error.
pub fn read_keypoint_rows<R: Read>(reader: R) -> Result<KeypointRows, CsvFileError> {
    let mut rdr = csv::ReaderBuilder::new().trim(csv::Trim::All).flexible(true).comment(Some(b'#')).from_reader(reader);
    let headers = rdr.headers().map_err(|e| CsvFileError::Header { message: format!("no header row ({e})") })?.clone();
    let col = |name: &str| headers.iter().position(|h| h.eq_ignore_ascii_case(name));
    let need =
        |name: &str| col(name).ok_or_else(|| CsvFileError::Header { message: format!("missing column {name:?}") });
    let (cf, cn, cx, cy, cz) = (need("frame")?, need("name")?, need("x")?, need("y")?, need("z")?);
    let ct = col("time_s");
    let mut out = KeypointRows { has_time: ct.is_some(), ..KeypointRows::default() };
    let mut rec = csv::StringRecord::new();
    let mut line = headers.position().map_or(1, |p| p.line());
    loop {
        match rdr.read_record(&mut rec) {
            Ok(false) => break,
            Ok(true) => {}
            Err(e) => {
                line += 1;
                out.problems.push(RowProblem::Csv { line, message: e.to_string() });
                continue;
            }
        }
        line = rec.position().map_or(line + 1, |p| p.line());
        let get = |i: usize| rec.get(i).unwrap_or("");
        let Ok(frame) = get(cf).parse::<u64>() else {
            out.problems.push(RowProblem::Frame { line, value: get(cf).to_string() });
            continue;
        };
        let Some(keypoint) = Keypoint::from_name(get(cn)) else { continue };
        let t = match ct.map(get) {
            None | Some("") => None,
            Some(s) => match s.parse::<f64>() {
                Ok(v) if v.is_finite() => Some(v),
                _ => {
                    out.problems.push(RowProblem::Time { line, frame, value: s.to_string() });
                    continue;
                }
            },
        };
        let mut xyz = [0.0; 3];
        let mut ok = true;
        for (j, c) in [cx, cy, cz].into_iter().enumerate() {
            match get(c).parse::<f64>() {
                Ok(v) if v.is_finite() => xyz[j] = v,
                _ => ok = false,
            }
        }
        out.rows.push(KeypointRow { line, frame, t, keypoint, xyz: ok.then_some(xyz) });
    }
    Ok(out)
}

/// One keypoint CSV row as gaitrig writes it (with the newline).
pub fn keypoint_row(frame: u64, t: f64, k: Keypoint, p: &nalgebra::Point3<f64>) -> String {
    format!("{frame},{t:.6},{},{:.6},{:.6},{:.6}\n", k.name(), p.x, p.y, p.z)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn old_files_with_comment_lines_still_read() {
        let old = "# gaitrig scores v1\n# SYNTHETIC reconstruction model (x); seed 42\ncamera,height_m\n";
        let lines = leading_comments(old);
        assert_eq!(lines.len(), 2);
        let p = Provenance::from_comment_lines(&lines);
        assert_eq!(p.seed, Some(42));
        assert!(leading_comments("camera,x\n").is_empty());
    }

    #[test]
    fn sidecar_round_trip_and_fallback() {
        let d = tempfile::tempdir().unwrap();
        let csv = d.path().join("scores.csv");
        let p = Provenance::new("scores", 1).seed(3).model("m").units("mm").note("n");
        write_with_provenance(&csv, "camera,height_m\n", &p).unwrap();
        assert_eq!(sidecar_path(&csv), d.path().join("scores.csv.json"));
        assert_eq!(read_provenance(&csv).unwrap(), Some(p.clone()));
        assert_eq!(p.lines()[..2], ["gaitrig scores v1".to_string(), "m; seed 3".to_string()]);
        let old = d.path().join("old.csv");
        std::fs::write(&old, "# gaitrig scores v1\n# seed 9\ncamera\n").unwrap();
        assert_eq!(read_provenance(&old).unwrap().unwrap().seed, Some(9));
        let bare = d.path().join("bare.csv");
        std::fs::write(&bare, "camera\n").unwrap();
        assert_eq!(read_provenance(&bare).unwrap(), None);
        std::fs::write(sidecar_path(&bare), "{").unwrap();
        assert!(read_provenance(&bare).unwrap_err().to_string().contains("bare.csv.json"));
    }

    #[test]
    fn keypoint_rows_name_bad_lines_and_keep_the_rest() {
        let text = "name,x,frame,z,y\nl_heel,1,0,3,2\nr_toe,1,x,1,1\nnose,0,1,0,0\nl_heel,1,1,1,1,extra\n";
        let k = read_keypoint_rows(text.as_bytes()).unwrap();
        assert!(!k.has_time);
        assert_eq!(k.rows.len(), 2);
        assert_eq!(k.rows[0].xyz, Some([1.0, 2.0, 3.0]));
        assert_eq!(k.problems, vec![RowProblem::Frame { line: 3, value: "x".into() }]);
        let e = read_keypoint_rows("frame,name,x,y\n".as_bytes()).unwrap_err();
        assert!(e.to_string().contains("missing column \"z\""), "{e}");
    }
}
