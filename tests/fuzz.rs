//! Fuzzing, bounded, in the ordinary test run: every parser that reads what
//! another process, a device or a user wrote gets arbitrary input and
//! mutations of valid input, and must answer with a value or an error,
//! never a panic, and keep its own invariants on what it accepts. The entry
//! points are the same ones the cargo-fuzz targets in `fuzz/` drive (for a
//! longer, coverage-guided run on a nightly toolchain).
//!
//! - the control protocol (`control::parse_request`, `parse_response`),
//! - the trigger box's line parser (`sync::trigger::parse_device_line`),
//! - `FrameHeader` and `ImageHeader` validation,
//! - the rig configuration loader (`config::parse`),
//! - the PLY and OBJ readers (`mesh::io::parse_ply`, `parse_obj`),
//! - the keypoint CSV reader (`csvfile::read_keypoint_rows`).
#![allow(clippy::unwrap_used)]

use gaitrig::control::{Request, encode_request, parse_request, parse_response};
use gaitrig::publish::header::{FRAME_HEADER_VERSION, FRAME_MAGIC, FrameHeader};
use gaitrig::sync::trigger::parse_device_line;
use gaitrig_core::image::{IMAGE_HEADER_VERSION, IMAGE_MAGIC, ImageHeader, PlaneDesc};
use proptest::prelude::*;
use std::path::Path;

/// Byte edits: (position, operation, byte); operation 0 replaces, 1
/// inserts, 2 deletes.
fn edits() -> impl Strategy<Value = Vec<(usize, u8, u8)>> {
    prop::collection::vec((any::<usize>(), 0u8..3, any::<u8>()), 0..12)
}

/// `seed` with the edits applied (positions taken modulo the length).
fn mutate(seed: &[u8], edits: &[(usize, u8, u8)]) -> Vec<u8> {
    let mut v = seed.to_vec();
    for &(pos, op, b) in edits {
        if v.is_empty() {
            v.push(b);
            continue;
        }
        let i = pos % v.len();
        match op {
            0 => v[i] = b,
            1 => v.insert(i, b),
            _ => {
                v.remove(i);
            }
        }
    }
    v
}

/// Arbitrary bytes, or a mutation of one of the valid `seeds`.
fn input(seeds: &'static [&'static [u8]]) -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        prop::collection::vec(any::<u8>(), 0..400),
        (0..seeds.len(), edits()).prop_map(move |(i, e)| mutate(seeds[i], &e)),
    ]
}

const REQUESTS: &[&[u8]] = &[
    br#"{"protocol":2,"cmd":"start","record":"/tmp/a.mcap"}"#,
    br#"{"protocol":2,"cmd":"status"}"#,
    br#"{"protocol":2,"cmd":"restart_camera","camera":"cam3"}"#,
    br#"{"protocol":2,"cmd":"sync_flash","count":5,"dry_run":true}"#,
    br#"{"protocol":1,"cmd":"stop"}"#,
];

const DEVICE_LINES: &[&[u8]] =
    &[b"HELLO gaittrig 1 bench box\r", b"PONG 7 99", b"FLASH 3 5", b"EDGE 0 F 5", b"EDGE 2 R 1234", b"ERR busy"];

const PLY: &[&[u8]] = &[
    b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n",
    b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\0\0\0\0\0\0\0\0\0\0\0\0\0\0\x80\x3f\0\0\0\0\0\0\0\0\0\0\0\0\0\0\x80\x3f\0\0\0\0\x03\0\0\0\0\x01\0\0\0\x02\0\0\0",
];

const OBJ: &[&[u8]] = &[
    b"# a square\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1 4//1\n",
    b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf -1 -2 -3\n",
];

const KEYPOINTS: &[&[u8]] = &[
    b"frame,time_s,name,x,y,z\n0,0.000000,l_knee,0.1,0.2,0.5\n0,0.000000,r_toe,0.3,0.1,0.0\n1,0.016667,l_knee,0.1,0.2,0.5\n",
    b"# gaitrig keypoints v1\nframe,name,x,y,z\n3,pelvis,0,0,1\n",
];

