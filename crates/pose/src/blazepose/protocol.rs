//! The gaitpose worker protocol, version [`PROTOCOL_VERSION`], as pure
//! functions: the handshake line, request frames and response frames. The
//! specification is the docstring of `tools/pose/gaitpose_worker.py`; this
//! module is its client half and does no I/O beyond `Read`/`Write`.
//!
//! A frame is `b"GPF1"`, `u32` header length, `u32` payload length (both
//! little-endian), a UTF-8 JSON header and the payload bytes.
//!
//! ```
//! use gaitrig_pose::blazepose::protocol::{read_frame, write_frame};
//! let mut buf = Vec::new();
//! write_frame(&mut buf, br#"{"op":"ping","id":1}"#, b"").unwrap();
//! let (header, payload) = read_frame(&mut buf.as_slice()).unwrap().unwrap();
//! assert_eq!(header["op"], "ping");
//! assert!(payload.is_empty());
//! ```

use std::io::{Read, Write};

/// The protocol version this client speaks.
pub const PROTOCOL_VERSION: u32 = 1;
/// The first word of the handshake line.
pub const HANDSHAKE_MAGIC: &str = "GAITPOSE";
/// The magic of every frame.
pub const FRAME_MAGIC: &[u8; 4] = b"GPF1";
/// Longest header either side accepts.
pub const MAX_HEADER: usize = 64 * 1024;
/// Longest payload either side accepts.
pub const MAX_PAYLOAD: usize = 256 * 1024 * 1024;
/// The worker's exit status when mediapipe, OpenCV or a model is missing.
pub const EXIT_NOT_INSTALLED: i32 = 3;
/// The worker's exit status after a broken frame stream.
pub const EXIT_PROTOCOL: i32 = 2;
/// Landmarks of the BlazePose GHUM topology.
pub const LANDMARKS: usize = 33;

/// A protocol violation by the other side.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    /// Reading or writing the pipe failed.
    #[error("pipe: {0}")]
    Io(#[from] std::io::Error),
    /// A frame did not start with `GPF1`.
    #[error("bad frame magic {0:?}")]
    Magic([u8; 4]),
    /// A length field is out of range.
    #[error("{what} length {len} out of range (max {max})")]
    Length {
        /// `header` or `payload`.
        what: &'static str,
        /// The length given.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// The stream ended inside a frame.
    #[error("truncated frame")]
    Truncated,
    /// The header is not a JSON object.
    #[error("header is not a JSON object: {0}")]
    Header(#[source] serde_json::Error),
    /// The handshake line is not `GAITPOSE <version> {json}`.
    #[error("bad handshake line {line:?}")]
    Handshake {
        /// The line (at most 200 characters of it).
        line: String,
    },
    /// The worker speaks another protocol version.
    #[error("the worker speaks protocol {got}, this client speaks {PROTOCOL_VERSION}")]
    Version {
        /// The worker's version.
        got: u32,
    },
    /// A response does not have the shape of the protocol.
    #[error("malformed response: {0}")]
    Response(String),
}

/// What the worker says about itself in its handshake.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
pub struct Handshake {
    /// The protocol version (equal to [`PROTOCOL_VERSION`] once accepted).
    pub protocol: u32,
    /// mediapipe's version, e.g. `0.10.14`.
    pub mediapipe: String,
    /// The model, e.g. `blazepose_ghum_full`.
    pub model: String,
    /// Landmarks per person.
    pub landmarks: usize,
    /// Their names in order.
    pub landmark_names: Vec<String>,
    /// Threads of the worker's executor.
    pub threads: usize,
    /// The worker's process id.
    pub pid: u32,
}

/// Parses the handshake line (without or with its `\n`).
pub fn parse_handshake(line: &str) -> Result<Handshake, ProtocolError> {
    let bad = || ProtocolError::Handshake { line: line.chars().take(200).collect() };
    let line = line.trim_end_matches(['\n', '\r']);
    let mut parts = line.splitn(3, ' ');
    if parts.next() != Some(HANDSHAKE_MAGIC) {
        return Err(bad());
    }
    let version: u32 = parts.next().and_then(|v| v.parse().ok()).ok_or_else(bad)?;
    if version != PROTOCOL_VERSION {
        return Err(ProtocolError::Version { got: version });
    }
    let info: Handshake = serde_json::from_str(parts.next().ok_or_else(bad)?).map_err(|_| bad())?;
    if info.protocol != version || info.landmarks != LANDMARKS || info.landmark_names.len() != LANDMARKS {
        return Err(bad());
    }
    Ok(info)
}

/// Writes one frame (does not flush).
pub fn write_frame(w: &mut impl Write, header: &[u8], payload: &[u8]) -> Result<(), ProtocolError> {
    if header.is_empty() || header.len() > MAX_HEADER {
        return Err(ProtocolError::Length { what: "header", len: header.len(), max: MAX_HEADER });
    }
    if payload.len() > MAX_PAYLOAD {
        return Err(ProtocolError::Length { what: "payload", len: payload.len(), max: MAX_PAYLOAD });
    }
    let mut prefix = [0u8; 12];
    prefix[..4].copy_from_slice(FRAME_MAGIC);
    prefix[4..8].copy_from_slice(&(header.len() as u32).to_le_bytes());
    prefix[8..].copy_from_slice(&(payload.len() as u32).to_le_bytes());
    w.write_all(&prefix)?;
    w.write_all(header)?;
    w.write_all(payload)?;
    Ok(())
}

fn read_exact_or_eof(r: &mut impl Read, buf: &mut [u8]) -> Result<bool, ProtocolError> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) if got == 0 => return Ok(false),
            Ok(0) => return Err(ProtocolError::Truncated),
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e.into()),
        }
    }
    Ok(true)
}

