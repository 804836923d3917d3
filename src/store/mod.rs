//! The daemon's persistent state: SQLite through sqlx, plus image files.
//!
//! # Layout of the data directory
//! ```text
//! <data dir>/armcal.sqlite          the database (WAL mode: also -wal and -shm files)
//! <data dir>/images/ab/abcdef….png   capture images, named by the SHA-256 of their bytes
//! <data dir>/tmp/                   files being written (emptied by `recover`)
//! ```
//! The schema is in the top-level `migrations/` folder and is applied by
//! [`Store::open`]. Repository functions are methods of [`Store`], grouped by table in
//! the submodules; each returns typed domain records ([`types`]), converted from row
//! structs that stay private to their module.
//!
//! # Why images are files and not BLOBs
//! - **WAL and cache size**: a 1920x1080 PNG is 1–3 MB and a session has hundreds; as
//!   BLOBs every capture would pass through the WAL (written twice) and crowd the page
//!   cache that the small rows need. Outside, the database stays a few MB.
//! - **Backup**: the database can be copied with `VACUUM INTO` in seconds; the image
//!   folder, being write-once and content-named, is copied incrementally by rsync or
//!   any file backup, with no need to hold a read transaction open meanwhile.
//! - **Serving**: the API and dashboard can stream a file with `sendfile`, ranges and
//!   ETag = its hash, without loading a BLOB into memory.
//! - **Dedup and integrity**: the name is the hash, so an image captured or imported
//!   twice is stored once, and anything can re-verify a file against its name.
//!
//! The cost is that the file system and the database must be kept consistent by hand,
//! which the invariant below does.
//!
//! # Invariant: a capture row exists only once its image is durable
//! [`Store::add_capture`] writes each file to `tmp/`, fsyncs it, renames it into
//! `images/`, fsyncs the directory, and only then inserts the row in a transaction.
//! A crash or error in between can leave an image with no row (never a row with no
//! image); such images and any temp files are deleted by [`Store::recover`], which the
//! daemon calls at start-up. Every path that writes or deletes image files holds one
//! store-wide lock, so `recover` never deletes a file whose row is about to be
//! inserted and a failing import never deletes a file another capture just reused.
//!
//! # One process per data directory
//! [`Store::open`] takes an exclusive advisory lock on `<data dir>/armcal.lock` for the
//! life of the store (all clones); a second process (say a CLI command while the
//! daemon runs) gets a [`StoreError::Conflict`] telling it so. The in-process lock above
//! cannot protect against another process's `recover` deleting a file it just wrote,
//! and SQLite alone does not cover the files.
//!
//! Deleting a session (cascading to its captures) is not offered yet; when it is, its
//! files become orphans that the next `recover` removes.
//!
//! # Concurrency
//! Several connections in WAL mode: readers never block the writer. Write
//! transactions start with `BEGIN IMMEDIATE`, so two writers queue on the busy timeout
//! instead of failing on a read-to-write upgrade. State changes are compare-and-set
//! (`UPDATE … WHERE state = ?`), so concurrent requests cannot skip a transition.

mod admin;
mod calibrations;
mod dataset_io;
pub mod error;
mod images;
mod schedules;
mod sessions;
mod solves;
mod space;
pub mod types;

pub use admin::MetricCounts;
pub use error::StoreError;
pub use space::RESERVE_FILE;
pub use types::*;

use error::db;
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// File name of the database inside the data directory.
pub const DB_FILE: &str = "armcal.sqlite";

/// File name of the lock file inside the data directory.
pub const LOCK_FILE: &str = "armcal.lock";

/// How long a writer waits for another writer's transaction before failing, unless
/// the store is opened with [`Store::open_with`] (`data.busy_timeout_ms`).
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(10);

/// Connections in the pool (SQLite allows one writer at a time anyway).
const MAX_CONNECTIONS: u32 = 4;

/// Handle to the store; cheap to clone (all clones share one pool and one lock).
#[derive(Clone)]
pub struct Store {
    pool: SqlitePool,
    data_dir: Arc<PathBuf>,
    /// Held by everything that creates or deletes image files (see the module doc).
    files_lock: Arc<tokio::sync::Mutex<()>>,
    /// Holds the data directory's exclusive lock until the last clone is dropped.
    _dir_lock: Arc<std::fs::File>,
    #[cfg(test)]
    failpoints: Arc<Failpoints>,
}

