#!/usr/bin/env python3
"""Self-checks of armcal_ref.py, independent of armcal:

1. the camera model against OpenCV's projectPoints;
2. Park's hand-eye against OpenCV's calibrateHandEye (PARK) on one placement;
3. the exact (complex-step) Jacobian and the gradient 2 Jᵀr of the objective against
   central differences, for ba, ba-eiv and hand-eye-eiv, and ba and ba-eiv with joint
   compliance, at a point off the optimum;
4. the gravity torques against central differences of the potential energy, and
   against their statics in two poses worked by hand;
5. synthetic round trips: datasets made here from known parameters with this file's
   own world generator and armcal_ref's forward model (Panda and UR5e joint data,
   noise-free and with 0.2 px noise; flange-pose data; pose errors; joint compliance),
   solved again.

Run: python3 scripts/reference/check_ref.py  (exits non-zero on a failed check).
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import armcal_ref as ref  # noqa: E402

FAILURES = []


def check(name, ok, detail):
    print(f"{'ok  ' if ok else 'FAIL'} {name}: {detail}")
    if not ok:
        FAILURES.append(name)


# ----------------------------------------------------------------------------------
# A small synthetic world (not armcal's simulator)
# ----------------------------------------------------------------------------------

HOME = {
    "panda": [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
    "ur5e": [0.0, -1.571, 1.571, -1.571, -1.571, 0.0],
}
TRUE_INTRINSICS = np.array([1400.0, 1395.0, 955.0, 545.0, -0.12, 0.06, 2e-4, -3e-4, -0.015])
IMAGE = (1920, 1080)


PAYLOAD = (1.1, np.array([0.01, -0.02, 0.06]))  # kg; m in the flange frame


def make_world(robot, seed, placements=3, poses=7, test_poses=4, noise_px=0.0,
               flange_data=False, pose_sigma=None, compliance=None):
    """Writes dataset.json and truth.json of a random cell into a new directory and
    returns it. pose_sigma = (m, rad): true flange poses differ from the reported ones
    by E(xi), xi ~ N(0, sigma²) (truth.json's flange_poses then holds the true ones).
    compliance (rad/Nm per joint): the arm stands at q + c * tau(q), tau the gravity
    torques of the nominal rows with PAYLOAD (dataset.json's "payload")."""
    rng = np.random.default_rng(seed)
    kin_nom, has_beta = ref.load_robot(robot)
    links = ref.load_links(robot)
    kin = kin_nom.copy()
    for r in range(kin.shape[0]):
        kin[r, 0] += rng.normal(0, math.radians(0.07))
        kin[r, 1] += rng.normal(0, 0.7e-3)
        if has_beta[r]:
            kin[r, 2] += rng.normal(0, math.radians(0.07))
        kin[r, 3] += rng.normal(0, math.radians(0.1))
        kin[r, 4] += rng.normal(0, 0.7e-3)
    he = ref.trans(0.04, -0.02, 0.07) @ ref.rot_z(0.3) @ ref.rot_x(0.05)
    cols, rows, square = 7, 5, 0.03
    pts = np.array([[c * square, r * square, 0.0] for r in range(rows) for c in range(cols)])
    centre = pts.mean(axis=0)
    home = np.array(HOME[robot])
    boards, captures, true_flange = [], [], {}
    for p in range(placements):
        while True:
            q0 = home + rng.normal(0, 0.25, home.size)
            cam0 = ref.forward_kinematics(kin, q0[None])[0] @ he
            # Board 0.6 m in front of the camera, tilted a little, centred on the axis.
            board = cam0 @ ref.trans(0, 0, 0.6) @ ref.rot_x(rng.normal(0, 0.2)) @ ref.rot_y(rng.normal(0, 0.2))
            board = board @ ref.trans(*(-centre))
            if board[2, 3] > 0.05:
                break
        boards.append(board)
        k = 0
        while k < poses + test_poses:
            q = q0 + rng.normal(0, 0.18, home.size)
            q_arm = q
            if compliance is not None:
                q_arm = q + np.asarray(compliance) * ref.gravity_torques(kin_nom, links, PAYLOAD, q[None])[0]
            t_ee = ref.forward_kinematics(kin, q_arm[None])[0]
            t_true = t_ee @ ref.pose_e(np.concatenate([rng.normal(0, pose_sigma[1], 3), rng.normal(0, pose_sigma[0], 3)])) if pose_sigma else t_ee
            t_cb = ref.inv(t_true @ he) @ board
            pc = pts @ t_cb[:3, :3].T + t_cb[:3, 3]
            if np.any(pc[:, 2] < 0.25):
                continue
            uv = ref.project(TRUE_INTRINSICS, pc)
            if np.any(uv < 30) or np.any(uv[:, 0] > IMAGE[0] - 30) or np.any(uv[:, 1] > IMAGE[1] - 30):
                continue
            uv = uv + rng.normal(0, noise_px, uv.shape) if noise_px else uv
            cid = f"p{p}-{k:03d}"
            cap = {"id": cid, "placement": p, "split": "train" if k < poses else "test",
                   "image": f"images/{cid}.png", "depth": None, "corners": uv.tolist()}
            if flange_data:
                cap["flange_pose"] = t_ee.tolist()
            else:
                cap["joints"] = q.tolist()
            true_flange[cid] = t_true.tolist()
            captures.append(cap)
            k += 1
    d = Path(tempfile.mkdtemp(prefix="armcal-ref-check-"))
    board_spec = {"cols": cols, "rows": rows, "square_mm": square * 1000}
    dataset = {"format": "armcal-dataset/1", "robot": robot, "board": board_spec,
               "camera": {"width": IMAGE[0], "height": IMAGE[1]}, "captures": captures}
    if compliance is not None:
        dataset["payload"] = {"mass_kg": PAYLOAD[0], "com_m": PAYLOAD[1].tolist()}
    json.dump(dataset, open(d / "dataset.json", "w"))
    truth = {"robot": robot, "mdh": ref.rows_to_json(kin), "hand_eye": he.tolist(),
             "intrinsics": ref.intrinsics_to_json(TRUE_INTRINSICS),
             "boards": [b.tolist() for b in boards], "board": board_spec}
    if pose_sigma or compliance is not None:
        truth["flange_poses"] = true_flange
    json.dump(truth, open(d / "truth.json", "w"))
    return d


# ----------------------------------------------------------------------------------
# Checks
# ----------------------------------------------------------------------------------


def check_camera_model():
    rng = np.random.default_rng(1)
    p = np.column_stack([rng.uniform(-0.4, 0.4, (200, 2)), rng.uniform(0.3, 1.5, 200)])
    k, dist = ref.camera_matrix(TRUE_INTRINSICS)
    cv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), k, dist)
    err = np.max(np.abs(cv.reshape(-1, 2) - ref.project(TRUE_INTRINSICS, p)))
    check("camera model = cv2.projectPoints", err < 1e-9, f"max difference {err:.2e} px")


