//! The verdict of a re-calibration run: pure, from the run's numbers and the
//! `[schedules]` thresholds.
//!
//! Rules, in order:
//! 1. `failed` when the new calibration is not trustworthy: its training RMS is not
//!    finite or exceeds `max_rms_px` (then it is never activated).
//! 2. `drift` when any of: the mean prediction drift exceeds `drift_mm`; the largest
//!    sampled drift exceeds `drift_max_mm`; the active calibration's mean 3D error on
//!    the new test captures (the paper's metric) exceeds `error_mm` (not judged when
//!    the session had too few test captures to form a pair, which the reason says).
//! 3. `ok` otherwise.

use crate::config::SchedulesSection;
use crate::store::Verdict;
use serde::Serialize;

/// The numbers a verdict is made from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Comparison {
    /// Mean prediction drift new vs active, mm.
    pub drift_mean_mm: f64,
    /// Largest sampled drift, mm.
    pub drift_max_mm: f64,
    /// Mean 3D error of the active calibration on the new test captures, mm (None: no
    /// test pair).
    pub active_error_mm: Option<f64>,
    /// Training RMS of the new calibration, px.
    pub new_rms_px: f64,
}

/// The verdict and a one-line reason naming the numbers and thresholds that decided it.
pub fn verdict(c: &Comparison, t: &SchedulesSection) -> (Verdict, String) {
    if !(c.new_rms_px.is_finite() && c.new_rms_px <= t.max_rms_px) {
        return (
            Verdict::Failed,
            format!(
                "the new calibration's training RMS {:.3} px exceeds max_rms_px {} px: the new data is not trusted and the active calibration stays",
                c.new_rms_px, t.max_rms_px
            ),
        );
    }
    let mut over = Vec::new();
    if !(c.drift_mean_mm <= t.drift_mm) {
        over.push(format!(
            "mean drift {:.3} mm > drift_mm {} mm",
            c.drift_mean_mm, t.drift_mm
        ));
    }
    if !(c.drift_max_mm <= t.drift_max_mm) {
        over.push(format!(
            "largest drift {:.3} mm > drift_max_mm {} mm",
            c.drift_max_mm, t.drift_max_mm
        ));
    }
    match c.active_error_mm {
        Some(e) if !(e <= t.error_mm) => over.push(format!(
            "the active calibration's 3D error on the new data {e:.3} mm > error_mm {} mm",
            t.error_mm
        )),
        _ => {}
    }
    if !over.is_empty() {
        return (Verdict::Drift, over.join("; "));
    }
    let error = match c.active_error_mm {
        Some(e) => format!("active 3D error on the new data {e:.3} mm"),
        None => "no test pair to measure the active calibration's error on".into(),
    };
    (
        Verdict::Ok,
        format!(
            "mean drift {:.3} mm, largest {:.3} mm, {error}: within the thresholds",
            c.drift_mean_mm, c.drift_max_mm
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> Comparison {
        Comparison {
            drift_mean_mm: 0.2,
            drift_max_mm: 0.9,
            active_error_mm: Some(0.7),
            new_rms_px: 0.3,
        }
    }

    #[test]
    fn within_every_threshold_is_ok() {
        let (v, why) = verdict(&good(), &SchedulesSection::default());
        assert_eq!(v, Verdict::Ok, "{why}");
        let c = Comparison {
            active_error_mm: None,
            ..good()
        };
        let (v, why) = verdict(&c, &SchedulesSection::default());
        assert_eq!(v, Verdict::Ok);
        assert!(why.contains("no test pair"), "{why}");
    }

    #[test]
    fn each_threshold_alone_gives_drift() {
        let t = SchedulesSection::default();
        for (c, needle) in [
            (
                Comparison {
                    drift_mean_mm: 0.51,
                    ..good()
                },
                "drift_mm",
            ),
            (
                Comparison {
                    drift_max_mm: 2.5,
                    ..good()
                },
                "drift_max_mm",
            ),
            (
                Comparison {
                    active_error_mm: Some(3.0),
                    ..good()
                },
                "error_mm",
            ),
            (
                Comparison {
                    drift_mean_mm: f64::NAN,
                    ..good()
                },
                "drift_mm",
            ),
        ] {
            let (v, why) = verdict(&c, &t);
            assert_eq!(v, Verdict::Drift, "{c:?}: {why}");
            assert!(why.contains(needle), "{why}");
        }
        // The boundary itself is still ok.
        let c = Comparison {
            drift_mean_mm: t.drift_mm,
            ..good()
        };
        assert_eq!(verdict(&c, &t).0, Verdict::Ok);
    }

    #[test]
    fn an_untrustworthy_solve_fails_before_drift_is_judged() {
        let t = SchedulesSection::default();
        for rms in [1.5, f64::NAN, f64::INFINITY] {
            let c = Comparison {
                new_rms_px: rms,
                drift_mean_mm: 9.0,
                ..good()
            };
            let (v, why) = verdict(&c, &t);
            assert_eq!(v, Verdict::Failed, "{why}");
            assert!(why.contains("max_rms_px"), "{why}");
        }
    }
}
