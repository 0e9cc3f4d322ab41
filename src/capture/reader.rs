//! Reading captures, including captures cut short by a power loss.
//!
//! The `mcap` crate's readers treat a chunk as all or nothing, and a recorder that
//! lost power mid-write leaves a final chunk (or record) that is incomplete. This
//! reader walks the records itself: each whole record is parsed with
//! [`mcap::parse_record`]; an uncompressed chunk whose end is missing is read record
//! by record up to the cut, so every message wholly written before the cut is
//! returned. Nothing after a damaged record is guessed at: reading stops there and
//! [`ReadEnd`] says where and why.
//!
//! Memory is bounded by the largest record (`max_record_len`), not by the file.

use super::CaptureError;
use mcap::records::{Record, op};
use std::collections::HashMap;
use std::io::Read;
use std::sync::Arc;

/// A channel as declared in the capture.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    /// Schema name ("" for schemaless channels).
    pub schema_name: String,
    pub metadata: std::collections::BTreeMap<String, String>,
}

/// One message of a capture.
#[derive(Debug, Clone)]
pub struct CapturedMessage {
    pub channel: Arc<ChannelInfo>,
    pub sequence: u32,
    /// Host receive time [ns since the Unix epoch].
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
    /// File offset just past this message's record (a cut at or after it keeps it).
    pub end_offset: u64,
}

/// What the reader yields.
#[derive(Debug, Clone)]
pub enum CaptureItem {
    Message(CapturedMessage),
    /// A metadata record: name and key–value pairs.
    Metadata {
        name: String,
        entries: std::collections::BTreeMap<String, String>,
    },
}

/// How reading ended.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum ReadEnd {
    /// Still reading.
    #[default]
    NotYet,
    /// The data section ended normally (footer and closing magic present or not needed).
    Complete,
    /// The file stops inside a record at byte `offset` (power loss, copy cut short);
    /// everything before was returned.
    Truncated { offset: u64 },
    /// A record at `offset` could not be parsed; everything before was returned.
    Damaged { offset: u64, reason: String },
}

/// Streaming reader over any `Read`.
pub struct CaptureReader<R: Read> {
    src: R,
    offset: u64,
    max_record_len: u64,
    channels: HashMap<u16, Arc<ChannelInfo>>,
    schemas: HashMap<u16, String>,
    /// Records of the chunk being read, and the read position in it.
    chunk: Vec<u8>,
    chunk_pos: usize,
    /// The chunk being read was cut: its last record may be incomplete.
    chunk_cut: bool,
    chunk_offset: u64,
    /// File offset of the first byte of the chunk's records.
    chunk_records_offset: u64,
    /// A compressed chunk's messages all end at the chunk's end in the file (their
    /// offsets in the decompressed records are not file offsets).
    chunk_end_offset: Option<u64>,
    body: Vec<u8>,
    pub end: ReadEnd,
}

impl<R: Read> std::fmt::Debug for CaptureReader<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CaptureReader")
            .field("offset", &self.offset)
            .field("end", &self.end)
            .finish_non_exhaustive()
    }
}

/// Largest record accepted by default (a chunk of several seconds of camera frames).
pub const DEFAULT_MAX_RECORD_LEN: u64 = 1 << 30;

impl<R: Read> CaptureReader<R> {
    /// Checks the leading magic and prepares to read.
    pub fn new(mut src: R) -> Result<Self, CaptureError> {
        let mut magic = [0u8; 8];
        src.read_exact(&mut magic)
            .map_err(|_| CaptureError::NotMcap("shorter than the MCAP magic".into()))?;
        if magic != mcap::MAGIC {
            return Err(CaptureError::NotMcap("no MCAP magic at the start".into()));
        }
        Ok(Self {
            src,
            offset: 8,
            max_record_len: DEFAULT_MAX_RECORD_LEN,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            chunk: Vec::new(),
            chunk_pos: 0,
            chunk_cut: false,
            chunk_offset: 0,
            chunk_records_offset: 0,
            chunk_end_offset: None,
            body: Vec::new(),
            end: ReadEnd::NotYet,
        })
    }

    /// Channels seen so far.
    pub fn channels(&self) -> impl Iterator<Item = &Arc<ChannelInfo>> {
        self.channels.values()
    }

    /// Byte offset reached in the file.
    pub fn offset(&self) -> u64 {
        self.offset
    }

    /// Reads up to `buf.len()` bytes; returns how many (less only at end of file).
    fn fill(&mut self, buf_len: usize) -> std::io::Result<usize> {
        self.body.clear();
        let got = (&mut self.src)
            .take(buf_len as u64)
            .read_to_end(&mut self.body)?;
        self.offset += got as u64;
        Ok(got)
    }

