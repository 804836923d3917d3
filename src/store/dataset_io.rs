//! Import and export of `armcal-dataset/1` directories ([`crate::dataset`]).
//!
//! Import checks every image (it must decode and have the dataset's camera size),
//! stores it by content hash, and inserts the session with all its captures in one
//! transaction: a dataset with a missing or corrupt image is refused whole, leaving
//! no session, no captures and no image files behind. The imported session is `done`.
//!
//! Export writes through [`StagedDir`], so the directory appears complete or not at
//! all, and re-verifies every stored image against its hash on the way out.

use super::error::{StoreError, db, io_at};
use super::images;
use super::sessions::{
    PreparedCapture, check_images, insert_capture, insert_session, remove_unreferenced,
};
use super::types::*;
use super::{Store, blocking};
use crate::dataset::{Capture, DATASET_FORMAT, Dataset, StagedDir};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// A file name stem for an exported capture: its key when that is a plain name.
fn export_stem(c: &CaptureRecord, used: &mut HashSet<String>) -> String {
    let plain = !c.key.is_empty()
        && c.key.len() <= 100
        && !c.key.starts_with('.')
        && c.key
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || matches!(ch, '-' | '_' | '.'));
    let mut stem = if plain {
        c.key.clone()
    } else {
        format!("capture-{}", c.id)
    };
    if used.contains(&stem) {
        stem = format!("{stem}-{}", c.id);
    }
    used.insert(stem.clone());
    stem
}

/// Reads a stored file and checks it against its hash.
fn read_verified(
    data_dir: &Path,
    rel: &str,
    sha256: &str,
    what: &str,
) -> Result<Vec<u8>, StoreError> {
    let path = data_dir.join(rel);
    let bytes = std::fs::read(&path).map_err(io_at(&path))?;
    if images::sha256_hex(&bytes) != sha256 {
        return Err(StoreError::invalid(
            what,
            format!("stored file {rel} no longer matches its SHA-256; restore it from a backup"),
        ));
    }
    Ok(bytes)
}

impl Store {
    /// Imports a dataset directory as a new session (state `done`) with its captures.
    pub async fn import_dataset(&self, dir: &Path) -> Result<SessionId, StoreError> {
        let src = dir.to_path_buf();
        let (ds, root) = blocking(move || Ok(Dataset::load(&src)?)).await?;
        let name = root
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "imported".into());
        let session = NewSession {
            name,
            robot: ds.robot.clone(),
            board: ds.board,
            camera: ds.camera,
            parameters: serde_json::json!({
                "imported_from": root.display().to_string(),
                "format": DATASET_FORMAT,
            }),
            nominal: ds.nominal.clone(),
        };