def check_park(d):
    ds = ref.Dataset(d)
    idx = np.flatnonzero((ds.split == "train") & (ds.placement == 0))
    t_ee = ds.flange_poses(ref.rows_from_json(ds.truth["mdh"]), idx)
    t_cb = ref.solve_pnp(ds, ref.calibrate_camera(ds, idx)[0], idx)
    mine = ref.park_hand_eye(t_ee, t_cb, [list(range(len(idx)))])
    r, t = cv2.calibrateHandEye(t_ee[:, :3, :3], t_ee[:, :3, 3], t_cb[:, :3, :3], t_cb[:, :3, 3],
                                method=cv2.CALIB_HAND_EYE_PARK)
    dr = np.max(np.abs(mine[:3, :3] - r))
    dt = np.max(np.abs(mine[:3, 3] - t.ravel()))
    check("Park hand-eye = cv2.calibrateHandEye PARK (one placement)", dr < 1e-9 and dt < 1e-9,
          f"rotation {dr:.1e}, translation {dt:.1e} m")


def gradient_check(d, method, eiv_sigmas=None, compliance=False):
    ds = ref.Dataset(d)
    state0, _ = ref.two_step(ds, ds.kin_nominal)
    if eiv_sigmas:
        prob = ref.Problem(ds, state0, True, *eiv_sigmas, compliance=compliance)
    else:
        prob = ref.Problem(ds, state0, False, compliance=compliance)
    if method == "hand-eye-eiv":
        for k, n in enumerate(prob.names):
            if prob.kind[k] == "kin":
                prob.fixed[n] = "nominal"
        prob.set_free()
    else:
        prob.fix_unidentifiable(prob.z0[prob.free_idx])
    rng = np.random.default_rng(5)
    x = prob.z0[prob.free_idx].copy()
    kind = prob.kind[prob.free_idx]
    scale = np.where(kind == "intrinsics", 1e-3 * np.abs(x) + 1e-4, 1e-3)
    # Compliances of a light arm's joints, 1e-5..1e-4 rad/Nm (joints sag by ~1 mrad).
    scale = np.where(kind == "compliance", 5e-5, scale)
    x = x + rng.normal(0, 1, x.size) * scale  # off the optimum: a gradient worth checking
    jac = prob.jacobian(x)
    r = prob.residuals(x)
    grad = 2 * jac.T @ r
    fd_grad = np.zeros_like(grad)
    worst_col, worst_compliance = 0.0, 0.0
    for c in range(x.size):
        # For a compliance, 1e-6 rad/Nm turns its joint by at most ~5e-5 rad.
        h = 1e-6 * max(1.0, abs(x[c]))
        xp, xm = x.copy(), x.copy()
        xp[c] += h
        xm[c] -= h
        rp, rm = prob.residuals(xp), prob.residuals(xm)
        fd_grad[c] = (rp @ rp - rm @ rm) / (2 * h)
        col = (rp - rm) / (2 * h)
        diff = np.linalg.norm(col - jac[:, c]) / np.linalg.norm(jac[:, c])
        worst_col = max(worst_col, diff)
        if kind[c] == "compliance":
            worst_compliance = max(worst_compliance, diff)
    rel = np.linalg.norm(fd_grad - grad) / np.linalg.norm(grad)
    label = f"{method}{' --compliance' if compliance else ''}"
    check(f"{label} Jacobian vs central differences ({x.size} columns, {ds.robot})", worst_col < 1e-6,
          f"worst column relative difference {worst_col:.1e}"
          + (f" ({np.sum(kind == 'compliance')} compliance columns: {worst_compliance:.1e})" if compliance else ""))
    check(f"{label} gradient 2Jᵀr vs central differences of the objective", rel < 1e-6,
          f"relative difference {rel:.1e} (|grad| {np.linalg.norm(grad):.3e})")


