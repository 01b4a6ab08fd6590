//! A ring of image rows that the remap kernels address as if it were a
//! whole plane: the same `slice` bytes of memory (a `memfd`) are mapped again
//! and again, back to back, over a virtual range the size of the padded
//! plane. Row `p` of the plane and row `p + ring_rows` are the same memory;
//! so a decoder can fill the plane band by band while only `ring_rows` rows
//! of physical memory (a few hundred kilobytes, which stay in the L2 cache)
//! are ever touched, and the kernels, which compute `origin + y * stride`,
//! need no change. Correct as long as no row is read after the row
//! `ring_rows` below it was written; the fused path's schedule
//! ([`super::fused`]) guarantees that.
//!
//! Because the copies alias, writes go through raw pointers for a short
//! range of rows at a time (never a `&mut` slice over more than
//! `ring_rows` rows), and reads through `&[u8]` only while nothing writes.
//!
//! ```
//! use gaitrig_capture::undistort::ring::RingMap;
//! let page = 4096;
//! if let Ok(r) = RingMap::new(page, 3) {
//!     // SAFETY: byte 0 lies in the first copy; byte `page` is the same memory in the second.
//!     unsafe {
//!         r.as_ptr().write(42);
//!         assert_eq!(r.as_ptr().add(page).read(), 42);
//!     }
//! }
//! ```

use std::ptr::NonNull;

/// Why a ring could not be mapped.
#[derive(Debug, thiserror::Error)]
pub enum RingError {
    /// A system call failed.
    #[error("cannot map a row ring of {bytes} bytes ({call}): {source}")]
    Sys {
        /// The call.
        call: &'static str,
        /// Size of one copy.
        bytes: usize,
        /// The error.
        source: std::io::Error,
    },
    /// The size is not a multiple of the page size.
    #[error("row ring of {bytes} bytes is not a multiple of the {page}-byte page")]
    Size {
        /// Size of one copy.
        bytes: usize,
        /// Page size.
        page: usize,
    },
}

/// `copies` back-to-back mappings of the same `slice` bytes; see the module docs.
#[derive(Debug)]
pub struct RingMap {
    base: NonNull<u8>,
    len: usize,
    slice: usize,
}

// SAFETY: the mapping is owned by this value; access is governed by & / &mut of its owner.
unsafe impl Send for RingMap {}
// SAFETY: shared access only reads (see the module docs).
unsafe impl Sync for RingMap {}

/// The system's page size.
pub fn page_size() -> usize {
    // SAFETY: sysconf has no preconditions.
    let p = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
    if p > 0 { p as usize } else { 4096 }
}

impl RingMap {
    /// Maps `copies` copies of `slice` bytes (a multiple of the page size),
    /// zero-filled and prefaulted.
    pub fn new(slice: usize, copies: usize) -> Result<RingMap, RingError> {
        let page = page_size();
        if slice == 0 || !slice.is_multiple_of(page) || copies == 0 {
            return Err(RingError::Size { bytes: slice, page });
        }
        let sys = |call: &'static str| RingError::Sys { call, bytes: slice, source: std::io::Error::last_os_error() };
        let len = slice.checked_mul(copies).ok_or(RingError::Size { bytes: slice, page })?;
        // SAFETY: plain syscalls; every pointer passed is either null or the
        // reservation made here; the fd is closed on every path (the mappings
        // keep the memory alive).
        unsafe {
            let fd = libc::memfd_create(c"gaitrig-row-ring".as_ptr(), libc::MFD_CLOEXEC);
            if fd < 0 {
                return Err(sys("memfd_create"));
            }
            if libc::ftruncate(fd, slice as libc::off_t) != 0 {
                let e = sys("ftruncate");
                libc::close(fd);
                return Err(e);
            }
            let base = libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_NONE,
                libc::MAP_PRIVATE | libc::MAP_ANONYMOUS | libc::MAP_NORESERVE,
                -1,
                0,
            );
            if base == libc::MAP_FAILED {
                let e = sys("mmap reserve");
                libc::close(fd);
                return Err(e);
            }
            for j in 0..copies {
                let at = (base as *mut u8).add(j * slice) as *mut libc::c_void;
                let p = libc::mmap(
                    at,
                    slice,
                    libc::PROT_READ | libc::PROT_WRITE,
                    libc::MAP_SHARED | libc::MAP_FIXED | libc::MAP_POPULATE,
                    fd,
                    0,
                );
                if p != at {
                    let e = sys("mmap copy");
                    libc::munmap(base, len);
                    libc::close(fd);
                    return Err(e);
                }
            }
            libc::close(fd);
            let base = NonNull::new(base as *mut u8).ok_or_else(|| sys("mmap"))?;
            Ok(RingMap { base, len, slice })
        }
    }

    /// Start of the mapping.
    pub fn as_ptr(&self) -> *mut u8 {
        self.base.as_ptr()
    }

    /// Bytes of the whole virtual range.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Always false (a ring has at least one copy of at least one page).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Bytes of one copy.
    pub fn slice_len(&self) -> usize {
        self.slice
    }
}

impl Drop for RingMap {
    fn drop(&mut self) {
        // SAFETY: the range was mapped by `new` and is unmapped once.
        unsafe {
            libc::munmap(self.base.as_ptr() as *mut libc::c_void, self.len);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn copies_alias() {
        let page = page_size();
        let r = RingMap::new(2 * page, 4).expect("ring");
        // SAFETY: all offsets are inside the 8-page mapping.
        unsafe {
            for j in 0..4 {
                r.as_ptr().add(j * 2 * page + 100).write(j as u8 + 1);
                for k in 0..4 {
                    assert_eq!(r.as_ptr().add(k * 2 * page + 100).read(), j as u8 + 1);
                }
            }
        }
        assert!(matches!(RingMap::new(page + 1, 2), Err(RingError::Size { .. })));
    }
}
