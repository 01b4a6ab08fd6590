//! MJPEG frames as browser-ready JPEG: many UVC cameras leave the Huffman
//! tables out of their MJPEG frames (the stream's format says "the standard
//! tables of JPEG Annex K.3"), which a browser's JPEG decoder does not
//! assume. [`browser_jpeg`] leaves a frame that has its tables as it is and
//! puts the standard tables in front of the scan of one that has none, the
//! same rewrite as FFmpeg's `mjpeg2jpeg` filter.
//!
//! Only the marker segments before the scan are read; nothing is decoded.
//! A buffer that is not a JPEG (no SOI, a segment running past the end, no
//! scan) is refused with [`JpegError`], never sent to a browser.
//!
//! ```
//! use gaitrig_ui::jpeg::{browser_jpeg, has_huffman_tables};
//! // SOI, an APP0 segment of 2 bytes of payload, SOS header, one entropy byte, EOI.
//! let frame = [0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x04, 0x00, 0x00, 0xFF, 0xDA, 0x00, 0x02, 0x12, 0xFF, 0xD9];
//! assert!(!has_huffman_tables(&frame).unwrap());
//! let fixed = browser_jpeg(&frame).unwrap();
//! assert!(has_huffman_tables(&fixed).unwrap());
//! assert_eq!(fixed.len(), frame.len() + 420);
//! ```

use std::borrow::Cow;

/// Why a buffer cannot be shown as a JPEG.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum JpegError {
    /// It does not start with SOI (FF D8).
    #[error("not a JPEG: no start-of-image marker")]
    NoSoi,
    /// A marker segment is cut off or malformed.
    #[error("JPEG marker segment malformed or cut off at byte {offset}")]
    Truncated {
        /// Where the bad segment starts.
        offset: usize,
    },
    /// No start-of-scan marker before the end.
    #[error("JPEG has no scan")]
    NoScan,
}

/// One DHT segment holding the four standard tables of JPEG Annex K.3
/// (luminance and chrominance, DC and AC), 420 bytes with its marker.
pub const STANDARD_DHT: [u8; 420] = [
    0xff, 0xc4, 0x01, 0xa2, 0x00, 0x00, 0x01, 0x05, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0a, 0x0b, 0x10, 0x00, 0x02, 0x01, 0x03,
    0x03, 0x02, 0x04, 0x03, 0x05, 0x05, 0x04, 0x04, 0x00, 0x00, 0x01, 0x7d, 0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05,
    0x12, 0x21, 0x31, 0x41, 0x06, 0x13, 0x51, 0x61, 0x07, 0x22, 0x71, 0x14, 0x32, 0x81, 0x91, 0xa1, 0x08, 0x23, 0x42,
    0xb1, 0xc1, 0x15, 0x52, 0xd1, 0xf0, 0x24, 0x33, 0x62, 0x72, 0x82, 0x09, 0x0a, 0x16, 0x17, 0x18, 0x19, 0x1a, 0x25,
    0x26, 0x27, 0x28, 0x29, 0x2a, 0x34, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49,
    0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74,
    0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89, 0x8a, 0x92, 0x93, 0x94, 0x95, 0x96,
    0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7,
    0xb8, 0xb9, 0xba, 0xc2, 0xc3, 0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8,
    0xd9, 0xda, 0xe1, 0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf1, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7,
    0xf8, 0xf9, 0xfa, 0x01, 0x00, 0x03, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x00, 0x00, 0x00, 0x00,
    0x00, 0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0a, 0x0b, 0x11, 0x00, 0x02, 0x01, 0x02, 0x04,
    0x04, 0x03, 0x04, 0x07, 0x05, 0x04, 0x04, 0x00, 0x01, 0x02, 0x77, 0x00, 0x01, 0x02, 0x03, 0x11, 0x04, 0x05, 0x21,
    0x31, 0x06, 0x12, 0x41, 0x51, 0x07, 0x61, 0x71, 0x13, 0x22, 0x32, 0x81, 0x08, 0x14, 0x42, 0x91, 0xa1, 0xb1, 0xc1,
    0x09, 0x23, 0x33, 0x52, 0xf0, 0x15, 0x62, 0x72, 0xd1, 0x0a, 0x16, 0x24, 0x34, 0xe1, 0x25, 0xf1, 0x17, 0x18, 0x19,
    0x1a, 0x26, 0x27, 0x28, 0x29, 0x2a, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49,
    0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74,
    0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x82, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89, 0x8a, 0x92, 0x93, 0x94, 0x95,
    0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6,
    0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3, 0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7,
    0xd8, 0xd9, 0xda, 0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8,
    0xf9, 0xfa,
];

