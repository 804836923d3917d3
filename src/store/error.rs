//! [`StoreError`]: everything the store can fail with, with structured fields so the API
//! layer can map variants to status codes (`NotFound` → 404, `Conflict` and
//! `InvalidTransition` → 409, `Invalid` → 400/422, the rest → 500) without parsing text.

use crate::dataset::DatasetError;
use std::path::Path;

/// Errors of the store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// A row that was asked for does not exist.
    #[error("{what} {id} not found: check the id, or list the {what}s to see which exist")]
    NotFound {
        /// Kind of thing (`session`, `solve`, …).
        what: &'static str,
        /// Its id or key as given.
        id: String,
    },
    /// The request contradicts data already stored (a constraint would be violated).
    #[error("{what}: {reason}")]
    Conflict {
        /// What was being done.
        what: String,
        /// What it conflicts with and what to do instead.
        reason: String,
    },
    /// A capture offered to a session that is not taking captures (paused, aborted,
    /// done, failed), possibly because its state changed while the capture was written.
    #[error(
        "adding capture '{key}' to session {session}: the session is '{state}'; captures can be added only while it is 'created' or 'running' (resume a paused session first)"
    )]
    NotAcceptingCaptures {
        /// Session id.
        session: i64,
        /// Capture key offered.
        key: String,
        /// The session's state.
        state: String,
    },
    /// A state change that the state machine does not allow.
    #[error("{what} {id} cannot go from '{from}' to '{to}'; allowed from '{from}': {allowed}")]
    InvalidTransition {
        /// `session` or `solve`.
        what: &'static str,
        /// Its id.
        id: i64,
        /// Current state.
        from: String,
        /// Requested state.
        to: String,
        /// States reachable from `from`, comma-separated (or `none (final state)`).
        allowed: String,
    },
    /// Input that is malformed or does not fit (a corrupt image, a wrong size, an
    /// unknown method).
    #[error("{what}: {reason}")]
    Invalid {
        /// What was being checked.
        what: String,
        /// What is wrong and what to do.
        reason: String,
    },
    /// A stored row that does not parse back (hand-edited or written by a newer armcal).
    #[error(
        "{table} row {id} is unreadable: {reason}; was the database written by a newer armcal?"
    )]
    Corrupt {
        /// Table.
        table: &'static str,
        /// Row id.
        id: i64,
        /// Parser message.
        reason: String,
    },
    /// A stored JSON column that does not parse back as the type it was written from.
    #[error(
        "{table} row {id} is unreadable: {source}; was the database written by a newer armcal?"
    )]
    CorruptJson {
        /// Table.
        table: &'static str,
        /// Row id.
        id: i64,
        /// The parser's error, with the line and column in the stored text.
        #[source]
        source: serde_json::Error,
    },
    /// Too little free space on the data disk to take another capture safely.
    #[error(
        "only {available_mb} MB free on the data disk ({dir}), less than the {required_mb} MB `data.min_free_mb` asks to keep"
    )]
    StorageLow {
        /// The data directory.
        dir: String,
        /// MB available.
        available_mb: u64,
        /// MB required.
        required_mb: u64,
    },
    /// File-system error.
    #[error("{path}: {source}")]
    Io {
        /// Path involved.
        path: String,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// A dataset directory that cannot be read or written.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// Applying the migrations failed.
    #[error(
        "applying database migrations: {0}; if the database was written by a newer armcal, use that version or restore a backup"
    )]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// Any other database error.
    #[error("database error while {context}: {source}")]
    Database {
        /// What was being done.
        context: &'static str,
        /// Cause.
        #[source]
        source: sqlx::Error,
    },
}

impl StoreError {
    pub(crate) fn not_found(what: &'static str, id: impl ToString) -> Self {
        StoreError::NotFound {
            what,
            id: id.to_string(),
        }
    }

    pub(crate) fn invalid(what: impl Into<String>, reason: impl Into<String>) -> Self {
        StoreError::Invalid {
            what: what.into(),
            reason: reason.into(),
        }
    }

    /// Whether this failed because the data directory's file system is full (the OS's
    /// ENOSPC on an image write, SQLite's SQLITE_FULL on a commit). Nothing was stored;
    /// the same write succeeds once space is freed.
    pub fn is_storage_full(&self) -> bool {
        match self {
            StoreError::StorageLow { .. } => true,
            StoreError::Io { source, .. } => io_is_storage_full(source),
            StoreError::Database { source, .. } => match source {
                sqlx::Error::Io(e) => io_is_storage_full(e),
                sqlx::Error::Database(e) => {
                    // SQLITE_FULL (13); SQLite also says so in the message.
                    sqlite_primary_code(e.as_ref()) == Some(13)
                        || e.message().contains("database or disk is full")
                }
                _ => false,
            },
            _ => false,
        }
    }

    pub(crate) fn conflict(what: impl Into<String>, reason: impl Into<String>) -> Self {
        StoreError::Conflict {
            what: what.into(),
            reason: reason.into(),
        }
    }
}

impl StoreError {
    /// Whether the database was locked by another connection or program for longer
    /// than the busy timeout (SQLITE_BUSY or SQLITE_LOCKED, with their extended codes).
    /// Nothing was written; the same request succeeds once the lock is released.
    pub fn is_busy(&self) -> bool {
        match self {
            StoreError::Database {
                source: sqlx::Error::Database(e),
                ..
            } => matches!(sqlite_primary_code(e.as_ref()), Some(5 | 6)),
            _ => false,
        }
    }
}

/// SQLite's primary result code of a database error (extended codes carry it in the
/// low byte).
fn sqlite_primary_code(e: &dyn sqlx::error::DatabaseError) -> Option<i32> {
    e.code()?.parse::<i32>().ok().map(|c| c & 0xff)
}

fn io_is_storage_full(e: &std::io::Error) -> bool {
    // ENOSPC, and EDQUOT (a user's disk quota) which calls for the same remedy.
    e.kind() == std::io::ErrorKind::StorageFull || e.kind() == std::io::ErrorKind::QuotaExceeded
}

/// An `Io` error builder for `map_err`.
pub(crate) fn io_at(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Classifies a sqlx error: constraint violations become [`StoreError::Conflict`] (or
/// [`StoreError::Invalid`] for CHECK failures) naming the constraint, everything else
/// [`StoreError::Database`].
pub(crate) fn db(context: &'static str) -> impl FnOnce(sqlx::Error) -> StoreError {
    move |source| {
        if let sqlx::Error::Database(e) = &source {
            let msg = e.message().to_string();
            match e.kind() {
                sqlx::error::ErrorKind::UniqueViolation => {
                    return StoreError::conflict(
                        context,
                        format!("an entry with the same unique values already exists ({msg})"),
                    );
                }
                sqlx::error::ErrorKind::ForeignKeyViolation => {
                    return StoreError::conflict(
                        context,
                        format!(
                            "it refers to a row that does not exist, or is still referred to ({msg})"
                        ),
                    );
                }
                sqlx::error::ErrorKind::CheckViolation
                | sqlx::error::ErrorKind::NotNullViolation => {
                    return StoreError::invalid(
                        context,
                        format!("a value is out of range ({msg})"),
                    );
                }
                _ => {}
            }
        }
        StoreError::Database { context, source }
    }
}