    /// Next top-level record (opcode, body in `self.body`), or the end.
    fn next_record(&mut self) -> Result<Option<(u8, bool)>, CaptureError> {
        let start = self.offset;
        let got = self.fill(9)?;
        if got == 0 {
            // Clean end without footer/closing magic: everything is in.
            self.end = ReadEnd::Complete;
            return Ok(None);
        }
        if got < 9 {
            // The trailing magic is 8 bytes; anything else this short is a cut record.
            self.end = if self.body[..] == mcap::MAGIC[..got.min(8)] && got == 8 {
                ReadEnd::Complete
            } else {
                ReadEnd::Truncated { offset: start }
            };
            return Ok(None);
        }
        let opcode = self.body[0];
        let mut len8 = [0u8; 8];
        len8.copy_from_slice(&self.body[1..9]);
        let len = u64::from_le_bytes(len8);
        if len > self.max_record_len {
            self.end = ReadEnd::Damaged {
                offset: start,
                reason: format!(
                    "record length {len} exceeds the {} limit",
                    self.max_record_len
                ),
            };
            return Ok(None);
        }
        let got = self.fill(len as usize)?;
        Ok(Some((opcode, (got as u64) < len)))
    }

    /// Parses a whole (or, for chunks, possibly cut) record body in `self.body`.
    fn take_record(
        &mut self,
        opcode: u8,
        cut: bool,
        offset: u64,
    ) -> Result<Option<CaptureItem>, String> {
        if opcode == op::CHUNK {
            return self.open_chunk(cut, offset).map(|()| None);
        }
        if cut {
            return Err(String::new()); // signalled as truncation by the caller
        }
        let body = std::mem::take(&mut self.body);
        let item = self.record_item(opcode, &body, self.offset);
        self.body = body;
        item
    }

    fn record_item(
        &mut self,
        opcode: u8,
        body: &[u8],
        end_offset: u64,
    ) -> Result<Option<CaptureItem>, String> {
        match opcode {
            op::SCHEMA | op::CHANNEL | op::MESSAGE | op::METADATA => {}
            // Indexes, statistics, attachments: not needed for a linear read.
            _ => return Ok(None),
        }
        if !prefixes_fit(opcode, body) {
            return Err("a length prefix overruns its record".into());
        }
        let rec = mcap::parse_record(opcode, body).map_err(|e| e.to_string())?;
        Ok(match rec {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name);
                None
            }
            Record::Channel(c) => {
                let info = ChannelInfo {
                    id: c.id,
                    topic: c.topic,
                    message_encoding: c.message_encoding,
                    schema_name: self.schemas.get(&c.schema_id).cloned().unwrap_or_default(),
                    metadata: c.metadata,
                };
                self.channels.insert(c.id, Arc::new(info));
                None
            }
            Record::Message { header, data } => {
                let channel = self
                    .channels
                    .get(&header.channel_id)
                    .cloned()
                    .ok_or_else(|| {
                        format!("message on undeclared channel {}", header.channel_id)
                    })?;
                Some(CaptureItem::Message(CapturedMessage {
                    channel,
                    sequence: header.sequence,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data: data.into_owned(),
                    end_offset,
                }))
            }
            Record::Metadata(m) => Some(CaptureItem::Metadata {
                name: m.name,
                entries: m.metadata,
            }),
            _ => None,
        })
    }

    /// Starts reading the records of the chunk in `self.body`.
    fn open_chunk(&mut self, cut: bool, offset: u64) -> Result<(), String> {
        let b = &self.body;
        let u64_at = |k: usize| -> Option<u64> {
            b.get(k..k + 8).map(|s| {
                let mut a = [0u8; 8];
                a.copy_from_slice(s);
                u64::from_le_bytes(a)
            })
        };
        // Header: start, end, uncompressed size (u64 ×3), crc (u32), compression
        // (u32-length string), records length (u64), records.
        let clen = b
            .get(28..32)
            .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]) as usize)
            .ok_or("chunk header cut")?;
        let compression = b
            .get(32..32 + clen)
            .and_then(|s| std::str::from_utf8(s).ok())
            .ok_or("chunk header cut")?
            .to_owned();
        let records_len = u64_at(32 + clen).ok_or("chunk header cut")? as usize;
        let records_start = 40 + clen;
        let avail = b.len().saturating_sub(records_start).min(records_len);
        let records = &b[records_start..records_start + avail];
        self.chunk_cut = cut || avail < records_len;
        self.chunk_offset = offset;
        self.chunk_records_offset = offset + 9 + records_start as u64;
        self.chunk_end_offset = (!compression.is_empty()).then_some(self.offset);
        match compression.as_str() {
            "" => {
                self.chunk.clear();
                self.chunk.extend_from_slice(records);
            }
            "zstd" if !self.chunk_cut => {
                // The header's uncompressed size is only a claim: grow the buffer
                // with what really decompresses (`bulk` would allocate the claim up
                // front), up to the claim and the record limit, and insist they agree.
                let want = u64_at(16).unwrap_or(0).min(self.max_record_len);
                let mut dec =
                    zstd::stream::read::Decoder::with_buffer(records).map_err(|e| e.to_string())?;
                self.chunk.clear();
                (&mut dec)
                    .take(want + 1)
                    .read_to_end(&mut self.chunk)
                    .map_err(|e| e.to_string())?;
                if self.chunk.len() as u64 != want {
                    return Err(format!(
                        "zstd chunk does not decompress to the {want} bytes its header says"
                    ));
                }
            }
            "zstd" => {
                // A cut zstd frame: no whole message can be trusted from it.
                self.chunk.clear();
            }
            other => {
                return Err(format!(
                    "chunk compression '{other}' is not supported (decompress the file with `mcap decompress`)"
                ));
            }
        }
        self.chunk_pos = 0;
        Ok(())
    }

    /// Next record inside the open chunk.
    fn next_in_chunk(&mut self) -> Option<Result<Option<CaptureItem>, ReadEnd>> {
        let rest = self.chunk.get(self.chunk_pos..)?;
        if rest.is_empty() {
            return None;
        }
        let at = self.chunk_offset;
        if rest.len() < 9 {
            self.chunk_pos = self.chunk.len();
            return Some(Err(ReadEnd::Truncated { offset: at }));
        }
        let opcode = rest[0];
        let mut len8 = [0u8; 8];
        len8.copy_from_slice(&rest[1..9]);
        let len = u64::from_le_bytes(len8);
        if len > (rest.len() - 9) as u64 {
            self.chunk_pos = self.chunk.len();
            return Some(Err(if self.chunk_cut {
                ReadEnd::Truncated { offset: at }
            } else {
                ReadEnd::Damaged {
                    offset: at,
                    reason: "record overruns its chunk".into(),
                }
            }));
        }
        let len = len as usize;
        let body_start = self.chunk_pos + 9;
        self.chunk_pos = body_start + len;
        let chunk = std::mem::take(&mut self.chunk);
        let end = self
            .chunk_end_offset
            .unwrap_or(self.chunk_records_offset + self.chunk_pos as u64);
        let item = self.record_item(opcode, &chunk[body_start..body_start + len], end);
        self.chunk = chunk;
        Some(item.map_err(|reason| ReadEnd::Damaged { offset: at, reason }))
    }

    /// Next item, `None` at the end (see [`CaptureReader::end`] for how it ended).
    pub fn next_item(&mut self) -> Result<Option<CaptureItem>, CaptureError> {
        loop {
            if self.end != ReadEnd::NotYet {
                return Ok(None);
            }
            match self.next_in_chunk() {
                Some(Ok(Some(item))) => return Ok(Some(item)),
                Some(Ok(None)) => continue,
                Some(Err(end)) => {
                    self.end = end;
                    return Ok(None);
                }
                None => {
                    if self.chunk_cut {
                        self.end = ReadEnd::Truncated {
                            offset: self.chunk_offset,
                        };
                        return Ok(None);
                    }
                }
            }
            let offset = self.offset;
            let Some((opcode, cut)) = self.next_record()? else {
                return Ok(None);
            };
            if opcode == op::FOOTER || opcode == op::DATA_END && !cut {
                // The summary section follows; the data section is complete.
                self.end = ReadEnd::Complete;
                return Ok(None);
            }
            match self.take_record(opcode, cut, offset) {
                Ok(Some(item)) => return Ok(Some(item)),
                Ok(None) => {}
                Err(reason) if cut || reason.is_empty() => {
                    self.end = ReadEnd::Truncated { offset };
                }
                Err(reason) => self.end = ReadEnd::Damaged { offset, reason },
            }
        }
    }
}

