// Types of the vendored libraries (web/vendor/), for the type check of web/js only
// (tsconfig.json; not served): the parts the dashboard uses, written from the
// libraries' documentation, so a call the libraries do not offer fails the check.

// ---- uPlot 1.6 (uPlot.iife.min.js defines the global `uPlot`)

declare namespace uPlot {
  type AlignedData = (number | null)[][];
  type PathBuilder = (u: uPlot, seriesIdx: number, idx0: number, idx1: number) => unknown;
  interface Scale { time?: boolean; range?: [number, number]; }
  interface Axis {
    label?: string;
    size?: number;
    incrs?: number[];
    values?: (u: uPlot, splits: number[]) => (string | number)[];
  }
  interface Series {
    label?: string;
    fill?: string;
    stroke?: string;
    paths?: PathBuilder;
    points?: { show?: boolean };
    value?: (u: uPlot, v: number | null) => string | number;
  }
  interface Options {
    width: number;
    height: number;
    legend?: { show?: boolean };
    cursor?: { drag?: { x?: boolean; y?: boolean } };
    scales?: Record<string, Scale>;
    axes?: Axis[];
    series: Series[];
  }
}

declare class uPlot {
  constructor(opts: uPlot.Options, data: uPlot.AlignedData, target: HTMLElement);
  destroy(): void;
  static paths: { bars(opts?: { size?: [number, number] }): uPlot.PathBuilder };
}

// ---- Swagger UI 5 (swagger-ui-bundle.js defines the global `SwaggerUIBundle`)

declare function SwaggerUIBundle(options: {
  url: string;
  dom_id: string;
  showExtensions?: boolean;
  validatorUrl?: string | null;
}): unknown;

interface Window {
  /** The Swagger UI instance of /api-docs (for debugging in the console). */
  ui?: unknown;
}

// ---- three.js 0.185 (the import map's `three` and its OrbitControls)

declare module "three" {
  export const NearestFilter: number;
  export const SRGBColorSpace: string;
  export const DoubleSide: number;

  export class Vector3 {
    constructor(x?: number, y?: number, z?: number);
    x: number;
    y: number;
    z: number;
    set(x: number, y: number, z: number): this;
    copy(v: Vector3): this;
    add(v: Vector3): this;
    multiplyScalar(s: number): this;
    length(): number;
    setFromMatrixPosition(m: Matrix4): this;
  }
  export class Euler {
    x: number;
    y: number;
    z: number;
  }
  export class Matrix4 {
    set(...elements: number[]): this;
  }
  export class Object3D {
    position: Vector3;
    rotation: Euler;
    up: Vector3;
    matrix: Matrix4;
    add(...objects: Object3D[]): this;
    applyMatrix4(m: Matrix4): void;
    lookAt(v: Vector3): void;
  }
  export class Scene extends Object3D {}
  export class Group extends Object3D {}
  export class AmbientLight extends Object3D {
    constructor(color?: number, intensity?: number);
  }
  export class GridHelper extends Object3D {
    constructor(size?: number, divisions?: number, color1?: number, color2?: number);
  }
  export class AxesHelper extends Object3D {
    constructor(size?: number);
  }
  export class PerspectiveCamera extends Object3D {
    constructor(fov?: number, aspect?: number, near?: number, far?: number);
  }

  export class BufferGeometry {
    setFromPoints(points: Vector3[]): this;
    dispose(): void;
  }
  export class CylinderGeometry extends BufferGeometry {
    constructor(radiusTop?: number, radiusBottom?: number, height?: number, radialSegments?: number);
  }
  export class PlaneGeometry extends BufferGeometry {
    constructor(width?: number, height?: number);
  }
  export class EdgesGeometry extends BufferGeometry {
    constructor(geometry: BufferGeometry);
  }

  export class Texture {
    magFilter: number;
    colorSpace: string;
    dispose(): void;
  }
  export class CanvasTexture extends Texture {
    constructor(canvas: HTMLCanvasElement);
  }

  export class Material {
    dispose(): void;
  }
  export class MeshBasicMaterial extends Material {
    constructor(parameters?: { color?: number; map?: Texture; side?: number });
  }
  export class LineBasicMaterial extends Material {
    constructor(parameters?: { color?: number | string });
  }
  export class LineDashedMaterial extends Material {
    constructor(parameters?: { color?: number | string; dashSize?: number; gapSize?: number });
  }

  export class Mesh extends Object3D {
    constructor(geometry: BufferGeometry, material: Material);
  }
  export class LineSegments extends Object3D {
    constructor(geometry: BufferGeometry, material: Material);
    computeLineDistances(): this;
  }

  export class Box3 {
    setFromPoints(points: Vector3[]): this;
    getCenter(target: Vector3): Vector3;
    getSize(target: Vector3): Vector3;
  }

  export class WebGLRenderer {
    constructor(parameters?: { antialias?: boolean; preserveDrawingBuffer?: boolean });
    domElement: HTMLCanvasElement;
    setPixelRatio(ratio: number): void;
    setSize(width: number, height: number): void;
    setClearColor(color: number): void;
    render(scene: Object3D, camera: PerspectiveCamera): void;
    dispose(): void;
  }
}

declare module "three/addons/controls/OrbitControls.js" {
  import type { PerspectiveCamera, Vector3 } from "three";
  export class OrbitControls {
    constructor(camera: PerspectiveCamera, domElement: HTMLElement);
    target: Vector3;
    update(): boolean;
    addEventListener(type: "change", listener: () => void): void;
    dispose(): void;
  }
}
