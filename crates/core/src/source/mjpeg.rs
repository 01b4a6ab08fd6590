//! Cheap MJPEG checks for the capture path: image dimensions from the frame
//! header (SOF marker) and a completeness check (SOI ... EOI), without
//! decoding.
//!
//! ```
//! use gaitrig_core::source::mjpeg;
//! assert_eq!(mjpeg::dimensions(&[0xFF, 0xD8, 0xFF, 0xD9]), None);
//! assert!(!mjpeg::looks_complete(&[0xFF, 0xD8, 0x00]));
//! ```

/// Width and height from the first SOF marker, if the data has one.
pub fn dimensions(data: &[u8]) -> Option<(u32, u32)> {
    if data.len() < 4 || data[0] != 0xFF || data[1] != 0xD8 {
        return None;
    }
    let mut i = 2;
    while i + 4 <= data.len() {
        if data[i] != 0xFF {
            i += 1;
            continue;
        }
        let marker = data[i + 1];
        if marker == 0xFF {
            i += 1;
            continue;
        }
        if marker == 0xD8 || (0xD0..=0xD7).contains(&marker) || marker == 0x01 {
            i += 2;
            continue;
        }
        if marker == 0xD9 || marker == 0xDA {
            return None;
        }
        let len = u16::from_be_bytes([data[i + 2], data[i + 3]]) as usize;
        if matches!(marker, 0xC0..=0xC3 | 0xC5..=0xC7 | 0xC9..=0xCB | 0xCD..=0xCF) {
            if i + 9 > data.len() {
                return None;
            }
            let h = u16::from_be_bytes([data[i + 5], data[i + 6]]) as u32;
            let w = u16::from_be_bytes([data[i + 7], data[i + 8]]) as u32;
            return Some((w, h));
        }
        i += 2 + len;
    }
    None
}

/// Whether the data starts with SOI and ends with EOI (trailing zero padding,
/// which some UVC firmwares add, is allowed).
pub fn looks_complete(data: &[u8]) -> bool {
    let end = data.iter().rposition(|&b| b != 0).map(|p| p + 1).unwrap_or(0);
    end >= 4 && data[0] == 0xFF && data[1] == 0xD8 && data[end - 2] == 0xFF && data[end - 1] == 0xD9
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_dimensions_of_a_real_jpeg() {
        let rgb = vec![128u8; 64 * 48 * 3];
        let img = turbojpeg::Image {
            pixels: rgb.as_slice(),
            width: 64,
            pitch: 64 * 3,
            height: 48,
            format: turbojpeg::PixelFormat::RGB,
        };
        let jpeg = turbojpeg::compress(img, 80, turbojpeg::Subsamp::Sub2x1).unwrap().to_vec();
        assert_eq!(dimensions(&jpeg), Some((64, 48)));
        assert!(looks_complete(&jpeg));
        assert!(!looks_complete(&jpeg[..jpeg.len() / 2]));
        let mut padded = jpeg.clone();
        padded.extend_from_slice(&[0, 0, 0]);
        assert!(looks_complete(&padded));
    }
}
