//! `armcal solve`: calibrate from a dataset and write calibration.json.

use super::common::load_problem;
use super::hint;
use armcal::calib::{
    Calibration, Loss, Method, ParamId, RobotNoise, Solution, SolveOptions, solve,
};
use armcal::geometry::HandEyeMethod;
use armcal::kinematics::ParamKind;
use clap::Args;
use indicatif::ProgressBar;
use std::path::PathBuf;

#[derive(Args)]
pub struct SolveArgs {
    /// Dataset directory (dataset.json + images).
    dataset: PathBuf,
    /// ba | hand-eye | hand-eye-closed-form | paper-small | paper-medium | paper-full
    #[arg(long, default_value = "ba")]
    method: String,
    /// Closed-form variant for hand-eye-closed-form: park | tsai | daniilidis.
    #[arg(long)]
    variant: Option<String>,
    /// Write calibration.json here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Hold parameters fixed (names like joint3.alpha; a trailing * matches a prefix).
    #[arg(long, value_delimiter = ',')]
    fix: Vec<String>,
    /// Keep parameters free even if found unidentifiable.
    #[arg(long, value_delimiter = ',')]
    free: Vec<String>,
    /// Robust loss: huber | cauchy | none.
    #[arg(long, default_value = "huber")]
    loss: String,
    /// Scale of the robust loss, pixels.
    #[arg(long, default_value_t = 1.0)]
    loss_scale: f64,
    /// The robot's pose error per capture (ba, hand-eye): `estimate` (its size and the
    /// pixel noise are estimated from the data), `exact` (poses taken as exact), or
    /// `MM,DEG` (known standard deviations of the flange's translation and rotation).
    #[arg(long, default_value = "exact")]
    robot_sigma: String,
    /// Estimate each joint's compliance under gravity with the kinematics (`ba` only;
    /// the robot model needs link masses, and the dataset's `payload` is used): for a
    /// light arm whose joints sag under its own weight and its tool.
    #[arg(long)]
    compliance: bool,
    /// Known intrinsics to start from instead of estimating them from the images: an
    /// armcal calibration.json, a ROS camera_info YAML or an OpenCV FileStorage YAML.
    /// They stay free unless --fix 'intrinsics.*' holds them or --intrinsics-prior
    /// ties them.
    #[arg(long)]
    intrinsics: Option<PathBuf>,
    /// Standard deviations of a prior on the --intrinsics values: nine numbers in the
    /// order fx,fy,cx,cy,k1,k2,p1,p2,k3 (px for the first four).
    #[arg(long, value_delimiter = ',', requires = "intrinsics")]
    intrinsics_prior: Option<Vec<f64>>,
    /// Print the calibration as JSON on stdout.
    #[arg(long)]
    json: bool,
}

