//! Solve jobs: build the calibration problem from a session's stored captures, solve
//! on a blocking thread (progress forwarded as events), store the result on the solve
//! and a new calibration version with its provenance (session and solve).

use super::{Service, ServiceError, ServiceEvent, SolveProgress};
use crate::calib::{Calibration, Method, Problem, SolveOptions, solve};
use crate::dataset::{Capture, DATASET_FORMAT, Dataset};
use crate::store::{CaptureRecord, Session, SolveId, SolveOutcome, SolveStatus, StoreError};
use std::time::{Duration, Instant};

/// Least time between two progress events of one solve.
const PROGRESS_PERIOD: Duration = Duration::from_millis(100);

/// How long a solve keeps retrying a write while another program holds the database's
/// write lock: a finished solve's result is minutes of work (hours in the paper), not
/// to be thrown away because someone left a `sqlite3` shell open for a while.
const LOCK_PATIENCE: Duration = Duration::from_secs(300);

/// Runs one of a solve's store writes, waiting out a database locked by another
/// program (retrying every `data.busy_timeout_ms`, 1-10 s, for up to
/// [`LOCK_PATIENCE`]) and, once, a full disk by giving up the reserve file; any other
/// error, or the same one again, is returned.
async fn persist<T, F, Fut>(
    svc: &Service,
    id: SolveId,
    what: &str,
    mut write: F,
) -> Result<T, StoreError>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<T, StoreError>>,
{
    let deadline = Instant::now() + LOCK_PATIENCE;
    let retry = Duration::from_millis(svc.inner.data.busy_timeout_ms)
        .clamp(Duration::from_secs(1), Duration::from_secs(10));
    let mut released = false;
    loop {
        match write().await {
            Err(e) if e.is_busy() && Instant::now() + retry < deadline => {
                eprintln!(
                    "armcal: solve {id}: {what}: the database is locked by another program ({e}); retrying in {:.0} s: close the program holding armcal.sqlite",
                    retry.as_secs_f64()
                );
                tokio::time::sleep(retry).await;
            }
            Err(e) if e.is_storage_full() && !released => {
                released = true;
                let store = svc.store().clone();
                match super::runner::blocking(move || store.release_reserve()).await {
                    Ok(Ok(true)) => eprintln!(
                        "armcal: solve {id}: {what}: the data disk is full; used its reserve to store the result: free space on the data disk"
                    ),
                    _ => return Err(e),
                }
            }
            r => return r,
        }
    }
}

/// The dataset of a session's stored captures (corners from their detections; images
/// are not read).
pub(super) fn session_dataset(session: &Session, captures: &[CaptureRecord]) -> Dataset {
    Dataset {
        format: DATASET_FORMAT.into(),
        robot: session.robot.clone(),
        board: session.board,
        camera: session.camera,
        nominal: session.nominal.clone(),
        payload: None,
        captures: captures
            .iter()
            .map(|c| Capture {
                id: c.key.clone(),
                placement: c.placement,
                split: c.split,
                joints: c.joints.clone(),
                flange_pose: c.flange_pose,
                image: c.image_path.clone(),
                depth: None,
                corners: c
                    .detection
                    .as_ref()
                    .filter(|d| d.found)
                    .and_then(|d| d.corners.clone()),
            })
            .collect(),
    }
}

pub(super) async fn run(svc: Service, id: SolveId) {
    if let Err(e) = run_inner(&svc, id).await {
        let message = e.to_string();
        // A solve cancelled meanwhile stays cancelled (the store refuses the change).
        let failed = persist(&svc, id, "recording the failure", || {
            svc.store()
                .finish_solve(id, SolveOutcome::Failed(message.clone()))
        })
        .await;
        if failed.is_err() {
            return;
        }
        svc.publish(ServiceEvent::Solve(SolveProgress {
            solve: id,
            status: SolveStatus::Failed,
            iteration: None,
            cost: None,
            calibration: None,
            error: Some(message),
        }));
    }
}

async fn run_inner(svc: &Service, id: SolveId) -> Result<(), ServiceError> {
    let store = svc.store();
    let solve_row = persist(svc, id, "starting", || store.start_solve(id)).await?;
    let progress = |status, iteration, cost| {
        ServiceEvent::Solve(SolveProgress {
            solve: id,
            status,
            iteration,
            cost,
            calibration: None,
            error: None,
        })
    };
    svc.publish(progress(SolveStatus::Running, None, None));
    let session = store.get_session(solve_row.session).await?;
    let captures = store.list_captures(session.id).await?;
    let method =
        Method::parse(&solve_row.method, None).map_err(|reason| ServiceError::Invalid {
            what: format!("solve {id}"),
            reason,
        })?;
    let model = session.model().map_err(|e| ServiceError::Invalid {
        what: format!("solve {id}"),
        reason: format!("robot model '{}': {e}", session.robot),
    })?;
    let ds = session_dataset(&session, &captures);
    let line = format!(
        "solving {} captures of session {} with {}",
        captures.len(),
        session.id,
        method.name()
    );
    persist(svc, id, "logging", || store.append_solve_log(id, &line)).await?;
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let job = tokio::task::spawn_blocking(move || {
        let corners = ds.captures.iter().map(|c| c.corners.clone()).collect();
        let (problem, mut skipped) = Problem::from_dataset(&ds, model, corners);
        let mut last = Instant::now();
        let mut report = |iteration: usize, cost: f64| {
            if last.elapsed() >= PROGRESS_PERIOD {
                last = Instant::now();
                let _ = tx.send((iteration, cost));
            }
        };
        let mut sol = solve(problem, method, &SolveOptions::default(), &mut report)?;
        skipped.append(&mut sol.skipped);
        sol.skipped = skipped;
        Ok::<_, crate::calib::SolveError>(Calibration::from_solution(&sol))
    });
    while let Some((iteration, cost)) = rx.recv().await {
        svc.publish(progress(SolveStatus::Running, Some(iteration), Some(cost)));
    }
    let mut calibration = job
        .await
        .map_err(|e| ServiceError::Internal(format!("solve {id} panicked: {e}")))?
        .map_err(|e| ServiceError::Invalid {
            what: format!("solve {id}"),
            reason: e.to_string(),
        })?;
    calibration.nominal = session.nominal.clone();
    let rms = calibration.residuals.rms_px;
    let result = serde_json::json!({
        "rms_px": rms,
        "captures": captures.len(),
        "calibration": calibration,
    });
    let stored = persist(svc, id, "storing the result", || {
        store.complete_solve(id, svc.robot_name(), result.clone(), calibration.clone())
    })
    .await;
    let cal_id = match stored {
        Ok(c) => c,
        Err(StoreError::InvalidTransition { .. })
            if store.get_solve(id).await?.status == SolveStatus::Cancelled =>
        {
            // Cancelled while it ran: the result is dropped, nothing is stored.
            svc.publish(progress(SolveStatus::Cancelled, None, None));
            return Ok(());
        }
        Err(e) => return Err(e.into()),
    };
    let line = format!("RMS {rms:.3} px; stored calibration {cal_id}");
    persist(svc, id, "logging", || store.append_solve_log(id, &line)).await?;
    svc.publish(ServiceEvent::Solve(SolveProgress {
        solve: id,
        status: SolveStatus::Done,
        iteration: None,
        cost: None,
        calibration: Some(cal_id),
        error: None,
    }));
    Ok(())
}
