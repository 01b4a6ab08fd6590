//! Versioned JSON messages of the side channels: framesets (`/frameset`) and
//! trigger events (`/trigger`), with their JSON schemas (MCAP schema encoding
//! `jsonschema`, message encoding `json`).
//!
//! Every message carries `"version"`; readers reject versions they do not
//! know. Version 1 is described by [`FRAMESET_SCHEMA`] and [`TRIGGER_SCHEMA`].
//! The frameset type of the sync engine converts into [`FramesetRecord`]; any
//! other producer may hand the recorder bytes that follow the schema.
//!
//! ```
//! use gaitrig_record::schema::{FramesetMember, FramesetRecord};
//! let f = FramesetRecord {
//!     version: 1, tick: 7, tick_ns: 1_000,
//!     members: vec![FramesetMember { camera: "cam0".into(), sequence: 3, capture_ns: 990, exposure_ns: None }],
//!     missing: vec!["cam1".into()],
//! };
//! let text = serde_json::to_string(&f).unwrap();
//! assert_eq!(FramesetRecord::parse(text.as_bytes()).unwrap(), f);
//! ```

use serde::{Deserialize, Serialize};

/// Current version of the side-channel messages.
pub const SIDE_VERSION: u32 = 1;
/// Schema name of framesets.
pub const FRAMESET: &str = "gaitrig.Frameset";
/// Schema name of trigger events.
pub const TRIGGER: &str = "gaitrig.TriggerEvent";

/// JSON schema of [`FramesetRecord`] version 1.
pub const FRAMESET_SCHEMA: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "gaitrig.Frameset",
  "description": "One frameset: the frames of all cameras grouped on one rig tick (version 1)",
  "type": "object",
  "properties": {
    "version": {"type": "integer", "const": 1},
    "tick": {"type": "integer", "description": "rig tick number"},
    "tick_ns": {"type": "integer", "description": "tick time, CLOCK_MONOTONIC ns"},
    "members": {"type": "array", "items": {"type": "object", "properties": {
      "camera": {"type": "string"},
      "sequence": {"type": "integer"},
      "capture_ns": {"type": "integer", "description": "capture time, CLOCK_MONOTONIC ns"},
      "exposure_ns": {"type": "integer", "description": "offset-corrected exposure start, CLOCK_MONOTONIC ns"}
    }, "required": ["camera", "sequence", "capture_ns"]}},
    "missing": {"type": "array", "items": {"type": "string"}, "description": "cameras without a frame on this tick"}
  },
  "required": ["version", "tick", "tick_ns", "members"]
}"#;

/// Schema name of per-frame flag exceptions.
pub const FRAME_FLAGS: &str = "gaitrig.FrameFlags";

/// JSON schema of [`FrameFlagsRecord`] version 1.
pub const FRAME_FLAGS_SCHEMA: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "gaitrig.FrameFlags",
  "description": "A frame whose FrameHeader flags differ from its stream's (version 1)",
  "type": "object",
  "properties": {
    "version": {"type": "integer", "const": 1},
    "sequence": {"type": "integer", "description": "the frame's camera sequence"},
    "flags": {"type": "integer", "description": "the frame's FrameHeader flags"}
  },
  "required": ["version", "sequence", "flags"]
}"#;

/// One frame's header flags, when they differ from the stream's (version 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameFlagsRecord {
    /// [`SIDE_VERSION`].
    pub version: u32,
    /// The frame's camera sequence.
    pub sequence: u64,
    /// Its flags.
    pub flags: u32,
}

/// JSON schema of [`TriggerRecord`] version 1.
pub const TRIGGER_SCHEMA: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "gaitrig.TriggerEvent",
  "description": "An external trigger event: sync flash, treadmill or force-plate pulse (version 1)",
  "type": "object",
  "properties": {
    "version": {"type": "integer", "const": 1},
    "t_ns": {"type": "integer", "description": "event time, CLOCK_MONOTONIC ns"},
    "source": {"type": "string", "description": "what sent it, e.g. sync_flash, treadmill, force_plate"},
    "kind": {"type": "string", "description": "e.g. rising, falling, flash"},
    "value": {"type": ["number", "null"]}
  },
  "required": ["version", "t_ns", "source", "kind"]
}"#;

