//! Byte-level access to the fixed-size V4L2 structs carried by FUSE ioctls.
//!
//! FUSE hands a restricted ioctl's argument over as the bytes of the struct
//! (`_IOC_SIZE(cmd)` of them); this module turns those bytes into the
//! bindgen structs of `v4l2-sys` and back. This is the emulator's only
//! `unsafe` besides the client-memory access in `fs.rs`.

use std::mem::size_of;
use v4l::v4l_sys as sys;

/// Plain-old-data V4L2 structs: every bit pattern is a valid value (integers,
/// arrays of integers, raw pointers, and unions of those), so reading one from
/// arbitrary bytes is sound.
///
/// # Safety
/// Implement only for `#[repr(C)]` structs made of integers, raw pointers,
/// arrays and unions of those.
pub(crate) unsafe trait Pod: Copy {}

// SAFETY: all of these are bindgen-generated #[repr(C)] structs of integers,
// integer arrays, raw pointers and unions of those.
unsafe impl Pod for sys::v4l2_capability {}
unsafe impl Pod for sys::v4l2_fmtdesc {}
unsafe impl Pod for sys::v4l2_frmsizeenum {}
unsafe impl Pod for sys::v4l2_frmivalenum {}
unsafe impl Pod for sys::v4l2_format {}
unsafe impl Pod for sys::v4l2_streamparm {}
unsafe impl Pod for sys::v4l2_queryctrl {}
unsafe impl Pod for sys::v4l2_query_ext_ctrl {}
unsafe impl Pod for sys::v4l2_querymenu {}
unsafe impl Pod for sys::v4l2_control {}
unsafe impl Pod for sys::v4l2_ext_controls {}
unsafe impl Pod for sys::v4l2_ext_control {}
unsafe impl Pod for sys::v4l2_requestbuffers {}
unsafe impl Pod for sys::v4l2_buffer {}
unsafe impl Pod for sys::v4l2_input {}
unsafe impl Pod for i32 {}
unsafe impl Pod for u32 {}

/// A zeroed struct.
pub(crate) fn zeroed<T: Pod>() -> T {
    // SAFETY: T is Pod, so the all-zero pattern is a valid value.
    unsafe { std::mem::zeroed() }
}

/// Reads a struct from the start of `bytes`; `None` when there are too few.
pub(crate) fn read<T: Pod>(bytes: &[u8]) -> Option<T> {
    if bytes.len() < size_of::<T>() {
        return None;
    }
    // SAFETY: bytes holds at least size_of::<T>() bytes and T is Pod; the read
    // is unaligned-safe.
    Some(unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) })
}

/// The bytes of a struct.
pub(crate) fn bytes<T: Pod>(v: &T) -> Vec<u8> {
    // SAFETY: v is a valid T, T is Pod (no padding reads matter: bindgen
    // structs of V4L2 have explicit reserved fields; any padding bytes are
    // copied as-is, which the kernel ABI allows).
    unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), size_of::<T>()) }.to_vec()
}

/// Copies a Rust string into a fixed, NUL-terminated byte array.
pub(crate) fn put_str<const N: usize>(dst: &mut [u8; N], s: &str) {
    let b = s.as_bytes();
    let n = b.len().min(N.saturating_sub(1));
    for (i, slot) in dst.iter_mut().enumerate() {
        *slot = if i < n { b[i] } else { 0 };
    }
}

/// Copies a Rust string into a fixed, NUL-terminated C `char` array.
pub(crate) fn put_cstr<const N: usize>(dst: &mut [std::os::raw::c_char; N], s: &str) {
    let b = s.as_bytes();
    let n = b.len().min(N.saturating_sub(1));
    for (i, slot) in dst.iter_mut().enumerate() {
        *slot = if i < n { b[i] as std::os::raw::c_char } else { 0 };
    }
}