def check_gravity_torques():
    """tau = −∂V/∂q by central differences of the potential energy at random joints of
    every model with link masses, with a payload; and joint 1 (a vertical axis) carries
    nothing."""
    rng = np.random.default_rng(3)
    for robot in ["panda", "ur5e", "ur10e"]:
        kin, _ = ref.load_robot(robot)
        links = ref.load_links(robot)
        q = rng.uniform(-math.pi, math.pi, (20, links[0].size))
        tau = ref.gravity_torques(kin, links, PAYLOAD, q)
        h = 1e-6
        worst, worst_j1 = 0.0, float(np.max(np.abs(tau[:, 0])))
        for j in range(q.shape[1]):
            dq = np.zeros(q.shape[1])
            dq[j] = h
            dv = (ref.potential_energy(kin, links, PAYLOAD, q + dq)
                  - ref.potential_energy(kin, links, PAYLOAD, q - dq)) / (2 * h)
            # V ~ 100 J: rounding 1e-16 * 100 / h ~ 1e-8 Nm, truncation O(h²).
            worst = max(worst, float(np.max(np.abs(tau[:, j] + dv) / (1 + np.abs(dv)))))
        check(f"gravity torques = −∂V/∂q ({robot}, 20 poses)", worst < 1e-6 and worst_j1 < 1e-12,
              f"worst relative difference {worst:.1e}, largest |tau_1| {worst_j1:.1e} Nm, "
              f"largest |tau| {np.max(np.abs(tau)):.1f} Nm")


