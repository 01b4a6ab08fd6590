//! Row-by-row planar JPEG decoding through the libjpeg API of the system
//! libjpeg-turbo (the library TurboJPEG wraps, with the same SIMD code), for
//! the fused decode-and-undistort path: [`RawDecoder::begin`] reads the
//! header and starts raw (downsampled, planar) decompression, and
//! [`RawSession::read_imcu`] decodes one iMCU row (8 luma rows for 4:2:2, 16
//! for 4:2:0) into caller-chosen row buffers.
//!
//! libjpeg's fatal errors end in `error_exit`, which must not return. The C
//! shim (`rawjpeg.c`, built by `build.rs`) sets a `jmp_buf` in each of its
//! functions and its `error_exit` longjmps back to it, so no jump crosses a
//! Rust frame: every call returns an error code and a message. Warnings
//! (corrupt data that libjpeg papers over, such as a truncated frame) are
//! errors here too, as in the TurboJPEG path ([`super::jpeg`]).
//!
//! The decoding is the TurboJPEG path's bit for bit (accurate integer IDCT,
//! no upsampling), which the tests check.
//!
//! ```
//! use gaitrig_capture::undistort::rawjpeg::RawDecoder;
//! let mut d = RawDecoder::new().unwrap();
//! assert!(d.begin(b"not a jpeg").is_err());
//! ```

use std::ffi::{CStr, c_char, c_int, c_long, c_uchar, c_ulong};
use std::marker::PhantomData;
use std::ptr::NonNull;

use super::UndistortError;
use super::jpeg::{JpegInfo, Subsampling};

#[repr(C)]
struct GrJpeg {
    _private: [u8; 0],
}

unsafe extern "C" {
    fn gr_jpeg_new() -> *mut GrJpeg;
    fn gr_jpeg_free(g: *mut GrJpeg);
    fn gr_jpeg_message(g: *const GrJpeg) -> *const c_char;
    fn gr_jpeg_warning(g: *const GrJpeg) -> *const c_char;
    fn gr_jpeg_warnings(g: *const GrJpeg) -> c_long;
    #[allow(clippy::too_many_arguments)]
    fn gr_jpeg_begin(
        g: *mut GrJpeg,
        data: *const c_uchar,
        len: c_ulong,
        width: *mut c_int,
        height: *mut c_int,
        color_space: *mut c_int,
        components: *mut c_int,
        factors: *mut c_int,
        imcu_rows: *mut c_int,
        imcu_count: *mut c_int,
    ) -> c_int;
    fn gr_jpeg_read_imcu(g: *mut GrJpeg, rows: *mut *mut *mut u8) -> c_int;
    fn gr_jpeg_finish(g: *mut GrJpeg) -> c_int;
    fn gr_jpeg_abort(g: *mut GrJpeg);
}

/// libjpeg's `JCS_GRAYSCALE`.
const JCS_GRAYSCALE: c_int = 1;
/// libjpeg's `JCS_YCbCr`.
const JCS_YCBCR: c_int = 3;

/// What [`RawDecoder::begin`] found: the image and how its iMCU rows come.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RawInfo {
    /// Size and subsampling.
    pub info: JpegInfo,
    /// Rows of each plane per iMCU row.
    pub imcu_rows: [usize; 3],
    /// Number of iMCU rows.
    pub imcu_count: usize,
}

/// A libjpeg decompressor (see the module docs).
#[derive(Debug)]
pub struct RawDecoder {
    handle: NonNull<GrJpeg>,
}

// SAFETY: the libjpeg state is owned by this handle and used by one thread at a time (&mut self).
unsafe impl Send for RawDecoder {}

impl RawDecoder {
    /// A new decompressor.
    pub fn new() -> Result<RawDecoder, UndistortError> {
        // SAFETY: plain constructor; null means failure.
        let p = unsafe { gr_jpeg_new() };
        let handle =
            NonNull::new(p).ok_or(UndistortError::Decoder { message: "jpeg_create_decompress failed".into() })?;
        Ok(RawDecoder { handle })
    }

    fn message(&self) -> String {
        // SAFETY: the shim returns a NUL-terminated buffer inside the handle.
        let m = unsafe { CStr::from_ptr(gr_jpeg_message(self.handle.as_ptr())) };
        let m = m.to_string_lossy();
        if m.is_empty() { "libjpeg error".into() } else { m.into_owned() }
    }