/// Reads one frame; `None` on a clean end of stream between frames.
pub fn read_frame(r: &mut impl Read) -> Result<Option<(serde_json::Value, Vec<u8>)>, ProtocolError> {
    let mut prefix = [0u8; 12];
    if !read_exact_or_eof(r, &mut prefix)? {
        return Ok(None);
    }
    let magic: [u8; 4] = [prefix[0], prefix[1], prefix[2], prefix[3]];
    if &magic != FRAME_MAGIC {
        return Err(ProtocolError::Magic(magic));
    }
    let hlen = u32::from_le_bytes([prefix[4], prefix[5], prefix[6], prefix[7]]) as usize;
    let plen = u32::from_le_bytes([prefix[8], prefix[9], prefix[10], prefix[11]]) as usize;
    if hlen == 0 || hlen > MAX_HEADER {
        return Err(ProtocolError::Length { what: "header", len: hlen, max: MAX_HEADER });
    }
    if plen > MAX_PAYLOAD {
        return Err(ProtocolError::Length { what: "payload", len: plen, max: MAX_PAYLOAD });
    }
    let mut header = vec![0u8; hlen];
    let mut payload = vec![0u8; plen];
    if !read_exact_or_eof(r, &mut header)? || (plen > 0 && !read_exact_or_eof(r, &mut payload)?) {
        return Err(ProtocolError::Truncated);
    }
    let v: serde_json::Value = serde_json::from_slice(&header).map_err(ProtocolError::Header)?;
    if !v.is_object() {
        return Err(ProtocolError::Response("header is not a JSON object".into()));
    }
    Ok(Some((v, payload)))
}

/// One landmark as the worker sends it: `[x, y, z, visibility, presence]`,
/// each `null` where mediapipe gave a non-finite number.
pub type RawLandmark = [Option<f64>; 5];

/// The mask descriptor of a response.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct RawMask {
    /// `u8` (raw rows) or `png`.
    pub format: String,
    /// Mask width, px.
    pub width: u32,
    /// Mask height, px.
    pub height: u32,
    /// Byte offset into the payload.
    pub offset: usize,
    /// Byte length in the payload.
    pub length: usize,
}

/// The worker's timing of one request, ms.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Deserialize, serde::Serialize)]
pub struct WorkerTiming {
    /// Image decode.
    pub decode: f64,
    /// Tracker creation (non-zero when the stream's graph was (re)built).
    pub setup: f64,
    /// The mediapipe graph.
    pub inference: f64,
    /// Mask encoding and landmark packing.
    pub mask: f64,
    /// All of it.
    pub total: f64,
}

