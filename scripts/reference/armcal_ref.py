#!/usr/bin/env python3
"""Independent reference implementation of armcal's calibration objectives.

Written from the definitions (README.md beside this file) and the file formats only,
with numpy, scipy and OpenCV; it shares no code with armcal's solvers. Usage:

    python3 scripts/reference/armcal_ref.py DATASET --method ba --out result.json
    python3 scripts/reference/armcal_ref.py DATASET --method ba-eiv \
        --sigma-px 0.2 --robot-sigma 0.3,0.03 --out result.json
    python3 scripts/reference/armcal_ref.py DATASET --method ba --compliance --out result.json

Methods: ba (kinematics, hand-eye, intrinsics, board poses), ba-eiv (ba plus one flange
pose error per training capture under a Gaussian prior), hand-eye (nominal kinematics or
the dataset's flange poses; hand-eye, intrinsics, board poses), hand-eye-eiv, two-step
(OpenCV calibrateCamera, solvePnP and Park's hand-eye, no refinement). With
--compliance, ba and ba-eiv also estimate one compliance c_j (rad/Nm) per joint: the arm
stands at q + c * tau(q) where its encoders read q, tau(q) the static torques gravity
exerts on the joints (gravity_torques below), computed on the nominal kinematics.

Conventions: metres, radians, pixels; `t_a_b` maps frame-b coordinates to frame a.
Every rigid transform that is estimated (hand-eye, board poses, pose errors) is
parameterised locally as `T0 · E(rx, ry, rz, tx, ty, tz)` with `E = [R(r) | t]`,
`R` Rodrigues' formula, and `T0` its initial value (identity for pose errors).

The Jacobian is exact to rounding: each column is the complex-step derivative
`Im r(x + i h e_k) / h` (no subtraction, so no truncation-vs-cancellation trade-off);
columns whose rows do not overlap (one board pose component over all placements, one
pose-error component over all captures) share a single evaluation.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tomllib
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

REPO = Path(__file__).resolve().parents[2]
INTRINSIC_NAMES = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"]
POSE_NAMES = ["rx", "ry", "rz", "tx", "ty", "tz"]
# Per MDH row, the stored order of the five values (beta only a parameter on some rows).
KIN_KINDS = ["alpha", "a", "beta", "theta", "d"]
PARALLEL_TOLERANCE = 1e-6  # twist (rad from 0 or pi) below which axes count as parallel
IDENTIFIABILITY_TOLERANCE = 1e-7  # unexplained fraction of a Jacobian column's norm
COMPLEX_STEP = 1e-30
GRAVITY = np.array([0.0, 0.0, -9.81])  # m/s², base frame: the arm stands upright
METHODS = ["ba", "ba-eiv", "hand-eye", "hand-eye-eiv", "two-step"]


# ----------------------------------------------------------------------------------
# Rigid transforms (batched over leading axes; real or complex, analytic in inputs)
# ----------------------------------------------------------------------------------


def _zeros(shape, *like):
    dtype = np.result_type(float, *[np.asarray(v).dtype for v in like])
    return np.zeros(shape, dtype=dtype)


def rot_x(a):
    a = np.asarray(a)
    m = _zeros(a.shape + (4, 4), a)
    c, s = np.cos(a), np.sin(a)
    m[..., 0, 0] = 1
    m[..., 1, 1], m[..., 1, 2], m[..., 2, 1], m[..., 2, 2] = c, -s, s, c
    m[..., 3, 3] = 1
    return m


def rot_y(a):
    a = np.asarray(a)
    m = _zeros(a.shape + (4, 4), a)
    c, s = np.cos(a), np.sin(a)
    m[..., 1, 1] = 1
    m[..., 0, 0], m[..., 0, 2], m[..., 2, 0], m[..., 2, 2] = c, s, -s, c
    m[..., 3, 3] = 1
    return m


def rot_z(a):
    a = np.asarray(a)
    m = _zeros(a.shape + (4, 4), a)
    c, s = np.cos(a), np.sin(a)
    m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1] = c, -s, s, c
    m[..., 2, 2] = 1
    m[..., 3, 3] = 1
    return m


def trans(x, y, z):
    x, y, z = np.broadcast_arrays(np.asarray(x), np.asarray(y), np.asarray(z))
    m = _zeros(x.shape + (4, 4), x, y, z)
    for k in range(4):
        m[..., k, k] = 1
    m[..., 0, 3], m[..., 1, 3], m[..., 2, 3] = x, y, z
    return m


def rodrigues(phi):
    """Rotation matrices (..., 3, 3) of rotation vectors (..., 3).

    Written in theta² = phi·phi (never |phi|), with series near zero, so it stays
    analytic for the complex step, also at phi = 0."""
    phi = np.asarray(phi)
    th2 = np.sum(phi * phi, axis=-1)
    small = np.abs(th2.real) < 1e-8
    th2_safe = np.where(small, 1.0, th2)
    th = np.sqrt(th2_safe)
    a = np.where(small, 1 - th2 / 6 + th2 * th2 / 120, np.sin(th) / th)
    b = np.where(small, 0.5 - th2 / 24 + th2 * th2 / 720, (1 - np.cos(th)) / th2_safe)
    k = _zeros(phi.shape[:-1] + (3, 3), phi)
    k[..., 0, 1], k[..., 0, 2] = -phi[..., 2], phi[..., 1]
    k[..., 1, 0], k[..., 1, 2] = phi[..., 2], -phi[..., 0]
    k[..., 2, 0], k[..., 2, 1] = -phi[..., 1], phi[..., 0]
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def pose_e(v):
    """E(rx, ry, rz, tx, ty, tz) = [R(r) | t] as (..., 4, 4)."""
    v = np.asarray(v)
    m = _zeros(v.shape[:-1] + (4, 4), v)
    m[..., :3, :3] = rodrigues(v[..., :3])
    m[..., :3, 3] = v[..., 3:]
    m[..., 3, 3] = 1
    return m


def inv(t):
    """Inverse of rigid transforms (transpose, not conjugate: complex-step safe)."""
    out = np.zeros_like(t)
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -(rt @ t[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1
    return out


def rotation_angle(r):
    """Angle (rad) of a real rotation matrix."""
    c = (np.trace(r) - 1) / 2
    s = np.linalg.norm([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2
    return math.atan2(s, c)


def rotvec(r):
    """Rotation vector of a real rotation matrix."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(r).as_rotvec()


