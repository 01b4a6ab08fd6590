//! Reading recordings: the file is memory-mapped (memmap2) and walked record
//! by record, so that frames are lent straight out of the map.
//!
//! The `mcap` crate's readers copy every record into their own buffers, so
//! this module walks the MCAP framing (opcode, u64 length, body) over the map
//! itself and hands each body to [`mcap::read::parse_record`], which borrows.
//! The index holds, per camera, where in the file each frame's JPEG starts
//! and how long it is, with its capture time and sequence.
//!
//! A file that ends early (a crash, a `kill -9`, a full disk) is read up to
//! its last complete chunk; [`End::Truncated`] then says where and why. With
//! [`IndexOptions::salvage`] the complete messages of a half-written last
//! chunk are read too (`gaitctl recover` does that). Damage (bad magic, a
//! record that does not parse, a chunk whose CRC does not match, a message on
//! an unknown channel) is a [`RecordError`] naming the byte offset and the
//! file; bad input never panics.
//!
//! ```
//! use gaitrig_record::reader::Recording;
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("garbage.mcap");
//! std::fs::write(&path, b"definitely not an mcap file").unwrap();
//! let err = Recording::open(&path).and_then(|r| r.index()).unwrap_err();
//! assert!(err.to_string().contains("garbage.mcap"));
//! ```

use super::{RecordError, proto};
use gaitrig_core::clock::MonoNs;
use mcap::records::{Record, op};
use memmap2::Mmap;
use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

/// How to index a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IndexOptions {
    /// Check each chunk's CRC (catches flipped bytes in frames).
    pub verify_crc: bool,
    /// Also read the complete messages of a half-written last chunk.
    pub salvage: bool,
}

impl Default for IndexOptions {
    fn default() -> Self {
        IndexOptions { verify_crc: true, salvage: false }
    }
}

/// A recording, memory-mapped.
pub struct Recording {
    path: PathBuf,
    map: Mmap,
}

impl std::fmt::Debug for Recording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recording").field("path", &self.path).field("len", &self.map.len()).finish()
    }
}

/// How the file ends.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum End {
    /// Data End, footer and closing magic are there.
    Complete,
    /// The file stops early; everything before `good_len` was read.
    Truncated {
        /// Bytes read (up to the end of the last complete record).
        good_len: u64,
        /// Why reading stopped.
        reason: String,
    },
}

impl End {
    /// True for a complete file.
    pub fn is_complete(&self) -> bool {
        matches!(self, End::Complete)
    }
}

/// A schema record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaInfo {
    /// Schema id.
    pub id: u16,
    /// Name, e.g. `foxglove.CompressedImage`.
    pub name: String,
    /// Encoding, e.g. `protobuf`.
    pub encoding: String,
    /// The schema data.
    pub data: Vec<u8>,
}

/// A channel record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// Channel id.
    pub id: u16,
    /// Schema id (0: none).
    pub schema_id: u16,
    /// Topic.
    pub topic: String,
    /// Message encoding.
    pub message_encoding: String,
    /// Channel metadata.
    pub metadata: BTreeMap<String, String>,
}

/// Where one message is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageRef {
    /// Channel id.
    pub channel_id: u16,
    /// MCAP sequence.
    pub sequence: u32,
    /// Log time.
    pub log_time: u64,
    /// Publish time.
    pub publish_time: u64,
    /// Offset of the message data in the file.
    pub offset: usize,
    /// Length of the message data.
    pub len: usize,
}

/// Where one frame is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameRef {
    /// Camera sequence (unwrapped to 64 bits).
    pub sequence: u64,
    /// Capture time, CLOCK_MONOTONIC ns (the log time).
    pub capture: MonoNs,
    /// When the frame was published live, CLOCK_MONOTONIC ns.
    pub publish_mono_ns: u64,
    /// Capture time on CLOCK_REALTIME (the CompressedImage timestamp), ns.
    pub realtime_ns: i64,
    /// Offset of the JPEG in the file.
    pub offset: usize,
    /// JPEG length.
    pub len: usize,
    /// Its header flags (the stream's, or its own from `/cam/<id>/frame_flags`).
    pub flags: u32,
    /// Index of its chunk in [`RecordingIndex::chunk_table`] ([`NO_CHUNK`] outside chunks).
    pub chunk: u32,
}

