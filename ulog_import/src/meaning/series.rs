//! Signals as the rows sample them: a topic's selected columns sorted by time, with
//! duplicates and unusable samples dropped ([`Series`]), and the small helpers that
//! fetch a topic's columns and prepare series on two threads.

use crate::source::{Column, Log, TopicData, Values};
use crate::ImportError;

/// A signal sorted by time with duplicates removed: times in seconds, values per column.
/// Columns are borrowed from the decoded topic when no row had to be dropped or moved.
#[derive(Debug, Clone, Default)]
pub(super) struct Series<'a> {
    /// Sample times, seconds, strictly increasing.
    pub(super) t: Vec<f64>,
    /// One entry per selected column, parallel to `t`.
    pub(super) v: Vec<Col<'a>>,
}

/// One column of a [`Series`]: a range of a decoded column, or values of its own
/// (stored as the decoded column was).
#[derive(Debug, Clone)]
pub(super) enum Col<'a> {
    /// A range of the decoded column.
    Borrowed(Values<'a>),
    /// Values of its own.
    Owned(Column),
}

impl Col<'_> {
    /// All values.
    #[inline]
    pub(super) fn values(&self) -> Values<'_> {
        match self {
            Col::Borrowed(v) => *v,
            Col::Owned(c) => c.values(),
        }
    }
    /// Value `i`.
    #[inline]
    pub(super) fn get(&self, i: usize) -> f64 {
        self.values().get(i)
    }
}

impl<'a> Series<'a> {
    /// Sorts `td` by timestamp (stable; a repeated timestamp keeps the last sample) and
    /// keeps the rows where `keep` holds for the selected columns.
    pub(super) fn from_topic(
        td: &TopicData,
        cols: &[Values<'a>],
        keep: impl Fn(&[f64]) -> bool,
    ) -> Series<'a> {
        let n = td.len();
        let ts = &td.timestamp;
        let mut row = vec![0.0; cols.len()];
        let mut keep_row = |i: usize| {
            for (k, c) in cols.iter().enumerate() {
                row[k] = c.get(i);
            }
            keep(&row)
        };
        // Strictly increasing (the usual case): no sort and no duplicates to drop. When
        // the kept rows are one contiguous run (often: all, or all after the estimator
        // has converged), the columns are borrowed.
        let sorted = ts.windows(2).all(|w| w[0] < w[1]);
        if sorted && cols.iter().all(|c| c.len() == n) {
            let a = (0..n).find(|&i| keep_row(i)).unwrap_or(n);
            let b = (a..n).find(|&i| !keep_row(i)).unwrap_or(n);
            if (b..n).all(|i| !keep_row(i)) {
                return Series {
                    t: ts[a..b].iter().map(|&x| x as f64 / 1e6).collect(),
                    v: cols.iter().map(|c| Col::Borrowed(c.slice(a..b))).collect(),
                };
            }
        }
        let idx: Vec<usize> = if sorted {
            Vec::new()
        } else {
            let mut idx: Vec<usize> = (0..n).collect();
            idx.sort_by_key(|&i| ts[i]);
            idx
        };
        let at = |j: usize| if sorted { j } else { idx[j] };
        let mut t = Vec::with_capacity(n);
        let mut v: Vec<Column> = cols
            .iter()
            .map(|c| match c {
                Values::F32(_) => Column::F32(Vec::with_capacity(n)),
                Values::F64(_) => Column::F64(Vec::with_capacity(n)),
            })
            .collect();
        for j in 0..n {
            let i = at(j);
            if !sorted && j + 1 < n && ts[idx[j + 1]] == ts[i] {
                continue;
            }
            if !keep_row(i) {
                continue;
            }
            t.push(ts[i] as f64 / 1e6);
            for (k, c) in cols.iter().enumerate() {
                // an f32 value back into an f32 column: exact
                v[k].push(c.get(i));
            }
        }
        Series {
            t,
            v: v.into_iter().map(Col::Owned).collect(),
        }
    }

    /// The same series owning its columns.
    pub(super) fn into_owned(self) -> Series<'static> {
        Series {
            t: self.t,
            v: self
                .v
                .into_iter()
                .map(|c| {
                    Col::Owned(match c {
                        Col::Owned(c) => c,
                        Col::Borrowed(v) => v.to_column(),
                    })
                })
                .collect(),
        }
    }
}

/// `(a(), b())`, with `b` on a second thread when `parallel`.
pub(super) fn join2<A: Send, B: Send>(
    parallel: bool,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B + Send,
) -> (A, B) {
    if !parallel {
        return (a(), b());
    }
    std::thread::scope(|sc| {
        let h = sc.spawn(b);
        let ra = a();
        (
            ra,
            h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)),
        )
    })
}

/// The `keep` rule of most series: every selected value finite.
pub(super) fn all_finite(r: &[f64]) -> bool {
    r.iter().all(|x| x.is_finite())
}

/// The error for a topic that lacks a field the importer needs.
pub(super) fn missing_field(log: &Log, topic: &str, field: &str) -> ImportError {
    ImportError::MissingField {
        path: log.path.clone(),
        topic: topic.into(),
        field: field.into(),
    }
}

/// The columns `names` of `td`; an error naming the first one it lacks.
pub(super) fn columns<'a>(
    log: &Log,
    td: &'a TopicData,
    names: &[&str],
) -> Result<Vec<Values<'a>>, ImportError> {
    names
        .iter()
        .map(|n| td.column(n).ok_or_else(|| missing_field(log, &td.topic, n)))
        .collect()
}