/// A `pose` response.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct PoseResponse {
    /// Echoed request id.
    pub id: u64,
    /// The stream.
    pub stream: String,
    /// Input image width, px.
    pub width: u32,
    /// Input image height, px.
    pub height: u32,
    /// A person was found.
    pub found: bool,
    /// 33 image landmarks (px, OpenCV convention; z in px-like units).
    pub landmarks: Option<Vec<RawLandmark>>,
    /// 33 world landmarks (m, hip-centred, y down).
    pub world_landmarks: Option<Vec<RawLandmark>>,
    /// The mask, when asked for.
    pub mask: Option<RawMask>,
    /// A new tracker was made for this request.
    pub tracker_reset: bool,
    /// The worker's timing.
    pub timing_ms: WorkerTiming,
}

/// A response after [`classify`]: served, refused (a request error: the
/// worker goes on), or not a response to this id.
#[derive(Debug, Clone, PartialEq)]
pub enum Answer {
    /// `ok: true` to a `pose` request.
    Pose(Box<PoseResponse>),
    /// `ok: true` to another op; the header as it came.
    Other(serde_json::Value),
    /// `ok: false`: the worker's message.
    Refused(String),
}

/// Checks a response header against the request id it must answer and
/// sorts it.
pub fn classify(header: serde_json::Value, expected_id: u64) -> Result<Answer, ProtocolError> {
    let id = header.get("id").and_then(serde_json::Value::as_u64);
    let ok = header.get("ok").and_then(serde_json::Value::as_bool);
    let Some(ok) = ok else {
        return Err(ProtocolError::Response(format!("no boolean 'ok' in {}", short(&header))));
    };
    if !ok {
        let msg = header.get("error").and_then(|e| e.as_str()).unwrap_or("(no message)").to_string();
        return match id {
            Some(i) if i == expected_id => Ok(Answer::Refused(msg)),
            // A fatal protocol error is answered with id null.
            _ => Err(ProtocolError::Response(format!("the worker reported: {msg}"))),
        };
    }
    if id != Some(expected_id) {
        return Err(ProtocolError::Response(format!("response id {id:?}, expected {expected_id}")));
    }
    if header.get("op").and_then(|o| o.as_str()) == Some("pose") {
        let text = short(&header);
        let r: PoseResponse =
            serde_json::from_value(header).map_err(|e| ProtocolError::Response(format!("{e} in {text}")))?;
        for (what, l) in [("landmarks", &r.landmarks), ("world_landmarks", &r.world_landmarks)] {
            if let Some(v) = l
                && v.len() != LANDMARKS
            {
                return Err(ProtocolError::Response(format!("{} {what}, expected {LANDMARKS}", v.len())));
            }
        }
        if r.found != r.landmarks.is_some() {
            return Err(ProtocolError::Response("'found' disagrees with 'landmarks'".into()));
        }
        return Ok(Answer::Pose(Box::new(r)));
    }
    Ok(Answer::Other(header))
}