/// [`FrameRef::chunk`] of a message outside any chunk.
pub const NO_CHUNK: u32 = u32::MAX;

/// Where a chunk's records are, and their CRC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkRef {
    /// Offset of the chunk record in the file.
    pub record_offset: usize,
    /// Offset of the chunk's records (its uncompressed data).
    pub data_offset: usize,
    /// Length of the data.
    pub len: usize,
    /// The CRC the chunk states (0: none).
    pub crc: u32,
}

impl ChunkRef {
    /// Checks the chunk's CRC over `file` (the whole mapped file).
    pub fn verify(&self, file: &[u8], path: &Path) -> Result<(), RecordError> {
        if self.crc == 0 {
            return Ok(());
        }
        let end = self.data_offset.saturating_add(self.len);
        let data = file.get(self.data_offset..end).unwrap_or(&[]);
        let crc = crc32fast::hash(data);
        if crc != self.crc {
            return Err(RecordError::Corrupt {
                offset: self.record_offset as u64,
                detail: format!("chunk CRC is {crc:08x}, the chunk says {:08x} (flipped bytes?)", self.crc),
                path: path.to_path_buf(),
            });
        }
        Ok(())
    }
}

/// One camera's frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraTrack {
    /// Camera id.
    pub id: String,
    /// Channel id.
    pub channel_id: u16,
    /// Camera index in the rig that recorded it.
    pub camera_index: u16,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// V4L2 fourcc.
    pub fourcc: u32,
    /// Header flags of the stream.
    pub flags: u32,
    /// Frames in log-time order.
    pub frames: Vec<FrameRef>,
}

/// A metadata record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MetadataRecord {
    /// Name.
    pub name: String,
    /// Key/values.
    pub metadata: BTreeMap<String, String>,
}

/// Everything known about a recording after one pass.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordingIndex {
    /// File size, bytes.
    pub file_len: u64,
    /// The MCAP header's library string.
    pub library: String,
    /// The MCAP header's profile.
    pub profile: String,
    /// Schemas by id.
    pub schemas: BTreeMap<u16, SchemaInfo>,
    /// Channels by id.
    pub channels: BTreeMap<u16, ChannelInfo>,
    /// All messages, in file order.
    pub messages: Vec<MessageRef>,
    /// Camera frame tracks, in channel order.
    pub cameras: Vec<CameraTrack>,
    /// Metadata records.
    pub metadata: Vec<MetadataRecord>,
    /// Complete chunks read.
    pub chunks: usize,
    /// The complete chunks, in file order.
    pub chunk_table: Vec<ChunkRef>,
    /// Messages taken from a half-written last chunk (salvage only).
    pub salvaged: usize,
    /// The file has a summary section (it is indexed).
    pub summary: bool,
    /// How the file ends.
    pub end: End,
}

impl RecordingIndex {
    /// Messages on a topic.
    pub fn messages_on<'a>(&'a self, topic: &'a str) -> impl Iterator<Item = &'a MessageRef> + 'a {
        let ids: Vec<u16> = self.channels.values().filter(|c| c.topic == topic).map(|c| c.id).collect();
        self.messages.iter().filter(move |m| ids.contains(&m.channel_id))
    }

    /// A metadata record by name (the last one of that name).
    pub fn metadata_named(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata.iter().rev().find(|m| m.name == name).map(|m| &m.metadata)
    }

    /// The camera track of an id.
    pub fn camera(&self, id: &str) -> Option<&CameraTrack> {
        self.cameras.iter().find(|c| c.id == id)
    }
}

/// Unwraps a 32-bit sequence that follows `prev` (64-bit) into 64 bits: the
/// value closest after `prev` with those low 32 bits (a jump back of more than
/// 2^31 is a wrap-around).
///
/// ```
/// use gaitrig_record::reader::unwrap_sequence;
/// assert_eq!(unwrap_sequence(None, 5), 5);
/// assert_eq!(unwrap_sequence(Some(0xFFFF_FFFE), 1), 0x1_0000_0001);
/// assert_eq!(unwrap_sequence(Some(10), 7), 7);
/// ```
pub fn unwrap_sequence(prev: Option<u64>, low: u32) -> u64 {
    let Some(prev) = prev else {
        return u64::from(low);
    };
    let base = prev & !0xFFFF_FFFF;
    let cand = base | u64::from(low);
    if cand + (1 << 31) < prev {
        cand + (1 << 32)
    } else if cand > prev + (1 << 31) && base > 0 {
        cand - (1 << 32)
    } else {
        cand
    }
}

