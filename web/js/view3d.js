// @ts-check
// The results page's 3D view (the paper's Fig. 5): the board placements and every
// picture's camera pose in the robot base frame, drawn with the vendored three.js
// (web/vendor/three, mapped as `three` by index.html's import map and loaded on first
// use), turned with OrbitControls.

/** @typedef {import("./types.js").Calibration} Calibration */
/** @typedef {import("./types.js").BoardSpec} BoardSpec */
/** @typedef {import("./types.js").Matrix4} Matrix4 */
/** @typedef {typeof import("three")} Three */

const PLACEMENT_COLOURS = ["#1f5fd1", "#d9480f", "#2b8a3e", "#9c36b5", "#c2255c", "#0b7285", "#5c940d", "#e67700"];
/** The board of the simulated cell, for a calibration whose session is not known here. */
const DEFAULT_BOARD = { cols: 7, rows: 5, square_mm: 30 };

/** @type {Promise<[Three, typeof import("three/addons/controls/OrbitControls.js")]> | null} */
let loading = null;

function loadThree() {
  if (!loading) loading = Promise.all([import("three"), import("three/addons/controls/OrbitControls.js")]);
  return loading;
}

/** @param {Three} THREE @param {Matrix4} rows */
function matrix4(THREE, rows) {
  const m = new THREE.Matrix4();
  m.set(...rows[0], ...rows[1], ...rows[2], ...rows[3]);
  return m;
}

/** A chessboard texture: cols x rows inner corners, so (cols + 1) x (rows + 1) squares. @param {Three} THREE @param {number} cols @param {number} rows */
function checkerTexture(THREE, cols, rows) {
  const px = 16;
  const cv = document.createElement("canvas");
  cv.width = (cols + 1) * px;
  cv.height = (rows + 1) * px;
  const g = cv.getContext("2d");
  if (g) {
    for (let j = 0; j <= rows; j++) for (let i = 0; i <= cols; i++) {
      g.fillStyle = (i + j) % 2 ? "#ffffff" : "#222222";
      g.fillRect(i * px, j * px, px, px);
    }
  }
  const t = new THREE.CanvasTexture(cv);
  t.magFilter = THREE.NearestFilter;
  t.colorSpace = THREE.SRGBColorSpace;
  return t;
}

/**
 * Draws the scene into `box` (replacing what it held) and describes it in `msg`.
 * @param {HTMLElement} box
 * @param {HTMLElement} msg
 * @param {Calibration} cal
 * @param {BoardSpec | null} board The session's board, when known.
 * @returns {Promise<() => void>} Frees the renderer.
 */
