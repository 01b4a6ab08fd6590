//! MJPEG decoding to planar YUV with libjpeg-turbo (TurboJPEG API), straight
//! into the padded [`SrcPlane`]s the remap kernels read. The only unsafe code
//! of the undistortion path besides the AVX2 kernel lives here: the FFI calls.

use super::UndistortError;
use super::remap::SrcPlane;
use turbojpeg::raw;

pub use gaitrig_core::image::Subsampling;

/// The subsampling of TurboJPEG's `TJSAMP_*` code.
fn subsampling_from_tj(v: i32) -> Option<Subsampling> {
    Some(match v {
        0 => Subsampling::S444,
        1 => Subsampling::S422,
        2 => Subsampling::S420,
        3 => Subsampling::Gray,
        4 => Subsampling::S440,
        _ => return None,
    })
}

/// What a JPEG's header says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JpegInfo {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Chroma subsampling.
    pub subsampling: Subsampling,
}

/// A TurboJPEG decompressor handle.
#[derive(Debug)]
pub struct JpegDecoder {
    handle: raw::tjhandle,
}

// SAFETY: a TurboJPEG handle may move between threads; it is used by one at a time (&mut self).
unsafe impl Send for JpegDecoder {}

impl JpegDecoder {
    /// A new decompressor.
    pub fn new() -> Result<JpegDecoder, UndistortError> {
        // SAFETY: plain constructor; null means failure.
        let handle = unsafe { raw::tjInitDecompress() };
        if handle.is_null() {
            return Err(UndistortError::Decoder { message: "tjInitDecompress failed".into() });
        }
        Ok(JpegDecoder { handle })
    }

    fn error(&self) -> String {
        // SAFETY: the handle is valid; the returned string is static or owned by the handle.
        let p = unsafe { raw::tjGetErrorStr2(self.handle) };
        if p.is_null() {
            return "unknown libjpeg-turbo error".into();
        }
        // SAFETY: TurboJPEG returns a NUL-terminated string.
        unsafe { std::ffi::CStr::from_ptr(p) }.to_string_lossy().into_owned()
    }

    /// Reads the header of a JPEG.
    pub fn header(&mut self, jpeg: &[u8]) -> Result<JpegInfo, UndistortError> {
        let (mut w, mut h, mut ss, mut cs) = (0i32, 0i32, 0i32, 0i32);
        // SAFETY: the pointers are valid for the call; jpeg is read-only.
        let r = unsafe {
            raw::tjDecompressHeader3(
                self.handle,
                jpeg.as_ptr(),
                jpeg.len() as libc::c_ulong,
                &mut w,
                &mut h,
                &mut ss,
                &mut cs,
            )
        };
        if r != 0 {
            return Err(UndistortError::Corrupt { message: self.error() });
        }
        let subsampling = subsampling_from_tj(ss)
            .ok_or(UndistortError::Unsupported { what: format!("JPEG subsampling code {ss}") })?;
        Ok(JpegInfo { width: w.max(0) as usize, height: h.max(0) as usize, subsampling })
    }

    /// Decodes `jpeg` into `planes` (one per JPEG plane, sized by
    /// [`Subsampling::plane_size`]) and restores their borders.
    pub fn decode(&mut self, jpeg: &[u8], info: &JpegInfo, planes: &mut [SrcPlane]) -> Result<(), UndistortError> {
        let n = info.subsampling.planes();
        if planes.len() < n {
            return Err(UndistortError::Unsupported { what: format!("{} planes for {n}", planes.len()) });
        }
        for (i, p) in planes.iter().enumerate().take(n) {
            let (pw, ph) = info.subsampling.plane_size(i, info.width, info.height);
            if p.width != pw || p.height != ph {
                return Err(UndistortError::SizeMismatch {
                    expected: (p.width as u32, p.height as u32),
                    got: (pw as u32, ph as u32),
                });
            }
        }
        let mut ptrs: [*mut u8; 3] = [std::ptr::null_mut(); 3];
        let mut strides = [0i32; 3];
        for (i, p) in planes.iter_mut().enumerate().take(n) {
            strides[i] = p.stride as i32;
            let Some(img) = p.image_mut() else {
                return Err(UndistortError::Unsupported { what: "a row ring as a whole-frame decode target".into() });
            };
            ptrs[i] = img.as_mut_ptr();
        }
        // SAFETY: each plane pointer addresses at least `stride * (height + PAD_BOTTOM)`
        // bytes and TurboJPEG writes at most the plane width rounded up to the
        // subsampling factor (< PAD_RIGHT extra) and height rounded likewise (< PAD_BOTTOM).
        let r = unsafe {
            raw::tjDecompressToYUVPlanes(
                self.handle,
                jpeg.as_ptr(),
                jpeg.len() as libc::c_ulong,
                ptrs.as_mut_ptr(),
                info.width as i32,
                strides.as_mut_ptr(),
                info.height as i32,
                0,
            )
        };
        for p in planes.iter_mut().take(n) {
            p.restore_border();
        }
        if r != 0 {
            return Err(UndistortError::Corrupt { message: self.error() });
        }
        Ok(())
    }
}

impl Drop for JpegDecoder {
    fn drop(&mut self) {
        // SAFETY: the handle came from tjInitDecompress and is destroyed once.
        unsafe {
            raw::tjDestroy(self.handle);
        }
    }
}