fn op_name(op: u8) -> &'static str {
    match op {
        op::HEADER => "Header",
        op::FOOTER => "Footer",
        op::SCHEMA => "Schema",
        op::CHANNEL => "Channel",
        op::MESSAGE => "Message",
        op::CHUNK => "Chunk",
        op::METADATA => "Metadata",
        op::DATA_END => "Data End",
        _ => "record",
    }
}

/// One framed record: opcode, body, offset after it.
fn frame(buf: &[u8], pos: usize) -> Option<(u8, &[u8], usize)> {
    let head = buf.get(pos..pos.checked_add(9)?)?;
    let len = u64::from_le_bytes(head[1..9].try_into().ok()?);
    let start = pos + 9;
    let end = start.checked_add(usize::try_from(len).ok()?)?;
    Some((head[0], buf.get(start..end)?, end))
}

struct Walker<'a> {
    base: &'a [u8],
    path: &'a Path,
    opts: IndexOptions,
    ix: RecordingIndex,
    camera_of_channel: BTreeMap<u16, usize>,
    current_chunk: u32,
}

impl<'a> Walker<'a> {
    fn corrupt(&self, offset: usize, detail: String) -> RecordError {
        RecordError::Corrupt { offset: offset as u64, detail, path: self.path.to_path_buf() }
    }

    fn undecodable(
        &self,
        offset: usize,
        what: String,
        e: impl std::error::Error + Send + Sync + 'static,
    ) -> RecordError {
        RecordError::Undecodable { offset: offset as u64, what, source: Box::new(e), path: self.path.to_path_buf() }
    }

    fn offset_of(&self, s: &[u8]) -> usize {
        (s.as_ptr() as usize).wrapping_sub(self.base.as_ptr() as usize)
    }