/// Faults injected by tests.
#[cfg(test)]
#[derive(Default)]
struct Failpoints {
    /// `add_capture` returns an error after the image is durable and before the row is
    /// inserted, without cleaning up: what a crash at that point leaves.
    crash_after_image_write: std::sync::atomic::AtomicBool,
}

/// What [`Store::recover`] found and removed.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecoveryReport {
    /// Image files no row refers to, deleted (relative to the data directory).
    pub removed_images: Vec<String>,
    /// Temp files of interrupted writes, deleted.
    pub removed_temp: Vec<String>,
    /// Files rows refer to that are missing (not repaired: restore them from a backup).
    pub missing: Vec<String>,
}

impl RecoveryReport {
    /// Whether nothing was found.
    pub fn is_clean(&self) -> bool {
        self.removed_images.is_empty() && self.removed_temp.is_empty() && self.missing.is_empty()
    }
}

/// Runs blocking file work off the async threads.
pub(crate) async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, StoreError> + Send + 'static,
) -> Result<T, StoreError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| StoreError::Io {
            path: "<blocking task>".into(),
            source: std::io::Error::other(e.to_string()),
        })?
}

/// Milliseconds since the Unix epoch.
pub(crate) fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

impl Store {
    /// Opens (creating if missing) the store in `data_dir`: makes the folders, opens
    /// `armcal.sqlite` in WAL mode with foreign keys on and a busy timeout, and applies
    /// pending migrations. Call [`Store::recover`] next, before serving requests.
    pub async fn open(data_dir: impl AsRef<Path>) -> Result<Store, StoreError> {
        Store::open_with(data_dir, BUSY_TIMEOUT).await
    }

    /// [`Store::open`] with how long a write waits for another program's lock on the
    /// database before it fails with a "busy" error ([`StoreError::is_busy`]).
    pub async fn open_with(
        data_dir: impl AsRef<Path>,
        busy_timeout: Duration,
    ) -> Result<Store, StoreError> {
        let data_dir = data_dir.as_ref().to_path_buf();
        let dir = data_dir.clone();
        let dir_lock = blocking(move || {
            std::fs::create_dir_all(&dir).map_err(error::io_at(&dir))?;
            let path = dir.join(LOCK_FILE);
            let lock = std::fs::File::options()
                .create(true)
                .truncate(false)
                .read(true)
                .write(true)
                .open(&path)
                .map_err(error::io_at(&path))?;
            match lock.try_lock() {
                Ok(()) => {}
                Err(std::fs::TryLockError::WouldBlock) => {
                    return Err(StoreError::conflict(
                        format!("opening the store in {}", dir.display()),
                        "another armcal process (or store) has it open; stop that process or use its API",
                    ));
                }
                Err(std::fs::TryLockError::Error(e)) => return Err(error::io_at(&path)(e)),
            }
            images::init_dirs(&dir)?;
            Ok(lock)
        })
        .await?;
        let options = SqliteConnectOptions::new()
            .filename(data_dir.join(DB_FILE))
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            // FULL: a committed capture survives power loss, like its image file.
            .synchronous(SqliteSynchronous::Full)
            .foreign_keys(true)
            .busy_timeout(busy_timeout);
        let pool = SqlitePoolOptions::new()
            .max_connections(MAX_CONNECTIONS)
            .connect_with(options)
            .await
            .map_err(db("opening the database"))?;
        sqlx::migrate!("./migrations").run(&pool).await?;
        Ok(Store {
            pool,
            data_dir: Arc::new(data_dir),
            files_lock: Arc::new(tokio::sync::Mutex::new(())),
            _dir_lock: Arc::new(dir_lock),
            #[cfg(test)]
            failpoints: Arc::new(Failpoints::default()),
        })
    }

    /// The data directory.
    pub fn data_dir(&self) -> &Path {
        &self.data_dir
    }

    /// Absolute path of a stored file from its relative path in a row.
    pub fn file_path(&self, rel_path: &str) -> PathBuf {
        self.data_dir.join(rel_path)
    }

