//! kinehand recordings: the frames of a live stream (or a dataset folder), the service's
//! results, and the settings and model they were made with, in one MCAP file (the robotics
//! log standard: <https://mcap.dev>), so a session can be replayed bit for bit, shared, and
//! read by other tools. The layout is docs/RECORDING.md.
//!
//! - channels `/kinehand/stream/{id}/frames` (schema [`FRAME_SCHEMA`]) and
//!   `/kinehand/stream/{id}/results` ([`RESULT_SCHEMA`]), message encoding
//!   [`MESSAGE_ENCODING`]: the `#[repr(C)]` wire bytes of `kinehand-proto`, a frame's header
//!   followed by its pixels;
//! - a message's `log_time` is when the recorder took it, its `publish_time` the frame's
//!   capture time (both `CLOCK_MONOTONIC` ns), its `sequence` the frame's sequence (low 32 bits);
//! - metadata records [`META_RECORDING`], [`META_SERVICE`] and [`META_MODEL`].
//!
//! Writing ([`RecordingWriter`]) reuses one buffer for every frame; reading
//! ([`RecordingReader`]) streams the file, so memory scales with one chunk, not the file.

mod schema;

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read};
use std::mem::size_of;
use std::path::{Path, PathBuf};

use kinehand_proto::bytes::{as_bytes, from_bytes};
use kinehand_proto::{FrameHeader, PoseResult, WIRE_VERSION};
use mcap::records::{MessageHeader, Metadata, Record};

pub use schema::{
    frame_layout, result_layout, FRAME_SCHEMA, MESSAGE_ENCODING, RESULT_SCHEMA, SCHEMA_ENCODING,
};

/// The recording layout's version (metadata `kinehand.recording`, key `format_version`).
pub const FORMAT_VERSION: &str = "1";
/// Metadata: what the recording is (format and wire version, source, prefix, streams).
pub const META_RECORDING: &str = "kinehand.recording";
/// Metadata: the service's settings, as the recorder knew them.
pub const META_SERVICE: &str = "kinehand.service";
/// Metadata: the model's manifest (key `manifest.json`: the file's text).
pub const META_MODEL: &str = "kinehand.model";

/// The frames topic of a stream.
pub fn frames_topic(stream: u32) -> String {
    format!("/kinehand/stream/{stream}/frames")
}

/// The results topic of a stream.
pub fn results_topic(stream: u32) -> String {
    format!("/kinehand/stream/{stream}/results")
}

/// What can go wrong with a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a readable MCAP file: {source}")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{path}: {what}")]
    Foreign { path: PathBuf, what: String },
}

pub type Result<T, E = RecordingError> = std::result::Result<T, E>;

/// The largest record or chunk a reader accepts (compressed and decompressed): far above any
/// frame (a 4096 × 4096 frame is 32 MiB), and a bound on what a corrupt length field can make
/// the reader allocate.
pub const MAX_RECORD_BYTES: usize = 256 << 20;

fn reader_options() -> mcap::sans_io::LinearReaderOptions {
    mcap::sans_io::LinearReaderOptions::default()
        .with_record_length_limit(MAX_RECORD_BYTES)
        .with_prevalidate_chunk_crcs(true)
}

/// Metadata: name → key → value.
pub type MetadataMap = BTreeMap<String, BTreeMap<String, String>>;

/// Messages written or read, per kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    pub frames: u64,
    pub results: u64,
}

/// Writes a recording; [`RecordingWriter::finish`] ends the file (summary and index).
pub struct RecordingWriter {
    path: PathBuf,
    out: mcap::Writer<BufWriter<File>>,
    frame_schema: u16,
    result_schema: u16,
    /// Channel ids by stream: frames, results.
    channels: BTreeMap<u32, (u16, u16)>,
    buf: Vec<u8>,
    counts: Counts,
}

