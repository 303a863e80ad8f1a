//! TensorBoard event files beside a run's `metrics.jsonl`, one event per
//! metrics line, so `tensorboard --logdir runs` shows every run live, and a
//! sweep's seeds (one run folder each) as runs it overlays.
//!
//! The writer is ours, about a page: the crates that write the format
//! either build their protobuf code with `protoc` at build time (`tboard`,
//! `tfrecord`) or are unmaintained and pull an old image stack
//! (`tensorboard-rs`). The format is small and fixed: TFRecord framing
//! (length, masked CRC-32C of it, the data, masked CRC-32C of that) around
//! `tensorflow.Event` protobuf messages, encoded with `prost`'s derive.
//! A test reads the files back with TensorBoard's own reader.

use anyhow::{Context, Result};

use crate::outputs::MetricsLine;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The folder inside a run folder.
pub const DIR: &str = "tensorboard";

/// (TensorBoard tag, its value in a metrics line): every scalar a line
/// gives. `faults/restarts` is the sum of the line's restart counters.
type Scalar = (&'static str, fn(&MetricsLine) -> Option<f64>);
pub const SCALARS: [Scalar; 12] = [
    ("success/test", |l| Some(l.test_success)),
    ("success/train", |l| l.train_success),
    ("learner/critic_loss", |l| Some(l.loss)),
    ("learner/actor_loss", |l| Some(l.actor_loss)),
    ("learner/mean_q", |l| Some(l.mean_q)),
    ("speed/env_steps_per_s", |l| Some(l.steps_per_s)),
    ("speed/updates_per_s", |l| Some(l.updates_per_s)),
    ("actors/policy_lag", |l| Some(l.policy_lag)),
    ("replay/size", |l| Some(l.replay_size as f64)),
    ("replay/evicted_episodes", |l| {
        Some(l.evicted_episodes as f64)
    }),
    ("faults/rejected", |l| Some(l.rejected as f64)),
    ("faults/restarts", |l| Some(l.restarts.total() as f64)),
];

#[derive(Clone, PartialEq, prost::Message)]
struct Event {
    #[prost(double, tag = "1")]
    wall_time: f64,
    #[prost(int64, tag = "2")]
    step: i64,
    #[prost(string, optional, tag = "3")]
    file_version: Option<String>,
    #[prost(message, optional, tag = "5")]
    summary: Option<Summary>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct Summary {
    #[prost(message, repeated, tag = "1")]
    value: Vec<Value>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct Value {
    #[prost(string, tag = "1")]
    tag: String,
    #[prost(float, optional, tag = "2")]
    simple_value: Option<f32>,
}

/// TFRecord's CRC: CRC-32C, rotated and offset so that a CRC of data that
/// itself holds CRCs is not degenerate.
fn masked_crc(bytes: &[u8]) -> u32 {
    let c = crc32c::crc32c(bytes);
    c.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One TFRecord around `data`.
fn record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc(data).to_le_bytes());
    out
}

fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// An event file of this launch: each launch of a run (a resume too) gets
/// its own, and TensorBoard reads a folder's files as one run.
pub struct EventWriter {
    file: File,
    path: PathBuf,
}

impl EventWriter {
    /// A new event file in `dir` (made if missing), named as TensorBoard
    /// looks for them (`events.out.tfevents.SECONDS.HOST.PID`).
    pub fn create(dir: &Path) -> Result<EventWriter> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_else(|_| "localhost".into());
        let now = unix_now();
        let mut n = 0;
        let (file, path) = loop {
            let path = dir.join(format!(
                "events.out.tfevents.{:010}.{host}.{}.{n}",
                now as u64,
                std::process::id()
            ));
            // Never over another launch's file.
            match File::options().write(true).create_new(true).open(&path) {
                Ok(f) => break (f, path),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && n < 100 => n += 1,
                Err(e) => {
                    return Err(e).with_context(|| format!("cannot create {}", path.display()));
                }
            }
        };
        let mut w = EventWriter { file, path };
        w.write(&Event {
            wall_time: now,
            step: 0,
            file_version: Some("brain.Event:2".into()),
            summary: None,
        })?;
        Ok(w)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write(&mut self, e: &Event) -> Result<()> {
        use prost::Message;
        self.file
            .write_all(&record(&e.encode_to_vec()))
            .with_context(|| format!("cannot write {}", self.path.display()))
    }

    /// Scalars at `step` (env steps), stamped now.
    pub fn scalars(&mut self, step: u64, values: &[(&str, f64)]) -> Result<()> {
        self.write(&Event {
            wall_time: unix_now(),
            step: step as i64,
            file_version: None,
            summary: Some(Summary {
                value: values
                    .iter()
                    .map(|(tag, v)| Value {
                        tag: tag.to_string(),
                        simple_value: Some(*v as f32),
                    })
                    .collect(),
            }),
        })
    }

    /// One metrics line's scalars (`SCALARS`; one that is not there or
    /// not finite, such as train success before any episode, is left out).
    pub fn metrics_line(&mut self, line: &MetricsLine) -> Result<()> {
        self.scalars(line.env_steps, &scalars_of(line))
    }
}

/// The `SCALARS` a metrics line holds.
pub fn scalars_of(line: &MetricsLine) -> Vec<(&'static str, f64)> {
    SCALARS
        .iter()
        .filter_map(|&(tag, value)| value(line).filter(|v| v.is_finite()).map(|v| (tag, v)))
        .collect()
}

/// Writes `tensorboard/` event files beside every `metrics.jsonl` under
/// `root` that has none, from its lines (committed results, runs from
/// before the launcher wrote them); returns the files written.
pub fn from_metrics(root: &Path) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let entries =
            std::fs::read_dir(&dir).with_context(|| format!("cannot read {}", dir.display()))?;
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() && p.file_name().is_some_and(|n| n != DIR) {
                stack.push(p);
            }
        }
        let metrics = dir.join(protocol::run_folder::METRICS);
        if !metrics.is_file() || dir.join(DIR).exists() {
            continue;
        }
        let lines = crate::outputs::read_metrics(&metrics)?;
        let mut w = EventWriter::create(&dir.join(DIR))?;
        for l in &lines {
            w.metrics_line(l)?;
        }
        written.push(w.path().to_path_buf());
    }
    written.sort();
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_frames_its_data_with_masked_crcs() {
        // CRC-32C of "123456789" is 0xE3069283 (the standard check value).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
        let r = record(b"abc");
        assert_eq!(r.len(), 8 + 4 + 3 + 4);
        assert_eq!(&r[..8], &3u64.to_le_bytes());
        assert_eq!(&r[12..15], b"abc");
        let c = crc32c::crc32c(b"abc");
        // TFRecord's mask as its spec writes it, not as our code does.
        #[allow(clippy::manual_rotate)]
        let masked = ((c >> 15) | (c << 17)).wrapping_add(0xa282_ead8);
        assert_eq!(&r[15..], &masked.to_le_bytes());
    }

    #[test]
    fn a_line_gives_its_scalars_and_skips_what_it_lacks() {
        let line = MetricsLine::parse(
            r#"{"epoch": 1, "env_steps": 5000, "test_success": 0.5, "train_success": null,
                "loss": 0.25, "mean_q": null, "actor_restarts": 2, "learner_restarts": 1}"#,
        )
        .unwrap();
        let s = scalars_of(&line);
        assert!(s.contains(&("success/test", 0.5)));
        assert!(s.contains(&("learner/critic_loss", 0.25)));
        assert!(s.contains(&("faults/restarts", 3.0)));
        assert!(
            !s.iter()
                .any(|(t, _)| *t == "success/train" || *t == "learner/mean_q")
        );
    }

    #[test]
    fn each_launch_writes_its_own_file() {
        let dir = std::env::temp_dir().join(format!("hs-tb-{}", std::process::id()));
        let a = EventWriter::create(&dir).unwrap();
        let b = EventWriter::create(&dir).unwrap();
        assert_ne!(a.path(), b.path());
        assert!(
            a.path()
                .file_name()
                .unwrap()
                .to_string_lossy()
                .contains("tfevents")
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