    /// The connection pool, for modules that need a query the store lacks.
    pub fn pool(&self) -> &SqlitePool {
        &self.pool
    }

    /// Closes the pool (checkpointing the WAL). Further use of any clone fails.
    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// Restores the file invariant after a crash: deletes image files that no capture
    /// refers to and every temp file, and lists referenced files that are missing.
    pub async fn recover(&self) -> Result<RecoveryReport, StoreError> {
        let _files = self.files_lock.lock().await;
        let referenced: Vec<String> = sqlx::query_scalar(
            "SELECT image_path FROM captures
             UNION SELECT depth_path FROM captures WHERE depth_path IS NOT NULL",
        )
        .fetch_all(&self.pool)
        .await
        .map_err(db("listing referenced image files"))?;
        let dir = self.data_dir.clone();
        blocking(move || {
            let referenced: HashSet<String> = referenced.into_iter().collect();
            let mut report = RecoveryReport::default();
            let present = images::list_images(&dir)?;
            for rel in &present {
                if !referenced.contains(rel) {
                    images::remove(&dir, rel)?;
                    report.removed_images.push(rel.clone());
                }
            }
            for tmp in images::list_temp(&dir)? {
                std::fs::remove_file(&tmp).map_err(error::io_at(&tmp))?;
                report.removed_temp.push(tmp.display().to_string());
            }
            let present: HashSet<&String> = present.iter().collect();
            let mut missing: Vec<String> = referenced
                .iter()
                .filter(|r| !present.contains(r))
                .cloned()
                .collect();
            missing.sort();
            report.missing = missing;
            Ok(report)
        })
        .await
    }
}

#[cfg(test)]
pub(crate) mod test_util {
    //! Helpers shared by the store's tests.
    use super::*;
    use crate::dataset::Split;
    use crate::target::{BoardSpec, ImageSize};

    /// A fresh store in a temp directory (kept alive by the returned guard).
    pub async fn store() -> (tempfile::TempDir, Store) {
        let dir = tempfile::tempdir().expect("temp dir");
        let store = Store::open(dir.path().join("data"))
            .await
            .expect("open store");
        (dir, store)
    }

    /// Camera size used by the tests' images.
    pub const CAMERA: ImageSize = ImageSize {
        width: 8,
        height: 6,
    };

    /// A session description with the test camera.
    pub fn new_session() -> NewSession {
        NewSession {
            name: "test".into(),
            robot: "panda".into(),
            board: BoardSpec {
                cols: 7,
                rows: 5,
                square_mm: 30.0,
            },
            camera: CAMERA,
            parameters: serde_json::json!({"placements": 2}),
            nominal: None,
        }
    }

    /// A tiny grey PNG whose pixels depend on `seed`.
    pub fn png(seed: u8) -> Vec<u8> {
        let img = image::GrayImage::from_fn(CAMERA.width, CAMERA.height, |x, y| {
            image::Luma([seed.wrapping_add((x * 7 + y * 13) as u8)])
        });
        let mut buf = std::io::Cursor::new(Vec::new());
        img.write_to(&mut buf, image::ImageFormat::Png)
            .expect("encode png");
        buf.into_inner()
    }