impl RecordingWriter {
    /// Creates `path` (replacing a file there) with the recording metadata `recording`
    /// (format and wire version are added).
    pub fn create(path: &Path, recording: BTreeMap<String, String>) -> Result<Self> {
        let io = |source| RecordingError::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = File::create(path).map_err(io)?;
        let mcap_err = |source| RecordingError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        let mut out = mcap::WriteOptions::new()
            .profile("kinehand")
            .library(concat!("kinehand-recording/", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Lz4))
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(mcap_err)?;
        let frame_schema = out
            .add_schema(FRAME_SCHEMA, SCHEMA_ENCODING, frame_layout().as_bytes())
            .map_err(mcap_err)?;
        let result_schema = out
            .add_schema(RESULT_SCHEMA, SCHEMA_ENCODING, result_layout().as_bytes())
            .map_err(mcap_err)?;
        let mut meta = recording;
        meta.insert("format_version".into(), FORMAT_VERSION.into());
        meta.insert("wire_version".into(), WIRE_VERSION.to_string());
        out.write_metadata(&Metadata {
            name: META_RECORDING.into(),
            metadata: meta,
        })
        .map_err(mcap_err)?;
        Ok(RecordingWriter {
            path: path.to_path_buf(),
            out,
            frame_schema,
            result_schema,
            channels: BTreeMap::new(),
            buf: Vec::new(),
            counts: Counts::default(),
        })
    }

    fn mcap_err(&self, source: mcap::McapError) -> RecordingError {
        RecordingError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    fn channels_of(&mut self, stream: u32) -> Result<(u16, u16)> {
        if let Some(&c) = self.channels.get(&stream) {
            return Ok(c);
        }
        let meta = BTreeMap::from([
            ("stream".to_string(), stream.to_string()),
            ("wire_version".to_string(), WIRE_VERSION.to_string()),
        ]);
        let frames = self
            .out
            .add_channel(
                self.frame_schema,
                &frames_topic(stream),
                MESSAGE_ENCODING,
                &meta,
            )
            .map_err(|e| self.mcap_err(e))?;
        let results = self
            .out
            .add_channel(
                self.result_schema,
                &results_topic(stream),
                MESSAGE_ENCODING,
                &meta,
            )
            .map_err(|e| self.mcap_err(e))?;
        self.channels.insert(stream, (frames, results));
        Ok((frames, results))
    }

    /// A metadata record (`META_SERVICE`, `META_MODEL`, or any other name).
    pub fn write_metadata(&mut self, name: &str, metadata: BTreeMap<String, String>) -> Result<()> {
        self.out
            .write_metadata(&Metadata {
                name: name.into(),
                metadata,
            })
            .map_err(|e| self.mcap_err(e))
    }

    /// One frame as it was sent: its header and its payload, on the header's stream.
    pub fn write_frame(&mut self, header: &FrameHeader, pixels: &[u16], log_ns: u64) -> Result<()> {
        let (channel_id, _) = self.channels_of(header.stream)?;
        self.buf.clear();
        self.buf.extend_from_slice(as_bytes(header));
        self.buf.reserve(pixels.len() * 2);
        for p in pixels {
            self.buf.extend_from_slice(&p.to_le_bytes());
        }
        let h = MessageHeader {
            channel_id,
            sequence: header.sequence as u32,
            log_time: log_ns,
            publish_time: header.capture_ns,
        };
        self.out
            .write_to_known_channel(&h, &self.buf)
            .map_err(|e| RecordingError::Mcap {
                path: self.path.clone(),
                source: e,
            })?;
        self.counts.frames += 1;
        Ok(())
    }

    /// One result, on its stream.
    pub fn write_result(&mut self, result: &PoseResult, log_ns: u64) -> Result<()> {
        let (_, channel_id) = self.channels_of(result.stream)?;
        let h = MessageHeader {
            channel_id,
            sequence: result.sequence as u32,
            log_time: log_ns,
            publish_time: result.capture_ns,
        };
        self.out
            .write_to_known_channel(&h, as_bytes(result))
            .map_err(|e| self.mcap_err(e))?;
        self.counts.results += 1;
        Ok(())
    }

    /// What was written so far.
    pub fn counts(&self) -> Counts {
        self.counts
    }

    /// Ends the file: summary, indexes, footer.
    pub fn finish(mut self) -> Result<Counts> {
        self.out.finish().map_err(|e| self.mcap_err(e))?;
        Ok(self.counts)
    }
}

/// One message of a recording.
// A result (1320 B) is larger than a frame's header and pixel vector; an entry is made once
// per message and moved out, so boxing it would only add an allocation per result.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Entry {
    Frame {
        header: FrameHeader,
        pixels: Vec<u16>,
        log_ns: u64,
    },
    Result {
        result: PoseResult,
        log_ns: u64,
    },
}