        let _files = self.files_lock.lock().await;
        let data_dir = self.data_dir.clone();
        let (prepared, created) = blocking(move || {
            let mut prepared = Vec::with_capacity(ds.captures.len());
            let mut created: Vec<String> = Vec::new();
            let result: Result<(), StoreError> = (|| {
                for c in &ds.captures {
                    let what = format!("importing {}: capture '{}'", root.display(), c.id);
                    let read = |rel: &str| {
                        let p = root.join(rel);
                        std::fs::read(&p).map_err(|e| {
                            StoreError::invalid(
                                &what,
                                format!(
                                    "cannot read {}: {e}; the dataset is incomplete, re-export it",
                                    p.display()
                                ),
                            )
                        })
                    };
                    let mut capture = NewCapture {
                        key: c.id.clone(),
                        placement: c.placement,
                        split: c.split,
                        joints: c.joints.clone(),
                        flange_pose: c.flange_pose,
                        image_bytes: read(&c.image)?,
                        depth_bytes: c.depth.as_deref().map(read).transpose()?,
                        captured_at_ms: None,
                        detection: c.corners.clone().map(|corners| Detection {
                            found: true,
                            corners: Some(corners),
                        }),
                    };
                    let (image, depth) = check_images(&capture, ds.camera, &what)?;
                    if images::write_durable(&data_dir, &image, &capture.image_bytes)? {
                        created.push(image.rel_path.clone());
                    }
                    if let (Some(d), Some(bytes)) = (&depth, &capture.depth_bytes)
                        && images::write_durable(&data_dir, d, bytes)?
                    {
                        created.push(d.rel_path.clone());
                    }
                    let image_size = capture.image_bytes.len() as i64;
                    // The bytes are on disk now; do not keep the whole dataset in memory.
                    capture.image_bytes = Vec::new();
                    capture.depth_bytes = None;
                    prepared.push(PreparedCapture {
                        capture,
                        image,
                        depth,
                        image_size,
                    });
                }
                Ok(())
            })();
            Ok((result.map(|()| prepared), created))
        })
        .await?;
        let prepared = match prepared {
            Ok(p) => p,
            Err(e) => {
                // Only this import could have created these files (the files lock is
                // held); remove_unreferenced keeps any that an existing row shares.
                remove_unreferenced(self, created).await;
                return Err(e);
            }
        };
        let insert = async {
            let mut tx = self
                .pool
                .begin_with("BEGIN IMMEDIATE")
                .await
                .map_err(db("starting a transaction"))?;
            let id = insert_session(&mut tx, &session, SessionState::Done).await?;
            for p in &prepared {
                insert_capture(&mut tx, id, p).await?;
            }
            tx.commit().await.map_err(db("committing an import"))?;
            Ok::<_, StoreError>(id)
        }
        .await;
        if insert.is_err() {
            remove_unreferenced(self, created).await;
        }
        insert
    }

    /// Writes a session as an `armcal-dataset/1` directory at `dir` (which must not
    /// exist or be empty); returns its path.
    pub async fn export_session(
        &self,
        session: SessionId,
        dir: &Path,
    ) -> Result<PathBuf, StoreError> {
        let s = self.get_session(session).await?;
        let captures = self.list_captures(session).await?;
        if captures.is_empty() {
            return Err(StoreError::invalid(
                format!("exporting session {session}"),
                "the session has no captures; there is nothing to export",
            ));
        }
        let data_dir = self.data_dir.clone();
        let target = dir.to_path_buf();
        blocking(move || {
            let staged = StagedDir::new(&target)?;
            let mut used = HashSet::new();
            let mut out = Vec::with_capacity(captures.len());
            for c in &captures {
                let what = format!("exporting session {session}: capture '{}'", c.key);
                let stem = export_stem(c, &mut used);
                let ext = Path::new(&c.image_path)
                    .extension()
                    .and_then(|e| e.to_str())
                    .unwrap_or("png");
                let image = format!("images/{stem}.{ext}");
                let bytes = read_verified(&data_dir, &c.image_path, &c.image_sha256, &what)?;
                staged.write(&image, &bytes)?;
                let depth = match (&c.depth_path, &c.depth_sha256) {
                    (Some(rel), Some(sha)) => {
                        let name = format!("depth/{stem}.png");
                        let bytes = read_verified(&data_dir, rel, sha, &what)?;
                        staged.write(&name, &bytes)?;
                        Some(name)
                    }
                    _ => None,
                };
                out.push(Capture {
                    id: c.key.clone(),
                    placement: c.placement,
                    split: c.split,
                    joints: c.joints.clone(),
                    flange_pose: c.flange_pose,
                    image,
                    depth,
                    corners: c
                        .detection
                        .as_ref()
                        .filter(|d| d.found)
                        .and_then(|d| d.corners.clone()),
                });
            }
            let ds = Dataset {
                format: DATASET_FORMAT.into(),
                robot: s.robot.clone(),
                board: s.board,
                camera: s.camera,
                nominal: s.nominal.clone(),
                payload: None,
                captures: out,
            };
            ds.validate().map_err(|reason| {
                StoreError::invalid(format!("exporting session {session}"), reason)
            })?;
            staged.write_json("dataset.json", &ds)?;
            Ok(staged.commit()?)
        })
        .await
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::store;
    use super::*;
    use crate::dataset::DatasetError;
    use crate::sim::{SimDatasetOptions, WorldOptions, write_dataset};
    use crate::target::ImageSize;

    /// A tiny simulated dataset: 2 placements x (2 train + 1 test), 320x240, with depth
    /// and simulated corners.
    fn sim_dataset(dir: &Path) -> Dataset {
        let opts = SimDatasetOptions {
            world: WorldOptions {
                placements: 2,
                image: ImageSize {
                    width: 320,
                    height: 240,
                },
                ..WorldOptions::default()
            },
            seed: 7,
            poses: 2,
            test_poses: 1,
            corner_noise_px: Some(0.1),
            depth: true,
            ..SimDatasetOptions::default()
        };
        write_dataset(dir, &opts, &|_, _| {})
            .expect("simulate a dataset")
            .1
    }

    /// Equal up to the last bits: serde_json's default float parser may be off by an
    /// ulp on some 17-digit values, and each JSON pass parses once.
    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * a.abs().max(1.0)
    }

    #[tokio::test]
    async fn import_then_export_round_trips() {
        let tmp = tempfile::tempdir().unwrap();
        let src = tmp.path().join("sim");
        let original = sim_dataset(&src);
        assert_eq!(original.captures.len(), 6);
        let (_d, store) = store().await;
        let id = store.import_dataset(&src).await.unwrap();
        let s = store.get_session(id).await.unwrap();
        assert_eq!(s.state, SessionState::Done);
        assert_eq!(
            (s.robot.as_str(), s.camera, s.board),
            ("panda", original.camera, original.board)
        );
        let caps = store.list_captures(id).await.unwrap();
        assert_eq!(caps.len(), 6);
        assert_eq!(store.list_placements(id).await.unwrap().len(), 2);
        assert!(store.recover().await.unwrap().is_clean());

        // Importing the same dataset again dedups the files.
        let files = images::list_images(store.data_dir()).unwrap().len();
        assert_eq!(files, 12, "6 images + 6 depth maps");
        store.import_dataset(&src).await.unwrap();
        assert_eq!(images::list_images(store.data_dir()).unwrap().len(), files);

        let out = tmp.path().join("export");
        store.export_session(id, &out).await.unwrap();
        let (back, back_dir) = Dataset::load(&out).unwrap();
        assert_eq!(back.robot, original.robot);
        assert_eq!(back.board, original.board);
        assert_eq!(back.camera, original.camera);
        assert_eq!(back.captures.len(), original.captures.len());
        for (a, b) in original.captures.iter().zip(&back.captures) {
            assert_eq!(a.id, b.id);
            assert_eq!(a.placement, b.placement);
            assert_eq!(a.split, b.split);
            let (qa, qb) = (a.joints.as_ref().unwrap(), b.joints.as_ref().unwrap());
            assert_eq!(qa.len(), qb.len());
            assert!(
                qa.iter().zip(qb).all(|(x, y)| close(*x, *y)),
                "{qa:?} vs {qb:?}"
            );
            let (ca, cb) = (a.corners.as_ref().unwrap(), b.corners.as_ref().unwrap());
            assert_eq!(ca.len(), cb.len());
            assert!(
                ca.iter()
                    .flatten()
                    .zip(cb.iter().flatten())
                    .all(|(x, y)| close(*x, *y))
            );
            assert_eq!(
                std::fs::read(src.join(&a.image)).unwrap(),
                std::fs::read(back_dir.join(&b.image)).unwrap(),
                "image of {}",
                a.id
            );
            assert_eq!(
                std::fs::read(src.join(a.depth.as_ref().unwrap())).unwrap(),
                std::fs::read(back_dir.join(b.depth.as_ref().unwrap())).unwrap(),
                "depth of {}",
                a.id
            );
        }
        // The export target must be new or empty; nothing is overwritten.
        let err = store.export_session(id, &out).await.unwrap_err();
        assert!(
            matches!(err, StoreError::Dataset(DatasetError::OutputExists { .. })),
            "{err}"
        );
    }

    async fn assert_nothing_imported(store: &Store) {
        assert!(store.list_sessions().await.unwrap().is_empty());
        assert!(images::list_images(store.data_dir()).unwrap().is_empty());
        assert!(store.recover().await.unwrap().is_clean());
    }

    #[tokio::test]
    async fn corrupt_or_missing_image_refuses_the_whole_import() {
        let tmp = tempfile::tempdir().unwrap();
        let src = tmp.path().join("sim");
        let ds = sim_dataset(&src);
        let (_d, store) = store().await;

        // Truncate the last capture's image: the first five were already stored when
        // it is reached, and must be removed again.
        let last = ds.captures.last().unwrap();
        let path = src.join(&last.image);
        let good = std::fs::read(&path).unwrap();
        std::fs::write(&path, &good[..good.len() / 2]).unwrap();
        let err = store.import_dataset(&src).await.unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, StoreError::Invalid { .. }), "{msg}");
        assert!(
            msg.contains(&last.id) && msg.contains("truncated or corrupt"),
            "{msg}"
        );
        assert_nothing_imported(&store).await;

        // Missing file.
        std::fs::remove_file(&path).unwrap();
        let err = store.import_dataset(&src).await.unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains(&last.id) && msg.contains("cannot read"),
            "{msg}"
        );
        assert_nothing_imported(&store).await;

        // Restored, it imports.
        std::fs::write(&path, &good).unwrap();
        store.import_dataset(&src).await.unwrap();

        // A dataset.json that is not one.
        let bad = tmp.path().join("bad");
        std::fs::create_dir_all(&bad).unwrap();
        std::fs::write(bad.join("dataset.json"), "{\"format\": 1}").unwrap();
        let err = store.import_dataset(&bad).await.unwrap_err();
        assert!(
            matches!(err, StoreError::Dataset(DatasetError::Parse { .. })),
            "{err}"
        );
    }

    #[tokio::test]
    async fn export_refuses_a_tampered_image_and_keeps_flange_poses() {
        use super::super::test_util::{new_capture, new_session};
        let (_d, store) = store().await;
        let s = store.create_session(new_session()).await.unwrap();
        let mut c = new_capture("../odd key", 1);
        c.joints = None;
        c.flange_pose = Some([
            [1.0, 0.0, 0.0, 0.4],
            [0.0, 1.0, 0.0, 0.1],
            [0.0, 0.0, 1.0, 0.6],
            [0.0, 0.0, 0.0, 1.0],
        ]);
        let id = store.add_capture(s, c.clone()).await.unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("ok");
        store.export_session(s, &out).await.unwrap();
        let (ds, dir) = Dataset::load(&out).unwrap();
        assert_eq!(ds.captures[0].id, "../odd key");
        assert_eq!(ds.captures[0].flange_pose, c.flange_pose);
        // An unsafe key does not become a path.
        assert_eq!(ds.captures[0].image, format!("images/capture-{id}.png"));
        assert_eq!(
            std::fs::read(dir.join(&ds.captures[0].image)).unwrap(),
            c.image_bytes
        );

        let rec = store.get_capture(id).await.unwrap();
        std::fs::write(store.file_path(&rec.image_path), b"bit rot").unwrap();
        let bad = tmp.path().join("bad");
        let err = store.export_session(s, &bad).await.unwrap_err();
        assert!(
            err.to_string().contains("no longer matches its SHA-256"),
            "{err}"
        );
        assert!(!bad.exists());
        assert_eq!(
            std::fs::read_dir(tmp.path()).unwrap().count(),
            1,
            "no staging left"
        );
    }

    #[tokio::test]
    async fn exporting_an_empty_session_says_so() {
        let (_d, store) = store().await;
        let id = store
            .create_session(super::super::test_util::new_session())
            .await
            .unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let err = store
            .export_session(id, &tmp.path().join("x"))
            .await
            .unwrap_err();
        assert!(err.to_string().contains("no captures"), "{err}");
        assert!(!tmp.path().join("x").exists());
    }
}
