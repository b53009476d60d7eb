//! The episode CSV recorder (`--record`): every row with the model's prediction of it
//! (`pred_*`, `pred_std_*` extra columns), one episode per run of consecutive ticks. Rows
//! are flushed every `flush_rows` to part files beside the output (each a valid episode
//! CSV, so a crash loses at most that many rows); the output itself is written at the end
//! and the parts removed.

use std::path::{Path, PathBuf};

use ustar_episode::format::{write_episodes, Episode, STATE_NAMES};

use super::assemble::Row;
use super::score::Prediction;
use super::session::ShadowError;

/// An episode CSV being recorded.
pub struct Recorder {
    path: PathBuf,
    parts: PathBuf,
    episodes: Vec<Episode>,
    last_tick: Option<i64>,
    flushed: (usize, usize), // (episode index, row index) already in part files
    part_no: usize,
    flush_rows: usize,
    rows_since_flush: usize,
}

fn extra_names() -> Vec<String> {
    STATE_NAMES
        .iter()
        .map(|n| format!("pred_{n}"))
        .chain(STATE_NAMES.iter().map(|n| format!("pred_std_{n}")))
        .collect()
}

impl Recorder {
    /// Starts a recording to `path`, flushing every `flush_rows` rows to `PATH.parts/`.
    pub fn new(path: &Path, flush_rows: usize) -> Result<Recorder, ShadowError> {
        let mut parts = path.as_os_str().to_owned();
        parts.push(".parts");
        let parts = PathBuf::from(parts);
        if parts.exists() {
            std::fs::remove_dir_all(&parts).map_err(|e| ShadowError::Io {
                path: parts.clone(),
                err: e,
            })?;
        }
        std::fs::create_dir_all(&parts).map_err(|e| ShadowError::Io {
            path: parts.clone(),
            err: e,
        })?;
        Ok(Recorder {
            path: path.into(),
            parts,
            episodes: Vec::new(),
            last_tick: None,
            flushed: (0, 0),
            part_no: 0,
            flush_rows: flush_rows.max(1),
            rows_since_flush: 0,
        })
    }

    /// Adds a row and the prediction made for it.
    pub fn push(&mut self, row: &Row, pred: Option<&Prediction>) -> Result<(), ShadowError> {
        if self.last_tick.is_none_or(|k| row.tick != k + 1) || self.episodes.is_empty() {
            let id = self.episodes.len() as i64;
            self.episodes.push(Episode {
                id,
                split: "shadow".into(),
                extra_names: extra_names(),
                ..Default::default()
            });
        }
        self.last_tick = Some(row.tick);
        let e = self.episodes.last_mut().unwrap();
        e.t.push(row.t);
        e.controls.push(row.u);
        e.wind.push(row.w);
        e.obs_mask.push(1);
        e.state.push(row.x);
        e.obs.push(row.x);
        let mut extra = [f64::NAN; 24];
        if let Some(p) = pred {
            extra[..12].copy_from_slice(&p.mean);
            if let Some(s) = p.std {
                extra[12..].copy_from_slice(&s);
            }
        }
        e.extra.extend_from_slice(&extra);
        self.rows_since_flush += 1;
        if self.rows_since_flush >= self.flush_rows {
            self.flush_part()?;
        }
        Ok(())
    }

    /// Writes the rows not yet in a part file to the next part (each part a valid episode CSV).
    fn flush_part(&mut self) -> Result<(), ShadowError> {
        let (ei, ri) = self.flushed;
        let mut chunk = Vec::new();
        for (i, e) in self.episodes.iter().enumerate().skip(ei) {
            let from = if i == ei { ri } else { 0 };
            if from >= e.len() {
                continue;
            }
            chunk.push(e.tail(from));
        }
        if !chunk.is_empty() {
            self.part_no += 1;
            write_episodes(
                &self.parts.join(format!("part-{:06}.csv", self.part_no)),
                &chunk,
            )?;
        }
        let last = self.episodes.len().saturating_sub(1);
        self.flushed = (last, self.episodes.last().map(|e| e.len()).unwrap_or(0));
        self.rows_since_flush = 0;
        Ok(())
    }

    /// Writes the recording and removes the part files; returns the rows written.
    pub fn finish(self) -> Result<usize, ShadowError> {
        write_episodes(&self.path, &self.episodes)?;
        std::fs::remove_dir_all(&self.parts).map_err(|e| ShadowError::Io {
            path: self.parts.clone(),
            err: e,
        })?;
        Ok(self.episodes.iter().map(|e| e.len()).sum())
    }
}