/// One camera's frame in a frameset.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FramesetMember {
    /// Camera id.
    pub camera: String,
    /// The frame's camera sequence.
    pub sequence: u64,
    /// The frame's capture time, CLOCK_MONOTONIC ns.
    pub capture_ns: u64,
    /// Its offset-corrected exposure start, CLOCK_MONOTONIC ns, if known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exposure_ns: Option<u64>,
}

/// A frameset as recorded (version 1).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FramesetRecord {
    /// [`SIDE_VERSION`].
    pub version: u32,
    /// Rig tick number.
    pub tick: u64,
    /// Tick time, CLOCK_MONOTONIC ns (the message's log time).
    pub tick_ns: u64,
    /// The frames on this tick.
    pub members: Vec<FramesetMember>,
    /// Cameras that had no frame on this tick.
    #[serde(default)]
    pub missing: Vec<String>,
}

/// A trigger event as recorded (version 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TriggerRecord {
    /// [`SIDE_VERSION`].
    pub version: u32,
    /// Event time, CLOCK_MONOTONIC ns (the message's log time).
    pub t_ns: u64,
    /// What sent it.
    pub source: String,
    /// What happened.
    pub kind: String,
    /// An optional value (e.g. a force).
    #[serde(default)]
    pub value: Option<f64>,
}

/// Why a side-channel message was rejected.
#[derive(Debug, thiserror::Error)]
pub enum SchemaError {
    /// Not valid JSON for the type.
    #[error("{schema} message does not parse: {source}")]
    Json {
        /// The schema name.
        schema: &'static str,
        /// The JSON error.
        source: serde_json::Error,
    },
    /// A version this build does not read.
    #[error("{schema} message has version {found}; this build reads version {SIDE_VERSION}")]
    Version {
        /// The schema name.
        schema: &'static str,
        /// The version found.
        found: u32,
    },
}

impl FramesetRecord {
    /// The record of a frameset of the sync engine; `ids` are the rig's camera
    /// ids by index.
    pub fn from_frameset(fs: &gaitrig_core::frameset::Frameset, ids: &[String]) -> FramesetRecord {
        let mut members = Vec::new();
        let mut missing = Vec::new();
        for (i, id) in ids.iter().enumerate().take(fs.camera_count as usize) {
            match fs.cameras.get(i) {
                Some(c) if fs.is_present(i) => members.push(FramesetMember {
                    camera: id.clone(),
                    sequence: c.sequence,
                    capture_ns: c.capture_mono_ns,
                    exposure_ns: Some(c.exposure_mono_ns),
                }),
                _ => missing.push(id.clone()),
            }
        }
        FramesetRecord { version: SIDE_VERSION, tick: fs.tick_id, tick_ns: fs.tick_mono_ns, members, missing }
    }

    /// Parses and checks the version.
    pub fn parse(bytes: &[u8]) -> Result<FramesetRecord, SchemaError> {
        let f: FramesetRecord =
            serde_json::from_slice(bytes).map_err(|source| SchemaError::Json { schema: FRAMESET, source })?;
        if f.version != SIDE_VERSION {
            return Err(SchemaError::Version { schema: FRAMESET, found: f.version });
        }
        Ok(f)
    }
}

impl TriggerRecord {
    /// Parses and checks the version.
    pub fn parse(bytes: &[u8]) -> Result<TriggerRecord, SchemaError> {
        let t: TriggerRecord =
            serde_json::from_slice(bytes).map_err(|source| SchemaError::Json { schema: TRIGGER, source })?;
        if t.version != SIDE_VERSION {
            return Err(SchemaError::Version { schema: TRIGGER, found: t.version });
        }
        Ok(t)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn schemas_are_json_and_versioned() {
        for s in [FRAMESET_SCHEMA, TRIGGER_SCHEMA] {
            let v: serde_json::Value = serde_json::from_str(s).unwrap();
            assert_eq!(v["properties"]["version"]["const"], 1);
        }
    }

    #[test]
    fn other_versions_are_rejected() {
        let t = br#"{"version":2,"t_ns":1,"source":"treadmill","kind":"rising"}"#;
        assert!(matches!(TriggerRecord::parse(t), Err(SchemaError::Version { found: 2, .. })));
        let ok = br#"{"version":1,"t_ns":1,"source":"treadmill","kind":"rising"}"#;
        assert_eq!(TriggerRecord::parse(ok).unwrap().value, None);
    }
}
