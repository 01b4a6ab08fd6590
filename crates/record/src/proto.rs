//! Protobuf for recordings: the foxglove schemas, as self-describing
//! `FileDescriptorSet`s, and their messages.
//!
//! - `foxglove.CompressedImage` (`timestamp = 1`, `frame_id = 4`, `data = 2`,
//!   `format = 3`) carries each camera frame. On the hot path the recorder
//!   writes only the short protobuf *prefix* (timestamp, frame id, format, and
//!   the tag and length of `data`) in front of the payload it already copied,
//!   with [`write_image_prefix`]; the reader finds the payload inside the memory
//!   map with [`parse_compressed_image`], without allocating. Both are checked
//!   against `prost`'s own encoder and decoder in the tests.
//! - `foxglove.CameraCalibration` is encoded with `prost` ([`CameraCalibration`],
//!   built by [`camera_calibration`]); it is written rarely.
//!
//! The descriptors are built with `prost-types` from the field tables of the
//! published foxglove `.proto` files, so the schema data in the file is exactly
//! what `protoc --include_imports --descriptor_set_out` gives for them.
//!
//! ```
//! use gaitrig_record::proto::{parse_compressed_image, write_image_prefix, IMAGE_PREFIX_RESERVE};
//! let jpeg = [0xFFu8, 0xD8, 1, 2, 3, 0xFF, 0xD9];
//! let mut buf = vec![0u8; IMAGE_PREFIX_RESERVE];
//! buf.extend_from_slice(&jpeg);
//! let start = write_image_prefix(&mut buf, 1_700_000_000_123_456_789, "cam0", jpeg.len()).unwrap();
//! let view = parse_compressed_image(&buf[start..]).unwrap();
//! assert_eq!(view.data, &jpeg);
//! assert_eq!(view.frame_id, "cam0");
//! assert_eq!(view.format, "jpeg");
//! assert_eq!(view.timestamp_ns, Some(1_700_000_000_123_456_789));
//! ```

use prost::Message as _;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

/// Schema name of camera frames.
pub const COMPRESSED_IMAGE: &str = "foxglove.CompressedImage";
/// Schema name of calibrations.
pub const CAMERA_CALIBRATION: &str = "foxglove.CameraCalibration";
/// Bytes reserved in front of each frame payload for the protobuf prefix.
/// Large enough for a timestamp, a 24-byte camera id, the format and the data tag.
pub const IMAGE_PREFIX_RESERVE: usize = 96;
/// The `format` every frame is written with (MJPEG frames are JPEG images).
pub const IMAGE_FORMAT: &str = "jpeg";

/// `foxglove.CompressedImage`, for `prost` (tests and non-hot paths).
#[derive(Clone, PartialEq, prost::Message)]
pub struct CompressedImage {
    /// Timestamp of the image.
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<prost_types::Timestamp>,
    /// Frame of reference (the camera id).
    #[prost(string, tag = "4")]
    pub frame_id: String,
    /// The compressed image.
    #[prost(bytes = "vec", tag = "2")]
    pub data: Vec<u8>,
    /// Image format.
    #[prost(string, tag = "3")]
    pub format: String,
}

/// `foxglove.CameraCalibration`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct CameraCalibration {
    /// Timestamp of the calibration.
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<prost_types::Timestamp>,
    /// Frame of reference (the camera id).
    #[prost(string, tag = "9")]
    pub frame_id: String,
    /// Image width.
    #[prost(fixed32, tag = "2")]
    pub width: u32,
    /// Image height.
    #[prost(fixed32, tag = "3")]
    pub height: u32,
    /// `plumb_bob` (k1 k2 p1 p2 k3) or `rational_polynomial` (8 coefficients).
    #[prost(string, tag = "4")]
    pub distortion_model: String,
    /// Distortion coefficients.
    #[prost(double, repeated, tag = "5")]
    pub d: Vec<f64>,
    /// Intrinsic matrix, 3x3 row-major.
    #[prost(double, repeated, tag = "6")]
    pub k: Vec<f64>,
    /// Rectification matrix, 3x3 row-major.
    #[prost(double, repeated, tag = "7")]
    pub r: Vec<f64>,
    /// Projection matrix, 3x4 row-major.
    #[prost(double, repeated, tag = "8")]
    pub p: Vec<f64>,
}

