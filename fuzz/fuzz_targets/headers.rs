//! FrameHeader and ImageHeader validation on headers made of arbitrary bytes.
#![no_main]
use gaitrig::publish::header::FrameHeader;
use gaitrig_core::image::{ImageHeader, PlaneDesc};
fn u32_at(d: &[u8], i: usize) -> u32 {
    let mut b = [0u8; 4];
    for (j, x) in b.iter_mut().enumerate() {
        *x = d.get(i * 4 + j).copied().unwrap_or(0);
    }
    u32::from_le_bytes(b)
}
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let mut f = FrameHeader::new("cam0", 0);
    (f.magic, f.version, f.header_len) = (u32_at(data, 0), u32_at(data, 1) as u16, u32_at(data, 2) as u16);
    let _ = f.validate();
    let _ = f.camera_id_str();
    let mut h = ImageHeader::new("cam0", 0);
    h.magic = u32_at(data, 0);
    h.pixel_format = u32_at(data, 3);
    (h.width, h.height, h.payload_len, h.plane_count) = (u32_at(data, 4), u32_at(data, 5), u32_at(data, 6), u32_at(data, 7) as u16);
    for (k, p) in h.planes.iter_mut().enumerate() {
        *p = PlaneDesc { offset: u32_at(data, 8 + 4 * k), stride: u32_at(data, 9 + 4 * k), width: u32_at(data, 10 + 4 * k), height: u32_at(data, 11 + 4 * k) };
    }
    let _ = h.validate();
});
