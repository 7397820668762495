// The vehicle shown in the attitude panel: a built-in mesh, or a user's .stl file.
// Meshes are in the body frame FRD (x forward, y right, z down), centred, radius ~1.
"use strict";

const Vehicle = (() => {
  // A small dart: two wing facets top and bottom and a vertical fin on top.
  const BUILTIN = {
    v: [[1.0, 0, 0], [-0.5, -0.8, 0], [-0.5, 0.8, 0], [-0.3, 0, 0],
        [-0.2, 0, -0.12], [-0.2, 0, 0.08], [-0.6, 0, -0.45]],
    f: [[0, 1, 4], [0, 4, 2], [1, 3, 4], [4, 3, 2],      // top (red)
        [0, 5, 1], [0, 2, 5], [1, 5, 3], [5, 2, 3],      // bottom (grey)
        [4, 6, 3]],                                       // fin (yellow)
    color: ["#d32f2f", "#d32f2f", "#d32f2f", "#d32f2f",
            "#9e9e9e", "#9e9e9e", "#9e9e9e", "#9e9e9e", "#fbc02d"],
  };

  // Body to NED: C_nb of q = [w, x, y, z] (Hamilton), as shared/frames.py quat_to_dcm.
  function dcm(q) {
    const [w, x, y, z] = q;
    return [
      [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ];
  }

  // Plotly mesh3d trace of `mesh` rotated by q; plot axes are east, north, up.
  function trace(mesh, q) {
    const C = dcm(q);
    const e = [], n = [], u = [];
    for (const p of mesh.v) {
      const r = C.map((row) => row[0] * p[0] + row[1] * p[1] + row[2] * p[2]);
      n.push(r[0]); e.push(r[1]); u.push(-r[2]);
    }
    return {
      type: "mesh3d", x: e, y: n, z: u,
      i: mesh.f.map((t) => t[0]), j: mesh.f.map((t) => t[1]), k: mesh.f.map((t) => t[2]),
      facecolor: mesh.color, flatshading: true, hoverinfo: "skip",
      lighting: { ambient: 0.6, diffuse: 0.6 },
    };
  }

  // Triangles of an STL file (binary or ASCII) as a centred mesh of radius 1 in FRD.
  // CAD files are usually x forward, y left, z up: y and z are flipped into FRD.
  function parseStl(buffer) {
    const bytes = new Uint8Array(buffer);
    const view = new DataView(buffer);
    const tris = [];
    const binarySize = bytes.length >= 84 ? 84 + 50 * view.getUint32(80, true) : -1;
    if (binarySize === bytes.length) {
      const count = view.getUint32(80, true);
      for (let t = 0; t < count; t++) {
        const o = 84 + 50 * t + 12;
        const tri = [];
        for (let k = 0; k < 3; k++) {
          tri.push([0, 1, 2].map((a) => view.getFloat32(o + 12 * k + 4 * a, true)));
        }
        tris.push(tri);
      }
    } else {
      const text = new TextDecoder().decode(bytes);
      const re = /vertex\s+(\S+)\s+(\S+)\s+(\S+)/g;
      let m, tri = [];
      while ((m = re.exec(text)) !== null) {
        tri.push([+m[1], +m[2], +m[3]]);
        if (tri.length === 3) { tris.push(tri); tri = []; }
      }
    }
    if (tris.length === 0) throw new Error("no triangles in this file");
    const v = [], f = [];
    for (const tri of tris) {
      f.push([v.length, v.length + 1, v.length + 2]);
      for (const p of tri) v.push([p[0], -p[1], -p[2]]);
    }
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (const p of v) for (let a = 0; a < 3; a++) {
      lo[a] = Math.min(lo[a], p[a]); hi[a] = Math.max(hi[a], p[a]);
    }
    const c = lo.map((l, a) => (l + hi[a]) / 2);
    let r = 0;
    for (const p of v) r = Math.max(r, Math.hypot(p[0] - c[0], p[1] - c[1], p[2] - c[2]));
    r = r || 1;
    const vs = v.map((p) => p.map((x, a) => (x - c[a]) / r));
    if (vs.some((p) => p.some((x) => !Number.isFinite(x)))) throw new Error("non-finite vertex");
    return { v: vs, f: f, color: f.map(() => "#607d8b") };
  }

  return { BUILTIN, trace, parseStl };
})();