/// A protobuf `Timestamp` from ns since the Unix epoch.
pub fn timestamp(ns: i64) -> prost_types::Timestamp {
    prost_types::Timestamp { seconds: ns.div_euclid(1_000_000_000), nanos: ns.rem_euclid(1_000_000_000) as i32 }
}

/// Builds a `foxglove.CameraCalibration` for one camera from OpenCV's model:
/// `k` the 3x3 camera matrix (row-major), `d` the distortion coefficients
/// (5: k1 k2 p1 p2 k3, `plumb_bob`; 8: `rational_polynomial`), the image size,
/// the camera id as frame id, and the time (ns since the epoch). R is the
/// identity and P = [K | 0] (a monocular camera).
///
/// ```
/// use gaitrig_record::proto::camera_calibration;
/// let k = [1100.0, 0.0, 959.5, 0.0, 1100.0, 539.5, 0.0, 0.0, 1.0];
/// let c = camera_calibration(&k, &[0.1, -0.05, 0.0, 0.0, 0.01], 1920, 1080, "cam0", 0);
/// assert_eq!(c.distortion_model, "plumb_bob");
/// assert_eq!(c.p[3], 0.0);
/// assert_eq!(c.p[2], 959.5);
/// ```
pub fn camera_calibration(
    k: &[f64; 9],
    d: &[f64],
    width: u32,
    height: u32,
    frame_id: &str,
    time_ns: i64,
) -> CameraCalibration {
    let model = if d.len() > 5 { "rational_polynomial" } else { "plumb_bob" };
    let p = vec![k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0];
    CameraCalibration {
        timestamp: Some(timestamp(time_ns)),
        frame_id: frame_id.to_string(),
        width,
        height,
        distortion_model: model.to_string(),
        d: d.to_vec(),
        k: k.to_vec(),
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p,
    }
}

/// Encodes a calibration message.
pub fn encode_calibration(c: &CameraCalibration) -> Vec<u8> {
    c.encode_to_vec()
}

fn field(name: &str, number: i32, ty: Type, label: Label, type_name: Option<&str>) -> FieldDescriptorProto {
    FieldDescriptorProto {
        name: Some(name.to_string()),
        number: Some(number),
        label: Some(label as i32),
        r#type: Some(ty as i32),
        type_name: type_name.map(str::to_string),
        json_name: Some(json_name(name)),
        ..Default::default()
    }
}

fn json_name(name: &str) -> String {
    let mut out = String::new();
    let mut upper = false;
    for c in name.chars() {
        if c == '_' {
            upper = true;
        } else if upper {
            out.extend(c.to_uppercase());
            upper = false;
        } else {
            out.push(c);
        }
    }
    out
}

fn timestamp_file() -> FileDescriptorProto {
    FileDescriptorProto {
        name: Some("google/protobuf/timestamp.proto".into()),
        package: Some("google.protobuf".into()),
        message_type: vec![DescriptorProto {
            name: Some("Timestamp".into()),
            field: vec![
                field("seconds", 1, Type::Int64, Label::Optional, None),
                field("nanos", 2, Type::Int32, Label::Optional, None),
            ],
            ..Default::default()
        }],
        syntax: Some("proto3".into()),
        ..Default::default()
    }
}

fn foxglove_file(file: &str, message: &str, fields: Vec<FieldDescriptorProto>) -> FileDescriptorProto {
    FileDescriptorProto {
        name: Some(format!("foxglove/{file}")),
        package: Some("foxglove".into()),
        dependency: vec!["google/protobuf/timestamp.proto".into()],
        message_type: vec![DescriptorProto { name: Some(message.into()), field: fields, ..Default::default() }],
        syntax: Some("proto3".into()),
        ..Default::default()
    }
}

const TS: Option<&str> = Some(".google.protobuf.Timestamp");