def compliance_round_trip(robot, seed):
    """Noise-free corners of an arm that sags by c * tau(q): ba --compliance fits them
    exactly and returns c on every joint but the first (fixed: no gravity torque)."""
    n = ref.load_links(robot)[0].size
    # About 2e4 Nm/rad on the big joints, 5e3 on the wrist.
    truth = np.array([3e-5] * 3 + [5e-5] + [2e-4] * (n - 4))
    d = make_world(robot, seed, compliance=truth)
    res = ref.run(d, "ba", compliance=True)
    rigid = ref.run(d, "ba")
    joints = res["compliance"]["joints"]
    worst = max(abs(e["rad_per_nm"] - truth[j]) / truth[j] for j, e in enumerate(joints) if e["fixed"] is None)
    kept = [e["name"] for e in joints if e["fixed"] is None]
    pic = res["truth"]["point_in_camera"]["all"]["max_mm"]
    ok = (res["cost"]["objective"] < 1e-14 and joints[0]["fixed"] is not None and len(kept) == n - 1
          and worst < 1e-6 and pic < 1e-6 and rigid["cost"]["rms_px"] > 100 * res["cost"]["rms_px"])
    check(f"noise-free ba --compliance round trip ({robot})", ok,
          f"cost {res['cost']['objective']:.1e} px², compliance worst relative error {worst:.1e} over {kept}, "
          f"point-in-camera max {pic:.1e} mm; rigid ba rms {rigid['cost']['rms_px']:.3f} px")
    return d


def round_trip(robot, noise_px, seed):
    d = make_world(robot, seed, noise_px=noise_px)
    res = ref.run(d, "ba")
    tr = res["truth"]
    ie = max(abs(v) / max(abs(TRUE_INTRINSICS[k]), 1e-3) for k, v in enumerate(tr["intrinsics_error"].values()))
    pic = tr["point_in_camera"]["all"]
    fixed = [f["name"] for f in res["parameters"]["fixed"]]
    if noise_px == 0:
        ok = res["cost"]["objective"] < 1e-16 and ie < 1e-9 and pic["max_mm"] < 1e-7
        check(f"noise-free ba round trip ({robot})", ok,
              f"cost {res['cost']['objective']:.1e} px², worst intrinsics rel. error {ie:.1e}, "
              f"point-in-camera max {pic['max_mm']:.1e} mm, hand-eye {tr['hand_eye_error']['translation_mm']:.1e} mm; "
              f"fixed {fixed}")
    else:
        # The cost is σ² χ²(dof): within 4 standard deviations of its mean; and ba must
        # beat nominal kinematics (hand-eye) on the true point-in-camera error.
        n = res["cost"]["corners"] * 2 - len(res["parameters"]["free"])
        chi2 = res["cost"]["sum_sq_px"] / noise_px ** 2 / n
        nominal = ref.run(d, "hand-eye")["truth"]["point_in_camera"]["all"]
        ok = abs(chi2 - 1) < 4 * math.sqrt(2 / n) and pic["mean_mm"] < 0.5 * nominal["mean_mm"]
        check(f"{noise_px} px ba round trip ({robot})", ok,
              f"cost / (σ² dof) {chi2:.3f} (dof {n}), point-in-camera mean {pic['mean_mm']:.3f} mm "
              f"(nominal kinematics {nominal['mean_mm']:.3f} mm), gradient {res['optimizer']['relative_gradient_inf']:.1e}")


def flange_round_trip(seed):
    d = make_world("panda", seed, flange_data=True)
    res = ref.run(d, "hand-eye")
    tr = res["truth"]
    e = tr["hand_eye_error"]
    ok = res["cost"]["objective"] < 1e-16 and e["translation_mm"] < 1e-7 and e["rotation_deg"] < 1e-8
    check("noise-free hand-eye round trip (flange-pose data)", ok,
          f"cost {res['cost']['objective']:.1e}, hand-eye error {e['translation_mm']:.1e} mm / {e['rotation_deg']:.1e} deg")


