//! Writing captures: an `mcap::Writer` with the crash-safety policy of a recorder.
//!
//! * Chunks are uncompressed by default: a file cut by a power loss is then readable up
//!   to the last whole message (see [`reader`](super::reader)), not only up to the
//!   last whole chunk. zstd can be chosen where disk space matters more.
//! * The open chunk is closed and handed to the OS at least once per second of
//!   `log_time` ([`CaptureWriter::write`]) and whenever the caller asks
//!   ([`CaptureWriter::flush`], which the recorder calls from a timer so a quiet
//!   channel cannot hold data back).
//! * Chunks are assembled in memory and written whole (`disable_seeking`), so a cut
//!   never leaves a chunk header that promises bytes that were never written.

use super::{CaptureError, foxglove};
use mcap::records::MessageHeader;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

/// How chunks are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ChunkCompression {
    /// Recoverable to the last whole message after a cut (the default).
    #[default]
    None,
    /// Smaller; a cut loses the chunk being written (at most `flush_interval`).
    Zstd,
}

/// Options of a capture file.
#[derive(Debug, Clone, Copy)]
pub struct CaptureOptions {
    pub compression: ChunkCompression,
    /// Close the open chunk once its first message is this old [ns of log_time].
    pub flush_interval_ns: u64,
    /// Also close it once it holds this many bytes.
    pub chunk_size: u64,
}

impl Default for CaptureOptions {
    fn default() -> Self {
        Self {
            compression: ChunkCompression::None,
            flush_interval_ns: 1_000_000_000,
            chunk_size: 8 << 20,
        }
    }
}

/// A channel of this capture.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChannelId(u16);

/// An MCAP capture being written.
pub struct CaptureWriter<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    opts: CaptureOptions,
    /// log_time of the first message in the open chunk.
    chunk_start_ns: Option<u64>,
    /// Next sequence number per channel.
    sequence: Vec<u32>,
    schemas: BTreeMap<&'static str, u16>,
    messages: u64,
}

impl<W: Write + Seek> std::fmt::Debug for CaptureWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CaptureWriter")
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

impl CaptureWriter<BufWriter<File>> {
    /// Creates (truncates) `path`.
    pub fn create(path: &Path, opts: CaptureOptions) -> Result<Self, CaptureError> {
        let file = File::create(path).map_err(|e| CaptureError::io(path, e))?;
        Self::new(BufWriter::with_capacity(1 << 20, file), opts)
    }
}

impl<W: Write + Seek> CaptureWriter<W> {
    pub fn new(w: W, opts: CaptureOptions) -> Result<Self, CaptureError> {
        let compression = match opts.compression {
            ChunkCompression::None => None,
            ChunkCompression::Zstd => Some(mcap::Compression::Zstd),
        };
        let mcap = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("georef/", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .chunk_size(Some(opts.chunk_size))
            .disable_seeking(true)
            .create(w)?;
        Ok(Self {
            mcap,
            opts,
            chunk_start_ns: None,
            sequence: Vec::new(),
            schemas: BTreeMap::new(),
            messages: 0,
        })
    }

    fn channel(
        &mut self,
        topic: &str,
        schema: u16,
        encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<ChannelId, CaptureError> {
        let id = self.mcap.add_channel(schema, topic, encoding, metadata)?;
        let k = usize::from(id);
        if self.sequence.len() <= k {
            self.sequence.resize(k + 1, 0);
        }
        Ok(ChannelId(id))
    }

    /// A channel of raw device bytes (no schema), e.g. `x-ln200-hdlc`.
    pub fn add_raw_channel(
        &mut self,
        topic: &str,
        message_encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<ChannelId, CaptureError> {
        self.channel(topic, 0, message_encoding, metadata)
    }

    /// A schemaless JSON channel (the simulator's truth channels).
    pub fn add_json_channel(
        &mut self,
        topic: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<ChannelId, CaptureError> {
        self.channel(topic, 0, "json", metadata)
    }

    fn foxglove_schema(&mut self, name: &'static str) -> Result<u16, CaptureError> {
        if let Some(id) = self.schemas.get(name) {
            return Ok(*id);
        }
        let data = match name {
            "foxglove.RawImage" => foxglove::raw_image_descriptor(),
            _ => foxglove::location_fix_descriptor(),
        };
        let id = self.mcap.add_schema(name, "protobuf", &data)?;
        self.schemas.insert(name, id);
        Ok(id)
    }

    /// A `foxglove.RawImage` channel (protobuf).
    pub fn add_raw_image_channel(
        &mut self,
        topic: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<ChannelId, CaptureError> {
        let schema = self.foxglove_schema("foxglove.RawImage")?;
        self.channel(topic, schema, "protobuf", metadata)
    }

    /// A `foxglove.LocationFix` channel (protobuf).
    pub fn add_location_fix_channel(
        &mut self,
        topic: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<ChannelId, CaptureError> {
        let schema = self.foxglove_schema("foxglove.LocationFix")?;
        self.channel(topic, schema, "protobuf", metadata)
    }

    /// A channel like `c` (a channel read from another capture): same topic,
    /// encoding, schema and metadata. For tools that copy or transform captures.
    pub fn add_channel_like(
        &mut self,
        c: &super::reader::ChannelInfo,
    ) -> Result<ChannelId, CaptureError> {
        match c.schema_name.as_str() {
            "foxglove.RawImage" => self.add_raw_image_channel(&c.topic, &c.metadata),
            "foxglove.LocationFix" => self.add_location_fix_channel(&c.topic, &c.metadata),
            _ if c.message_encoding == "json" => self.add_json_channel(&c.topic, &c.metadata),
            _ => self.add_raw_channel(&c.topic, &c.message_encoding, &c.metadata),
        }
    }

    /// Writes one message. `log_time_ns` is the host receive time (ns since the Unix
    /// epoch); `publish_time_ns` the device's own time of the data where it has one
    /// (exposure time of a frame), else the receive time.
    pub fn write(
        &mut self,
        channel: ChannelId,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> Result<(), CaptureError> {
        let k = usize::from(channel.0);
        let sequence = self.sequence.get(k).copied().unwrap_or(0);
        if let Some(s) = self.sequence.get_mut(k) {
            *s = s.wrapping_add(1);
        }
        let start = *self.chunk_start_ns.get_or_insert(log_time_ns);
        self.mcap.write_to_known_channel(
            &MessageHeader {
                channel_id: channel.0,
                sequence,
                log_time: log_time_ns,
                publish_time: publish_time_ns,
            },
            data,
        )?;
        self.messages += 1;
        if log_time_ns.saturating_sub(start) >= self.opts.flush_interval_ns {
            self.flush()?;
        }
        Ok(())
    }

    /// Closes the open chunk and pushes it to the OS.
    pub fn flush(&mut self) -> Result<(), CaptureError> {
        self.mcap.flush()?;
        self.chunk_start_ns = None;
        Ok(())
    }

    /// A metadata record (device configuration, calibration, simulator parameters).
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), CaptureError> {
        self.mcap.write_metadata(&mcap::records::Metadata {
            name: name.to_owned(),
            metadata,
        })?;
        Ok(())
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Writes the summary section and the closing magic.
    pub fn finish(mut self) -> Result<W, CaptureError> {
        self.mcap.finish()?;
        Ok(self.mcap.into_inner())
    }
}