def mean_pose(ts):
    """Chordal mean of rigid transforms (rotations projected by SVD, mean translation)."""
    ts = np.asarray(ts)
    u, _, vt = np.linalg.svd(ts[:, :3, :3].sum(axis=0))
    r = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = ts[:, :3, 3].mean(axis=0)
    return out


# ----------------------------------------------------------------------------------
# Robot model, kinematics, camera
# ----------------------------------------------------------------------------------


def read_model_file(name, dataset_dir=None):
    """The parsed TOML of config/robots/NAME.toml or of a model file path."""
    candidates = [REPO / "config" / "robots" / f"{name}.toml", Path(name)]
    if dataset_dir is not None:
        candidates.append(Path(dataset_dir) / name)
    path = next((p for p in candidates if p.is_file()), None)
    if path is None:
        raise SystemExit(f"robot model '{name}' not found (built-in name or model file)")
    with open(path, "rb") as f:
        return tomllib.load(f)


def load_links(name, dataset_dir=None):
    """Link masses (n,) in kg and centres of mass (n, 3) in m, each in its joint row's
    own frame (the frame after row i, on joint i's axis: the body joint i moves), from
    the model file's `mass` and `com`; None when the file gives none."""
    joints = read_model_file(name, dataset_dir)["joints"]
    if not any("mass" in j for j in joints):
        return None
    if not all("mass" in j and "com" in j for j in joints):
        raise SystemExit(f"robot model '{name}': mass and com on some joint rows only")
    return np.array([j["mass"] for j in joints], dtype=float), np.array([j["com"] for j in joints], dtype=float)


def load_robot(name, dataset_dir=None):
    """MDH rows (joints then flange) as an (R, 5) array in KIN_KINDS order, and per row
    whether beta is a parameter, from config/robots/NAME.toml or a model file path.

    beta is a parameter where the file says `beta = true` or a number, or, when absent,
    on joint rows after the first whose twist makes the axis parallel to the previous."""
    model = read_model_file(name, dataset_dir)
    rows, has_beta = [], []
    for i, j in enumerate(model["joints"]):
        beta = j.get("beta")
        if beta is None:
            free, value = i > 0 and abs(math.sin(j["alpha"])) < PARALLEL_TOLERANCE, 0.0
        elif isinstance(beta, bool):
            free, value = beta, 0.0
        else:
            free, value = True, float(beta)
        rows.append([j["alpha"], j["a"], value, j["theta"], j["d"]])
        has_beta.append(free)
    fl = model["flange"]
    rows.append([fl["alpha"], fl["a"], 0.0, fl["theta"], fl["d"]])
    has_beta.append(False)
    return np.array(rows, dtype=float), has_beta


def rows_from_json(mdh):
    return np.array(
        [[r["alpha"], r["a"], r.get("beta", 0.0), r["theta"], r["d"]] for r in mdh],
        dtype=float,
    )


def rows_to_json(kin):
    return [
        {"a": r[1], "alpha": r[0], "d": r[4], "theta": r[3], "beta": r[2]}
        for r in np.asarray(kin, dtype=float).tolist()
    ]


def chain_frames(kin, q):
    """t_base_i (N, R, 4, 4) after every row i for joint vectors q (N, n): rows
    RotX(alpha) TransX(a) RotY(beta) RotZ(theta + q) TransZ(d), then the flange row with
    q = 0. Frame i of a joint row has its z on joint i's axis; the last is the flange."""
    q = np.asarray(q)
    if not np.iscomplexobj(q):
        q = q.astype(float)
    t = np.broadcast_to(np.eye(4), (q.shape[0], 4, 4)).astype(np.result_type(kin, q))
    frames = []
    for j, (alpha, a, beta, theta, d) in enumerate(kin):
        qj = q[:, j] if j < q.shape[1] else np.zeros(q.shape[0])
        fixed = rot_x(alpha) @ trans(a, 0.0, 0.0) @ rot_y(beta)
        t = t @ fixed @ rot_z(theta + qj) @ trans(0.0, 0.0, d)
        frames.append(t)
    return np.stack(frames, axis=1)


def forward_kinematics(kin, q):
    """t_base_ee for joint vectors q (N, n) (real or complex): the last of chain_frames."""
    return chain_frames(kin, q)[:, -1]


