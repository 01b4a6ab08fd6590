//! `gaitctl recover`: turns a truncated or unindexed recording into a
//! complete, indexed one.
//!
//! Everything readable is kept: every complete chunk, and the complete
//! messages of a half-written last chunk (salvage). Schemas, channels (with
//! their metadata), metadata records and messages are copied in file order
//! into a new file written by the `mcap` crate's writer, which adds the summary
//! (chunk and message indexes, statistics). The new file is written next to
//! the target and renamed over it only when it is complete, so a failure
//! leaves the original untouched.
//!
//! ```no_run
//! use gaitrig_record::recover::recover;
//! let report = recover(std::path::Path::new("trial.mcap"), None)?;
//! println!("kept {} messages", report.messages);
//! # Ok::<(), gaitrig_record::RecordError>(())
//! ```

use super::RecordError;
use super::reader::{End, IndexOptions, Recording};
use mcap::records::{MessageHeader, Metadata};
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// What recover did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecoverReport {
    /// The file read.
    pub input: PathBuf,
    /// The file written.
    pub output: PathBuf,
    /// How the input ended.
    pub input_end: End,
    /// Messages kept.
    pub messages: u64,
    /// Of those, from a half-written last chunk.
    pub salvaged: u64,
    /// Size of the output.
    pub output_bytes: u64,
}

/// Recovers `input` into `output` (default: in place).
pub fn recover(input: &Path, output: Option<&Path>) -> Result<RecoverReport, RecordError> {
    let rec = Recording::open(input)?;
    let ix = rec.index_with(IndexOptions { verify_crc: true, salvage: true })?;
    let target = output.unwrap_or(input).to_path_buf();
    let dir = target.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = target.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "recording".into());
    let tmp = dir.join(format!(".{name}.recover-{}", std::process::id()));
    let io = |action, source, path: &Path| RecordError::Io { action, source, path: path.to_path_buf() };
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)
        .map_err(|e| io("cannot create the recovered file", e, &tmp))?;
    let result = (|| {
        let mcap_err = |source| RecordError::Mcap { source, path: tmp.clone() };
        let library = if ix.library.is_empty() { super::writer::software_version() } else { ix.library.clone() };
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .chunk_size(Some(8 << 20))
            .profile(ix.profile.clone())
            .library(library)
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(mcap_err)?;
        let mut schema_ids = BTreeMap::new();
        for s in ix.schemas.values() {
            schema_ids.insert(s.id, w.add_schema(&s.name, &s.encoding, &s.data).map_err(mcap_err)?);
        }
        let mut channel_ids = BTreeMap::new();
        for c in ix.channels.values() {
            let schema = if c.schema_id == 0 { 0 } else { schema_ids.get(&c.schema_id).copied().unwrap_or(0) };
            let id =
                w.add_channel_with_id(c.id, schema, &c.topic, &c.message_encoding, &c.metadata).map_err(mcap_err)?;
            channel_ids.insert(c.id, id);
        }
        for m in &ix.metadata {
            w.write_metadata(&Metadata { name: m.name.clone(), metadata: m.metadata.clone() }).map_err(mcap_err)?;
        }
        for m in &ix.messages {
            let Some(&channel_id) = channel_ids.get(&m.channel_id) else {
                continue;
            };
            let header =
                MessageHeader { channel_id, sequence: m.sequence, log_time: m.log_time, publish_time: m.publish_time };
            w.write_to_known_channel(&header, rec.message_bytes(m)).map_err(mcap_err)?;
        }
        w.finish().map_err(mcap_err)?;
        let mut inner = w.into_inner();
        std::io::Write::flush(&mut inner).map_err(|e| io("cannot write the recovered file", e, &tmp))?;
        inner.get_ref().sync_all().map_err(|e| io("cannot sync the recovered file", e, &tmp))?;
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, &target).map_err(|e| io("cannot move the recovered file into place", e, &target))?;
    let output_bytes = std::fs::metadata(&target).map(|m| m.len()).unwrap_or(0);
    Ok(RecoverReport {
        input: input.to_path_buf(),
        output: target,
        input_end: ix.end.clone(),
        messages: ix.messages.len() as u64,
        salvaged: ix.salvaged as u64,
        output_bytes,
    })
}
