//! A TensorBoard event-file writer for scalars and text: TFRecord framing (length, masked
//! CRC32C of the length, the serialised `Event`, its masked CRC32C) around TensorFlow's `Event`
//! message. No maintained Rust crate writes these with the current prost, and the format is 30
//! lines.
//!
//! A resumed run continues from its last checkpoint, so the event files may hold steps past it
//! (written before a crash). [`EventWriter::resume`] cuts them back to the checkpoint, as the
//! CSV logs are cut, and writes `SessionLog START` at the first new step, which TensorBoard
//! itself reads as "drop what older files hold from here on".

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use prost::Message;
use selftransfer_proto::tensorboard::{
    Event, SessionLog, Summary, SummaryMetadata, TensorProto, event::What, session_log, summary,
    summary_metadata,
};

pub struct EventWriter {
    out: BufWriter<File>,
}

/// TensorFlow's `DT_STRING`.
const DT_STRING: i32 = 7;

fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

fn frame(event: &Event) -> Vec<u8> {
    let data = event.encode_to_vec();
    let len = (data.len() as u64).to_le_bytes();
    let mut record = Vec::with_capacity(data.len() + 16);
    record.extend_from_slice(&len);
    record.extend_from_slice(&masked_crc(&len).to_le_bytes());
    record.extend_from_slice(&data);
    record.extend_from_slice(&masked_crc(&data).to_le_bytes());
    record
}

/// The events of one file, in order, up to the first record that is cut short or fails its
/// checksum (the tail of a file whose writer was killed).
pub fn read_events(bytes: &[u8]) -> Vec<Event> {
    let mut events = Vec::new();
    let mut rest = bytes;
    while rest.len() >= 12 {
        let len_bytes = &rest[..8];
        let crc = u32::from_le_bytes(rest[8..12].try_into().expect("4 bytes"));
        if crc != masked_crc(len_bytes) {
            break;
        }
        let len = u64::from_le_bytes(len_bytes.try_into().expect("8 bytes"));
        let Some(end) = usize::try_from(len).ok().and_then(|l| l.checked_add(16)) else {
            break;
        };
        if rest.len() < end {
            break;
        }
        let data = &rest[12..end - 4];
        let crc = u32::from_le_bytes(rest[end - 4..end].try_into().expect("4 bytes"));
        match Event::decode(data) {
            Ok(event) if crc == masked_crc(data) => events.push(event),
            _ => break,
        }
        rest = &rest[end..];
    }
    events
}

/// Rewrites every event file in `dir` without the events after `step` (atomically, file by
/// file).
fn cut_after(dir: &Path, step: i64) -> std::io::Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    for entry in entries {
        let path = entry?.path();
        let is_events = path
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with("events.out.tfevents."));
        if !is_events {
            continue;
        }
        let bytes = std::fs::read(&path)?;
        let events = read_events(&bytes);
        let kept: Vec<u8> = events
            .iter()
            .filter(|e| e.step <= step || matches!(e.what, Some(What::FileVersion(_))))
            .flat_map(frame)
            .collect();
        if kept.len() != bytes.len() {
            selftransfer_policy::io::write_atomic(&path, &kept)?;
        }
    }
    Ok(())
}

