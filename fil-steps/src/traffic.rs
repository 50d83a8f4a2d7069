//! Communication accounting: what a `fil robot` or `fil cloud serve` run sends to and reads from
//! its exchange ([`fil_exchange::Exchange::traffic`]), booked one row per activity and appended to
//! `traffic.parquet` in the run's folder (a `fil-formats` traffic table; `fil report` sums them).
//!
//! A row holds the traffic since the previous one, so the rows of a run add up to everything its
//! exchange handle moved. Consecutive polls (or failed passes) merge into one row, so an idle
//! service does not grow the table.

use std::path::{Path, PathBuf};

use crate::error::{Context, Result};
use fil_exchange::{Exchange, Traffic};
use fil_formats::{read_traffic, write_traffic, TrafficRow};

/// The table's name in the run's folder.
pub const FILE: &str = "traffic.parquet";

/// Activity of the reads of the exchange's state (listings, acks, manifests).
pub const POLL: &str = "poll";
/// Activity of the traffic no other activity claimed: the step that failed.
pub const OTHER: &str = "other";

/// What a row is about: everything but its counts.
#[derive(Clone, Debug, Default)]
pub struct Entry {
    /// `upload`, `guide`, `review`, `poll`, `fuse`, `publish` or `other` (a step that failed).
    pub activity: &'static str,
    /// The robot concerned.
    pub robot: Option<String>,
    /// The sensor concerned.
    pub sensor: Option<String>,
    /// The guide generation concerned.
    pub generation: Option<u64>,
    /// The robot's round.
    pub round: Option<u64>,
    /// The upload concerned.
    pub upload_seq: Option<u64>,
}

impl Entry {
    /// An entry about nothing but its activity.
    pub fn of(activity: &'static str) -> Entry {
        Entry {
            activity,
            ..Entry::default()
        }
    }
}

/// The traffic rows of one run, booked as it goes and appended to the table by [`Ledger::write`].
pub struct Ledger {
    path: PathBuf,
    side: &'static str,
    run: u32,
    mark: Traffic,
    rows: Vec<TrafficRow>,
}

/// The rows of the table at `path` (none when there is no file); a file that is not a traffic
/// table is an error, never overwritten.
fn existing(path: &Path) -> Result<Vec<TrafficRow>> {
    if !path.try_exists().unwrap_or(true) {
        return Ok(Vec::new());
    }
    let (rows, _) = read_traffic(path).with_context(|| {
        format!(
            "reading the traffic table {} (move it away to start a new one)",
            path.display()
        )
    })?;
    Ok(rows)
}

impl Ledger {
    /// A ledger for this run on `ex` (`side`: `robot` or `cloud`), appending to
    /// `folder/traffic.parquet`: a table already there is read first (so a damaged one stops the
    /// run before it works), and this run's rows get the next run number.
    pub fn open(folder: &Path, side: &'static str, ex: &Exchange) -> Result<Ledger> {
        Ledger::open_from(folder, side, ex.traffic())
    }

    /// [`Ledger::open`], booking from the handle's count `mark` (`Traffic::default()`: everything
    /// the handle has moved since it was opened).
    pub fn open_from(folder: &Path, side: &'static str, mark: Traffic) -> Result<Ledger> {
        let path = folder.join(FILE);
        let run = existing(&path)?.iter().map(|r| r.run).max().unwrap_or(0) + 1;
        Ok(Ledger {
            path,
            side,
            run,
            mark,
            rows: Vec::new(),
        })
    }

    /// Books the traffic of `ex` since the previous booking as `entry` (nothing when there was
    /// none).
    pub fn book(&mut self, ex: &Exchange, entry: Entry) {
        let now = ex.traffic();
        let d = Traffic {
            requests: now.requests.saturating_sub(self.mark.requests),
            bytes_up: now.bytes_up.saturating_sub(self.mark.bytes_up),
            bytes_down: now.bytes_down.saturating_sub(self.mark.bytes_down),
        };
        self.mark = now;
        if d == Traffic::default() {
            return;
        }
        // Polls (and failures) in a row merge: an idle or failing service books one row.
        if entry.activity == POLL || entry.activity == OTHER {
            if let Some(last) = self
                .rows
                .last_mut()
                .filter(|r| r.activity == entry.activity)
            {
                last.requests += d.requests;
                last.bytes_up += d.bytes_up;
                last.bytes_down += d.bytes_down;
                return;
            }
        }
        self.rows.push(TrafficRow {
            run: self.run,
            side: self.side.to_string(),
            activity: entry.activity.to_string(),
            exchange: ex.url().to_string(),
            robot: entry.robot,
            sensor: entry.sensor,
            generation: entry.generation,
            round: entry.round,
            upload_seq: entry.upload_seq,
            requests: d.requests,
            bytes_up: d.bytes_up,
            bytes_down: d.bytes_down,
        });
    }

    /// Appends the rows booked since the last write to the table (rewritten atomically with the
    /// rows already there); nothing when there are none.
    pub fn write(&mut self) -> Result<()> {
        if self.rows.is_empty() {
            return Ok(());
        }
        let mut all = existing(&self.path)?;
        all.extend(self.rows.iter().cloned());
        write_traffic(&self.path, &all, serde_json::Value::Null)
            .with_context(|| format!("writing {}", self.path.display()))?;
        self.rows.clear();
        Ok(())
    }

    /// Books what no activity claimed as `other` (the step that failed, when `result` is an
    /// error), writes the table, and returns `result`; after a failed run, a failure to write is
    /// logged, so it does not hide the run's own error.
    pub fn finish<T>(&mut self, ex: &Exchange, result: Result<T>) -> Result<T> {
        match result {
            Ok(v) => {
                self.book(ex, Entry::of(OTHER));
                self.write()?;
                Ok(v)
            }
            Err(e) => {
                self.book(ex, Entry::of(OTHER));
                if let Err(w) = self.write() {
                    crate::progress::log(crate::error::chain(&w));
                }
                Err(e)
            }
        }
    }
}