    fn parse(&self, opcode: u8, body: &'a [u8], at: usize) -> Result<Record<'a>, RecordError> {
        mcap::read::parse_record(opcode, body)
            .map_err(|e| self.undecodable(at, format!("{} record does not parse", op_name(opcode)), e))
    }

    /// Handles a record that may appear in the data section or in a chunk.
    fn record(&mut self, opcode: u8, body: &'a [u8], at: usize) -> Result<(), RecordError> {
        match opcode {
            op::SCHEMA => {
                let Record::Schema { header, data } = self.parse(opcode, body, at)? else {
                    return Ok(());
                };
                if header.id == 0 {
                    return Err(self.corrupt(at, "schema with id 0".into()));
                }
                self.ix.schemas.insert(
                    header.id,
                    SchemaInfo { id: header.id, name: header.name, encoding: header.encoding, data: data.into_owned() },
                );
            }
            op::CHANNEL => {
                let Record::Channel(c) = self.parse(opcode, body, at)? else {
                    return Ok(());
                };
                if c.schema_id != 0 && !self.ix.schemas.contains_key(&c.schema_id) {
                    return Err(self.corrupt(at, format!("channel {} uses unknown schema {}", c.topic, c.schema_id)));
                }
                if self.ix.channels.contains_key(&c.id) {
                    return Ok(()); // repeated (e.g. in the summary)
                }
                let schema = self.ix.schemas.get(&c.schema_id);
                let is_frames = schema.is_some_and(|s| s.name == proto::COMPRESSED_IMAGE && s.encoding == "protobuf");
                if let (true, Some(id)) = (is_frames, super::camera_of_topic(&c.topic)) {
                    let num = |k: &str| c.metadata.get(k).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
                    self.camera_of_channel.insert(c.id, self.ix.cameras.len());
                    self.ix.cameras.push(CameraTrack {
                        id: id.to_string(),
                        channel_id: c.id,
                        camera_index: num("camera_index") as u16,
                        width: num("width") as u32,
                        height: num("height") as u32,
                        fourcc: num("fourcc") as u32,
                        flags: num("flags") as u32,
                        frames: Vec::new(),
                    });
                }
                self.ix.channels.insert(
                    c.id,
                    ChannelInfo {
                        id: c.id,
                        schema_id: c.schema_id,
                        topic: c.topic,
                        message_encoding: c.message_encoding,
                        metadata: c.metadata,
                    },
                );
            }
            op::MESSAGE => {
                let Record::Message { header, data } = self.parse(opcode, body, at)? else {
                    return Ok(());
                };
                let std::borrow::Cow::Borrowed(data) = data else {
                    return Ok(());
                };
                if !self.ix.channels.contains_key(&header.channel_id) {
                    return Err(self.corrupt(at, format!("message on unknown channel {}", header.channel_id)));
                }
                let offset = self.offset_of(data);
                if let Some(&cam) = self.camera_of_channel.get(&header.channel_id) {
                    let img = proto::parse_compressed_image(data).map_err(|e| {
                        let id = self.ix.cameras.get(cam).map(|c| c.id.as_str()).unwrap_or("?");
                        self.undecodable(at, format!("frame of camera {id} is not a CompressedImage"), e)
                    })?;
                    if let Some(track) = self.ix.cameras.get_mut(cam) {
                        let prev = track.frames.last().map(|f| f.sequence);
                        track.frames.push(FrameRef {
                            sequence: unwrap_sequence(prev, header.sequence),
                            capture: MonoNs(header.log_time),
                            publish_mono_ns: header.publish_time,
                            realtime_ns: img.timestamp_ns.unwrap_or(0),
                            offset: (img.data.as_ptr() as usize).wrapping_sub(self.base.as_ptr() as usize),
                            len: img.data.len(),
                            flags: track.flags,
                            chunk: self.current_chunk,
                        });
                    }
                }
                self.ix.messages.push(MessageRef {
                    channel_id: header.channel_id,
                    sequence: header.sequence,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    offset,
                    len: data.len(),
                });
            }
            op::METADATA => {
                let Record::Metadata(m) = self.parse(opcode, body, at)? else {
                    return Ok(());
                };
                self.ix.metadata.push(MetadataRecord { name: m.name, metadata: m.metadata });
            }
            _ => {}
        }
        Ok(())
    }

    /// Walks the records inside chunk data; `partial` stops quietly at an incomplete record.
    fn chunk_records(&mut self, data: &'a [u8], partial: bool) -> Result<usize, RecordError> {
        let mut pos = 0;
        let mut n = 0;
        while pos < data.len() {
            let at = self.offset_of(data) + pos;
            let Some((opcode, body, next)) = frame(data, pos) else {
                if partial {
                    break;
                }
                return Err(self.corrupt(at, "a record inside a chunk runs past the chunk's end".into()));
            };
            if matches!(opcode, op::CHUNK | op::HEADER | op::FOOTER | op::DATA_END) {
                return Err(self.corrupt(at, format!("{} record inside a chunk", op_name(opcode))));
            }
            let before = self.ix.messages.len();
            self.record(opcode, body, at)?;
            n += self.ix.messages.len() - before;
            pos = next;
        }
        Ok(n)
    }

    fn chunk(&mut self, body: &'a [u8], at: usize) -> Result<(), RecordError> {
        let Record::Chunk { header, data } = self.parse(op::CHUNK, body, at)? else {
            return Ok(());
        };
        if !header.compression.is_empty() {
            return Err(RecordError::Unsupported {
                detail: format!("{} chunk compression (chunk at byte {at})", header.compression),
                path: self.path.to_path_buf(),
            });
        }
        let std::borrow::Cow::Borrowed(data) = data else {
            return Ok(());
        };
        if header.uncompressed_size != data.len() as u64 {
            return Err(
                self.corrupt(at, format!("chunk says {} bytes but holds {}", header.uncompressed_size, data.len()))
            );
        }
        let chunk = ChunkRef {
            record_offset: at,
            data_offset: self.offset_of(data),
            len: data.len(),
            crc: header.uncompressed_crc,
        };
        if self.opts.verify_crc {
            chunk.verify(self.base, self.path)?;
        }
        self.current_chunk = u32::try_from(self.ix.chunk_table.len()).unwrap_or(NO_CHUNK);
        self.ix.chunk_table.push(chunk);
        let res = self.chunk_records(data, false);
        self.current_chunk = NO_CHUNK;
        res?;
        self.ix.chunks += 1;
        Ok(())
    }

    /// Reads the complete records of a half-written chunk at `at`.
    fn salvage(&mut self, at: usize) -> usize {
        // opcode + length (9), then start, end, uncompressed size (24), crc (4), compression string.
        let Some(rest) = self.base.get(at + 9..) else {
            return 0;
        };
        let Some(name_len) = rest.get(28..32).and_then(|b| b.try_into().ok()).map(u32::from_le_bytes) else {
            return 0;
        };
        if name_len != 0 {
            return 0; // a compressed chunk cannot be read in part
        }
        let Some(data) = rest.get(32 + 8..) else {
            return 0;
        };
        let before = self.ix.messages.len();
        // Any error ends the salvage; what was read before it stays.
        let _ = self.chunk_records(data, true);
        self.ix.messages.len() - before
    }

    fn walk(mut self) -> Result<RecordingIndex, RecordError> {
        let buf = self.base;
        if buf.len() < 8 || &buf[..8] != mcap::MAGIC {
            return Err(RecordError::NotMcap { path: self.path.to_path_buf() });
        }
        let ends_with_magic = buf.len() >= 16 && &buf[buf.len() - 8..] == mcap::MAGIC;
        let mut pos = 8;
        let mut first = true;
        let mut data_end = false;
        loop {
            if pos == buf.len() {
                let reason = if data_end {
                    "the file ends in its summary section, before the footer".to_string()
                } else {
                    "the file ends without Data End and footer (the recording was interrupted)".to_string()
                };
                self.ix.end = End::Truncated { good_len: pos as u64, reason };
                break;
            }
            let Some((opcode, body, next)) = frame(buf, pos) else {
                if ends_with_magic && !data_end && buf.len() - pos > 8 {
                    return Err(self.corrupt(pos, "a record runs past the end of the file".into()));
                }
                let name = buf.get(pos).map(|&o| op_name(o)).unwrap_or("record");
                if self.opts.salvage && buf.get(pos) == Some(&op::CHUNK) {
                    self.ix.salvaged = self.salvage(pos);
                }
                self.ix.end = End::Truncated {
                    good_len: pos as u64,
                    reason: format!("the {name} at byte {pos} is incomplete (the recording was interrupted)"),
                };
                break;
            };
            if first {
                if opcode != op::HEADER {
                    return Err(self.corrupt(pos, "the first record is not an MCAP Header".into()));
                }
                if let Record::Header(h) = self.parse(opcode, body, pos)? {
                    self.ix.library = h.library;
                    self.ix.profile = h.profile;
                }
                first = false;
                pos = next;
                continue;
            }
            match opcode {
                op::CHUNK if !data_end => self.chunk(body, pos)?,
                op::DATA_END => data_end = true,
                op::FOOTER => {
                    let Record::Footer(f) = self.parse(opcode, body, pos)? else {
                        break;
                    };
                    if buf.get(next..) != Some(mcap::MAGIC) {
                        return Err(self.corrupt(next, "the footer is not followed by the closing magic".into()));
                    }
                    self.ix.summary = f.summary_start != 0;
                    self.ix.end = End::Complete;
                    break;
                }
                op::SCHEMA | op::CHANNEL if data_end => self.record(opcode, body, pos)?,
                op::HEADER => return Err(self.corrupt(pos, "a second MCAP Header".into())),
                _ if !data_end => self.record(opcode, body, pos)?,
                _ => {}
            }
            pos = next;
        }
        for track in &mut self.ix.cameras {
            track.frames.sort_by_key(|f| f.capture);
        }
        // Per-frame flag exceptions.
        let flag_topics: Vec<(u16, String)> = self
            .ix
            .channels
            .values()
            .filter_map(|c| {
                let id = c.topic.strip_prefix("/cam/")?.strip_suffix("/frame_flags")?;
                Some((c.id, id.to_string()))
            })
            .collect();
        for (channel, id) in flag_topics {
            let Some(track) = self.ix.cameras.iter_mut().find(|t| t.id == id) else {
                continue;
            };
            for m in self.ix.messages.iter().filter(|m| m.channel_id == channel) {
                let Some(bytes) = self.base.get(m.offset..m.offset + m.len) else {
                    continue;
                };
                let Ok(rec) = serde_json::from_slice::<super::schema::FrameFlagsRecord>(bytes) else {
                    return Err(self.corrupt(m.offset, format!("frame flags of camera {id} do not parse")));
                };
                let t = MonoNs(m.log_time);
                if let Ok(i) = track.frames.binary_search_by_key(&t, |f| f.capture)
                    && let Some(f) = track.frames.get_mut(i)
                    && f.sequence as u32 == rec.sequence as u32
                {
                    f.flags = rec.flags;
                }
            }
        }
        // Rig order, whatever camera's first frame came first.
        self.ix.cameras.sort_by(|a, b| (a.camera_index, &a.id).cmp(&(b.camera_index, &b.id)));
        Ok(self.ix)
    }
}

/// Indexes a recording held in memory (`path` only names it in errors).
/// Offsets in the index are relative to `bytes`. The fuzz target uses this.
pub fn index_bytes(bytes: &[u8], path: &Path, opts: IndexOptions) -> Result<RecordingIndex, RecordError> {
    let w = Walker {
        base: bytes,
        path,
        opts,
        ix: RecordingIndex {
            file_len: bytes.len() as u64,
            library: String::new(),
            profile: String::new(),
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            messages: Vec::new(),
            cameras: Vec::new(),
            metadata: Vec::new(),
            chunks: 0,
            chunk_table: Vec::new(),
            salvaged: 0,
            summary: false,
            end: End::Truncated { good_len: 0, reason: String::new() },
        },
        camera_of_channel: BTreeMap::new(),
        current_chunk: NO_CHUNK,
    };
    w.walk()
}

impl Recording {
    /// Memory-maps a recording.
    pub fn open(path: &Path) -> Result<Recording, RecordError> {
        let io = |source| RecordError::Io { action: "cannot open recording", source, path: path.to_path_buf() };
        let file = File::open(path).map_err(io)?;
        // SAFETY: the map is read-only and private to this process. Recordings are
        // written once and then only read; a file that another process shortens
        // while it is mapped would fault (SIGBUS), which no safe API can prevent.
        // `recover` never shortens in place: it renames a new file over the old.
        let map = unsafe { Mmap::map(&file) }.map_err(io)?;
        Ok(Recording { path: path.to_path_buf(), map })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The mapped bytes.
    pub fn bytes(&self) -> &[u8] {
        &self.map
    }

    /// Asks the kernel to read ahead (sequential access).
    pub fn advise_sequential(&self) {
        // Only a hint: a failure changes nothing but speed.
        let _ = self.map.advise(memmap2::Advice::Sequential);
    }

    /// Indexes with the default options (CRC checked, no salvage).
    pub fn index(&self) -> Result<RecordingIndex, RecordError> {
        self.index_with(IndexOptions::default())
    }

    /// Indexes the whole file in one pass.
    pub fn index_with(&self, opts: IndexOptions) -> Result<RecordingIndex, RecordError> {
        index_bytes(&self.map, &self.path, opts)
    }

    /// The JPEG of a frame (empty if the reference is not from this file).
    pub fn frame_bytes(&self, f: &FrameRef) -> &[u8] {
        self.map.get(f.offset..f.offset.saturating_add(f.len)).unwrap_or(&[])
    }

    /// The data of a message (empty if the reference is not from this file).
    pub fn message_bytes(&self, m: &MessageRef) -> &[u8] {
        self.map.get(m.offset..m.offset.saturating_add(m.len)).unwrap_or(&[])
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn unwrap_sequence_recovers_64_bit_counters(start in 0u64..(1u64 << 40), steps in proptest::collection::vec(1u64..1000, 1..50)) {
            let mut prev = Some(start);
            let mut cur = start;
            prop_assert_eq!(unwrap_sequence(None, start as u32), u64::from(start as u32));
            for s in steps {
                cur += s;
                let got = unwrap_sequence(prev, cur as u32);
                prop_assert_eq!(got, cur);
                prev = Some(got);
            }
        }
    }

    #[test]
    fn frame_rejects_lengths_past_the_end() {
        let mut b = vec![op::CHUNK];
        b.extend_from_slice(&u64::MAX.to_le_bytes());
        assert!(frame(&b, 0).is_none());
        let mut ok = vec![op::DATA_END];
        ok.extend_from_slice(&4u64.to_le_bytes());
        ok.extend_from_slice(&[0; 4]);
        assert_eq!(frame(&ok, 0).map(|f| f.2), Some(13));
    }
}