/// Reads a recording's messages in file order.
pub struct RecordingReader {
    path: PathBuf,
    messages: mcap::io::MessageReader<BufReader<File>>,
    index: u64,
    failed: bool,
}

impl RecordingReader {
    pub fn open(path: &Path) -> Result<Self> {
        let file = File::open(path).map_err(|source| RecordingError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(RecordingReader {
            path: path.to_path_buf(),
            messages: mcap::io::MessageReader::new_with_options(
                BufReader::with_capacity(1 << 20, file),
                reader_options(),
            ),
            index: 0,
            failed: false,
        })
    }

    fn foreign(&self, what: String) -> RecordingError {
        RecordingError::Foreign {
            path: self.path.clone(),
            what,
        }
    }

    fn decode(&self, m: &mcap::Message<'_>) -> Result<Entry> {
        let channel = &m.channel;
        let schema = channel.schema.as_deref();
        let kind = check_channel(channel.as_ref(), schema).map_err(|what| self.foreign(what))?;
        let data = &m.data;
        match kind {
            Kind::Frame => {
                let hs = size_of::<FrameHeader>();
                if data.len() < hs || (data.len() - hs) % 2 != 0 {
                    return Err(self.foreign(format!(
                        "message {} on {}: {} bytes, not a {hs}-byte frame header and whole u16 pixels",
                        self.index,
                        channel.topic,
                        data.len()
                    )));
                }
                let header = from_bytes::<FrameHeader>(&data[..hs]).expect("the length matches");
                let pixels = data[hs..]
                    .chunks_exact(2)
                    .map(|b| u16::from_le_bytes([b[0], b[1]]))
                    .collect();
                Ok(Entry::Frame {
                    header,
                    pixels,
                    log_ns: m.log_time,
                })
            }
            Kind::Result => {
                let result = from_bytes::<PoseResult>(data).ok_or_else(|| {
                    self.foreign(format!(
                        "message {} on {}: {} bytes, a result is {}",
                        self.index,
                        channel.topic,
                        data.len(),
                        size_of::<PoseResult>()
                    ))
                })?;
                Ok(Entry::Result {
                    result,
                    log_ns: m.log_time,
                })
            }
        }
    }
}

impl Iterator for RecordingReader {
    type Item = Result<Entry>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let out = match self.messages.next()? {
            Ok(m) => self.decode(&m),
            Err(source) => Err(RecordingError::Mcap {
                path: self.path.clone(),
                source,
            }),
        };
        self.index += 1;
        self.failed = out.is_err();
        Some(out)
    }
}

enum Kind {
    Frame,
    Result,
}

/// Which kinehand channel this is, or why it is none: topic, encodings and the schema's exact
/// layout text (a recording of another wire layout does not pass).
fn check_channel(
    channel: &mcap::Channel<'_>,
    schema: Option<&mcap::Schema<'_>>,
) -> std::result::Result<Kind, String> {
    let Some(schema) = schema else {
        return Err(format!("channel {} has no schema", channel.topic));
    };
    let (kind, layout) = match schema.name.as_str() {
        FRAME_SCHEMA => (Kind::Frame, frame_layout()),
        RESULT_SCHEMA => (Kind::Result, result_layout()),
        other => {
            return Err(format!(
                "channel {} has schema {other:?}, not a kinehand schema ({FRAME_SCHEMA}, {RESULT_SCHEMA})",
                channel.topic
            ))
        }
    };
    if channel.message_encoding != MESSAGE_ENCODING || schema.encoding != SCHEMA_ENCODING {
        return Err(format!(
            "channel {}: encodings {:?}/{:?}, expected {MESSAGE_ENCODING:?}/{SCHEMA_ENCODING:?}",
            channel.topic, channel.message_encoding, schema.encoding
        ));
    }
    if schema.data != Cow::Borrowed(layout.as_bytes()) {
        let first = String::from_utf8_lossy(&schema.data)
            .lines()
            .next()
            .unwrap_or_default()
            .to_string();
        return Err(format!(
            "channel {}: schema {} is another layout ({first:?}); this build reads wire version {WIRE_VERSION}",
            channel.topic, schema.name
        ));
    }
    Ok(kind)
}