impl EventWriter {
    /// Creates a new event file in `dir` (TensorBoard reads every file of a folder).
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let host = std::env::var("HOSTNAME").unwrap_or_else(|_| "localhost".into());
        let stem = format!(
            "events.out.tfevents.{}.{host}.{}",
            now() as u64,
            std::process::id()
        );
        // A second writer in the same second and process gets a numbered name.
        let mut n = 0;
        let file = loop {
            let name = if n == 0 {
                stem.clone()
            } else {
                format!("{stem}.{n}")
            };
            match File::create_new(dir.join(name)) {
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => n += 1,
                other => break other?,
            }
        };
        let mut writer = Self {
            out: BufWriter::new(file),
        };
        writer.write_event(&Event {
            wall_time: now(),
            step: 0,
            what: Some(What::FileVersion("brain.Event:2".into())),
        })?;
        Ok(writer)
    }

    /// Continues the events of a run resumed at `step`: older files lose what they hold after
    /// `step`, and a new file starts with `SessionLog START` at `step + 1`.
    pub fn resume(dir: &Path, step: i64) -> std::io::Result<Self> {
        cut_after(dir, step)?;
        let mut writer = Self::create(dir)?;
        writer.write_event(&Event {
            wall_time: now(),
            step: step + 1,
            what: Some(What::SessionLog(SessionLog {
                status: session_log::SessionStatus::Start as i32,
                checkpoint_path: String::new(),
                msg: format!("resumed from the checkpoint at step {step}"),
            })),
        })?;
        Ok(writer)
    }

    fn write_event(&mut self, event: &Event) -> std::io::Result<()> {
        self.out.write_all(&frame(event))
    }

    /// Writes scalars `(tag, value)` at `step`.
    pub fn scalars(&mut self, step: i64, values: &[(&str, f64)]) -> std::io::Result<()> {
        let value = values
            .iter()
            .map(|(tag, v)| summary::Value {
                tag: (*tag).to_owned(),
                metadata: None,
                value: Some(summary::value::Value::SimpleValue(*v as f32)),
            })
            .collect();
        self.summary(step, value)
    }

    /// Writes `markdown` under `tag` at `step` (TensorBoard's Text tab).
    pub fn text(&mut self, step: i64, tag: &str, markdown: &str) -> std::io::Result<()> {
        let value = summary::Value {
            tag: tag.to_owned(),
            metadata: Some(SummaryMetadata {
                plugin_data: Some(summary_metadata::PluginData {
                    plugin_name: "text".into(),
                    content: Vec::new(),
                }),
            }),
            value: Some(summary::value::Value::Tensor(TensorProto {
                dtype: DT_STRING,
                tensor_shape: Some(Default::default()),
                string_val: vec![markdown.as_bytes().to_vec()],
            })),
        };
        self.summary(step, vec![value])
    }

    fn summary(&mut self, step: i64, value: Vec<summary::Value>) -> std::io::Result<()> {
        self.write_event(&Event {
            wall_time: now(),
            step,
            what: Some(What::Summary(Summary { value })),
        })
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn masked_crc_matches_tensorflow() {
        // TensorFlow's crc32c test vector: crc32c("123456789") = 0xe3069283.
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
        // ((crc >> 15) | (crc << 17)) + 0xa282ead8, computed by hand.
        assert_eq!(masked_crc(b"123456789"), 0xc78a_b0e5);
    }

    fn files(dir: &Path) -> Vec<Vec<Event>> {
        let mut paths: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        paths.sort();
        paths
            .iter()
            .map(|p| read_events(&std::fs::read(p).unwrap()))
            .collect()
    }

    #[test]
    fn records_are_framed_and_decode() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::create(dir.path()).unwrap();
        w.scalars(7, &[("a/b", 1.5)]).unwrap();
        w.text(7, "config", "`seed = 3`").unwrap();
        w.flush().unwrap();
        let events = files(dir.path()).remove(0);
        assert_eq!(events.len(), 3);
        assert_eq!(events[1].step, 7);
        let Some(What::Summary(s)) = &events[1].what else {
            panic!()
        };
        assert_eq!(s.value[0].tag, "a/b");
        let Some(What::Summary(s)) = &events[2].what else {
            panic!()
        };
        let Some(summary::value::Value::Tensor(t)) = &s.value[0].value else {
            panic!()
        };
        assert_eq!(t.string_val, [b"`seed = 3`".to_vec()]);
    }

    #[test]
    fn a_torn_tail_is_dropped() {
        let mut bytes = frame(&Event {
            step: 1,
            ..Default::default()
        });
        let second = frame(&Event {
            step: 2,
            ..Default::default()
        });
        bytes.extend_from_slice(&second[..second.len() - 3]);
        let events = read_events(&bytes);
        assert_eq!(events.iter().map(|e| e.step).collect::<Vec<_>>(), [1]);
    }

    #[test]
    fn resume_cuts_older_files_and_marks_the_restart() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::create(dir.path()).unwrap();
        for step in [100, 200, 300, 400] {
            w.scalars(step, &[("x", step as f64)]).unwrap();
        }
        w.flush().unwrap();
        drop(w);
        // Resumed from the checkpoint at 200.
        let mut w = EventWriter::resume(dir.path(), 200).unwrap();
        w.scalars(300, &[("x", -1.0)]).unwrap();
        w.flush().unwrap();
        let mut all = files(dir.path());
        // The older file is the one that starts with steps before the checkpoint.
        all.sort_by_key(|f| {
            f.iter()
                .any(|e| matches!(e.what, Some(What::SessionLog(_))))
        });
        let steps = |events: &[Event]| -> Vec<i64> {
            events
                .iter()
                .filter(|e| matches!(e.what, Some(What::Summary(_))))
                .map(|e| e.step)
                .collect()
        };
        let (older, newer) = (&all[0], &all[1]);
        assert_eq!(steps(older), [100, 200], "cut back to the checkpoint");
        assert_eq!(steps(newer), [300]);
        let Some(What::SessionLog(log)) = &newer[1].what else {
            panic!("{:?}", newer[1])
        };
        assert_eq!(log.status, session_log::SessionStatus::Start as i32);
        assert_eq!(newer[1].step, 201);
    }
}