def eiv_round_trip(seed):
    """Flange-pose data whose true poses are off by xi ~ N(0, (0.3 mm, 0.03 deg)), with
    0.02 px corners. The images fix every camera pose relative to its board almost
    exactly; which part of that goes into the pose errors and which into the hand-eye
    and the board poses (6 + 6 per placement of the 6 per capture) is the prior's
    choice. Checked: the camera-board poses, the corner RMS at σ_px, and the pose
    errors' part beyond their mean (expected error about sqrt(24/126) of the spread
    for 3 placements of 7 captures)."""
    sig = (0.3e-3, math.radians(0.03))
    d = make_world("panda", seed, flange_data=True, pose_sigma=sig, noise_px=0.02)
    res = ref.run(d, "hand-eye-eiv", sigma_px=0.02, robot_sigma=[0.3, 0.03])
    plain = ref.run(d, "hand-eye")
    truth = json.load(open(d / "truth.json"))
    ds = ref.Dataset(d)
    est, true = [], []
    for e in res["pose_errors"]:
        i = e["index"]
        dxi = ref.inv(ds.flange[i]) @ np.array(truth["flange_poses"][ds.ids[i]])
        true.append(1000 * dxi[:3, 3])
        est.append(e["rho_mm"])
    est, true = np.array(est), np.array(true)
    # Compare after removing the mean (the part the prior decides).
    err = np.sqrt(np.mean(((est - est.mean(0)) - (true - true.mean(0))) ** 2))
    spread = np.sqrt(np.mean((true - true.mean(0)) ** 2))
    rms_eiv, rms_plain = res["cost"]["rms_px"], plain["cost"]["rms_px"]
    # The corners the estimate predicts (reported pose · E(xi) · X, its board pose and
    # intrinsics) against the noise-free true projections: the fit removes most noise.
    he, boards = np.array(res["state"]["hand_eye"]), np.array(res["state"]["boards"])
    he_t, boards_t = np.array(truth["hand_eye"]), np.array(truth["boards"])
    intr = np.array([res["state"]["intrinsics"][n] for n in ref.INTRINSIC_NAMES])
    sq = []
    for e in res["pose_errors"]:
        i = e["index"]
        xi = np.concatenate([np.radians(e["phi_deg"]), np.array(e["rho_mm"]) / 1000])
        c_est = ref.inv(ds.flange[i] @ ref.pose_e(xi) @ he) @ boards[ds.placement[i]]
        c_true = ref.inv(np.array(truth["flange_poses"][ds.ids[i]]) @ he_t) @ boards_t[ds.placement[i]]
        uv_est = ref.project(intr, ds.board_points @ c_est[:3, :3].T + c_est[:3, 3])
        uv_true = ref.project(TRUE_INTRINSICS, ds.board_points @ c_true[:3, :3].T + c_true[:3, 3])
        sq.append(np.sum((uv_est - uv_true) ** 2, axis=1))
    pred = math.sqrt(np.mean(sq) / 2)
    ok = err < 0.6 * spread and abs(rms_eiv / 0.02 - 1) < 0.1 and pred < 0.5 * 0.02
    check("hand-eye-eiv round trip (pose errors recovered)", ok,
          f"predicted corners vs noise-free truth {pred:.4f} px rms; rho error beyond the mean {err:.4f} mm "
          f"vs spread {spread:.4f} mm; rms {rms_eiv:.4f} px (eiv) vs {rms_plain:.4f} px (exact pose)")
    return d


def main():
    check_camera_model()
    d = make_world("panda", 11, noise_px=0.2)
    check_park(d)
    gradient_check(d, "ba")
    gradient_check(d, "ba-eiv", (0.2, 0.3e-3, math.radians(0.03)))
    d_ur = make_world("ur5e", 12, noise_px=0.2)
    gradient_check(d_ur, "ba")
    d_eiv = eiv_round_trip(13)
    gradient_check(d_eiv, "hand-eye-eiv", (0.02, 0.3e-3, math.radians(0.03)))
    check_gravity_torques()
    d_c = compliance_round_trip("panda", 31)
    gradient_check(d_c, "ba", compliance=True)
    gradient_check(d_c, "ba-eiv", (0.2, 0.3e-3, math.radians(0.03)), compliance=True)
    compliance_round_trip("ur5e", 32)
    round_trip("panda", 0.0, 21)
    round_trip("ur5e", 0.0, 22)
    round_trip("panda", 0.2, 23)
    round_trip("ur5e", 0.2, 24)
    flange_round_trip(25)
    if FAILURES:
        print(f"{len(FAILURES)} failed: {FAILURES}")
        sys.exit(1)
    print("all checks passed")


if __name__ == "__main__":
    main()
