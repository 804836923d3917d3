//! The report's reading: one paragraph per table, sweep and check, saying what the
//! numbers show against the paper's. Measured figures come from the results, the
//! paper's from [`super::paper`], the cell's settings from the options that made it.

use super::fmt;
use super::paper;
use super::results::{ExperimentResults, SweepPoint};
use std::fmt::Write as _;

/// `a` against `b` with a 10 % band of "about equal".
fn compare(a: f64, b: f64) -> &'static str {
    if a > 1.1 * b {
        "worse than"
    } else if a < b / 1.1 {
        "better than"
    } else {
        "about equal to"
    }
}

/// A short honest reading of the numbers against the paper's, one paragraph per item.
pub fn reading(r: &ExperimentResults) -> Vec<String> {
    let agg = |m: &str| r.method(m).map(|m| &m.aggregate).filter(|a| a.ok > 0);
    let cell = &r.cell;
    let w = &cell.world;
    let mut out = vec![format!(
        "Scale: our cell is simulated with {} px Gaussian corner noise and no unmodelled errors (no joint compliance, gear backlash, thermal drift, detector bias or board flatness error), so every method's absolute numbers are lower than the paper's real Panda; compare ratios and orderings, not absolute values. The paper's ± is the spread over corners of one dataset; ours is the same spread averaged over {} seeds, with the spread of the per-seed means over seeds in its own column.",
        cell.noise_px,
        r.seeds.len()
    )];
    if let (Some(he), Some(full), Some(ba)) = (agg("hand-eye"), agg("paper-full"), agg("ba")) {
        let ours = he.err2d_mean / full.err2d_mean.max(1e-12);
        let theirs = paper::HAND_EYE.err2d_px.0 / paper::FULL.err2d_px.0;
        out.push(format!(
            "Table 1 {}: calibrating the arm with the hand-eye transform cuts the test 2D error {:.1}x (paper {:.1}x); the true point-in-camera error falls from {:.2} mm (hand-eye only) to {:.2} mm (paper-full) and {:.2} mm (ba). Hand-eye only comes nearest the paper's absolute numbers ({:.2} vs {:.2} px, {:.2} vs {:.2} mm), because there the error is dominated by the kinematic error, which the simulated cell has at a realistic size ({} mm, {}°, {}° per parameter); what remains after calibration is set by the corner noise, which is lower here.",
            if ours > 3.0 { "agrees" } else { "does not agree" },
            ours,
            theirs,
            he.pic_mean,
            full.pic_mean,
            ba.pic_mean,
            he.err2d_mean,
            paper::HAND_EYE.err2d_px.0,
            he.err3d_mean,
            paper::HAND_EYE.err3d_mm.0,
            fmt::setting(w.length_sigma * 1e3),
            fmt::setting(w.twist_sigma.to_degrees()),
            fmt::setting(w.zero_sigma.to_degrees()),
        ));
    }
    if let (Some(he), Some(full), Some(ba)) = (agg("hand-eye"), agg("paper-full"), agg("ba"))
        && full.validation_moves > 0
    {
        // The flange-offset figures are what an earlier simulator measured; they
        // explain a design choice and are not in these results.
        out.push(format!(
            "Validation move (Fig. 7) {}: the tool centre ends {:.2} mm (mean, max {:.2}) from the board's normal line with hand-eye only, {:.3} mm (max {:.3}) with paper-full and {:.3} mm (max {:.3}) with ba; {} of {} moves could not be made (a straight-down approach out of reach or in collision), reported per seed in results.json. The simulated flange is concentric with the last joint's axis: a flange off that axis would move the tool centre off the line by the same amount whatever the calibration, since a wrist camera cannot see it (an earlier version of the simulator drew such an error and every calibration then missed by 0.3-1.6 mm).",
            if full.validation_normal_max < 0.5
                && he.validation_normal_mean > 2.0 * full.validation_normal_mean
            {
                "agrees"
            } else {
                "does not agree"
            },
            he.validation_normal_mean,
            he.validation_normal_max,
            full.validation_normal_mean,
            full.validation_normal_max,
            ba.validation_normal_mean,
            ba.validation_normal_max,
            full.validation_failed,
            full.validation_moves + full.validation_failed,
        ));
    }
    if let (Some(rgbd), Some(full)) = (agg("rgbd"), agg("paper-full")) {
        let c = compare(rgbd.err2d_mean, full.err2d_mean);
        let worse = c == "worse than";
        let depth = match &cell.depth {
            Some(d) => format!(
                " (σ = {:.1} mm at 0.5 m, {:.1} mm at 1 m, plus a per-image offset)",
                d.sigma(0.5) * 1e3,
                d.sigma(1.0) * 1e3
            ),
            None => String::new(),
        };
        out.push(format!(
            "Table 2 {}: RGB-D is {} RGB ({:.2} vs {:.2} px, {:.2} vs {:.2} mm; paper {:.2} vs {:.2} px). With D435-like depth noise{depth} the depth-lifted 3D corners are much noisier than what PnP gets from {} corners at {} px, and the intrinsics stay at a camera-only calibration.",
            if worse { "agrees" } else { "does not agree" },
            c,
            rgbd.err2d_mean,
            full.err2d_mean,
            rgbd.err3d_mean,
            full.err3d_mean,
            paper::RGBD.err2d_px.0,
            paper::FULL.err2d_px.0,
            w.board.cols * w.board.rows,
            cell.noise_px,
        ));
    }
    if let (Some(tr), Some(full)) = (agg("tracker"), agg("paper-full")) {
        let c = compare(tr.err2d_mean, full.err2d_mean);
        out.push(format!(
            "Table 3 {}: tracker + hand-eye gives {:.2} px / {:.2} mm ({} the proposed {:.2} px / {:.2} mm; true point-in-camera {:.2} vs {:.2} mm), where the paper has {:.2} vs {:.2} px. {}",
            if c == "worse than" { "agrees in direction" } else { "does not reproduce the paper's gap" },
            tr.err2d_mean,
            tr.err3d_mean,
            c,
            full.err2d_mean,
            full.err3d_mean,
            tr.pic_mean,
            full.pic_mean,
            paper::TRACKER.err2d_px.0,
            paper::FULL.err2d_px.0,
            if c == "worse than" {
                "The tracker identifies the kinematics, but the hand-eye transform is then fitted on top of fixed kinematics, and the tracker's poses cover a different part of the workspace than the camera views."
            } else {
                "Our simulated tracker measures an arm whose kinematics are exactly the modified-DH model it fits (no compliance, no non-geometric errors, no tracker-to-robot synchronisation error) with 15 µm-class noise, so it recovers the kinematics almost perfectly, which a real arm does not allow; the paper's gap most likely comes from such unmodelled errors, which this simulation cannot show."
            }
        ));
    }
    if let (Some(s), Some(m), Some(f)) =
        (agg("paper-small"), agg("paper-medium"), agg("paper-full"))
    {
        let ordered = s.err2d_mean >= m.err2d_mean && m.err2d_mean >= f.err2d_mean;
        let time = |row: paper::PaperRow| row.time.unwrap_or("—");
        out.push(format!(
            "Table 4 {}: Small {:.2} px, Medium {:.2} px, Full {:.2} px (paper {:.2}, {:.2}, {:.2}). Times: {}, {}, {} per solve here against the paper's {}, {} and {}: exact Jacobians and Gauss-Newton normal equations instead of scipy's finite differences. Small keeps the camera-only intrinsics, Medium refines them, Full also refines each image's board pose.",
            if ordered { "agrees in ordering" } else { "does not agree in ordering" },
            s.err2d_mean,
            m.err2d_mean,
            f.err2d_mean,
            paper::SMALL.err2d_px.0,
            paper::MEDIUM.err2d_px.0,
            paper::FULL.err2d_px.0,
            fmt::time(s.time_ms_mean),
            fmt::time(m.time_ms_mean),
            fmt::time(f.time_ms_mean),
            time(paper::SMALL),
            time(paper::MEDIUM),
            time(paper::FULL),
        ));
    }
    if let (Some(ba), Some(full)) = (agg("ba"), agg("paper-full")) {
        out.push(format!(
            "armcal's ba (maximum likelihood, one board pose per placement) against the paper's Full: point-in-camera {:.2} vs {:.2} mm, test 2D {:.2} vs {:.2} px, in {} vs {}.",
            ba.pic_mean,
            full.pic_mean,
            ba.err2d_mean,
            full.err2d_mean,
            fmt::time(ba.time_ms_mean),
            fmt::time(full.time_ms_mean)
        ));
    }
    if let Some(ratio) = r.honesty.ratio_of_rms {
        out.push(format!(
            "Covariance honesty: observed / predicted RMS point-in-camera error over {} seeds = {:.2} ({}). With few seeds this ratio itself is uncertain by roughly ±{:.0} %.",
            r.honesty.per_seed.len(),
            ratio,
            if (0.8..=1.25).contains(&ratio) {
                "the reported uncertainty is about right"
            } else if ratio > 1.25 {
                "the covariance is optimistic: observed errors are larger than predicted"
            } else {
                "the covariance is pessimistic"
            },
            100.0 / (2.0 * r.honesty.per_seed.len() as f64).sqrt()
        ));
    }
    for m in r.timed_methods() {
        let ok: Vec<(f64, f64)> = r
            .solve_times
            .iter()
            .filter(|t| t.method == m)
            .filter_map(|t| Some((t.images as f64, t.time_ms?)))
            .collect();
        if let (Some(first), Some(last)) = (ok.first(), ok.last())
            && last.0 > first.0
            && first.1 > 0.0
        {
            let exponent = (last.1 / first.1).ln() / (last.0 / first.0).ln();
            out.push(format!(
                "Solve time of {m}: {} at {} training images, {} at {} (time grows about as images^{:.1} over this range).",
                fmt::time(first.1),
                first.0,
                fmt::time(last.1),
                last.0,
                exponent
            ));
        }
    }
    for sw in &r.sweeps {
        let ok: Vec<(f64, f64)> = sw
            .points
            .iter()
            .filter_map(|p| p.mean_mm.map(|m| (p.x, m)))
            .collect();
        let failed: Vec<String> = sw
            .points
            .iter()
            .filter(|p| !p.failures.is_empty())
            .map(|p| {
                format!(
                    "{} ({} of {} seeds failed)",
                    p.x,
                    p.failures.len(),
                    p.failures.len() + p.pic_mean_mm.len()
                )
            })
            .collect();
        let mut s = format!("{}: ", sw.title);
        if let (Some(first), Some(last)) = (ok.first(), ok.last()) {
            let _ = write!(
                s,
                "{}'s point-in-camera error goes from {:.2} mm at {} to {:.2} mm at {}.",
                sw.method, first.1, first.0, last.1, last.0
            );
        }
        if !failed.is_empty() {
            let _ = write!(s, " Failed at {}.", failed.join(", "));
        }
        if let (Some(first), Some(last)) = (ok.first(), ok.last())
            && sw.name == "kinematic_error"
            && (0.5..=2.0).contains(&(last.1 / first.1.max(1e-12)))
        {
            let _ = write!(
                s,
                " The error hardly depends on how large the kinematic error is: {} estimates it rather than assuming it small.",
                sw.method
            );
        }
        if sw.name == "placements"
            && let (Some(one), Some(rest)) = (
                sw.points.iter().find(|p| p.x == 1.0),
                sw.points.iter().rfind(|p| p.x > 1.0),
            )
        {
            let u = |p: &SweepPoint| p.unidentifiable.iter().max().copied().unwrap_or(0);
            if one.mean_mm.is_some() {
                let _ = write!(
                    s,
                    " With one placement the solver fixed {} parameters as unidentifiable ({} with {} placements): {}",
                    u(one),
                    u(rest),
                    rest.x,
                    if u(one) > u(rest) {
                        "the rest is identified from the views alone, with a larger error."
                    } else {
                        "a single board still constrains every parameter the wrist camera can see, only less well."
                    }
                );
            }
        }
        out.push(s);
    }
    out
}
