//! Per-run CSV files: `metrics.csv` (one row per episode) and `diagnostics.csv` (training
//! scalars every K updates). Rows are flushed as they are written; on `--resume` the rows that
//! came after the checkpoint are cut (atomically) so that the files match the restored run.

use std::fs::{File, OpenOptions};
use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRow {
    pub episode: u64,
    /// Environment steps when the episode ended.
    pub step: u64,
    #[serde(rename = "return")]
    pub episode_return: f64,
    pub length: u32,
    pub wall_s: f64,
    /// Share of this episode's executed actions that were advisor samples.
    #[serde(default)]
    pub advisor_share: f64,
    /// Mean index of the accepted advisor candidate (empty when none was accepted).
    #[serde(default)]
    pub mean_accepted_index: Option<f64>,
    /// Version of the advisor in use (0: none yet; Self-Transfer generation otherwise).
    #[serde(default)]
    pub advisor_version: u32,
    /// Which learner ran the episode (0, or 0/1 for Dual Policy Distillation).
    #[serde(default)]
    pub learner: u32,
    /// Of the accepted advisor candidates, the share that had the highest learner density of
    /// their N (empty when none was accepted).
    #[serde(default)]
    pub argmax_share: Option<f64>,
    /// The episode ended in a terminal state (the robot fell) ...
    #[serde(default)]
    pub terminated: bool,
    /// ... or was cut by the time limit.
    #[serde(default)]
    pub truncated: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticsRow {
    pub update: u64,
    pub step: u64,
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub alpha_loss: f64,
    pub alpha: f64,
    pub entropy: f64,
    pub q_mean: f64,
}

/// One deterministic evaluation of the learner's actor (`evaluations.csv`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvaluationRow {
    /// Environment steps when it ran.
    pub step: u64,
    /// Episodes finished when it ran.
    pub episode: u64,
    pub mean_return: f64,
    pub std_return: f64,
    pub mean_length: f64,
    pub episodes: usize,
    /// Each episode's return, `;`-separated.
    pub returns: String,
}

/// Appends rows of `T` to a CSV file, writing the header for a new file.
pub struct CsvLog<T> {
    writer: csv::Writer<File>,
    _row: std::marker::PhantomData<T>,
}

impl<T: Serialize + for<'de> Deserialize<'de>> CsvLog<T> {
    /// Opens `path`, first keeping only the rows for which `keep` holds (all rows if `None`).
    pub fn open(path: &Path, keep: Option<&dyn Fn(&T) -> bool>) -> Result<Self> {
        let exists = path.exists();
        if let (true, Some(keep)) = (exists, keep) {
            let rows: Vec<T> = read_rows(path)?.into_iter().filter(|r| keep(r)).collect();
            let mut w = csv::Writer::from_writer(Vec::new());
            for r in &rows {
                w.serialize(r)?;
            }
            if rows.is_empty() {
                // Still write the header so the file is a valid CSV.
                std::fs::remove_file(path)?;
            } else {
                selftransfer_policy::io::write_atomic(path, &w.into_inner()?)?;
            }
        }
        let has_rows = path.exists() && std::fs::metadata(path)?.len() > 0;
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("opening {}", path.display()))?;
        let writer = csv::WriterBuilder::new()
            .has_headers(!has_rows)
            .from_writer(file);
        Ok(Self {
            writer,
            _row: std::marker::PhantomData,
        })
    }

    pub fn write(&mut self, row: &T) -> Result<()> {
        self.writer.serialize(row)?;
        self.writer.flush()?;
        Ok(())
    }
}

pub fn read_rows<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<Vec<T>> {
    let mut r =
        csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    r.deserialize()
        .collect::<Result<_, _>>()
        .with_context(|| format!("parsing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(episode: u64) -> EpisodeRow {
        EpisodeRow {
            episode,
            step: episode * 10,
            episode_return: -1.0,
            length: 10,
            wall_s: 0.5,
            advisor_share: 0.0,
            mean_accepted_index: None,
            advisor_version: 0,
            learner: 0,
            argmax_share: None,
            terminated: true,
            truncated: false,
        }
    }

    #[test]
    fn appends_and_truncates_on_resume() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.csv");
        let mut log = CsvLog::open(&path, None).unwrap();
        for e in 0..5 {
            log.write(&row(e)).unwrap();
        }
        drop(log);
        let keep = |r: &EpisodeRow| r.episode < 3;
        let mut log = CsvLog::<EpisodeRow>::open(&path, Some(&keep)).unwrap();
        log.write(&row(3)).unwrap();
        let rows: Vec<EpisodeRow> = read_rows(&path).unwrap();
        assert_eq!(
            rows.iter().map(|r| r.episode).collect::<Vec<_>>(),
            [0, 1, 2, 3]
        );
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with(
            "episode,step,return,length,wall_s,advisor_share,mean_accepted_index,advisor_version,learner,argmax_share,terminated,truncated\n"
        ));
    }
}