    /// A capture with a test image.
    pub fn new_capture(key: &str, seed: u8) -> NewCapture {
        NewCapture {
            key: key.into(),
            placement: 0,
            split: Split::Train,
            joints: Some(vec![0.1, -0.3, 0.0, -2.2, 0.0, 1.9, 0.8]),
            flange_pose: None,
            image_bytes: png(seed),
            depth_bytes: None,
            captured_at_ms: Some(1_700_000_000_000),
            detection: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::test_util::*;
    use super::*;

    #[tokio::test]
    async fn migrations_apply_on_fresh_file_and_reopen() {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("nested/data");
        let store = Store::open(&data).await.unwrap();
        assert!(data.join(DB_FILE).is_file());
        let mode: String = sqlx::query_scalar("PRAGMA journal_mode")
            .fetch_one(store.pool())
            .await
            .unwrap();
        assert_eq!(mode, "wal");
        let fk: i64 = sqlx::query_scalar("PRAGMA foreign_keys")
            .fetch_one(store.pool())
            .await
            .unwrap();
        assert_eq!(fk, 1);
        let tables: Vec<String> = sqlx::query_scalar(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE '\\_%' ESCAPE '\\' AND name NOT LIKE 'sqlite%' ORDER BY name",
        )
        .fetch_all(store.pool())
        .await
        .unwrap();
        for t in [
            "api_tokens",
            "audit_log",
            "calibrations",
            "captures",
            "placements",
            "schedule_runs",
            "schedules",
            "sessions",
            "solves",
            "validations",
        ] {
            assert!(
                tables.iter().any(|n| n == t),
                "missing table {t}: {tables:?}"
            );
        }
        // Version 5 dropped the never-used jobs table.
        assert!(!tables.iter().any(|n| n == "jobs"), "{tables:?}");
        let id = store.create_session(new_session()).await.unwrap();
        store.close().await;
        drop(store);

        // Re-open: migrations are not re-applied, data is still there.
        let store = Store::open(&data).await.unwrap();
        let applied: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM _sqlx_migrations")
            .fetch_one(store.pool())
            .await
            .unwrap();
        let files = std::fs::read_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/migrations"))
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .path()
                    .extension()
                    .is_some_and(|x| x == "sql")
            })
            .count();
        assert_eq!(applied as usize, files);
        assert_eq!(store.get_session(id).await.unwrap().name, "test");
        assert!(store.recover().await.unwrap().is_clean());
    }

    #[tokio::test]
    async fn a_data_directory_is_opened_by_one_store_at_a_time() {
        let dir = tempfile::tempdir().unwrap();
        let first = Store::open(dir.path()).await.unwrap();
        let err = Store::open(dir.path())
            .await
            .err()
            .expect("second open fails");
        assert!(matches!(err, StoreError::Conflict { .. }), "{err}");
        assert!(err.to_string().contains("another armcal process"), "{err}");
        let clone = first.clone();
        drop(first);
        assert!(
            Store::open(dir.path()).await.is_err(),
            "a clone still holds it"
        );
        drop(clone);
        Store::open(dir.path()).await.unwrap();
    }

    #[tokio::test]
    async fn crash_between_image_write_and_row_insert_leaves_no_orphan() {
        let (_dir, store) = store().await;
        let s = store.create_session(new_session()).await.unwrap();
        store
            .failpoints
            .crash_after_image_write
            .store(true, std::sync::atomic::Ordering::SeqCst);
        let err = store.add_capture(s, new_capture("c0", 1)).await;
        assert!(err.is_err());
        // The image is durable but has no row: exactly one orphan on disk.
        let files = images::list_images(store.data_dir()).unwrap();
        assert_eq!(files.len(), 1);
        assert!(store.list_captures(s).await.unwrap().is_empty());
        // An interrupted temp file too.
        std::fs::write(store.data_dir().join("tmp/dead.part"), b"half").unwrap();

        let report = store.recover().await.unwrap();
        assert_eq!(report.removed_images, files);
        assert_eq!(report.removed_temp.len(), 1);
        assert!(report.missing.is_empty());
        assert!(images::list_images(store.data_dir()).unwrap().is_empty());
        assert!(images::list_temp(store.data_dir()).unwrap().is_empty());

        // After the "restart" the same request succeeds and its file is kept.
        store
            .failpoints
            .crash_after_image_write
            .store(false, std::sync::atomic::Ordering::SeqCst);
        let id = store.add_capture(s, new_capture("c0", 1)).await.unwrap();
        assert!(store.recover().await.unwrap().is_clean());
        let c = store.get_capture(id).await.unwrap();
        assert!(store.file_path(&c.image_path).is_file());
    }

    #[tokio::test]
    async fn recover_reports_missing_files() {
        let (_dir, store) = store().await;
        let s = store.create_session(new_session()).await.unwrap();
        let id = store.add_capture(s, new_capture("c0", 1)).await.unwrap();
        let c = store.get_capture(id).await.unwrap();
        std::fs::remove_file(store.file_path(&c.image_path)).unwrap();
        let report = store.recover().await.unwrap();
        assert_eq!(report.missing, vec![c.image_path]);
        assert!(report.removed_images.is_empty());
    }
}
