//! `report/index.html`: one page with the 3D view of the trial, the events,
//! the spatio-temporal parameters, the plots and links to every result file,
//! that works opened from disk, offline.
//!
//! Beside it go `trial.glb`, `trial.glb.js` (the same bytes in base64 as a
//! classic script, since a `file://` page may not `fetch()` them) and
//! `viewer.js`, the three.js viewer built from `tools/viewer/` and embedded in
//! this crate ([`VIEWER_JS`]). The tables are in the HTML itself, so they show
//! without JavaScript or WebGL; clicking an event seeks the 3D view there.
//!
//! ```
//! use gaitrig_viz::report::escape;
//! assert_eq!(escape("<a & 'b'>"), "&lt;a &amp; &#39;b&#39;&gt;");
//! ```

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use base64::Engine as _;

use crate::VizError;
use crate::stage::{StageOutput, marker_name};

/// The built viewer (`tools/viewer/dist/viewer.js`).
pub const VIEWER_JS: &[u8] = include_bytes!("../../../tools/viewer/dist/viewer.js");

/// HTML-escapes text.
pub fn escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '&' => o.push_str("&amp;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

const STYLE: &str = r#"
  :root { color-scheme: dark; }
  body { margin: 0; font: 14px/1.4 system-ui, sans-serif; background: #16191e; color: #dde; }
  header, section { max-width: 1200px; margin: 0 auto; padding: 8px 16px; }
  h1 { font-size: 20px; margin: 12px 0 4px; } h2 { font-size: 16px; margin: 18px 0 6px; border-bottom: 1px solid #333; }
  .meta { color: #99a; }
  #view { height: 540px; background: #20242b; border-radius: 4px; overflow: hidden; }
  #bar { display: flex; gap: 10px; align-items: center; margin-top: 6px; }
  #scrub { flex: 1; }
  #time { font-variant-numeric: tabular-nums; min-width: 150px; }
  #ticks { position: relative; height: 30px; margin: 2px 0 0 0; }
  .tick { position: absolute; transform: translateX(-50%); font-size: 10px; line-height: 13px; cursor: pointer; padding: 0 2px; border-radius: 2px; }
  .tick.left { top: 0; } .tick.right { top: 15px; }
  .left { color: #6fa0ff; } .right { color: #ff7a60; }
  .tick.left { background: #1d3160; color: #cfe; } .tick.right { background: #5a261c; color: #fec; }
  #status { color: #99a; font-size: 12px; } #status.error { color: #f66; }
  table { border-collapse: collapse; } td, th { padding: 2px 10px; text-align: left; } th { color: #99a; font-weight: normal; }
  td.num { text-align: right; font-variant-numeric: tabular-nums; }
  tr[data-t] { cursor: pointer; } tr[data-t]:hover { background: #2a2f38; }
  .cols { display: flex; gap: 40px; flex-wrap: wrap; align-items: flex-start; }
  img.plot { max-width: 100%; background: #fff; border-radius: 4px; }
  a { color: #8ab4ff; }
"#;

/// What the page links to, if present in the report directory.
const FILES: [(&str, &str); 11] = [
    ("gait.json", "everything the analysis found (format gaitrig.gait)"),
    ("angles.csv", "joint angles per frame"),
    ("footprint.csv", "contact area per foot per frame"),
    ("cycles.csv", "normalised cycles"),
    ("gait.c3d", "keypoints, angles and events (C3D)"),
    ("angles.mot", "joint angles (OpenSim)"),
    ("trial.glb", "the trial in 3D (glTF 2.0; Blender: the GAMA 3D add-on)"),
    ("../analysis.mcap", "overlays for Foxglove, to open with the recording"),
    ("angles.svg", "joint angle plot"),
    ("footprint.svg", "footprint plot"),
    ("../run.json", "what the stage run did"),
];

/// Writes `index.html`, `trial.glb`, `trial.glb.js` and `viewer.js` into
/// `report_dir`; returns the paths written.
pub fn write_report_page(report_dir: &Path, stage: &StageOutput, glb: &[u8]) -> Result<Vec<PathBuf>, VizError> {
    let write = |name: &str, bytes: &[u8]| -> Result<PathBuf, VizError> {
        let p = report_dir.join(name);
        std::fs::write(&p, bytes).map_err(|source| VizError::Io { action: "write", source, path: p.clone() })?;
        Ok(p)
    };
    let mut written = vec![write("trial.glb", glb)?];
    let b64 = base64::engine::general_purpose::STANDARD.encode(glb);
    written.push(write("trial.glb.js", format!("window.GAITRIG_TRIAL_GLB_B64=\"{b64}\";\n").as_bytes())?);
    written.push(write("viewer.js", VIEWER_JS)?);
    written.push(write("index.html", page(report_dir, stage).as_bytes())?);
    Ok(written)
}

/// The page's HTML.
pub fn page(report_dir: &Path, stage: &StageOutput) -> String {
    let t0 = stage.t0();
    let mut h = String::new();
    let tr = &stage.trial;
    let _ = write!(
        h,
        "<!doctype html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>Gait report: {}</title>\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n<style>{STYLE}</style>\n</head>\n\
         <body data-state=\"loading\">\n<header>\n<h1>Gait report</h1>\n<p class=\"meta\">{} frames at {:.2} fps ({:.2} s), \
         frames {}..{}; events from {}; stage output {}</p>\n</header>\n",
        escape(&stage.dir.display().to_string()),
        tr.frames.len(),
        tr.fps,
        tr.duration(),
        tr.frames.first().map_or(0, |f| f.frame),
        tr.frames.last().map_or(0, |f| f.frame),
        escape(&stage.event_method),
        escape(&stage.dir.display().to_string()),
    );
    h.push_str(
        "<section id=\"trial3d\">\n<h2>The trial in 3D</h2>\n<div id=\"view\"></div>\n<div id=\"ticks\"></div>\n\
         <div id=\"bar\"><button id=\"play\">Play</button><input id=\"scrub\" type=\"range\" min=\"0\" max=\"1\" step=\"0.0166667\" value=\"0\">\
         <span id=\"time\">0.000 s</span><label><input id=\"meshes\" type=\"checkbox\" checked> meshes</label>\
         <select id=\"camera\" title=\"view\"><option value=\"orbit\">orbit (drag to turn)</option></select></div>\n\
         <p id=\"status\">loading the 3D view...</p>\n<noscript><p>The 3D view needs JavaScript.</p></noscript>\n</section>\n",
    );
    h.push_str("<section class=\"cols\">\n<div>\n<h2>Events</h2>\n<table>\n<tr><th>event</th><th>foot</th><th>time (s)</th><th>frame</th></tr>\n");
    let mut ev = stage.events.clone();
    ev.sort_by(|a, b| a.t.total_cmp(&b.t));
    for e in &ev {
        let _ = writeln!(
            h,
            "<tr data-t=\"{:.6}\" class=\"{}\" title=\"{}\"><td>{}</td><td>{}</td><td class=\"num\">{:.3}</td><td class=\"num\">{}</td></tr>",
            (e.t - t0).max(0.0),
            e.side.name(),
            marker_name(e),
            e.event.name(),
            e.side.name(),
            e.t,
            e.frame
        );
    }
    h.push_str("</table>\n</div>\n<div>\n<h2>Spatio-temporal parameters</h2>\n<table>\n<tr><th>parameter</th><th>value</th><th>SD</th><th>n</th></tr>\n");
    for p in &stage.parameters {
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td class=\"num\">{:.3}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
            escape(&p.label),
            p.value,
            p.sd.map_or(String::new(), |s| format!("{s:.3}")),
            p.n.map_or(String::new(), |n| n.to_string())
        );
    }
    h.push_str("</table>\n</div>\n</section>\n");
    for (file, title) in [("angles.svg", "Joint angles"), ("footprint.svg", "Footprints")] {
        if report_dir.join(file).is_file() {
            let _ = writeln!(
                h,
                "<section>\n<h2>{title}</h2>\n<img class=\"plot\" src=\"{file}\" alt=\"{title}\">\n</section>"
            );
        }
    }
    h.push_str("<section>\n<h2>Files</h2>\n<ul>\n");
    for (file, what) in FILES {
        let exists = report_dir.join(file).is_file() || file == "trial.glb";
        if exists {
            let _ = writeln!(h, "<li><a href=\"{file}\">{}</a>: {what}</li>", file.trim_start_matches("../"));
        }
    }
    h.push_str("</ul>\n</section>\n<script src=\"trial.glb.js\"></script>\n<script src=\"viewer.js\"></script>\n</body>\n</html>\n");
    h
}