/// Whether every `u32` length prefix (strings, byte arrays, string maps) of a
/// Schema, Channel or Metadata record fits inside the record: `mcap::parse_record`
/// reserves what a prefix claims before reading, so one lying prefix would allocate
/// up to 4 GiB from a few bytes of file (found by fuzzing).
fn prefixes_fit(opcode: u8, body: &[u8]) -> bool {
    fn skip(c: &mut &[u8], n: usize) -> Option<()> {
        *c = c.get(n..)?;
        Some(())
    }
    fn prefixed<'a>(c: &mut &'a [u8]) -> Option<&'a [u8]> {
        let n = u32::from_le_bytes(c.get(..4)?.try_into().ok()?) as usize;
        let field = c.get(4..4usize.checked_add(n)?)?;
        *c = &c[4 + n..];
        Some(field)
    }
    fn map(c: &mut &[u8]) -> Option<()> {
        let mut m = prefixed(c)?;
        while !m.is_empty() {
            prefixed(&mut m)?;
            prefixed(&mut m)?;
        }
        Some(())
    }
    let c = &mut &body[..];
    match opcode {
        op::SCHEMA => skip(c, 2)
            .and_then(|()| prefixed(c))
            .and_then(|_| prefixed(c))
            .and_then(|_| prefixed(c))
            .is_some(),
        op::CHANNEL => skip(c, 4)
            .and_then(|()| prefixed(c))
            .and_then(|_| prefixed(c))
            .and_then(|_| map(c))
            .is_some(),
        op::METADATA => prefixed(c).and_then(|_| map(c)).is_some(),
        _ => true,
    }
}

impl<R: Read> Iterator for CaptureReader<R> {
    type Item = Result<CaptureItem, CaptureError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_item().transpose()
    }
}