/// Where the scan starts and whether a DHT segment comes before it.
fn scan_position(data: &[u8]) -> Result<(usize, bool), JpegError> {
    if data.len() < 4 || data[0] != 0xFF || data[1] != 0xD8 {
        return Err(JpegError::NoSoi);
    }
    let mut i = 2;
    let mut dht = false;
    loop {
        // Fill bytes (0xFF repeated) may come before a marker.
        while i + 1 < data.len() && data[i] == 0xFF && data[i + 1] == 0xFF {
            i += 1;
        }
        if i + 2 > data.len() {
            return Err(JpegError::NoScan);
        }
        if data[i] != 0xFF {
            return Err(JpegError::Truncated { offset: i });
        }
        let marker = data[i + 1];
        match marker {
            0xDA => return Ok((i, dht)),
            0xD9 => return Err(JpegError::NoScan),
            // Markers without a length.
            0x01 | 0xD0..=0xD7 => {
                i += 2;
                continue;
            }
            _ => {}
        }
        if i + 4 > data.len() {
            return Err(JpegError::Truncated { offset: i });
        }
        let len = usize::from(data[i + 2]) << 8 | usize::from(data[i + 3]);
        if len < 2 || i + 2 + len > data.len() {
            return Err(JpegError::Truncated { offset: i });
        }
        if marker == 0xC4 {
            dht = true;
        }
        i += 2 + len;
    }
}

/// Whether the frame carries its own Huffman tables before the scan.
pub fn has_huffman_tables(data: &[u8]) -> Result<bool, JpegError> {
    scan_position(data).map(|(_, dht)| dht)
}

/// The frame as a browser can decode it: as it is when it has Huffman
/// tables, else with [`STANDARD_DHT`] inserted before its scan.
pub fn browser_jpeg(data: &[u8]) -> Result<Cow<'_, [u8]>, JpegError> {
    let (sos, dht) = scan_position(data)?;
    if dht {
        return Ok(Cow::Borrowed(data));
    }
    let mut out = Vec::with_capacity(data.len() + STANDARD_DHT.len());
    out.extend_from_slice(&data[..sos]);
    out.extend_from_slice(&STANDARD_DHT);
    out.extend_from_slice(&data[sos..]);
    Ok(Cow::Owned(out))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A real JPEG from libjpeg-turbo (which writes the standard tables).
    fn encoded(w: usize, h: usize) -> Vec<u8> {
        let pixels: Vec<u8> = (0..w * h * 3).map(|i| ((i * 7919) % 251) as u8).collect();
        let img = turbojpeg::Image {
            pixels: pixels.as_slice(),
            width: w,
            pitch: w * 3,
            height: h,
            format: turbojpeg::PixelFormat::RGB,
        };
        turbojpeg::compress(img, 85, turbojpeg::Subsamp::Sub2x1).unwrap().to_vec()
    }

    /// The frame without its DHT segments, as a UVC camera sends MJPEG.
    fn strip_dht(data: &[u8]) -> Vec<u8> {
        let (sos, _) = scan_position(data).unwrap();
        let mut out = data[..2].to_vec();
        let mut i = 2;
        while i < sos {
            let len = usize::from(data[i + 2]) << 8 | usize::from(data[i + 3]);
            if data[i + 1] != 0xC4 {
                out.extend_from_slice(&data[i..i + 2 + len]);
            }
            i += 2 + len;
        }
        out.extend_from_slice(&data[sos..]);
        out
    }

    fn decode(data: &[u8]) -> Result<Vec<u8>, turbojpeg::Error> {
        let img: turbojpeg::Image<Vec<u8>> = turbojpeg::decompress(data, turbojpeg::PixelFormat::RGB)?;
        Ok(img.pixels)
    }

    #[test]
    fn a_frame_with_tables_is_left_alone() {
        let j = encoded(64, 48);
        assert!(has_huffman_tables(&j).unwrap());
        assert!(matches!(browser_jpeg(&j).unwrap(), Cow::Borrowed(_)));
    }

    #[test]
    fn a_stripped_frame_decodes_to_the_same_pixels_once_the_standard_tables_are_back() {
        let j = encoded(96, 64);
        let stripped = strip_dht(&j);
        assert!(!has_huffman_tables(&stripped).unwrap());
        assert!(stripped.len() < j.len());
        let fixed = browser_jpeg(&stripped).unwrap();
        assert_eq!(decode(&fixed).unwrap(), decode(&j).unwrap());
    }

    #[test]
    fn not_a_jpeg_is_refused() {
        assert_eq!(browser_jpeg(b"GIF89a..."), Err(JpegError::NoSoi));
        assert_eq!(browser_jpeg(&[0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x40, 0x00]), Err(JpegError::Truncated { offset: 2 }));
        assert_eq!(browser_jpeg(&[0xFF, 0xD8, 0xFF, 0xD9]), Err(JpegError::NoScan));
        assert_eq!(browser_jpeg(&[0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x02]), Err(JpegError::NoScan));
    }

    proptest! {
        /// Any bytes at all: an answer, never a panic, and an accepted frame
        /// always ends up with tables before the same scan.
        #[test]
        fn arbitrary_bytes_never_panic(mut data in proptest::collection::vec(any::<u8>(), 0..300), soi in any::<bool>()) {
            if soi && data.len() >= 2 {
                data[0] = 0xFF;
                data[1] = 0xD8;
            }
            if let Ok(out) = browser_jpeg(&data) {
                prop_assert!(has_huffman_tables(&out).unwrap());
                let (sos_in, _) = scan_position(&data).unwrap();
                let (sos_out, _) = scan_position(&out).unwrap();
                prop_assert_eq!(&data[sos_in..], &out[sos_out..]);
            }
        }
    }
}