pub fn run(a: SolveArgs) -> anyhow::Result<()> {
    let variant = a
        .variant
        .as_deref()
        .map(|v| v.parse::<HandEyeMethod>())
        .transpose()
        .map_err(|e| {
            hint(
                anyhow::anyhow!(e),
                "--variant takes park, tsai or daniilidis",
            )
        })?;
    let method = Method::parse(&a.method, variant)
        .map_err(|e| hint(anyhow::anyhow!(e), "see armcal solve --help"))?;
    if a.loss_scale.is_nan() || a.loss_scale <= 0.0 {
        return Err(hint(
            anyhow::anyhow!("--loss-scale must be positive"),
            "use e.g. --loss-scale 1.0",
        ));
    }
    let loss = match a.loss.as_str() {
        "huber" => Loss::Huber(a.loss_scale),
        "cauchy" => Loss::Cauchy(a.loss_scale),
        "none" => Loss::None,
        other => {
            return Err(hint(
                anyhow::anyhow!("unknown loss '{other}'"),
                "--loss takes huber, cauchy or none",
            ));
        }
    };
    let robot_noise = RobotNoise::parse(&a.robot_sigma).map_err(|e| {
        hint(
            anyhow::anyhow!(e),
            "--robot-sigma takes estimate, exact or MM,DEG such as 0.3,0.03",
        )
    })?;
    let known_intrinsics = match &a.intrinsics {
        None => None,
        Some(path) => Some(read_intrinsics(path)?),
    };
    let intrinsics_prior = match &a.intrinsics_prior {
        None => None,
        Some(v) => {
            let sigma: [f64; 9] = v.as_slice().try_into().map_err(|_| {
                hint(
                    anyhow::anyhow!("--intrinsics-prior has {} values, it takes 9", v.len()),
                    "give fx,fy,cx,cy,k1,k2,p1,p2,k3 standard deviations, e.g. 5,5,5,5,0.05,0.05,0.001,0.001,0.05",
                )
            })?;
            if !sigma.iter().all(|s| s.is_finite() && *s > 0.0) {
                return Err(hint(
                    anyhow::anyhow!("--intrinsics-prior values must be positive"),
                    "to hold an intrinsic exactly, use --fix intrinsics.NAME instead",
                ));
            }
            Some(sigma)
        }
    };
    let loaded = load_problem(&a.dataset, method == Method::Rgbd)?;
    let opts = SolveOptions {
        loss,
        fix: a.fix.clone(),
        free: a.free.clone(),
        robot_noise,
        compliance: a.compliance,
        nominal_intrinsics: known_intrinsics,
        intrinsics_prior,
        ..Default::default()
    };
    let bar = if a.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new_spinner()
    };
    let mut progress =
        |iter: usize, cost: f64| bar.set_message(format!("iteration {iter}: cost {cost:.6e}"));
    let nominal = loaded.nominal;
    let mut sol = solve(loaded.problem, method, &opts, &mut progress).map_err(|e| {
        hint(
            e,
            "check the dataset's captures and the method's requirements (armcal solve --help)",
        )
    })?;
    bar.finish_and_clear();
    let mut skipped = loaded.skipped;
    skipped.append(&mut sol.skipped);
    sol.skipped = skipped;
    let mut cal = Calibration::from_solution(&sol);
    cal.nominal = nominal;
    if let Some(out) = &a.out {
        let text = serde_json::to_string_pretty(&cal)?;
        write_atomic(out, text.as_bytes())
            .map_err(|e| hint(e, "check that the --out directory exists and is writable"))?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&cal)?);
    } else {
        print_table(&sol);
        if let Some(out) = &a.out {
            println!("wrote {}", out.display());
        }
    }
    Ok(())
}

/// Reads known intrinsics from a calibration.json, a ROS camera_info or an OpenCV YAML.
fn read_intrinsics(path: &std::path::Path) -> anyhow::Result<armcal::camera_model::Intrinsics> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        hint(
            anyhow::anyhow!("cannot read --intrinsics {}: {e}", path.display()),
            "give the path of a calibration.json, ROS camera_info YAML or OpenCV YAML",
        )
    })?;
    let (k, _) = armcal::export::camera::parse_intrinsics(&text).map_err(|e| {
        hint(
            anyhow::anyhow!("--intrinsics {}: {e}", path.display()),
            "the file must be an armcal calibration.json, a ROS camera_info YAML (plumb_bob) or an OpenCV FileStorage YAML with camera_matrix and 5 distortion_coefficients",
        )
    })?;
    Ok(k)
}

/// Writes a file via a temporary sibling and a rename, so readers never see half a file.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path)
}