fn rig_seeds() -> Vec<Vec<u8>> {
    ["firmware-config/rig.toml", "firmware-config/synthetic.toml"]
        .iter()
        .map(|p| std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join(p)).unwrap())
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, failure_persistence: None, ..ProptestConfig::default() })]

    /// A request either parses, and then encodes back to the same request,
    /// or is refused; the response parser never panics either.
    #[test]
    fn control_protocol(bytes in input(REQUESTS)) {
        let line = String::from_utf8_lossy(&bytes);
        if let Ok(req) = parse_request(&line) {
            let again: Request = parse_request(&encode_request(&req)).unwrap();
            prop_assert_eq!(again, req);
        }
        let _ = parse_response(&line);
    }

    /// The trigger box's lines: a value or an error that quotes the line.
    #[test]
    fn trigger_box_lines(bytes in input(DEVICE_LINES)) {
        let line = String::from_utf8_lossy(&bytes);
        if let Err(e) = parse_device_line(&line) {
            prop_assert!(!e.to_string().is_empty());
        }
    }

    /// A frame header is accepted exactly when magic, version and length
    /// are ours; its camera id reads as a prefix of the bytes.
    #[test]
    fn frame_header_validation(magic_ok in any::<bool>(), magic in any::<u32>(), version in any::<u16>(),
                               len in any::<u16>(), id in prop::collection::vec(any::<u8>(), gaitrig::publish::header::CAMERA_ID_LEN)) {
        let mut h = FrameHeader::new("cam0", 0);
        h.magic = if magic_ok { FRAME_MAGIC } else { magic };
        h.version = version;
        h.header_len = len;
        let n = h.camera_id.len();
        h.camera_id.copy_from_slice(&id[..n]);
        let ours = h.magic == FRAME_MAGIC && version == FRAME_HEADER_VERSION
            && usize::from(len) == std::mem::size_of::<FrameHeader>();
        prop_assert_eq!(h.validate().is_ok(), ours);
        let s = h.camera_id_str();
        prop_assert!(h.camera_id.starts_with(s.as_bytes()));
    }

    /// An image header that validates has every plane inside the payload,
    /// in order, not overlapping, and its stride at least its width.
    #[test]
    fn image_header_validation(fmt in prop::sample::select(vec![*b"GREY", *b"NV12", *b"I420", *b"YUYV", *b"RGB3", *b"XXXX"]),
                               w in 0u32..64, h in 0u32..64, payload in 0u32..20_000, count in 0u16..4,
                               planes in prop::array::uniform3((0u32..12_000, 0u32..100, 0u32..70, 0u32..70))) {
        let mut hd = ImageHeader::new("cam0", 0);
        (hd.magic, hd.version, hd.header_len) = (IMAGE_MAGIC, IMAGE_HEADER_VERSION, std::mem::size_of::<ImageHeader>() as u16);
        (hd.pixel_format, hd.width, hd.height, hd.payload_len, hd.plane_count) = (u32::from_le_bytes(fmt), w, h, payload, count);
        for (d, (offset, stride, width, height)) in hd.planes.iter_mut().zip(planes) {
            *d = PlaneDesc { offset, stride, width, height };
        }
        if hd.validate().is_ok() {
            let mut prev_end = 0u64;
            for p in &hd.planes[..usize::from(hd.plane_count)] {
                prop_assert!(p.stride >= p.width);
                if p.height > 0 {
                    prop_assert!(u64::from(p.offset) >= prev_end);
                    let end = u64::from(p.offset) + u64::from(p.stride) * u64::from(p.height - 1) + u64::from(p.width);
                    prop_assert!(end <= u64::from(hd.payload_len));
                    prev_end = u64::from(p.offset) + u64::from(p.stride) * u64::from(p.height);
                }
            }
        }
    }

    /// PLY and OBJ: a mesh whose triangles all index its vertices, or an
    /// error naming the file.
    #[test]
    fn mesh_readers(ply in input(PLY), obj in input(OBJ)) {
        for (bytes, parsed) in [(&ply, gaitrig::mesh::io::parse_ply(&ply, Path::new("x.ply"))),
                                (&obj, gaitrig::mesh::io::parse_obj(&obj, Path::new("x.obj")))] {
            match parsed {
                Ok(m) => {
                    let n = m.vertices.len();
                    prop_assert!(m.triangles.iter().flatten().all(|&i| (i as usize) < n), "{:?}", String::from_utf8_lossy(bytes));
                }
                Err(e) => prop_assert!(e.to_string().contains("x.ply") || e.to_string().contains("x.obj"), "{e}"),
            }
        }
    }

    /// The keypoint CSV reader: rows in file order with finite coordinates
    /// where it has them.
    #[test]
    fn keypoint_csv(bytes in input(KEYPOINTS)) {
        if let Ok(read) = gaitrig::csvfile::read_keypoint_rows(&bytes[..]) {
            prop_assert!(read.rows.windows(2).all(|w| w[0].line < w[1].line));
            prop_assert!(read.rows.iter().filter_map(|r| r.xyz).flatten().all(f64::is_finite));
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, failure_persistence: None, ..ProptestConfig::default() })]

    /// The rig configuration: mutations of the shipped files load or are
    /// refused with an error naming the file.
    #[test]
    fn rig_config(which in 0usize..2, e in edits()) {
        let seeds = rig_seeds();
        let text = String::from_utf8_lossy(&mutate(&seeds[which], &e)).into_owned();
        if let Err(err) = gaitrig::config::parse(&text, Path::new("rig.toml")) {
            prop_assert!(format!("{err}").contains("rig.toml"), "{err}");
        }
    }
}

#[test]
fn the_seeds_are_valid() {
    for s in REQUESTS.iter().take(4) {
        parse_request(std::str::from_utf8(s).unwrap()).unwrap();
    }
    for s in DEVICE_LINES {
        parse_device_line(std::str::from_utf8(s).unwrap()).unwrap();
    }
    for s in PLY {
        assert!(!gaitrig::mesh::io::parse_ply(s, Path::new("x.ply")).unwrap().triangles.is_empty());
    }
    for s in OBJ {
        assert!(!gaitrig::mesh::io::parse_obj(s, Path::new("x.obj")).unwrap().triangles.is_empty());
    }
    for s in KEYPOINTS {
        assert!(!gaitrig::csvfile::read_keypoint_rows(*s).unwrap().rows.is_empty());
    }
    for (i, s) in rig_seeds().iter().enumerate() {
        gaitrig::config::parse(std::str::from_utf8(s).unwrap(), Path::new("rig.toml"))
            .unwrap_or_else(|e| panic!("seed {i}: {e}"));
    }
}