/// Every metadata record of the file (a later record of the same name replaces an earlier).
pub fn read_metadata(path: &Path) -> Result<MetadataMap> {
    let io = |source| RecordingError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mcap_err = |source| RecordingError::Mcap {
        path: path.to_path_buf(),
        source,
    };
    let mut file = File::open(path).map_err(io)?;
    let mut reader = mcap::sans_io::LinearReader::new_with_options(reader_options());
    let mut out = MetadataMap::new();
    while let Some(event) = reader.next_event() {
        match event.map_err(mcap_err)? {
            mcap::sans_io::LinearReadEvent::ReadRequest(need) => {
                let n = file.read(reader.insert(need)).map_err(io)?;
                reader.notify_read(n);
            }
            mcap::sans_io::LinearReadEvent::Record { opcode, data } => {
                if opcode == mcap::records::op::METADATA {
                    if let Record::Metadata(m) =
                        mcap::parse_record(opcode, data).map_err(mcap_err)?
                    {
                        out.insert(m.name, m.metadata);
                    }
                }
            }
        }
    }
    Ok(out)
}

/// What [`check`] found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CheckReport {
    pub counts: Counts,
    /// Streams that have frames or results.
    pub streams: Vec<u32>,
    /// Frames whose payload is not `width × height` pixels (recorded as sent).
    pub odd_frames: u64,
    pub metadata: MetadataMap,
}

/// Reads the whole file back: every message decodes under this build's schemas, and the
/// recording metadata is there with this format version.
pub fn check(path: &Path) -> Result<CheckReport> {
    let metadata = read_metadata(path)?;
    let foreign = |what: String| RecordingError::Foreign {
        path: path.to_path_buf(),
        what,
    };
    let rec = metadata.get(META_RECORDING).ok_or_else(|| {
        foreign(format!(
            "no {META_RECORDING} metadata: not a kinehand recording"
        ))
    })?;
    match rec.get("format_version").map(String::as_str) {
        Some(FORMAT_VERSION) => {}
        other => {
            return Err(foreign(format!(
                "recording format version {other:?}, this build reads {FORMAT_VERSION}"
            )))
        }
    }
    let mut report = CheckReport {
        metadata,
        ..CheckReport::default()
    };
    let mut streams = std::collections::BTreeSet::new();
    for entry in RecordingReader::open(path)? {
        match entry? {
            Entry::Frame { header, pixels, .. } => {
                report.counts.frames += 1;
                streams.insert(header.stream);
                if pixels.len() as u64 != header.pixel_count() {
                    report.odd_frames += 1;
                }
            }
            Entry::Result { result, .. } => {
                report.counts.results += 1;
                streams.insert(result.stream);
            }
        }
    }
    report.streams = streams.into_iter().collect();
    Ok(report)
}

/// The metadata map of the model folder `dir`: its manifest's text.
pub fn model_metadata(dir: &Path) -> Result<BTreeMap<String, String>> {
    let path = dir.join("manifest.json");
    let text = std::fs::read_to_string(&path).map_err(|source| RecordingError::Io {
        path: path.clone(),
        source,
    })?;
    Ok(BTreeMap::from([
        ("path".to_string(), dir.display().to_string()),
        ("manifest.json".to_string(), text),
    ]))
}