/// The `FileDescriptorSet` (serialized) of `foxglove.CompressedImage`.
pub fn compressed_image_schema() -> Vec<u8> {
    let file = foxglove_file(
        "CompressedImage.proto",
        "CompressedImage",
        vec![
            field("timestamp", 1, Type::Message, Label::Optional, TS),
            field("frame_id", 4, Type::String, Label::Optional, None),
            field("data", 2, Type::Bytes, Label::Optional, None),
            field("format", 3, Type::String, Label::Optional, None),
        ],
    );
    FileDescriptorSet { file: vec![timestamp_file(), file] }.encode_to_vec()
}

/// The `FileDescriptorSet` (serialized) of `foxglove.CameraCalibration`.
pub fn camera_calibration_schema() -> Vec<u8> {
    let rep = Label::Repeated;
    let file = foxglove_file(
        "CameraCalibration.proto",
        "CameraCalibration",
        vec![
            field("timestamp", 1, Type::Message, Label::Optional, TS),
            field("frame_id", 9, Type::String, Label::Optional, None),
            field("width", 2, Type::Fixed32, Label::Optional, None),
            field("height", 3, Type::Fixed32, Label::Optional, None),
            field("distortion_model", 4, Type::String, Label::Optional, None),
            field("D", 5, Type::Double, rep, None),
            field("K", 6, Type::Double, rep, None),
            field("R", 7, Type::Double, rep, None),
            field("P", 8, Type::Double, rep, None),
        ],
    );
    FileDescriptorSet { file: vec![timestamp_file(), file] }.encode_to_vec()
}

fn put_varint(out: &mut [u8], pos: &mut usize, mut v: u64) -> Option<()> {
    loop {
        let byte = (v & 0x7F) as u8;
        v >>= 7;
        let slot = out.get_mut(*pos)?;
        *pos += 1;
        if v == 0 {
            *slot = byte;
            return Some(());
        }
        *slot = byte | 0x80;
    }
}

fn put_bytes(out: &mut [u8], pos: &mut usize, bytes: &[u8]) -> Option<()> {
    let dst = out.get_mut(*pos..*pos + bytes.len())?;
    dst.copy_from_slice(bytes);
    *pos += bytes.len();
    Some(())
}

fn varint_len(v: u64) -> usize {
    (64 - (v | 1).leading_zeros() as usize).div_ceil(7)
}

/// Writes the protobuf prefix of a `foxglove.CompressedImage` whose `data` is
/// the `payload_len` bytes that follow `buf[..IMAGE_PREFIX_RESERVE]`, so that
/// `buf[start..IMAGE_PREFIX_RESERVE + payload_len]` is the whole message.
/// Returns `start`, or `None` if the prefix does not fit (camera id too long)
/// or `buf` is shorter than the reserve plus the payload.
pub fn write_image_prefix(buf: &mut [u8], realtime_ns: i64, frame_id: &str, payload_len: usize) -> Option<usize> {
    if buf.len() < IMAGE_PREFIX_RESERVE + payload_len {
        return None;
    }
    let mut tmp = [0u8; IMAGE_PREFIX_RESERVE];
    let mut n = 0;
    let ts = timestamp(realtime_ns);
    let secs = ts.seconds as u64;
    let nanos = ts.nanos as u64;
    let mut ts_len = 0;
    if secs != 0 {
        ts_len += 1 + varint_len(secs);
    }
    if nanos != 0 {
        ts_len += 1 + varint_len(nanos);
    }
    put_bytes(&mut tmp, &mut n, &[0x0A])?; // field 1, length-delimited
    put_varint(&mut tmp, &mut n, ts_len as u64)?;
    if secs != 0 {
        put_bytes(&mut tmp, &mut n, &[0x08])?;
        put_varint(&mut tmp, &mut n, secs)?;
    }
    if nanos != 0 {
        put_bytes(&mut tmp, &mut n, &[0x10])?;
        put_varint(&mut tmp, &mut n, nanos)?;
    }
    if !frame_id.is_empty() {
        put_bytes(&mut tmp, &mut n, &[0x22])?; // field 4
        put_varint(&mut tmp, &mut n, frame_id.len() as u64)?;
        put_bytes(&mut tmp, &mut n, frame_id.as_bytes())?;
    }
    put_bytes(&mut tmp, &mut n, &[0x1A])?; // field 3
    put_varint(&mut tmp, &mut n, IMAGE_FORMAT.len() as u64)?;
    put_bytes(&mut tmp, &mut n, IMAGE_FORMAT.as_bytes())?;
    put_bytes(&mut tmp, &mut n, &[0x12])?; // field 2
    put_varint(&mut tmp, &mut n, payload_len as u64)?;
    let start = IMAGE_PREFIX_RESERVE - n;
    buf[start..IMAGE_PREFIX_RESERVE].copy_from_slice(&tmp[..n]);
    Some(start)
}