fn print_table(sol: &Solution) {
    let nominal = &sol.problem.model.nominal;
    println!(
        "method {}: {} training captures, RMS {:.3} px -> {:.3} px, {} outlier corners, solve {:.1} ms (+{:.1} ms initialisation)",
        sol.method.name(),
        sol.problem.train().len(),
        sol.rms_px.0,
        sol.rms_px.1,
        sol.outliers.len(),
        sol.timings.solve_ms,
        sol.timings.init_ms
    );
    for s in &sol.skipped {
        println!("  skipped {}: {}", s.id, s.reason);
    }
    println!(
        "{:<20} {:>14} {:>14} {:>12} {:>10}  status",
        "parameter", "nominal", "calibrated", "delta", "std"
    );
    for p in &sol.layout.params {
        let (nom, cal, unit, scale) = match p.id {
            ParamId::Kin(row, kind) => {
                let (u, s) = if kind.is_angle() {
                    ("deg", 180.0 / std::f64::consts::PI)
                } else {
                    ("mm", 1e3)
                };
                let _ = matches!(kind, ParamKind::Beta);
                (
                    nominal.rows[row].get(kind),
                    sol.state.mdh.rows[row].get(kind),
                    u,
                    s,
                )
            }
            ParamId::Intrinsic(k) => (f64::NAN, sol.state.intrinsics.to_array()[k], "", 1.0),
            ParamId::HandEye(_) | ParamId::Board(..) => continue,
            ParamId::Image(..) => continue,
            // Nominally rigid; shown in µrad/Nm (a stiffness of 2e4 Nm/rad is 50).
            ParamId::Compliance(j) => (
                0.0,
                sol.state.compliance.get(j).copied().unwrap_or(0.0),
                "µrad/Nm",
                1e6,
            ),
        };
        let std = p
            .column
            .and_then(|c| sol.covariance.as_ref().map(|cv| cv.std(c) * scale));
        let status = match &p.fixed_reason {
            Some(r) => format!("fixed: {r}"),
            None => "free".into(),
        };
        let fmt = |v: f64| {
            if v.is_nan() {
                "-".to_string()
            } else {
                format!("{:.4}", v * scale)
            }
        };
        println!(
            "{:<20} {:>14} {:>14} {:>12} {:>10}  {status}",
            format!("{} [{unit}]", p.name).trim_end_matches(" []"),
            fmt(nom),
            fmt(cal),
            if nom.is_nan() {
                "-".into()
            } else {
                format!("{:+.4}", (cal - nom) * scale)
            },
            std.map(|s| format!("{s:.4}")).unwrap_or_else(|| "-".into()),
        );
    }
    let he = sol.state.t_ee_cam;
    let (a, b, g) = armcal::geometry::zyx_angles(&he.rotation.to_rotation_matrix());
    println!(
        "hand-eye T_ee_cam: t = ({:.2}, {:.2}, {:.2}) mm, R = Rz({:.3}°) Ry({:.3}°) Rx({:.3}°)",
        he.translation.x * 1e3,
        he.translation.y * 1e3,
        he.translation.z * 1e3,
        g.to_degrees(),
        b.to_degrees(),
        a.to_degrees()
    );
    let poses: Vec<Vec<f64>> = sol
        .problem
        .observations
        .iter()
        .filter_map(|o| o.joints.clone())
        .collect();
    if let Some(mm) = armcal::calib::predicted_point_in_camera_rms_mm(sol, &poses) {
        println!(
            "predicted uncertainty: {mm:.3} mm RMS for a point 0.5 m in front of the camera, between the captured poses"
        );
    }
    if let Some(n) = &sol.noise {
        println!("{}", noise_sentence(n, sol.noise_estimated));
    }
    if let Some(mc) = &sol.model_check {
        let word = match mc.verdict {
            armcal::calib::Verdict::Good => "good",
            armcal::calib::Verdict::Check => "check",
            armcal::calib::Verdict::Poor => "poor",
        };
        println!("model check: {word}");
        for r in &mc.reasons {
            println!("  {r}");
        }
    }
    for c in &sol.correlations {
        println!("  correlation {} ~ {}: {:+.3}", c.a, c.b, c.rho);
    }
}

/// The noise levels in a technician's words.
fn noise_sentence(n: &armcal::calib::NoiseLevels, estimated: bool) -> String {
    let pixels = format!(
        "the detected corners are off by about {:.2} px from where the calibrated model puts them",
        n.pixel_px
    );
    match n.robot {
        None => format!("noise: {pixels}; the arm's poses were taken as exact"),
        Some(r) => format!(
            "noise: {pixels}; the arm's poses are off by about {:.2} mm and {:.3}° beyond what its kinematic model explains ({})",
            r.mm(),
            r.deg(),
            if estimated {
                "estimated from the data"
            } else {
                "as given by --robot-sigma"
            }
        ),
    }
}