export async function render3d(box, msg, cal, board) {
  const rows = (cal.report && cal.report.per_image) || [];
  let THREE, OrbitControls;
  try {
    const [t, oc] = await loadThree();
    THREE = t;
    OrbitControls = oc.OrbitControls;
  } catch (e) {
    msg.textContent = "The 3D view could not be loaded: " + (e instanceof Error ? e.message : String(e));
    return () => {};
  }
  box.replaceChildren();
  let renderer;
  try {
    renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  } catch {
    msg.textContent = "The 3D view needs WebGL, which this browser does not offer.";
    return () => {};
  }
  const width = Math.max(300, box.clientWidth || 600);
  const height = Math.round(Math.min(520, Math.max(320, width * 0.6)));
  renderer.setPixelRatio(Math.min(2, window.devicePixelRatio || 1));
  renderer.setSize(width, height);
  renderer.setClearColor(0xf3f5f8);
  box.append(renderer.domElement);
  renderer.domElement.setAttribute("aria-hidden", "true");

  const scene = new THREE.Scene();
  scene.add(new THREE.AmbientLight(0xffffff, 2.5));
  const grid = new THREE.GridHelper(2, 20, 0x9aa3ad, 0xd5dae0);
  grid.rotation.x = Math.PI / 2; // the base frame's z is up
  scene.add(grid);
  scene.add(new THREE.AxesHelper(0.25));
  const base = new THREE.Mesh(new THREE.CylinderGeometry(0.08, 0.1, 0.06, 24), new THREE.MeshBasicMaterial({ color: 0x6c757d }));
  base.rotation.x = Math.PI / 2;
  base.position.z = 0.03;
  scene.add(base);

  const points = [new THREE.Vector3()];
  const b = board || DEFAULT_BOARD;
  const sq = b.square_mm / 1000;
  const tex = checkerTexture(THREE, b.cols, b.rows);
  cal.boards.forEach((pose, i) => {
    const colour = PLACEMENT_COLOURS[i % PLACEMENT_COLOURS.length];
    const g = new THREE.Group();
    const w = (b.cols + 1) * sq, h = (b.rows + 1) * sq;
    const plane = new THREE.Mesh(new THREE.PlaneGeometry(w, h), new THREE.MeshBasicMaterial({ map: tex, side: THREE.DoubleSide }));
    // Inner corners run from (0, 0) to ((cols-1) sq, (rows-1) sq) in the board frame.
    plane.position.set((b.cols - 1) * sq / 2, (b.rows - 1) * sq / 2, 0);
    g.add(plane);
    const edge = new THREE.LineSegments(new THREE.EdgesGeometry(new THREE.PlaneGeometry(w * 1.06, h * 1.1)), new THREE.LineBasicMaterial({ color: colour }));
    edge.position.copy(plane.position);
    g.add(edge);
    g.applyMatrix4(matrix4(THREE, pose));
    scene.add(g);
    points.push(new THREE.Vector3().setFromMatrixPosition(matrix4(THREE, pose)));
  });

  // Camera poses: small frustums looking along the camera's +z.
  const f = 0.045;
  const corners = [[-1, -0.6], [1, -0.6], [1, 0.6], [-1, 0.6]].map(([x, y]) => new THREE.Vector3(x * f * 0.8, y * f * 0.8, f * 1.4));
  /** @type {import("three").Vector3[]} */
  const frustum = [];
  for (let i = 0; i < 4; i++) frustum.push(new THREE.Vector3(), corners[i], corners[i], corners[(i + 1) % 4]);
  const frustumGeom = new THREE.BufferGeometry().setFromPoints(frustum);
  for (const r of rows) {
    if (!r.t_base_cam) continue;
    const colour = PLACEMENT_COLOURS[r.placement % PLACEMENT_COLOURS.length];
    const mat = r.split === "test"
      ? new THREE.LineDashedMaterial({ color: colour, dashSize: 0.008, gapSize: 0.006 })
      : new THREE.LineBasicMaterial({ color: colour });
    const l = new THREE.LineSegments(frustumGeom, mat);
    if (r.split === "test") l.computeLineDistances();
    l.applyMatrix4(matrix4(THREE, r.t_base_cam));
    scene.add(l);
    points.push(new THREE.Vector3().setFromMatrixPosition(l.matrix));
  }

  const bounds = new THREE.Box3().setFromPoints(points);
  const centre = bounds.getCenter(new THREE.Vector3());
  const radius = Math.max(0.3, bounds.getSize(new THREE.Vector3()).length() / 2);
  const camera = new THREE.PerspectiveCamera(45, width / height, 0.01, 50);
  camera.up.set(0, 0, 1);
  camera.position.copy(centre).add(new THREE.Vector3(1.6, -1.9, 1.3).multiplyScalar(radius));
  camera.lookAt(centre);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.copy(centre);
  controls.update();
  const draw = () => renderer.render(scene, camera);
  controls.addEventListener("change", draw);
  draw();
  box.dataset.drawn = "1";
  msg.textContent = cal.boards.length + " board positions (coloured outlines), " + rows.length +
    " camera poses (solid: calibration pictures, dashed: check pictures), robot base at the axes (x red, y green, z blue).";
  return () => { controls.dispose(); renderer.dispose(); tex.dispose(); frustumGeom.dispose(); };
}