    /// Reads the header of `jpeg` and starts decoding it. The session borrows
    /// the decoder and the data until it ends.
    pub fn begin<'a>(&'a mut self, jpeg: &'a [u8]) -> Result<RawSession<'a>, UndistortError> {
        let (mut w, mut h, mut cs, mut nc, mut count) = (0, 0, 0, 0, 0);
        let mut factors = [0 as c_int; 6];
        let mut rows = [0 as c_int; 3];
        // SAFETY: the handle is valid; every out pointer addresses a local of the
        // size the shim writes; `jpeg` outlives the session (lifetime 'a), which
        // is the only user of the source manager.
        let r = unsafe {
            gr_jpeg_begin(
                self.handle.as_ptr(),
                jpeg.as_ptr(),
                jpeg.len() as c_ulong,
                &mut w,
                &mut h,
                &mut cs,
                &mut nc,
                factors.as_mut_ptr(),
                rows.as_mut_ptr(),
                &mut count,
            )
        };
        if r != 0 {
            return Err(UndistortError::Corrupt { message: self.message() });
        }
        let mut session = RawSession { dec: self, raw: None, done: false, _data: PhantomData };
        let f = |i: usize| (factors[2 * i], factors[2 * i + 1]);
        let subsampling = match (nc, cs) {
            (1, JCS_GRAYSCALE) => Some(Subsampling::Gray),
            (3, JCS_YCBCR) if f(1) == (1, 1) && f(2) == (1, 1) => match f(0) {
                (1, 1) => Some(Subsampling::S444),
                (2, 1) => Some(Subsampling::S422),
                (2, 2) => Some(Subsampling::S420),
                (1, 2) => Some(Subsampling::S440),
                _ => None,
            },
            _ => None,
        };
        let Some(subsampling) = subsampling else {
            return Err(UndistortError::Unsupported {
                what: format!("JPEG with {nc} components, colour space {cs}, sampling factors {factors:?}"),
            });
        };
        let info = JpegInfo { width: w.max(0) as usize, height: h.max(0) as usize, subsampling };
        session.raw =
            Some(RawInfo { info, imcu_rows: rows.map(|r| r.max(0) as usize), imcu_count: count.max(0) as usize });
        Ok(session)
    }
}

impl Drop for RawDecoder {
    fn drop(&mut self) {
        // SAFETY: the handle came from gr_jpeg_new and is freed once.
        unsafe { gr_jpeg_free(self.handle.as_ptr()) }
    }
}

/// One image being decoded; see [`RawDecoder::begin`]. Dropping it before
/// [`RawSession::finish`] aborts the decoding.
#[derive(Debug)]
pub struct RawSession<'a> {
    dec: &'a mut RawDecoder,
    raw: Option<RawInfo>,
    done: bool,
    _data: PhantomData<&'a [u8]>,
}

impl RawSession<'_> {
    /// The image's size, subsampling and iMCU geometry.
    pub fn info(&self) -> RawInfo {
        self.raw.unwrap_or(RawInfo {
            info: JpegInfo { width: 0, height: 0, subsampling: Subsampling::Gray },
            imcu_rows: [0; 3],
            imcu_count: 0,
        })
    }

    /// Decodes the next iMCU row: plane `c`'s row `r` of it goes to
    /// `rows[c][r]`.
    ///
    /// # Safety
    /// For each plane `c` of the image, `rows[c]` points to
    /// [`RawInfo::imcu_rows`]`[c]` row pointers, each valid for writes of the
    /// plane's width rounded up to a multiple of 8 times its horizontal
    /// sampling factor ... i.e. at least plane width + 16 bytes; rows may
    /// coincide (a scratch row for rows past the image).
    pub unsafe fn read_imcu(&mut self, rows: &mut [*mut *mut u8; 3]) -> Result<(), UndistortError> {
        if self.done {
            return Err(UndistortError::Decoder { message: "decoding already ended".into() });
        }
        // SAFETY: the handle is valid and decompression started; the row
        // pointers are valid per the caller's contract.
        let r = unsafe { gr_jpeg_read_imcu(self.dec.handle.as_ptr(), rows.as_mut_ptr()) };
        if r != 0 {
            self.done = true;
            return Err(UndistortError::Corrupt { message: self.dec.message() });
        }
        Ok(())
    }

    /// Ends the image; a warning libjpeg raised on the way (corrupt data)
    /// is an error.
    pub fn finish(mut self) -> Result<(), UndistortError> {
        if self.done {
            return Err(UndistortError::Decoder { message: "decoding already ended".into() });
        }
        self.done = true;
        let h = self.dec.handle.as_ptr();
        // SAFETY: the handle is valid and decompression started.
        if unsafe { gr_jpeg_finish(h) } != 0 {
            return Err(UndistortError::Corrupt { message: self.dec.message() });
        }
        // SAFETY: the handle is valid; the shim returns a NUL-terminated buffer inside it.
        if unsafe { gr_jpeg_warnings(h) } > 0 {
            let w = unsafe { CStr::from_ptr(gr_jpeg_warning(h)) }.to_string_lossy().into_owned();
            return Err(UndistortError::Corrupt { message: w });
        }
        Ok(())
    }
}

impl Drop for RawSession<'_> {
    fn drop(&mut self) {
        if !self.done {
            // SAFETY: the handle is valid; aborting resets it for the next image.
            unsafe { gr_jpeg_abort(self.dec.handle.as_ptr()) }
        }
    }
}