def gravity_torques(kin, links, payload, q):
    """Static joint torques of gravity (N, n), Nm, at joint vectors q (N, n) on rows kin.

    Body b (link b, moved by joints 1..b; the payload is moved by all) weighs m_b g at
    its centre of mass p_b. Turning joint j by dq moves p_b by (z_j × (p_b − o_j)) dq for
    j ≤ b (z_j, o_j: joint j's axis and a point on it), so the virtual work of gravity
    is Σ_b m_b g · (z_j × (p_b − o_j)) dq: the generalised force τ_j = Σ_b J_b,jᵀ m_b g,
    which is −∂V/∂q_j for the potential energy V = Σ_b m_b 9.81 height(p_b). Positive
    where gravity would turn the joint the positive way. links = (masses, coms) in each
    row's frame; payload = (mass, com in the flange frame)."""
    masses, coms = links
    frames = chain_frames(kin, q)
    n = masses.size
    bodies = [(masses[b], frames[:, b], coms[b], b) for b in range(n)]
    bodies.append((payload[0], frames[:, -1], np.asarray(payload[1], dtype=float), n - 1))
    tau = np.zeros((frames.shape[0], n))
    for m, frame, com, last_joint in bodies:
        p = frame[:, :3, :3] @ com + frame[:, :3, 3]
        for j in range(last_joint + 1):
            z, o = frames[:, j, :3, 2], frames[:, j, :3, 3]
            jv = np.cross(z, p - o)  # velocity of p per unit joint-j rate
            tau[:, j] += m * jv @ GRAVITY
    return tau


def potential_energy(kin, links, payload, q):
    """V(q) = Σ_b m_b 9.81 height(p_b), J (N,): what gravity_torques is minus the gradient of."""
    masses, coms = links
    frames = chain_frames(kin, q)
    heights = [frames[:, b, 2, :3] @ coms[b] + frames[:, b, 2, 3] for b in range(masses.size)]
    v = sum(m * h for m, h in zip(masses, heights))
    v = v + payload[0] * (frames[:, -1, 2, :3] @ np.asarray(payload[1], dtype=float) + frames[:, -1, 2, 3])
    return -GRAVITY[2] * v


def project(intr, p):
    """OpenCV pinhole + (k1, k2, p1, p2, k3) distortion of points p (..., 3) -> (..., 2)."""
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = intr
    x, y = p[..., 0] / p[..., 2], p[..., 1] / p[..., 2]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([fx * xd + cx, fy * yd + cy], axis=-1)


def intrinsics_to_json(v):
    return dict(zip(INTRINSIC_NAMES, np.asarray(v, dtype=float).tolist()))


def camera_matrix(intr):
    fx, fy, cx, cy = intr[:4]
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), np.array(intr[[4, 5, 6, 7, 8]])


# ----------------------------------------------------------------------------------
# Dataset
# ----------------------------------------------------------------------------------


class Dataset:
    """dataset.json (armcal-dataset/1) with corners on every used capture, and
    truth.json when present. With joint data and link masses in the robot model,
    `torques` holds every capture's static gravity torques on the nominal rows, with
    the dataset's `"payload"` (none declared: no payload)."""

    def __init__(self, path):
        path = Path(path)
        self.dir = path if path.is_dir() else path.parent
        with open(self.dir / "dataset.json" if path.is_dir() else path) as f:
            ds = json.load(f)
        if ds.get("format") != "armcal-dataset/1":
            raise SystemExit(f"{path}: not an armcal-dataset/1 file")
        self.robot = ds["robot"]
        b = ds["board"]
        s = b["square_mm"] / 1000.0
        self.board_points = np.array(
            [[c * s, r * s, 0.0] for r in range(b["rows"]) for c in range(b["cols"])]
        )
        self.image_size = (ds["camera"]["width"], ds["camera"]["height"])
        self.skipped = []
        caps = []
        for c in ds["captures"]:
            if c.get("corners") is None:
                self.skipped.append({"id": c["id"], "reason": "no corners in dataset.json"})
                continue
            caps.append(c)
        self.uses_joints = all(c.get("joints") is not None for c in caps)
        if not self.uses_joints and not all(c.get("flange_pose") is not None for c in caps):
            raise SystemExit("captures must all have joints or all have flange_pose")
        self.kin_nominal, self.has_beta, self.links = (None, None, None)
        if self.uses_joints:
            self.kin_nominal, self.has_beta = load_robot(self.robot, self.dir)
            if ds.get("nominal"):
                self.kin_nominal = rows_from_json(ds["nominal"]["mdh"])
            self.links = load_links(self.robot, self.dir)
        pl = ds.get("payload")
        self.payload = (float(pl["mass_kg"]), np.array(pl["com_m"], dtype=float)) if pl else (0.0, np.zeros(3))
        # Placements renumbered densely over those with >= 2 training captures.
        train_count = {}
        for c in caps:
            if c["split"] == "train":
                train_count[c["placement"]] = train_count.get(c["placement"], 0) + 1
        kept = sorted(p for p, n in train_count.items() if n >= 2)
        self.placement_ids = kept
        remap = {p: k for k, p in enumerate(kept)}
        self.captures = []
        for c in caps:
            if c["placement"] not in remap:
                self.skipped.append({"id": c["id"], "reason": "placement without 2 training captures"})
                continue
            self.captures.append(c)
        self.ids = [c["id"] for c in self.captures]
        self.placement = np.array([remap[c["placement"]] for c in self.captures])
        self.split = np.array([c["split"] for c in self.captures])
        self.corners = np.array([c["corners"] for c in self.captures], dtype=float)
        self.torques = None
        if self.uses_joints:
            self.joints = np.array([c["joints"] for c in self.captures], dtype=float)
            if self.links is not None:
                self.torques = gravity_torques(self.kin_nominal, self.links, self.payload, self.joints)
        else:
            self.flange = np.array([c["flange_pose"] for c in self.captures], dtype=float)
        self.placements = len(kept)
        self.truth = None
        if (self.dir / "truth.json").exists():
            with open(self.dir / "truth.json") as f:
                self.truth = json.load(f)

    def arm_joints(self, idx, compliance=None):
        """Where the arm stands at captures idx: the encoders' q, plus c * tau(q) with
        joint compliances c (rad/Nm, real or complex; None: a rigid arm)."""
        q = self.joints[idx]
        if compliance is None:
            return q
        return q + np.asarray(compliance)[None, :] * self.torques[idx]

    def flange_poses(self, kin, idx, compliance=None):
        """t_base_ee of captures idx: FK of rows kin at arm_joints, or the recorded
        flange poses."""
        if self.uses_joints:
            return forward_kinematics(kin, self.arm_joints(idx, compliance))
        return self.flange[idx]

    def true_flange_poses(self, idx):
        """True t_base_ee: truth.json's per-capture `flange_poses` (keyed by capture id;
        this directory's check_ref.py) or `captures[].t_base_ee` (armcal's simulator of
        an imperfect arm) where recorded, else the true rows' FK (joint data) or the
        recorded poses."""
        t = self.truth
        if t.get("flange_poses"):
            return np.array([t["flange_poses"][self.ids[i]] for i in idx], dtype=float)
        if t.get("captures"):
            by_id = {c["id"]: c["t_base_ee"] for c in t["captures"]}
            return np.array([by_id[self.ids[i]] for i in idx], dtype=float)
        if self.uses_joints:
            return forward_kinematics(rows_from_json(t["mdh"]), self.joints[idx])
        return self.flange[idx]


