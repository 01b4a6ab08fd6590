//! The MCAP file writer of the recorder thread: channels, chunking by time and
//! size, and a clean end even when the disk fills.
//!
//! Chunks are written in place (seekable mode): a chunk becomes readable once
//! it is closed, which happens when it holds `chunk_bytes` or when its first
//! message is `chunk_max_ms` old ([`McapFileWriter::maybe_close_chunk`]).
//! After each closed chunk the file length is remembered as the *good
//! length*. When a write fails (disk full), [`McapFileWriter::seal`] cuts the
//! file back to the good length (freeing the half chunk) and appends a Data
//! End record, a Footer without a summary and the closing magic, so the file is
//! a complete MCAP that every reader opens; `gaitctl recover` later adds the
//! index.
//!
//! **Write-behind.** After each closed chunk the writer starts the kernel's
//! writeback of that chunk (`sync_file_range(SYNC_FILE_RANGE_WRITE)`, which
//! does not wait), waits for the writeback of the chunk before it (started a
//! chunk earlier, so normally done), and drops that one from the page cache
//! (`POSIX_FADV_DONTNEED`). Dirty data stays at about two chunks, so the
//! kernel never throttles the recorder for seconds to flush a backlog of
//! gigabytes (which a bounded queue cannot ride out), recording does not push
//! the rest of the lab PC out of memory, and a crash or power cut loses at
//! most about two chunks. Both calls are advice: where a filesystem refuses
//! them (tmpfs, some FUSE), writing goes on through the page cache as before.
//!
//! ```
//! use gaitrig_core::clock::MonoNs;
//! use gaitrig_record::writer::{McapFileWriter, WriterOptions};
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("t.mcap");
//! let mut w = McapFileWriter::create(&path, "version = 1", WriterOptions::default()).unwrap();
//! let ch = w.add_camera("cam0", 0, 640, 480, 0, 0).unwrap();
//! let mut msg = vec![0u8; gaitrig_record::proto::IMAGE_PREFIX_RESERVE];
//! msg.extend_from_slice(&[0xFF, 0xD8, 0xFF, 0xD9]);
//! let start = gaitrig_record::proto::write_image_prefix(&mut msg, 0, "cam0", 4).unwrap();
//! w.write_frame(ch, 0, MonoNs(1_000), 1_100, &msg[start..], MonoNs(0)).unwrap();
//! w.finish(&[]).unwrap();
//! let index = gaitrig_record::reader::Recording::open(&path).unwrap().index().unwrap();
//! assert_eq!(index.cameras[0].frames.len(), 1);
//! assert!(index.end.is_complete());
//! ```

use super::{RecordError, proto, schema};
use gaitrig_core::clock::MonoNs;
use mcap::records::{MessageHeader, Metadata};
use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// Chunking and buffering of the writer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriterOptions {
    /// Close a chunk once it holds this many bytes.
    pub chunk_bytes: u64,
    /// Close a chunk once its first message is this old (recorder clock).
    pub chunk_max_ms: u64,
    /// The `BufWriter` in front of the file.
    pub buffer_bytes: usize,
}

impl Default for WriterOptions {
    fn default() -> Self {
        WriterOptions { chunk_bytes: 8 << 20, chunk_max_ms: 500, buffer_bytes: 1 << 20 }
    }
}

/// The software that wrote a recording.
pub fn software_version() -> String {
    format!("gaitrig {}", env!("CARGO_PKG_VERSION"))
}

/// An open recording file. Not thread-safe: it lives on the recorder thread.
pub struct McapFileWriter {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    probe: File,
    good_len: u64,
    opts: WriterOptions,
    schema_image: u16,
    schema_calibration: u16,
    channel_frameset: u16,
    channel_trigger: u16,
    calibration_channels: BTreeMap<String, u16>,
    flags_channels: BTreeMap<String, u16>,
    schema_frame_flags: u16,
    chunk_opened: Option<MonoNs>,
    /// The previous closed chunk's byte range, whose writeback was started.
    behind: Option<(u64, u64)>,
    sealed: bool,
}