/// A `foxglove.CompressedImage` decoded in place.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CompressedImageView<'a> {
    /// `timestamp` as ns since the epoch, if present.
    pub timestamp_ns: Option<i64>,
    /// `frame_id`.
    pub frame_id: &'a str,
    /// `format`.
    pub format: &'a str,
    /// `data`: borrowed from the input.
    pub data: &'a [u8],
}

/// Why a protobuf message did not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// The input ended inside a field.
    #[error("protobuf message ends inside field {field}")]
    Truncated {
        /// The field number being read (0 while reading a tag).
        field: u64,
    },
    /// A varint longer than 10 bytes.
    #[error("protobuf varint too long in field {field}")]
    Varint {
        /// The field number.
        field: u64,
    },
    /// A wire type that protobuf 3 does not use.
    #[error("protobuf wire type {wire_type} (field {field}) is not supported")]
    WireType {
        /// The field number.
        field: u64,
        /// The wire type.
        wire_type: u64,
    },
    /// A string field that is not UTF-8.
    #[error("protobuf field {field} is not UTF-8")]
    Utf8 {
        /// The field number.
        field: u64,
    },
}

/// A field number and its value: `Ok(bytes)` or `Err(varint)`.
type Field<'a> = (u64, Result<&'a [u8], u64>);

struct Wire<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Wire<'a> {
    fn varint(&mut self, field: u64) -> Result<u64, WireError> {
        let mut v = 0u64;
        for i in 0..10 {
            let b = *self.buf.get(self.pos).ok_or(WireError::Truncated { field })?;
            self.pos += 1;
            v |= u64::from(b & 0x7F) << (7 * i);
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(WireError::Varint { field })
    }
    fn take(&mut self, n: u64, field: u64) -> Result<&'a [u8], WireError> {
        let n = usize::try_from(n).map_err(|_| WireError::Truncated { field })?;
        let end = self.pos.checked_add(n).ok_or(WireError::Truncated { field })?;
        let s = self.buf.get(self.pos..end).ok_or(WireError::Truncated { field })?;
        self.pos = end;
        Ok(s)
    }
    /// Next (field, value): varints as `Err(v)`, bytes (fixed or length-delimited) as `Ok(slice)`.
    fn next_field(&mut self) -> Option<Result<Field<'a>, WireError>> {
        if self.pos >= self.buf.len() {
            return None;
        }
        Some((|| {
            let key = self.varint(0)?;
            let (field, wt) = (key >> 3, key & 7);
            let value = match wt {
                0 => Err(self.varint(field)?),
                1 => Ok(self.take(8, field)?),
                2 => {
                    let n = self.varint(field)?;
                    Ok(self.take(n, field)?)
                }
                5 => Ok(self.take(4, field)?),
                _ => {
                    return Err(WireError::WireType { field, wire_type: wt });
                }
            };
            Ok((field, value))
        })())
    }
}

fn utf8(bytes: &[u8], field: u64) -> Result<&str, WireError> {
    std::str::from_utf8(bytes).map_err(|_| WireError::Utf8 { field })
}