# ----------------------------------------------------------------------------------
# The problem: parameter layout, residuals, exact Jacobian
# ----------------------------------------------------------------------------------


class Problem:
    """Full parameter vector z = [kinematics (R x 5), hand-eye (6, local), intrinsics
    (9), boards (P x 6, local), pose errors (N_train x 6, only with eiv), compliances
    (n joints, rad/Nm, only with compliance)]; the free ones form x. Residuals: training
    corners (capture-major, (u, v)) divided by sigma_px, then with eiv per capture
    (phi / sigma_r, rho / sigma_t)."""

    def __init__(self, ds, state0, eiv, sigma_px=1.0, sigma_t=None, sigma_r=None, compliance=False):
        self.ds = ds
        self.train = np.flatnonzero(ds.split == "train")
        self.eiv = eiv
        if compliance and ds.torques is None:
            raise SystemExit("--compliance needs joint data and link masses in the robot model")
        self.compliance = compliance
        n_c = ds.joints.shape[1] if compliance else 0
        self.sigma_px, self.sigma_t, self.sigma_r = sigma_px, sigma_t, sigma_r
        self.he0 = state0["hand_eye"]
        self.boards0 = state0["boards"]
        kin = state0["kin"] if state0["kin"] is not None else np.zeros((0, 5))
        n_xi = len(self.train) if eiv else 0
        self.z0 = np.concatenate(
            [kin.ravel(), np.zeros(6), state0["intrinsics"], np.zeros(6 * ds.placements), np.zeros(6 * n_xi),
             np.zeros(n_c)]
        )
        # Names, and which parameters exist (beta only on some rows).
        self.names, self.exists, self.kind = [], [], []
        rows = kin.shape[0]
        for r in range(rows):
            row = "flange" if r == rows - 1 else f"joint{r + 1}"
            for k in KIN_KINDS:
                self.names.append(f"{row}.{k}")
                self.exists.append(k != "beta" or ds.has_beta[r])
                self.kind.append("kin")
        self.names += [f"hand_eye.{n}" for n in POSE_NAMES]
        self.names += [f"intrinsics.{n}" for n in INTRINSIC_NAMES]
        self.names += [f"board{p}.{n}" for p in range(ds.placements) for n in POSE_NAMES]
        self.names += [f"image{i}.{n}" for i in self.train[:n_xi] for n in POSE_NAMES]
        self.names += [f"joint{j + 1}.compliance" for j in range(n_c)]
        self.kind += ["hand_eye"] * 6 + ["intrinsics"] * 9
        self.kind += ["board"] * (6 * ds.placements) + ["image"] * (6 * n_xi) + ["compliance"] * n_c
        self.exists += [True] * (len(self.names) - len(self.exists))
        self.exists = np.array(self.exists)
        self.kind = np.array(self.kind)
        self.sl_kin = slice(0, kin.size)
        o = kin.size
        self.sl_he, self.sl_in = slice(o, o + 6), slice(o + 6, o + 15)
        self.sl_bd = slice(o + 15, o + 15 + 6 * ds.placements)
        self.sl_xi = slice(self.sl_bd.stop, self.sl_bd.stop + 6 * n_xi)
        self.sl_c = slice(self.sl_xi.stop, len(self.z0))
        self.fixed = {}  # name -> reason
        self.set_free()

    def set_free(self):
        self.free = np.array(
            [e and n not in self.fixed for n, e in zip(self.names, self.exists)]
        )
        self.free_idx = np.flatnonzero(self.free)

    def fix(self, name, reason):
        self.fixed[name] = reason
        self.set_free()

    # --- the model ----------------------------------------------------------------

    def unpack(self, z):
        ds = self.ds
        kin = z[self.sl_kin].reshape(-1, 5)
        he = self.he0 @ pose_e(z[self.sl_he])
        boards = self.boards0 @ pose_e(z[self.sl_bd].reshape(-1, 6))
        xi = z[self.sl_xi].reshape(-1, 6)
        return kin, he, z[self.sl_in], boards, xi

    def compliance_of(self, z):
        """The compliances in z (rad/Nm per joint), None without the compliance block."""
        return z[self.sl_c] if self.compliance else None

    def full(self, x):
        z = self.z0.astype(np.result_type(x, float))
        z[self.free_idx] = x
        return z

    def residuals_z(self, z):
        ds = self.ds
        kin, he, intr, boards, xi = self.unpack(z)
        if ds.uses_joints:
            t_ee = ds.flange_poses(kin, self.train, self.compliance_of(z))
        else:
            t_ee = ds.flange[self.train].astype(z.dtype)
        if self.eiv:
            t_ee = t_ee @ pose_e(xi)
        t_cam_board = inv(t_ee @ he) @ boards[ds.placement[self.train]]
        p = np.einsum("nij,kj->nki", t_cam_board[:, :3, :3], ds.board_points)
        p = p + t_cam_board[:, None, :3, 3]
        r = (project(intr, p) - ds.corners[self.train]) / self.sigma_px
        parts = [r.ravel()]
        if self.eiv:
            scale = np.array([self.sigma_r] * 3 + [self.sigma_t] * 3)
            parts.append((xi / scale).ravel())
        return np.concatenate(parts)

    def residuals(self, x):
        return self.residuals_z(self.full(x))

    def pixel_rows(self):
        return self.ds.corners[self.train].size

    # --- exact Jacobian by the complex step -----------------------------------------

    def _groups(self):
        """(columns perturbed together, rows of each column) over the free parameters."""
        ds = self.ds
        k2 = 2 * len(ds.board_points)
        n_tr = len(self.train)
        m = self.pixel_rows() + (6 * n_tr if self.eiv else 0)
        pix_rows = [np.arange(i * k2, (i + 1) * k2) for i in range(n_tr)]
        groups = {}
        for col, zi in enumerate(self.free_idx):
            kind = self.kind[zi]
            if kind == "board":
                p, comp = divmod(zi - self.sl_bd.start, 6)
                caps = np.flatnonzero(ds.placement[self.train] == p)
                rows = np.concatenate([pix_rows[i] for i in caps])
                groups.setdefault(("board", comp), []).append((col, rows))
            elif kind == "image":
                i, comp = divmod(zi - self.sl_xi.start, 6)
                rows = np.concatenate([pix_rows[i], [self.pixel_rows() + 6 * i + comp]])
                groups.setdefault(("image", comp), []).append((col, rows))
            else:
                groups[("global", col)] = [(col, np.arange(m))]
        return list(groups.values()), m

    def jacobian(self, x):
        if not hasattr(self, "_group_cache") or self._group_cache[0] is not self.free_idx:
            self._group_cache = (self.free_idx, *self._groups())
        _, groups, m = self._group_cache
        jac = np.zeros((m, len(x)))
        for members in groups:
            xc = x.astype(complex)
            for col, _ in members:
                xc[col] += 1j * COMPLEX_STEP
            im = self.residuals(xc).imag / COMPLEX_STEP
            for col, rows in members:
                jac[rows, col] = im[rows]
        return jac

    # --- identifiability ------------------------------------------------------------

    def fix_unidentifiable(self, x):
        """Fixes the kinematic parameters and compliances whose Jacobian column
        (exact-pose part, unit norm) lies in the span of the hand-eye, intrinsics and
        board columns and the kinematic and compliance columns kept before it (canonical
        order: rows in order, per row alpha, a, beta, theta, d; then the compliances by
        joint, so that where a compliance and a kinematic offset explain the same motion
        the compliance is fixed): greedy Gram-Schmidt with re-orthogonalisation, a
        rank-revealing QR with that column order. A zero column (a joint gravity never
        loads, such as an upright arm's first) is fixed as well. Returns the unexplained
        fractions."""
        jac = self.jacobian(x)[: self.pixel_rows()]
        cols = list(range(len(self.free_idx)))
        kind = [self.kind[self.free_idx[c]] for c in cols]
        tested = ("kin", "compliance")
        order = [c for c in cols if kind[c] not in tested + ("image",)]
        order += [c for c in cols if kind[c] == "kin"] + [c for c in cols if kind[c] == "compliance"]
        basis, report = [], {}
        for c in order:
            norm = np.linalg.norm(jac[:, c])
            w = jac[:, c] / norm if norm > 0 else np.zeros_like(jac[:, c])
            for _ in range(2):
                for b in basis:
                    w -= (b @ w) * b
            frac = float(np.linalg.norm(w))
            name = self.names[self.free_idx[c]]
            if kind[c] in tested:
                report[name] = frac
            if frac > IDENTIFIABILITY_TOLERANCE:
                basis.append(w / frac)
            elif norm == 0 and kind[c] in tested:
                self.fixed[name] = "unidentifiable (zero column: moves no corner)"
            elif kind[c] in tested:
                self.fixed[name] = "unidentifiable (column in the span of the others)"
            else:
                raise SystemExit(f"{name} is not identifiable from these captures")
        self.set_free()
        return report