impl std::fmt::Debug for McapFileWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapFileWriter")
            .field("path", &self.path)
            .field("good_len", &self.good_len)
            .field("sealed", &self.sealed)
            .finish_non_exhaustive()
    }
}

const MAGIC: &[u8] = mcap::MAGIC;

impl McapFileWriter {
    /// Creates the file (never overwriting one), writes the header, schemas,
    /// side channels and the `gaitrig.recording` metadata, and flushes them.
    pub fn create(path: &Path, rig_config_toml: &str, opts: WriterOptions) -> Result<McapFileWriter, RecordError> {
        let file = OpenOptions::new().write(true).create_new(true).open(path).map_err(|source| {
            if source.kind() == std::io::ErrorKind::AlreadyExists {
                RecordError::Exists { path: path.to_path_buf() }
            } else {
                RecordError::Io { action: "cannot create recording", source, path: path.to_path_buf() }
            }
        })?;
        let probe = file.try_clone().map_err(|source| RecordError::Io {
            action: "cannot open recording",
            source,
            path: path.to_path_buf(),
        })?;
        let mcap_err = |source| RecordError::Mcap { source, path: path.to_path_buf() };
        let options = mcap::WriteOptions::new()
            .compression(None)
            // Chunk CRCs catch damage chunk by chunk; a data-section CRC would be
            // one more pass over every byte for no extra information.
            .calculate_data_section_crc(false)
            .chunk_size(Some(opts.chunk_bytes))
            .library(format!("{}; mcap-rust {}", software_version(), mcap::VERSION));
        let mut writer = options.create(BufWriter::with_capacity(opts.buffer_bytes, file)).map_err(mcap_err)?;
        let schema_image = writer
            .add_schema(proto::COMPRESSED_IMAGE, "protobuf", &proto::compressed_image_schema())
            .map_err(mcap_err)?;
        let schema_calibration = writer
            .add_schema(proto::CAMERA_CALIBRATION, "protobuf", &proto::camera_calibration_schema())
            .map_err(mcap_err)?;
        let schema_frameset =
            writer.add_schema(schema::FRAMESET, "jsonschema", schema::FRAMESET_SCHEMA.as_bytes()).map_err(mcap_err)?;
        let schema_trigger =
            writer.add_schema(schema::TRIGGER, "jsonschema", schema::TRIGGER_SCHEMA.as_bytes()).map_err(mcap_err)?;
        let schema_frame_flags = writer
            .add_schema(schema::FRAME_FLAGS, "jsonschema", schema::FRAME_FLAGS_SCHEMA.as_bytes())
            .map_err(mcap_err)?;
        let version = BTreeMap::from([("version".to_string(), schema::SIDE_VERSION.to_string())]);
        let channel_frameset =
            writer.add_channel(schema_frameset, super::TOPIC_FRAMESET, "json", &version).map_err(mcap_err)?;
        let channel_trigger =
            writer.add_channel(schema_trigger, super::TOPIC_TRIGGER, "json", &version).map_err(mcap_err)?;
        let meta = Metadata {
            name: super::META_RECORDING.into(),
            metadata: BTreeMap::from([
                ("format_version".into(), super::RECORDING_FORMAT_VERSION.to_string()),
                ("software".into(), "gaitrig".into()),
                ("software_version".into(), env!("CARGO_PKG_VERSION").into()),
                ("rig_config".into(), rig_config_toml.into()),
            ]),
        };
        writer.write_metadata(&meta).map_err(mcap_err)?;
        let mut w = McapFileWriter {
            path: path.to_path_buf(),
            writer: Some(writer),
            probe,
            good_len: 0,
            opts,
            schema_image,
            schema_calibration,
            channel_frameset,
            channel_trigger,
            calibration_channels: BTreeMap::new(),
            flags_channels: BTreeMap::new(),
            schema_frame_flags,
            chunk_opened: None,
            behind: None,
            sealed: false,
        };
        w.close_chunk()?;
        Ok(w)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Bytes known to be complete on disk (up to the last closed chunk).
    pub fn good_len(&self) -> u64 {
        self.good_len
    }

    fn mcap_err(&self, source: mcap::McapError) -> RecordError {
        RecordError::Mcap { source, path: self.path.clone() }
    }

    fn w(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>, RecordError> {
        match self.writer.as_mut() {
            Some(w) if !self.sealed => Ok(w),
            _ => Err(RecordError::Setup { detail: "the recording has already ended".into(), path: self.path.clone() }),
        }
    }

    /// Adds a camera's frame channel; returns its channel id.
    pub fn add_camera(
        &mut self,
        camera_id: &str,
        camera_index: u16,
        width: u32,
        height: u32,
        fourcc: u32,
        flags: u32,
    ) -> Result<u16, RecordError> {
        if camera_id.is_empty() || camera_id.contains('/') {
            return Err(RecordError::Setup {
                detail: format!("camera id {camera_id:?} cannot name an MCAP topic"),
                path: self.path.clone(),
            });
        }
        let meta = BTreeMap::from([
            ("camera_id".to_string(), camera_id.to_string()),
            ("camera_index".into(), camera_index.to_string()),
            ("width".into(), width.to_string()),
            ("height".into(), height.to_string()),
            ("fourcc".into(), fourcc.to_string()),
            ("flags".into(), flags.to_string()),
        ]);
        let schema = self.schema_image;
        let topic = super::camera_topic(camera_id);
        self.w()?.add_channel(schema, &topic, "protobuf", &meta).map_err(|e| self.mcap_err(e))
    }

    fn note_write(&mut self, now: MonoNs) {
        if self.chunk_opened.is_none() {
            self.chunk_opened = Some(now);
        }
    }

    /// Writes one frame message (`msg` is a whole `foxglove.CompressedImage`).
    pub fn write_frame(
        &mut self,
        channel: u16,
        sequence: u64,
        capture: MonoNs,
        publish_mono_ns: u64,
        msg: &[u8],
        now: MonoNs,
    ) -> Result<(), RecordError> {
        let header = MessageHeader {
            channel_id: channel,
            sequence: sequence as u32,
            log_time: capture.0,
            publish_time: publish_mono_ns,
        };
        self.note_write(now);
        self.w()?.write_to_known_channel(&header, msg).map_err(|e| self.mcap_err(e))
    }

    fn write_side(&mut self, channel: u16, log_time: u64, msg: &[u8], now: MonoNs) -> Result<(), RecordError> {
        let header = MessageHeader { channel_id: channel, sequence: 0, log_time, publish_time: log_time };
        self.note_write(now);
        self.w()?.write_to_known_channel(&header, msg).map_err(|e| self.mcap_err(e))
    }

    /// Writes an encoded frameset (JSON, [`schema::FramesetRecord`]).
    pub fn write_frameset(&mut self, log_time: MonoNs, msg: &[u8], now: MonoNs) -> Result<(), RecordError> {
        self.write_side(self.channel_frameset, log_time.0, msg, now)
    }

    /// Writes an encoded trigger event (JSON, [`schema::TriggerRecord`]).
    pub fn write_trigger(&mut self, log_time: MonoNs, msg: &[u8], now: MonoNs) -> Result<(), RecordError> {
        self.write_side(self.channel_trigger, log_time.0, msg, now)
    }

    /// Writes a camera's calibration (protobuf `foxglove.CameraCalibration`).
    pub fn write_calibration(
        &mut self,
        camera_id: &str,
        log_time: MonoNs,
        msg: &[u8],
        now: MonoNs,
    ) -> Result<(), RecordError> {
        let channel = match self.calibration_channels.get(camera_id) {
            Some(&c) => c,
            None => {
                let schema = self.schema_calibration;
                let topic = super::calibration_topic(camera_id);
                let meta = BTreeMap::from([("camera_id".to_string(), camera_id.to_string())]);
                let c = self.w()?.add_channel(schema, &topic, "protobuf", &meta).map_err(|e| self.mcap_err(e))?;
                self.calibration_channels.insert(camera_id.to_string(), c);
                c
            }
        };
        self.write_side(channel, log_time.0, msg, now)
    }

    /// Writes the calibration file's text as the `gaitrig.calibration`
    /// metadata record.
    pub fn write_calibration_file(&mut self, toml: &str, now: MonoNs) -> Result<(), RecordError> {
        let meta = Metadata {
            name: super::META_CALIBRATION.into(),
            metadata: BTreeMap::from([
                ("format_version".to_string(), "1".to_string()),
                ("calibration_toml".to_string(), toml.to_string()),
            ]),
        };
        self.note_write(now);
        self.w()?.write_metadata(&meta).map_err(|e| self.mcap_err(e))
    }

    /// Records that one frame's header flags differ from its stream's (e.g. the
    /// driver flagged it as erroneous), on `/cam/<id>/frame_flags`.
    pub fn write_frame_flags(
        &mut self,
        camera_id: &str,
        capture: MonoNs,
        sequence: u64,
        flags: u32,
        now: MonoNs,
    ) -> Result<(), RecordError> {
        let channel = match self.flags_channels.get(camera_id) {
            Some(&c) => c,
            None => {
                let schema = self.schema_frame_flags;
                let topic = super::frame_flags_topic(camera_id);
                let meta = BTreeMap::from([("camera_id".to_string(), camera_id.to_string())]);
                let c = self.w()?.add_channel(schema, &topic, "json", &meta).map_err(|e| self.mcap_err(e))?;
                self.flags_channels.insert(camera_id.to_string(), c);
                c
            }
        };
        let msg = serde_json::to_vec(&schema::FrameFlagsRecord { version: schema::SIDE_VERSION, sequence, flags })
            .unwrap_or_default();
        let header = MessageHeader {
            channel_id: channel,
            sequence: sequence as u32,
            log_time: capture.0,
            publish_time: capture.0,
        };
        self.note_write(now);
        self.w()?.write_to_known_channel(&header, &msg).map_err(|e| self.mcap_err(e))
    }

    /// Closes the open chunk and pushes it to the kernel, then remembers the
    /// file length as good.
    pub fn close_chunk(&mut self) -> Result<(), RecordError> {
        self.w()?.flush().map_err(|e| self.mcap_err(e))?;
        self.chunk_opened = None;
        let start = self.good_len;
        self.good_len = self
            .probe
            .metadata()
            .map_err(|source| RecordError::Io { action: "cannot stat recording", source, path: self.path.clone() })?
            .len();
        self.write_behind(start, self.good_len);
        Ok(())
    }

    /// Starts writeback of `[start, end)` and retires the previous range;
    /// see the module docs. Failures are ignored: the calls are advice.
    fn write_behind(&mut self, start: u64, end: u64) {
        use std::os::fd::AsRawFd;
        if end <= start {
            return;
        }
        let fd = self.probe.as_raw_fd();
        let range = |a: u64, b: u64| (a as libc::off64_t, (b - a) as libc::off64_t);
        let (off, len) = range(start, end);
        // SAFETY: sync_file_range takes no pointers; `fd` is our open file.
        unsafe { libc::sync_file_range(fd, off, len, libc::SYNC_FILE_RANGE_WRITE) };
        if let Some((a, b)) = self.behind.replace((start, end)) {
            let (off, len) = range(a, b);
            let wait =
                libc::SYNC_FILE_RANGE_WAIT_BEFORE | libc::SYNC_FILE_RANGE_WRITE | libc::SYNC_FILE_RANGE_WAIT_AFTER;
            // SAFETY: as above.
            unsafe { libc::sync_file_range(fd, off, len, wait) };
            let _ =
                nix::fcntl::posix_fadvise(&self.probe, off, len, nix::fcntl::PosixFadviseAdvice::POSIX_FADV_DONTNEED);
        }
    }

    /// Closes the open chunk if its first message was written at least
    /// `chunk_max_ms` before `now`.
    pub fn maybe_close_chunk(&mut self, now: MonoNs) -> Result<(), RecordError> {
        match self.chunk_opened {
            Some(t) if now.since(t) >= self.opts.chunk_max_ms * 1_000_000 => self.close_chunk(),
            _ => Ok(()),
        }
    }

    /// Ends the recording normally: writes the recorder's counters as
    /// `gaitrig.recording_stats`, the summary (index) and the footer.
    pub fn finish(&mut self, stats: &[(String, String)]) -> Result<(), RecordError> {
        let meta = Metadata { name: super::META_STATS.into(), metadata: stats.iter().cloned().collect() };
        let w = self.w()?;
        let res = w.write_metadata(&meta).and_then(|_| w.finish().map(|_| ()));
        if let Err(e) = res {
            return Err(self.mcap_err(e));
        }
        self.sealed = true;
        if let Some(w) = self.writer.take() {
            let mut buf = w.into_inner();
            buf.flush().map_err(|source| RecordError::Io {
                action: "cannot finish recording",
                source,
                path: self.path.clone(),
            })?;
        }
        Ok(())
    }

    /// After a failed write: drops the MCAP writer, cuts the file back to the
    /// last complete chunk and closes it with Data End + Footer + magic (no
    /// summary). Returns the final length. If even that fails, the file stays
    /// readable up to its last complete chunk, like after a crash.
    pub fn seal(&mut self) -> Result<u64, RecordError> {
        self.sealed = true;
        // Dropping the writer lets its BufWriter flush what it holds; that lands
        // past the good length and is cut off below.
        drop(self.writer.take());
        let io = |action, source| RecordError::Io { action, source, path: self.path.clone() };
        self.probe.set_len(self.good_len).map_err(|e| io("cannot cut the recording back to its last chunk", e))?;
        let mut tail = Vec::with_capacity(64);
        tail.push(mcap::records::op::DATA_END);
        tail.extend_from_slice(&4u64.to_le_bytes());
        tail.extend_from_slice(&0u32.to_le_bytes()); // data section CRC not computed
        tail.push(mcap::records::op::FOOTER);
        tail.extend_from_slice(&20u64.to_le_bytes());
        tail.extend_from_slice(&[0u8; 20]); // no summary, no summary offsets, no CRC
        tail.extend_from_slice(MAGIC);
        self.probe.seek(SeekFrom::Start(self.good_len)).map_err(|e| io("cannot seek in the recording", e))?;
        self.probe.write_all(&tail).map_err(|e| io("cannot close the recording", e))?;
        self.good_len += tail.len() as u64;
        Ok(self.good_len)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn refuses_to_overwrite() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.mcap");
        std::fs::write(&p, b"x").unwrap();
        let e = McapFileWriter::create(&p, "", WriterOptions::default()).unwrap_err();
        assert!(matches!(e, RecordError::Exists { .. }), "{e}");
    }

    #[test]
    fn chunks_close_by_time() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.mcap");
        let mut w = McapFileWriter::create(&p, "", WriterOptions::default()).unwrap();
        let ch = w.add_camera("c", 0, 1, 1, 0, 0).unwrap();
        let after_header = w.good_len();
        w.write_frame(ch, 0, MonoNs(10), 10, b"\x12\x00", MonoNs(0)).unwrap();
        w.maybe_close_chunk(MonoNs(499_000_000)).unwrap();
        assert_eq!(w.good_len(), after_header, "chunk closed too early");
        w.maybe_close_chunk(MonoNs(500_000_000)).unwrap();
        assert!(w.good_len() > after_header, "chunk not closed after 500 ms");
    }

    #[test]
    fn sealed_file_is_complete_without_summary() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.mcap");
        let mut w = McapFileWriter::create(&p, "", WriterOptions::default()).unwrap();
        let ch = w.add_camera("c", 0, 1, 1, 0, 0).unwrap();
        w.write_frame(ch, 0, MonoNs(10), 10, b"\x12\x00", MonoNs(0)).unwrap();
        w.close_chunk().unwrap();
        w.write_frame(ch, 1, MonoNs(20), 20, b"\x12\x00", MonoNs(0)).unwrap();
        w.seal().unwrap();
        let rec = crate::reader::Recording::open(&p).unwrap();
        let index = rec.index().unwrap();
        assert!(index.end.is_complete());
        assert!(!index.summary);
        // The frame of the open chunk is gone, the closed one is kept.
        assert_eq!(index.cameras[0].frames.len(), 1);
        assert!(w.write_frame(ch, 2, MonoNs(30), 30, b"", MonoNs(0)).is_err());
    }
}
