//! Configuration validation: the shipped files load, and each broken field
//! gives its own clear error naming the file, line and field.

#![allow(clippy::unwrap_used)]

use gaitrig::config::{self, ConfigError, SourceKind};
use std::path::{Path, PathBuf};

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

#[test]
fn shipped_configurations_load() {
    let rig = config::load(&repo("firmware-config/rig.toml")).unwrap();
    assert_eq!(rig.cameras.len(), 7);
    assert_eq!(rig.rig.source, SourceKind::V4l2);
    assert!(rig.cameras.iter().all(|c| c.mode.width == 1920 && c.mode.fps == 60 && c.radius_m == 2.5));
    assert!(rig.cameras.iter().all(|c| (0.2..=1.0).contains(&c.height_m)));
    let syn = config::load(&repo("firmware-config/synthetic.toml")).unwrap();
    assert_eq!(syn.rig.source, SourceKind::Synthetic);
    assert_eq!(syn.cameras.len(), 7);
}

/// Applies `edit` to the synthetic config and returns the error text.
fn broken(edit: impl Fn(&str) -> String) -> String {
    let text = std::fs::read_to_string(repo("firmware-config/synthetic.toml")).unwrap();
    let bad = edit(&text);
    assert_ne!(bad, text, "the edit must change the file");
    let err = config::parse(&bad, Path::new("synthetic.toml")).unwrap_err();
    let msg = err.to_string();
    assert!(msg.ends_with("synthetic.toml"), "path last: {msg}");
    msg
}

/// Replaces only the `nth` (0-based) occurrence of `from`.
fn replace_nth(text: &str, from: &str, to: &str, nth: usize) -> String {
    let (i, _) = text.match_indices(from).nth(nth).unwrap();
    format!("{}{}{}", &text[..i], to, &text[i + from.len()..])
}

fn line_of(text: &str, needle: &str, nth: usize) -> usize {
    text.lines().enumerate().filter(|(_, l)| l.contains(needle)).nth(nth).unwrap().0 + 1
}

/// Name, edit, expected field, expected line.
type Case = (&'static str, Box<dyn Fn(&str) -> String>, &'static str, Option<usize>);

#[test]
fn each_broken_field_names_itself_and_its_line() {
    let text = std::fs::read_to_string(repo("firmware-config/synthetic.toml")).unwrap();
    let cases: Vec<Case> = vec![
        (
            "fps",
            Box::new(|t: &str| replace_nth(t, "fps = 60", "fps = 0", 2)),
            "camera[2].mode.fps",
            Some(line_of(&text, "fps = 60", 2)),
        ),
        (
            "width",
            Box::new(|t: &str| t.replacen("width = 1920", "width = 1921", 1)),
            "camera[0].mode.width",
            Some(line_of(&text, "width = 1920", 0)),
        ),
        (
            "format",
            Box::new(|t: &str| t.replacen("format = \"MJPG\"", "format = \"YUYV\"", 1)),
            "camera[0].mode.format",
            None,
        ),
        (
            "dup id",
            Box::new(|t: &str| t.replacen("id = \"cam1\"", "id = \"cam0\"", 1)),
            "camera[1].id",
            Some(line_of(&text, "id = \"cam1\"", 0)),
        ),
        ("bad id", Box::new(|t: &str| t.replacen("id = \"cam3\"", "id = \"cam 3\"", 1)), "camera[3].id", None),
        ("selector", Box::new(|t: &str| t.replacen("synthetic:4", "/dev/video4", 1)), "camera[4].selector", None),
        (
            "radius",
            Box::new(|t: &str| replace_nth(t, "radius_m = 2.5", "radius_m = -1.0", 5)),
            "camera[5].radius_m",
            None,
        ),
        ("height", Box::new(|t: &str| t.replacen("height_m = 1.0", "height_m = 9.0", 1)), "camera[6].height_m", None),
        (
            "jitter",
            Box::new(|t: &str| t.replacen("jitter_ms = 0.2", "jitter_ms = 50.0", 1)),
            "camera[0].synthetic.jitter_ms",
            None,
        ),
        (
            "version",
            Box::new(|t: &str| t.replacen("version = 1", "version = 7", 1)),
            "version",
            Some(line_of(&text, "version = 1", 0)),
        ),
        (
            "quality",
            Box::new(|t: &str| t.replacen("jpeg_quality = 90", "jpeg_quality = 0", 1)),
            "synthetic.jpeg_quality",
            None,
        ),
        (
            "payload",
            Box::new(|t: &str| t.replacen("max_payload_bytes = 1048576", "max_payload_bytes = 12", 1)),
            "publish.max_payload_bytes",
            None,
        ),
        (
            "subscribers",
            Box::new(|t: &str| t.replacen("max_subscribers = 4", "max_subscribers = 0", 1)),
            "publish.max_subscribers",
            None,
        ),
        (
            "prefix",
            Box::new(|t: &str| t.replacen("service_prefix = \"gaitrig\"", "service_prefix = \"a b\"", 1)),
            "publish.service_prefix",
            None,
        ),
    ];
    for (name, edit, field, line) in cases {
        let msg = broken(edit);
        assert!(msg.starts_with(field), "{name}: expected field {field}: {msg}");
        if let Some(l) = line {
            assert!(msg.contains(&format!("(line {l})")), "{name}: expected line {l}: {msg}");
        }
    }
}

#[test]
fn syntax_and_type_errors_carry_line_and_key() {
    let msg = broken(|t| t.replacen("fps = 60", "fps = \"sixty\"", 1));
    assert!(msg.contains("line"), "{msg}");
    let msg = broken(|t| t.replacen("angle_deg = 90.0", "angel_deg = 90.0", 1));
    assert!(msg.contains("angel_deg"), "unknown key named: {msg}");
    let msg = broken(|t| t.replacen("[rig]", "[rig", 1));
    assert!(msg.contains("line"), "{msg}");
}

#[test]
fn unknown_control_and_missing_file() {
    let text = std::fs::read_to_string(repo("firmware-config/rig.toml")).unwrap();
    let bad = text.replacen("focus_absolute = 0", "focus_absolutely = 0", 1);
    let err = config::parse(&bad, Path::new("rig.toml")).unwrap_err().to_string();
    assert!(err.starts_with("camera[0].controls.focus_absolutely: unknown UVC control"), "{err}");
    match config::load(Path::new("/nonexistent/rig.toml")) {
        Err(ConfigError::Read { path, .. }) => assert_eq!(path, Path::new("/nonexistent/rig.toml")),
        other => panic!("expected a read error, got {other:?}"),
    }
}