# ----------------------------------------------------------------------------------
# Initialisation and the two-step baseline (OpenCV + Park's closed form)
# ----------------------------------------------------------------------------------


def calibrate_camera(ds, idx):
    import cv2

    obj = [ds.board_points.astype(np.float32) for _ in idx]
    img = [ds.corners[i].astype(np.float32) for i in idx]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 500, 1e-15)
    rms, k, dist, _, _ = cv2.calibrateCamera(obj, img, ds.image_size, None, None, criteria=crit)
    d = np.asarray(dist, dtype=float).ravel()[:5]
    return np.array([k[0, 0], k[1, 1], k[0, 2], k[1, 2], d[0], d[1], d[2], d[3], d[4]]), rms


def solve_pnp(ds, intr, idx):
    """t_cam_board of captures idx under intrinsics intr (OpenCV iterative PnP)."""
    import cv2

    k, dist = camera_matrix(intr)
    out = []
    for i in idx:
        ok, rv, tv = cv2.solvePnP(ds.board_points, ds.corners[i], k, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            raise SystemExit(f"solvePnP failed on capture {ds.ids[i]}")
        t = np.eye(4)
        t[:3, :3] = cv2.Rodrigues(rv)[0]
        t[:3, 3] = tv.ravel()
        out.append(t)
    return np.array(out)


def park_hand_eye(t_base_ee, t_cam_board, groups):
    """Park & Martin's closed form of AX = XB over every pair (i < j) of captures that
    see the same board placement (the same pairs OpenCV's calibrateHandEye PARK forms
    over one static target): A = t_ee_j⁻¹ t_ee_i, B = t_cam_j_board t_cam_i_board⁻¹.
    Returns X = t_ee_cam."""
    pairs = []
    for g in groups:
        pairs += [(g[a], g[b]) for a in range(len(g)) for b in range(a + 1, len(g))]
    ms = np.zeros((3, 3))
    a_all, b_all = [], []
    for i, j in pairs:
        a = inv(t_base_ee[j]) @ t_base_ee[i]
        b = t_cam_board[j] @ inv(t_cam_board[i])
        ms += np.outer(rotvec(b[:3, :3]), rotvec(a[:3, :3]))
        a_all.append(a)
        b_all.append(b)
    w, v = np.linalg.eigh(ms.T @ ms)
    r = v @ np.diag(w ** -0.5) @ v.T @ ms.T
    c = np.concatenate([a[:3, :3] - np.eye(3) for a in a_all])
    d = np.concatenate([r @ b[:3, 3] - a[:3, 3] for a, b in zip(a_all, b_all)])
    t = np.linalg.lstsq(c, d, rcond=None)[0]
    x = np.eye(4)
    x[:3, :3], x[:3, 3] = r, t
    return x


def two_step(ds, kin):
    """OpenCV calibrateCamera on the training corners, solvePnP under those
    intrinsics, Park's hand-eye with the flange poses of kinematics kin; board poses as
    the mean of t_base_ee · t_ee_cam · t_cam_board per placement."""
    train = np.flatnonzero(ds.split == "train")
    intr, cv_rms = calibrate_camera(ds, train)
    t_cb = solve_pnp(ds, intr, train)
    t_ee = ds.flange_poses(kin, train)
    groups = [list(np.flatnonzero(ds.placement[train] == p)) for p in range(ds.placements)]
    he = park_hand_eye(t_ee, t_cb, groups)
    boards = np.array([mean_pose([t_ee[k] @ he @ t_cb[k] for k in g]) for g in groups])
    return {"kin": kin, "hand_eye": he, "intrinsics": intr, "boards": boards}, cv_rms


# ----------------------------------------------------------------------------------
# Solving
# ----------------------------------------------------------------------------------


def gauss_newton_polish(prob, x, steps=10):
    """Plain Gauss-Newton steps after least_squares, each kept only if it lowers the
    cost: at a regular, small-residual optimum they converge quadratically to the
    precision of the arithmetic."""
    r = prob.residuals(x)
    cost, taken = r @ r, 0
    for _ in range(steps):
        j = prob.jacobian(x)
        dx = np.linalg.lstsq(j, -r, rcond=None)[0]
        r_new = prob.residuals(x + dx)
        if not r_new @ r_new < cost:
            break
        x, r, cost, taken = x + dx, r_new, r_new @ r_new, taken + 1
    return x, taken


def solve(prob):
    x0 = prob.z0[prob.free_idx].copy()
    res = least_squares(
        prob.residuals, x0, jac=prob.jacobian, method="lm", x_scale="jac",
        xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=10000,
    )
    x, polish = gauss_newton_polish(prob, res.x)
    r, j = prob.residuals(x), prob.jacobian(x)
    info = {
        "least_squares": {"status": int(res.status), "message": res.message, "nfev": int(res.nfev),
                          "njev": int(res.njev) if res.njev is not None else None},
        "gauss_newton_polish_steps": polish,
        # |J^T r|_inf relative to |J|·|r| columnwise: 0 at an exact stationary point.
        "relative_gradient_inf": float(np.max(np.abs(j.T @ r) / (np.linalg.norm(j, axis=0) * np.linalg.norm(r) + 1e-300))),
    }
    return x, info


def state_of(prob, z):
    kin, he, intr, boards, xi = prob.unpack(z)
    c = prob.compliance_of(z)
    return {"kin": kin if kin.size else None, "hand_eye": he, "intrinsics": intr, "boards": boards,
            "compliance": None if c is None else np.asarray(c, dtype=float)}, xi


def standard_deviations(prob, x, variance):
    """Standard deviations of the free parameters x from the Gauss-Newton covariance
    variance · (JᵀJ)⁻¹ (columns scaled to unit norm before the inversion: the free
    parameters span pixels to rad/Nm)."""
    j = prob.jacobian(x)
    norms = np.linalg.norm(j, axis=0)
    js = j / norms
    cov = np.linalg.inv(js.T @ js)
    return np.sqrt(variance * np.diag(cov)) / norms


# ----------------------------------------------------------------------------------
# Errors against truth.json
# ----------------------------------------------------------------------------------


def truth_errors(ds, state):
    """True point-in-camera error over ordered pairs of test captures, intrinsics errors
    and the hand-eye error after aligning the base gauge."""
    t = ds.truth
    he_true = np.array(t["hand_eye"], dtype=float)
    out = {}
    test = np.flatnonzero(ds.split == "test")
    cam_true = ds.true_flange_poses(test) @ he_true
    cam_cal = ds.flange_poses(state["kin"], test, state["compliance"]) @ state["hand_eye"]
    p = np.array([0.0, 0.0, 0.5, 1.0])
    same, cross = [], []
    for a in range(len(test)):
        for b in range(len(test)):
            if a == b:
                continue
            pt = inv(cam_true[b]) @ cam_true[a] @ p
            pc = inv(cam_cal[b]) @ cam_cal[a] @ p
            e = 1000 * float(np.linalg.norm(pt[:3] - pc[:3]))
            (same if ds.placement[test[a]] == ds.placement[test[b]] else cross).append(e)

    def summary(v):
        return {"pairs": len(v), "mean_mm": float(np.mean(v)) if v else None, "max_mm": float(np.max(v)) if v else None}

    out["point_in_camera"] = {
        "point": "0.5 m on the optical axis of camera i, expressed in camera j (test captures)",
        "all": summary(same + cross), "same_placement": summary(same), "cross_placement": summary(cross),
    }
    ti = t["intrinsics"]
    out["intrinsics_error"] = {n: float(state["intrinsics"][k] - ti[n]) for k, n in enumerate(INTRINSIC_NAMES)}
    # Base gauge: A = chordal mean of t_true_i t_cal_i⁻¹ over all captures; the hand-eye
    # in the true flange frame is then the mean of t_ee_true_i⁻¹ A t_cam_cal_i.
    idx = np.arange(len(ds.ids))
    ee_true = ds.true_flange_poses(idx)
    cam_cal = ds.flange_poses(state["kin"], idx, state["compliance"]) @ state["hand_eye"]
    align = mean_pose([ct @ inv(cc) for ct, cc in zip(ee_true @ he_true, cam_cal)])
    he_eff = mean_pose([inv(et) @ align @ cc for et, cc in zip(ee_true, cam_cal)])
    d = inv(he_true) @ he_eff
    out["hand_eye_error"] = {
        "how": "camera poses of all captures aligned to the truth by one base transform (chordal mean), "
               "then the calibrated camera expressed in the true flange frame (mean over captures)",
        "translation_mm": 1000 * float(np.linalg.norm(d[:3, 3])),
        "rotation_deg": math.degrees(rotation_angle(d[:3, :3])),
    }
    return out


# ----------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------


def run(dataset, method, sigma_px=None, robot_sigma=None, fixed_from=None, compliance=False):
    ds = Dataset(dataset)
    eiv = method.endswith("-eiv")
    if compliance and method not in ("ba", "ba-eiv"):
        raise SystemExit("--compliance is for ba and ba-eiv")
    if method.startswith("ba") and not ds.uses_joints:
        raise SystemExit(f"{method} needs joint angles; this dataset has flange poses")
    if eiv and (sigma_px is None or robot_sigma is None):
        raise SystemExit(f"{method} needs --sigma-px and --robot-sigma")
    kin0 = ds.kin_nominal
    state0, cv_rms = two_step(ds, kin0)
    result = {"format": "armcal-reference/1", "method": method, "dataset": {
        "robot": ds.robot, "captures": len(ds.ids), "train": int(np.sum(ds.split == "train")),
        "test": int(np.sum(ds.split == "test")), "placements": ds.placements,
        "corners_per_capture": len(ds.board_points), "skipped": ds.skipped,
    }}
    if eiv:
        result["options"] = {"sigma_px": sigma_px, "sigma_t_mm": robot_sigma[0], "sigma_r_deg": robot_sigma[1]}
        prob = Problem(ds, state0, True, sigma_px, robot_sigma[0] / 1000, math.radians(robot_sigma[1]),
                       compliance=compliance)
    else:
        prob = Problem(ds, state0, False, compliance=compliance)
    if compliance:
        result["options"] = {**result.get("options", {}), "compliance": True}
    if method.startswith("hand-eye") or method == "two-step":
        for k, n in enumerate(prob.names):
            if prob.kind[k] == "kin" and prob.exists[k]:
                prob.fixed[n] = "not estimated by this method"
        if method == "two-step":
            for k, n in enumerate(prob.names):
                if prob.exists[k]:
                    prob.fixed.setdefault(n, "two-step: no joint refinement")
        prob.set_free()
    elif fixed_from:
        with open(fixed_from) as f:
            cal = json.load(f)
        unknown = []
        for item in cal["fixed"]:
            if item["name"] in prob.names:
                prob.fixed[item["name"]] = f"fixed as in {Path(fixed_from).name}: {item['reason']}"
            else:
                unknown.append(item["name"])
        prob.set_free()
        result["fixed_from_ignored"] = unknown
    else:
        result["identifiability"] = {"tolerance": IDENTIFIABILITY_TOLERANCE, "unexplained_fraction":
                                     prob.fix_unidentifiable(prob.z0[prob.free_idx])}
    if method == "two-step":
        x = prob.z0[prob.free_idx]
        result["opencv_calibrate_camera_rms_px"] = cv_rms
        info = None
    else:
        x, info = solve(prob)
    z = prob.full(x)
    r = prob.residuals_z(z)
    npx = prob.pixel_rows()
    pixel_part = float(r[:npx] @ r[:npx])
    sum_sq_px = pixel_part * prob.sigma_px ** 2
    result["cost"] = {
        "objective": float(r @ r), "pixel_part": pixel_part, "prior_part": float(r[npx:] @ r[npx:]),
        "sum_sq_px": sum_sq_px, "corners": npx // 2, "rms_px": math.sqrt(sum_sq_px / npx),
    }
    if info:
        result["optimizer"] = info
    result["parameters"] = {
        "free": [prob.names[k] for k in prob.free_idx],
        "fixed": [{"name": n, "reason": prob.fixed[n]} for n in prob.names if n in prob.fixed],
    }
    state, xi = state_of(prob, z)
    result["state"] = {
        "mdh": rows_to_json(state["kin"]) if state["kin"] is not None else None,
        "hand_eye": state["hand_eye"].tolist(), "intrinsics": intrinsics_to_json(state["intrinsics"]),
        "boards": state["boards"].tolist(),
    }
    if eiv:
        result["pose_errors"] = [
            {"id": ds.ids[i], "index": int(i), "rho_mm": (1000 * xi[k, 3:]).tolist(),
             "phi_deg": np.degrees(xi[k, :3]).tolist()}
            for k, i in enumerate(prob.train)
        ]
    if compliance:
        # Exact poses: σ_px unknown, estimated from the residuals (objective / dof);
        # eiv: the objective is already in units of the given σ's.
        dof = r.size - len(prob.free_idx)
        variance = 1.0 if eiv else float(r @ r) / dof
        std = standard_deviations(prob, x, variance)
        col = {k: c for c, k in enumerate(prob.free_idx)}
        joints = []
        for j, k in enumerate(range(prob.sl_c.start, prob.sl_c.stop)):
            joints.append({
                "name": prob.names[k], "rad_per_nm": float(state["compliance"][j]),
                "std_rad_per_nm": float(std[col[k]]) if k in col else None,
                "fixed": prob.fixed.get(prob.names[k]),
            })
        result["compliance"] = {
            "payload": {"mass_kg": ds.payload[0], "com_m": ds.payload[1].tolist()},
            "std_from": "Gauss-Newton covariance, " + ("the given σ's" if eiv else
                                                       f"σ_px² estimated as objective / dof (dof {dof})"),
            "joints": joints,
        }
        result["state"]["compliance"] = state["compliance"].tolist()
    if ds.truth is not None:
        result["truth"] = truth_errors(ds, state)
    return result


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", help="dataset directory (dataset.json with corners)")
    ap.add_argument("--method", required=True, choices=METHODS)
    ap.add_argument("--sigma-px", type=float, help="corner noise σ, px (eiv methods)")
    ap.add_argument("--robot-sigma", help="pose error prior σ_t,σ_r as MM,DEG (eiv methods)")
    ap.add_argument("--fixed-from", help="fix the parameters an armcal calibration.json fixed")
    ap.add_argument("--compliance", action="store_true",
                    help="ba, ba-eiv: also estimate each joint's compliance under gravity (rad/Nm)")
    ap.add_argument("--out", required=True, help="result JSON")
    a = ap.parse_args(argv)
    rs = None
    if a.robot_sigma:
        rs = [float(v) for v in a.robot_sigma.split(",")]
        if len(rs) != 2 or min(rs) <= 0:
            ap.error("--robot-sigma is MM,DEG with both positive")
    result = run(a.dataset, a.method, a.sigma_px, rs, a.fixed_from, a.compliance)
    with open(a.out, "w") as f:
        json.dump(result, f, indent=1)
        f.write("\n")
    c = result["cost"]
    print(f"{a.method}: objective {c['objective']:.12g}, rms {c['rms_px']:.6f} px", file=sys.stderr)


if __name__ == "__main__":
    main()