/// Decodes a `foxglove.CompressedImage` without copying or allocating; unknown
/// fields are skipped, as protobuf requires.
pub fn parse_compressed_image(msg: &[u8]) -> Result<CompressedImageView<'_>, WireError> {
    let mut view = CompressedImageView { timestamp_ns: None, frame_id: "", format: "", data: &[] };
    let mut w = Wire { buf: msg, pos: 0 };
    while let Some(f) = w.next_field() {
        match f? {
            (1, Ok(ts)) => {
                let (mut secs, mut nanos) = (0i64, 0i64);
                let mut t = Wire { buf: ts, pos: 0 };
                while let Some(g) = t.next_field() {
                    match g? {
                        (1, Err(v)) => secs = v as i64,
                        (2, Err(v)) => nanos = i64::from(v as i32),
                        _ => {}
                    }
                }
                view.timestamp_ns = Some(secs.saturating_mul(1_000_000_000).saturating_add(nanos));
            }
            (2, Ok(data)) => view.data = data,
            (3, Ok(s)) => view.format = utf8(s, 3)?,
            (4, Ok(s)) => view.frame_id = utf8(s, 4)?,
            _ => {}
        }
    }
    Ok(view)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn descriptors_decode_and_name_the_foxglove_types() {
        let set = FileDescriptorSet::decode(compressed_image_schema().as_slice()).unwrap();
        assert_eq!(set.file.len(), 2);
        assert_eq!(set.file[1].package(), "foxglove");
        assert_eq!(set.file[1].message_type[0].name(), "CompressedImage");
        let numbers: Vec<i32> = set.file[1].message_type[0].field.iter().map(|f| f.number()).collect();
        assert_eq!(numbers, vec![1, 4, 2, 3]);
        let cal = FileDescriptorSet::decode(camera_calibration_schema().as_slice()).unwrap();
        assert_eq!(cal.file[1].message_type[0].field.len(), 9);
    }

    #[test]
    fn json_names_are_camel_case() {
        assert_eq!(json_name("frame_id"), "frameId");
        assert_eq!(json_name("distortion_model"), "distortionModel");
    }

    #[test]
    fn calibration_round_trips_through_prost() {
        let k = [1.0, 0.0, 2.0, 0.0, 3.0, 4.0, 0.0, 0.0, 1.0];
        let c = camera_calibration(&k, &[0.0; 8], 640, 480, "c", -1);
        assert_eq!(c.distortion_model, "rational_polynomial");
        assert_eq!(c.timestamp, Some(prost_types::Timestamp { seconds: -1, nanos: 999_999_999 }));
        let buf = encode_calibration(&c);
        assert_eq!(CameraCalibration::decode(buf.as_slice()).unwrap(), c);
    }

    proptest! {
        #[test]
        fn prefix_plus_payload_equals_prost_encoding(
            ns in -4_000_000_000_000_000_000i64..4_000_000_000_000_000_000,
            id in "[a-z0-9_-]{0,24}",
            payload in proptest::collection::vec(any::<u8>(), 0..3000),
        ) {
            let mut buf = vec![0u8; IMAGE_PREFIX_RESERVE];
            buf.extend_from_slice(&payload);
            let start = write_image_prefix(&mut buf, ns, &id, payload.len()).unwrap();
            let ours = &buf[start..];
            let decoded = CompressedImage::decode(ours).unwrap();
            prop_assert_eq!(&decoded.data, &payload);
            prop_assert_eq!(&decoded.frame_id, &id);
            prop_assert_eq!(decoded.format.as_str(), IMAGE_FORMAT);
            let ts = decoded.timestamp.unwrap_or_default();
            prop_assert_eq!(ts, timestamp(ns));
            // And our zero-copy parser agrees with prost on prost's own encoding.
            let theirs = CompressedImage {
                timestamp: Some(timestamp(ns)), frame_id: id.clone(), data: payload.clone(),
                format: IMAGE_FORMAT.into(),
            }.encode_to_vec();
            let view = parse_compressed_image(&theirs).unwrap();
            prop_assert_eq!(view.data, payload.as_slice());
            prop_assert_eq!(view.frame_id, id.as_str());
            prop_assert_eq!(view.timestamp_ns, Some(ns));
        }

        #[test]
        fn parser_never_panics_on_garbage(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let _ = parse_compressed_image(&bytes);
        }
    }
}