fn short(v: &serde_json::Value) -> String {
    let s = v.to_string();
    if s.len() > 200 { format!("{}...", &s[..s.char_indices().nth(200).map_or(s.len(), |(i, _)| i)]) } else { s }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const HS: &str = r#"GAITPOSE 1 {"worker":"gaitpose","protocol":1,"mediapipe":"0.10.14","model":"blazepose_ghum_full","model_complexity":1,"landmarks":33,"landmark_names":["a","b","c","d","e","f","g","h","i","j","k","l","m","n","o","p","q","r","s","t","u","v","w","x","y","z","A","B","C","D","E","F","G"],"threads":1,"pid":42}"#;

    #[test]
    fn handshake_is_checked_for_magic_version_and_landmarks() {
        let h = parse_handshake(&format!("{HS}\n")).unwrap();
        assert_eq!((h.protocol, h.pid, h.landmarks), (1, 42, 33));
        assert!(matches!(
            parse_handshake(&HS.replace("GAITPOSE 1", "GAITPOSE 2")),
            Err(ProtocolError::Version { got: 2 })
        ));
        assert!(matches!(parse_handshake("hello world"), Err(ProtocolError::Handshake { .. })));
        assert!(matches!(
            parse_handshake(&HS.replace("\"landmarks\":33", "\"landmarks\":17")),
            Err(ProtocolError::Handshake { .. })
        ));
        assert!(matches!(parse_handshake("GAITPOSE 1 {not json"), Err(ProtocolError::Handshake { .. })));
    }

    #[test]
    fn bad_frames_are_errors_not_panics() {
        let e = read_frame(&mut &b"NOPE\x02\0\0\0\0\0\0\0{}"[..]).unwrap_err();
        assert!(matches!(e, ProtocolError::Magic(_)), "{e}");
        let e = read_frame(&mut &b"GPF1\x10\0\0\0\0\0\0\0{\"op\""[..]).unwrap_err();
        assert!(matches!(e, ProtocolError::Truncated), "{e}");
        let e = read_frame(&mut &b"GPF1\0\0\0\0\0\0\0\0"[..]).unwrap_err();
        assert!(matches!(e, ProtocolError::Length { what: "header", .. }), "{e}");
        let e = read_frame(&mut &b"GPF1\x02\0\0\0\0\0\0\0[]"[..]).unwrap_err();
        assert!(matches!(e, ProtocolError::Response(_)), "{e}");
        assert!(read_frame(&mut &b""[..]).unwrap().is_none());
        assert!(matches!(read_frame(&mut &b"GPF"[..]), Err(ProtocolError::Truncated)));
    }

    #[test]
    fn responses_are_classified_against_their_id() {
        let lm: Vec<serde_json::Value> = (0..33).map(|i| serde_json::json!([i, 2.0, null, 0.9, 1.0])).collect();
        let ok = serde_json::json!({"op":"pose","id":7,"ok":true,"stream":"cam0","width":1920,"height":1080,
            "found":true,"landmarks":lm,"world_landmarks":lm,"mask":null,"tracker_reset":false,
            "timing_ms":{"decode":1.0,"setup":0.0,"inference":40.0,"mask":0.1,"total":41.1}});
        let Answer::Pose(r) = classify(ok.clone(), 7).unwrap() else { panic!() };
        assert_eq!(r.landmarks.as_ref().unwrap()[3], [Some(3.0), Some(2.0), None, Some(0.9), Some(1.0)]);
        assert!(classify(ok.clone(), 8).is_err());
        let mut short = ok.clone();
        short["landmarks"] = serde_json::json!([[1, 2, 3, 4, 5]]);
        assert!(classify(short, 7).unwrap_err().to_string().contains("1 landmarks"));
        let refused = serde_json::json!({"op":"pose","id":9,"ok":false,"error":"JPEG decode failed"});
        assert_eq!(classify(refused, 9).unwrap(), Answer::Refused("JPEG decode failed".into()));
        let fatal = serde_json::json!({"op":null,"id":null,"ok":false,"error":"protocol: bad frame magic"});
        assert!(classify(fatal, 9).unwrap_err().to_string().contains("bad frame magic"));
    }

    proptest! {
        #[test]
        fn frames_round_trip(key in "[a-z]{1,12}", n in 0u64..u64::MAX, payload in proptest::collection::vec(any::<u8>(), 0..2000)) {
            let header = serde_json::json!({ key.clone(): n }).to_string();
            let mut buf = Vec::new();
            write_frame(&mut buf, header.as_bytes(), &payload).unwrap();
            write_frame(&mut buf, br#"{"op":"ping"}"#, b"").unwrap();
            let mut r = buf.as_slice();
            let (h, p) = read_frame(&mut r).unwrap().unwrap();
            prop_assert_eq!(h[&key].as_u64(), Some(n));
            prop_assert_eq!(p, payload);
            let (h, _) = read_frame(&mut r).unwrap().unwrap();
            prop_assert_eq!(h["op"].as_str(), Some("ping"));
            prop_assert!(read_frame(&mut r).unwrap().is_none());
        }

        #[test]
        fn any_prefix_of_a_frame_is_truncated_never_a_panic(cut in 1usize..40) {
            let mut buf = Vec::new();
            write_frame(&mut buf, br#"{"op":"ping","id":1}"#, b"abcdefgh").unwrap();
            let cut = cut.min(buf.len() - 1);
            prop_assert!(read_frame(&mut &buf[..cut]).is_err());
        }
    }
}
