//! Mesh and centreline files: OBJ and STL (ASCII and binary) import, OBJ export, centreline
//! CSV, plus the checks and repairs applied to imported lumen meshes and the extraction of a
//! centreline from a tube mesh.
//!
//! Repairs are stated ([`MeshReport`], returned as sentences and logged by the caller), never
//! silent, and a correct mesh comes out unchanged ([`repair_lumen`]): polygons are
//! fan-triangulated, vertices welded within [`WELD_TOL_M`], zero-area and duplicate triangles
//! dropped, holes shorter than [`MAX_HOLE_PERIMETER_M`] filled, the outer sheet of a double
//! wall dropped, and each connected component oriented as a whole (a consistent winding by a
//! flood fill over shared edges, the side decided by the centreline). The entry may be a ring,
//! a slit or closed. What cannot be repaired (an open seam, non-manifold edges, a closed shell
//! of inner and outer wall, an empty mesh) is one error that names the repair to ask for.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::Path;

use crate::geometry::{Centreline, PhantomError, TriMesh};

fn io_err(path: &Path, source: std::io::Error) -> PhantomError {
    PhantomError::Io {
        path: path.into(),
        source,
    }
}
fn parse_err(path: &Path, line: usize, message: impl Into<String>) -> PhantomError {
    PhantomError::Parse {
        path: path.into(),
        line,
        message: message.into(),
    }
}
fn invalid(path: &Path, message: impl Into<String>) -> PhantomError {
    PhantomError::InvalidMesh {
        path: path.into(),
        message: message.into(),
    }
}

/// Reads an OBJ or STL mesh (by extension; STL is told ASCII or binary by its content).
/// Polygons with more than 3 vertices are fan-triangulated (a stated repair, reported by
/// [`check_and_repair`] through the face count); faces with fewer than 3 are an error.
pub fn read_mesh(path: &Path) -> Result<TriMesh, PhantomError> {
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    parse_mesh(&bytes, path)
}

/// Parses the bytes of an OBJ or STL mesh; `path` names the file in messages and its
/// extension chooses the format (the file is not read). The fuzz targets call this.
pub fn parse_mesh(bytes: &[u8], path: &Path) -> Result<TriMesh, PhantomError> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "obj" => read_obj(path, bytes),
        "stl" => read_stl(path, bytes),
        other => Err(parse_err(
            path,
            0,
            format!("unknown mesh format `.{other}` (expected .obj or .stl)"),
        )),
    }
}

fn parse_f64(path: &Path, line: usize, tok: Option<&str>, what: &str) -> Result<f64, PhantomError> {
    let t = tok.ok_or_else(|| parse_err(path, line, format!("missing {what}")))?;
    let v: f64 = t
        .parse()
        .map_err(|_| parse_err(path, line, format!("bad {what} `{t}`")))?;
    if !v.is_finite() {
        return Err(parse_err(path, line, format!("non-finite {what}")));
    }
    Ok(v)
}

fn read_obj(path: &Path, bytes: &[u8]) -> Result<TriMesh, PhantomError> {
    let text =
        std::str::from_utf8(bytes).map_err(|_| parse_err(path, 0, "OBJ file is not UTF-8 text"))?;
    let mut mesh = TriMesh::default();
    let mut polygons = 0usize;
    for (ln, raw) in text.lines().enumerate() {
        let line = ln + 1;
        let l = raw.split('#').next().unwrap_or("").trim();
        let mut it = l.split_whitespace();
        match it.next() {
            Some("v") => {
                let x = parse_f64(path, line, it.next(), "x")?;
                let y = parse_f64(path, line, it.next(), "y")?;
                let z = parse_f64(path, line, it.next(), "z")?;
                mesh.vertices.push([x, y, z]);
            }
            Some("f") => {
                let mut idx = Vec::new();
                for tok in it {
                    let first = tok.split('/').next().unwrap_or("");
                    let i: i64 = first
                        .parse()
                        .map_err(|_| parse_err(path, line, format!("bad face index `{tok}`")))?;
                    let n = mesh.vertices.len() as i64;
                    let k = if i > 0 {
                        i - 1
                    } else if i < 0 {
                        n + i
                    } else {
                        -1
                    };
                    if k < 0 || k >= n {
                        return Err(parse_err(
                            path,
                            line,
                            format!("face index {i} out of range (1..={n})"),
                        ));
                    }
                    idx.push(k as u32);
                }
                if idx.len() < 3 {
                    return Err(parse_err(
                        path,
                        line,
                        format!("face with {} vertices (a triangle needs 3)", idx.len()),
                    ));
                }
                if idx.len() > 3 {
                    polygons += 1;
                }
                for j in 1..idx.len() - 1 {
                    mesh.triangles.push([idx[0], idx[j], idx[j + 1]]);
                }
            }
            _ => {}
        }
    }
    if polygons > 0 {
        tracing::warn!(file = %path.display(), "mesh repair: fan-triangulated {polygons} non-triangle faces");
    }
    Ok(mesh)
}

fn read_stl(path: &Path, bytes: &[u8]) -> Result<TriMesh, PhantomError> {
    let is_binary = bytes.len() >= 84 && {
        let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
        bytes.len() == 84 + 50 * n
    };
    let mut soup: Vec<[[f64; 3]; 3]> = Vec::new();
    if is_binary {
        let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
        for t in 0..n {
            let o = 84 + 50 * t + 12;
            let mut tri = [[0.0; 3]; 3];
            for (k, v) in tri.iter_mut().enumerate() {
                for (d, c) in v.iter_mut().enumerate() {
                    let p = o + 12 * k + 4 * d;
                    let f = f32::from_le_bytes([bytes[p], bytes[p + 1], bytes[p + 2], bytes[p + 3]])
                        as f64;
                    if !f.is_finite() {
                        return Err(parse_err(
                            path,
                            0,
                            format!("triangle {t}: non-finite coordinate"),
                        ));
                    }
                    *c = f;
                }
            }
            soup.push(tri);
        }
    } else {
        let text = std::str::from_utf8(bytes).map_err(|_| {
            parse_err(
                path,
                0,
                "STL is neither binary (size mismatch) nor ASCII text",
            )
        })?;
        if !text.trim_start().starts_with("solid") {
            return Err(parse_err(path, 1, "ASCII STL must start with `solid` (and a binary STL's size must be 84 + 50 n bytes)"));
        }
        let mut cur: Vec<[f64; 3]> = Vec::new();
        let mut in_facet = 0usize;
        for (ln, raw) in text.lines().enumerate() {
            let line = ln + 1;
            let mut it = raw.split_whitespace();
            match it.next() {
                Some("facet") => {
                    cur.clear();
                    in_facet = line;
                }
                Some("vertex") => {
                    let x = parse_f64(path, line, it.next(), "x")?;
                    let y = parse_f64(path, line, it.next(), "y")?;
                    let z = parse_f64(path, line, it.next(), "z")?;
                    cur.push([x, y, z]);
                }
                Some("endfacet") => {
                    if cur.len() != 3 {
                        return Err(parse_err(
                            path,
                            in_facet,
                            format!("facet with {} vertices (a triangle needs 3)", cur.len()),
                        ));
                    }
                    soup.push([cur[0], cur[1], cur[2]]);
                }
                _ => {}
            }
        }
    }
    let mut mesh = TriMesh::default();
    for tri in soup {
        let base = mesh.vertices.len() as u32;
        mesh.vertices.extend_from_slice(&tri);
        mesh.triangles.push([base, base + 1, base + 2]);
    }
    Ok(mesh)
}

/// Weld tolerance of the importer, in metres: vertices closer than this are one vertex.
/// 10 um is far below any triangle edge of a lumen mesh (scan-derived surfaces have edges of
/// 0.5-5 mm) and far above the rounding of a binary STL's f32 coordinates (about 0.03 um at
/// 0.5 m from the origin), so unwelded sheets that meet at a seam become one surface.
pub const WELD_TOL_M: f64 = 1e-5;

/// Largest perimeter of a boundary loop that is filled as a hole, in metres. 30 mm is 40 % of
/// the circumference of the narrowest lumen of a distended colon on CT colonography (radius
/// 12 mm, 75 mm round), so the lumen's own openings are never taken for holes; a loop at
/// either end of the centreline is never filled whatever its size.
pub const MAX_HOLE_PERIMETER_M: f64 = 0.03;

/// Two sheets whose walls run within this distance of each other (median, along the length
/// they share) are one wall exported twice (a double wall), in metres. The wall of the
/// distended colon is at most 3 mm thick (the usual CT-colonography threshold for a normal
/// wall), while the lumen is at least 24 mm across, so 5 mm separates a doubled wall from
/// another part of the lumen.
pub const DOUBLE_WALL_GAP_M: f64 = 0.005;

/// What the importer found and changed in a mesh, for the log and `endotwin phantom check`.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct MeshReport {
    /// Vertices and triangles as read.
    pub vertices_in: usize,
    /// Triangles as read (after fan triangulation of polygons).
    pub triangles_in: usize,
    /// Vertices merged into another within [`WELD_TOL_M`].
    pub welded_vertices: usize,
    /// Zero-area triangles dropped.
    pub degenerate_dropped: usize,
    /// Triangles dropped because another one has the same three vertices (a coincident
    /// duplicate sheet, either winding).
    pub duplicate_triangles_dropped: usize,
    /// Edges shared by more than two triangles (after the repairs above).
    pub nonmanifold_edges: usize,
    /// Perimeters of the holes filled, in metres.
    pub holes_filled_m: Vec<f64>,
    /// Separate sheets dropped as the outer copy of a double wall.
    pub duplicate_sheets_dropped: Vec<DroppedSheet>,
    /// The connected components (over shared edges) of the final mesh.
    pub components: Vec<ComponentReport>,
    /// The boundary loops left (the lumen's openings).
    pub openings: Vec<Opening>,
    /// How the lumen starts: `"open"`, `"slit"` (an opening much longer than it is wide) or
    /// `"closed"` (no opening at the centreline's first point).
    pub entry: String,
    /// Whether the centreline was extracted from the mesh (none given).
    pub centreline_extracted: bool,
    /// Final vertex and triangle counts.
    pub vertices_out: usize,
    /// Final triangle count.
    pub triangles_out: usize,
}

/// A separate sheet dropped as the outer copy of a double wall.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DroppedSheet {
    /// Its triangles.
    pub triangles: usize,
    /// Median distance between it and the wall kept, in metres.
    pub gap_m: f64,
}

/// One connected component of the final mesh and what orienting it changed.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ComponentReport {
    /// Its triangles.
    pub triangles: usize,
    /// Triangles wound against the component's majority winding (a flipped patch).
    pub rewound: usize,
    /// Whether the component's majority winding faced away from the centreline (so that
    /// majority was flipped).
    pub inverted: bool,
    /// Triangles whose winding the import changed, in all: `rewound`, or the rest of the
    /// component when `inverted`. 0 for a correctly oriented component.
    pub flipped: usize,
    /// Edges whose two triangles cannot agree (a Moebius-like or self-glued sheet).
    pub winding_conflicts: usize,
    /// Fraction of the area whose normal clearly points to or from the centreline that points
    /// towards it, after orienting (1 for a clean tube).
    pub inward_fraction: f64,
}

/// A boundary loop of the final mesh.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Opening {
    /// Its vertices.
    pub vertices: usize,
    /// Its length, in metres.
    pub perimeter_m: f64,
    /// Centroid of its vertices, in metres.
    pub centroid_m: [f64; 3],
    /// Arc length of the centreline point nearest the centroid, in metres.
    pub s_m: f64,
    /// Largest over mean distance of its vertices from the centroid (1 for a circle, 1.3 or
    /// more for a slit).
    pub elongation: f64,
    /// `"entry"`, `"far end"` or `"seam"` (anywhere else).
    pub role: String,
}

impl MeshReport {
    /// The repairs in words, one sentence each (empty when nothing was changed).
    pub fn repairs(&self) -> Vec<String> {
        let mut r = Vec::new();
        if self.welded_vertices > 0 {
            r.push(format!(
                "welded {} duplicate vertices (within {:.0} um)",
                self.welded_vertices,
                WELD_TOL_M * 1e6
            ));
        }
        if self.degenerate_dropped > 0 {
            r.push(format!(
                "dropped {} degenerate (zero-area) triangles",
                self.degenerate_dropped
            ));
        }
        if self.duplicate_triangles_dropped > 0 {
            r.push(format!(
                "dropped {} duplicate triangles (a coincident second sheet)",
                self.duplicate_triangles_dropped
            ));
        }
        for d in &self.duplicate_sheets_dropped {
            r.push(format!("dropped a double wall: a separate sheet of {} triangles {:.1} mm outside the lumen's wall", d.triangles, d.gap_m * 1e3));
        }
        if !self.holes_filled_m.is_empty() {
            let max = self.holes_filled_m.iter().cloned().fold(0.0, f64::max);
            r.push(format!(
                "filled {} small holes (perimeter up to {:.1} mm)",
                self.holes_filled_m.len(),
                max * 1e3
            ));
        }
        for (i, c) in self.components.iter().enumerate() {
            if c.inverted && c.rewound == 0 {
                r.push(format!("inverted normals: component {} faced outwards and was flipped as one ({} triangles)", i + 1, c.triangles));
            } else if c.inverted {
                r.push(format!(
                    "component {}: flipped {} of {} triangles: its majority winding faced outwards; the other {} (a patch wound against it) already faced the lumen",
                    i + 1,
                    c.flipped,
                    c.triangles,
                    c.rewound
                ));
            } else if c.rewound > 0 {
                r.push(format!("component {}: re-wound {} of {} triangles that disagreed with their neighbours", i + 1, c.rewound, c.triangles));
            }
        }
        match self.entry.as_str() {
            "slit" => r.push("the entry opening is slit-shaped (accepted as it is)".into()),
            "closed" => r.push("the lumen is closed at its entry: the scope starts inside it, at the centreline's first point".into()),
            _ => {}
        }
        r
    }
}

fn dist3(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Merges vertices within `tol` metres of an earlier one (first occurrence kept, order
/// otherwise unchanged, so a welded mesh is left exactly as it was). Returns the count merged.
pub fn weld(mesh: &mut TriMesh, tol: f64) -> usize {
    let cell = |v: [f64; 3]| {
        [
            (v[0] / tol).floor() as i64,
            (v[1] / tol).floor() as i64,
            (v[2] / tol).floor() as i64,
        ]
    };
    let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
    let mut remap = Vec::with_capacity(mesh.vertices.len());
    let mut verts: Vec<[f64; 3]> = Vec::new();
    for v in &mesh.vertices {
        let c = cell(*v);
        let mut found = None;
        'search: for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(ids) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                        for &id in ids {
                            if dist3(verts[id as usize], *v) <= tol {
                                found = Some(id);
                                break 'search;
                            }
                        }
                    }
                }
            }
        }
        let id = found.unwrap_or_else(|| {
            verts.push(*v);
            let id = (verts.len() - 1) as u32;
            grid.entry(c).or_default().push(id);
            id
        });
        remap.push(id);
    }
    let merged = mesh.vertices.len() - verts.len();
    mesh.vertices = verts;
    for t in &mut mesh.triangles {
        for i in t.iter_mut() {
            *i = remap[*i as usize];
        }
    }
    merged
}

/// The boundary loops as directed edges (in the winding of the one triangle using each).
fn boundary_edge_loops(mesh: &TriMesh) -> Vec<Vec<(u32, u32)>> {
    let uses = edge_uses(mesh);
    let mut directed = Vec::new();
    for t in &mesh.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            if uses.get(&(a.min(b), a.max(b))) == Some(&1) {
                directed.push((a, b));
            }
        }
    }
    let mut parent: BTreeMap<u32, u32> = BTreeMap::new();
    fn find(p: &BTreeMap<u32, u32>, x: u32) -> u32 {
        let mut r = x;
        while p[&r] != r {
            r = p[&r];
        }
        r
    }
    for &(a, b) in &directed {
        parent.entry(a).or_insert(a);
        parent.entry(b).or_insert(b);
        let (ra, rb) = (find(&parent, a), find(&parent, b));
        if ra != rb {
            parent.insert(ra.max(rb), ra.min(rb));
        }
    }
    let mut groups: BTreeMap<u32, Vec<(u32, u32)>> = BTreeMap::new();
    for &(a, b) in &directed {
        let r = find(&parent, a);
        groups.entry(r).or_default().push((a, b));
    }
    groups.into_values().collect()
}

fn loop_geometry(mesh: &TriMesh, edges: &[(u32, u32)]) -> (usize, f64, [f64; 3], f64) {
    let mut vs: Vec<u32> = edges.iter().flat_map(|&(a, b)| [a, b]).collect();
    vs.sort_unstable();
    vs.dedup();
    let n = vs.len() as f64;
    let c = vs.iter().fold([0.0; 3], |acc, &v| {
        let p = mesh.vertices[v as usize];
        [acc[0] + p[0] / n, acc[1] + p[1] / n, acc[2] + p[2] / n]
    });
    let d: Vec<f64> = vs
        .iter()
        .map(|&v| dist3(mesh.vertices[v as usize], c))
        .collect();
    let mean = d.iter().sum::<f64>() / n;
    let max = d.iter().cloned().fold(0.0, f64::max);
    let perimeter = edges
        .iter()
        .map(|&(a, b)| dist3(mesh.vertices[a as usize], mesh.vertices[b as usize]))
        .sum();
    (
        vs.len(),
        perimeter,
        c,
        if mean > 0.0 { max / mean } else { 1.0 },
    )
}

/// Connected components of the triangles over shared edges: a component id per triangle,
/// numbered in order of each component's first triangle.
fn components(mesh: &TriMesh) -> (Vec<usize>, usize) {
    let mut by_edge: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for (i, t) in mesh.triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            by_edge.entry((a.min(b), a.max(b))).or_default().push(i);
        }
    }
    let mut comp = vec![usize::MAX; mesh.triangles.len()];
    let mut n = 0;
    let mut stack = Vec::new();
    for start in 0..mesh.triangles.len() {
        if comp[start] != usize::MAX {
            continue;
        }
        comp[start] = n;
        stack.push(start);
        while let Some(i) = stack.pop() {
            let t = mesh.triangles[i];
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                for &j in &by_edge[&(a.min(b), a.max(b))] {
                    if comp[j] == usize::MAX {
                        comp[j] = n;
                        stack.push(j);
                    }
                }
            }
        }
        n += 1;
    }
    (comp, n)
}

/// Signed area vote of one triangle: + area when its normal points towards the centreline,
/// - area when away, 0 when nearly tangential (end caps, fold flanks).
fn inward_vote(mesh: &TriMesh, i: usize, cl: &Centreline) -> f64 {
    let (n, area) = mesh.triangle_normal_area(i);
    let c = mesh.triangle_centroid(i);
    let (s, d) = cl.project(c);
    if d <= 0.0 {
        return 0.0;
    }
    let q = cl.point_at(s);
    let k = (n[0] * (q[0] - c[0]) + n[1] * (q[1] - c[1]) + n[2] * (q[2] - c[2])) / d;
    if k > 0.3 {
        area
    } else if k < -0.3 {
        -area
    } else {
        0.0
    }
}

/// Orients every connected component by a consistent winding: a flood fill over shared edges
/// makes each triangle traverse a shared edge opposite to its neighbour, the winding most of
/// the component already has is kept, and the centreline decides inside from outside for the
/// component as a whole (normals point into the lumen, as the renderer's back-face culling and
/// the colliders expect). A triangle is never flipped on its own normal's say.
fn orient_components(mesh: &mut TriMesh, cl: &Centreline) -> Vec<ComponentReport> {
    let (comp, ncomp) = components(mesh);
    let mut by_edge: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for (i, t) in mesh.triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            by_edge.entry((a.min(b), a.max(b))).or_default().push(i);
        }
    }
    // Whether triangle i traverses the directed edge a -> b.
    let has = |t: [u32; 3], a: u32, b: u32| (0..3).any(|k| t[k] == a && t[(k + 1) % 3] == b);
    let mut flip = vec![false; mesh.triangles.len()];
    let mut seen = vec![false; mesh.triangles.len()];
    let mut conflicts = vec![0usize; ncomp];
    let mut queue = std::collections::VecDeque::new();
    for start in 0..mesh.triangles.len() {
        if seen[start] {
            continue;
        }
        seen[start] = true;
        queue.push_back(start);
        while let Some(i) = queue.pop_front() {
            let mut t = mesh.triangles[i];
            if flip[i] {
                t.swap(1, 2);
            }
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                let shared = &by_edge[&(a.min(b), a.max(b))];
                if shared.len() != 2 {
                    continue; // boundary (or non-manifold: refused before this)
                }
                for &j in shared {
                    if j == i {
                        continue;
                    }
                    // j agrees with i when it traverses b -> a.
                    let needs_flip = has(mesh.triangles[j], a, b);
                    if !seen[j] {
                        seen[j] = true;
                        flip[j] = needs_flip;
                        queue.push_back(j);
                    } else if flip[j] != needs_flip {
                        conflicts[comp[i]] += 1;
                    }
                }
            }
        }
    }
    let mut reports = Vec::with_capacity(ncomp);
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); ncomp];
    for (i, &c) in comp.iter().enumerate() {
        members[c].push(i);
    }
    for (c, tris) in members.iter().enumerate() {
        // Keep the winding most of the component has (the flood fill's seed may be in the
        // minority), then let the centreline decide the side.
        let flipped = tris.iter().filter(|&&i| flip[i]).count();
        if 2 * flipped > tris.len() {
            for &i in tris {
                flip[i] = !flip[i];
            }
        }
        let rewound = tris.iter().filter(|&&i| flip[i]).count();
        for &i in tris {
            if flip[i] {
                mesh.triangles[i].swap(1, 2);
            }
        }
        let (mut inward, mut outward) = (0.0, 0.0);
        for &i in tris {
            let v = inward_vote(mesh, i, cl);
            if v > 0.0 {
                inward += v;
            } else {
                outward -= v;
            }
        }
        let inverted = outward > inward;
        if inverted {
            for &i in tris {
                mesh.triangles[i].swap(1, 2);
            }
            std::mem::swap(&mut inward, &mut outward);
        }
        let decided = inward + outward;
        reports.push(ComponentReport {
            triangles: tris.len(),
            rewound,
            inverted,
            flipped: if inverted {
                tris.len() - rewound
            } else {
                rewound
            },
            // Each conflicting edge is met from both of its triangles.
            winding_conflicts: conflicts[c] / 2,
            inward_fraction: if decided > 0.0 { inward / decided } else { 1.0 },
        });
    }
    reports
}

/// Per-component radial wall distance binned along the centreline: (bin -> (sum d, count)).
fn radial_profile(
    mesh: &TriMesh,
    tris: &[usize],
    cl: &Centreline,
    bin_m: f64,
) -> BTreeMap<i64, (f64, usize)> {
    let mut verts: Vec<u32> = tris.iter().flat_map(|&i| mesh.triangles[i]).collect();
    verts.sort_unstable();
    verts.dedup();
    let step = (verts.len() / 4000).max(1);
    let mut prof: BTreeMap<i64, (f64, usize)> = BTreeMap::new();
    for &v in verts.iter().step_by(step) {
        let (s, d) = cl.project(mesh.vertices[v as usize]);
        let e = prof.entry((s / bin_m).floor() as i64).or_insert((0.0, 0));
        e.0 += d;
        e.1 += 1;
    }
    prof
}

/// Drops separate sheets that double another one's wall (see [`DOUBLE_WALL_GAP_M`]): of two
/// components that share at least half of the shorter one's length along the centreline and
/// run within the gap of each other there, the outer one (farther from the centreline) goes.
fn drop_double_walls(mesh: &mut TriMesh, cl: &Centreline, report: &mut MeshReport) {
    let (comp, ncomp) = components(mesh);
    if ncomp < 2 {
        return;
    }
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); ncomp];
    for (i, &c) in comp.iter().enumerate() {
        members[c].push(i);
    }
    let bin = 0.01;
    let profs: Vec<BTreeMap<i64, (f64, usize)>> = members
        .iter()
        .map(|m| radial_profile(mesh, m, cl, bin))
        .collect();
    let mean = |p: &BTreeMap<i64, (f64, usize)>| {
        let (s, n) = p
            .values()
            .fold((0.0, 0usize), |a, v| (a.0 + v.0, a.1 + v.1));
        s / n.max(1) as f64
    };
    let mut dropped = vec![false; ncomp];
    for a in 0..ncomp {
        for b in a + 1..ncomp {
            if dropped[a] || dropped[b] {
                continue;
            }
            let (pa, pb) = (&profs[a], &profs[b]);
            let mut gaps: Vec<f64> = pa
                .iter()
                .filter_map(|(k, va)| {
                    pb.get(k)
                        .map(|vb| (va.0 / va.1 as f64 - vb.0 / vb.1 as f64).abs())
                })
                .collect();
            let shorter = pa.len().min(pb.len());
            if gaps.is_empty() || 2 * gaps.len() < shorter {
                continue;
            }
            gaps.sort_by(f64::total_cmp);
            let median = gaps[gaps.len() / 2];
            if median < DOUBLE_WALL_GAP_M {
                let outer = if mean(pa) > mean(pb) { a } else { b };
                dropped[outer] = true;
                report.duplicate_sheets_dropped.push(DroppedSheet {
                    triangles: members[outer].len(),
                    gap_m: median,
                });
            }
        }
    }
    if dropped.iter().any(|&d| d) {
        let keep: Vec<[u32; 3]> = mesh
            .triangles
            .iter()
            .enumerate()
            .filter(|(i, _)| !dropped[comp[*i]])
            .map(|(_, t)| *t)
            .collect();
        mesh.triangles = keep;
        compact_vertices(mesh);
    }
}

/// Removes vertices no triangle uses (order of the others kept).
fn compact_vertices(mesh: &mut TriMesh) {
    let mut used = vec![false; mesh.vertices.len()];
    for t in &mesh.triangles {
        for &i in t {
            used[i as usize] = true;
        }
    }
    if used.iter().all(|&u| u) {
        return;
    }
    let mut remap = vec![u32::MAX; mesh.vertices.len()];
    let mut verts = Vec::new();
    for (i, v) in mesh.vertices.iter().enumerate() {
        if used[i] {
            remap[i] = verts.len() as u32;
            verts.push(*v);
        }
    }
    mesh.vertices = verts;
    for t in &mut mesh.triangles {
        for i in t.iter_mut() {
            *i = remap[*i as usize];
        }
    }
}

/// Whether a point lies at one end of the centreline: within the lumen radius (plus 10 mm)
/// of its first (`Some(true)`) or last (`Some(false)`) point.
fn at_end(cl: &Centreline, p: [f64; 3]) -> Option<bool> {
    let n = cl.points.len();
    if n == 0 {
        return None;
    }
    let r0 = cl
        .radius_m
        .first()
        .copied()
        .filter(|r| r.is_finite())
        .unwrap_or(0.025);
    let r1 = cl
        .radius_m
        .last()
        .copied()
        .filter(|r| r.is_finite())
        .unwrap_or(0.025);
    let (d0, d1) = (dist3(p, cl.points[0]), dist3(p, cl.points[n - 1]));
    if d0 <= r0 + 0.01 && d0 <= d1 {
        Some(true)
    } else if d1 <= r1 + 0.01 {
        Some(false)
    } else {
        None
    }
}

/// Fills the boundary loops shorter than [`MAX_HOLE_PERIMETER_M`] that are not at an end of
/// `cl` (when known) with a fan about the loop's centroid, wound to match the triangles around.
fn fill_small_holes(mesh: &mut TriMesh, cl: Option<&Centreline>, report: &mut MeshReport) {
    for edges in boundary_edge_loops(mesh) {
        let (_, perimeter, c, _) = loop_geometry(mesh, &edges);
        if perimeter >= MAX_HOLE_PERIMETER_M || cl.is_some_and(|cl| at_end(cl, c).is_some()) {
            continue;
        }
        let ci = mesh.vertices.len() as u32;
        mesh.vertices.push(c);
        for (a, b) in edges {
            mesh.triangles.push([b, a, ci]);
        }
        report.holes_filled_m.push(perimeter);
    }
}

/// The importer's checks and repairs of a lumen mesh, in order: weld within [`WELD_TOL_M`],
/// drop zero-area and duplicate triangles, refuse non-manifold edges, fill holes below
/// [`MAX_HOLE_PERIMETER_M`], take the centreline (`centreline`, points entry first) or extract
/// one, drop double walls, orient each component, classify the openings. A correct mesh comes
/// out unchanged. `report` is filled as far as the checks got, also on an error; an error
/// names the repair to ask for.
pub fn repair_lumen(
    mesh: &mut TriMesh,
    path: &Path,
    centreline: Option<Vec<[f64; 3]>>,
    report: &mut MeshReport,
) -> Result<Centreline, PhantomError> {
    report.vertices_in = mesh.vertices.len();
    report.triangles_in = mesh.triangles.len();
    if mesh.triangles.is_empty() {
        return Err(invalid(path, "no triangles"));
    }
    if mesh.vertices.iter().flatten().any(|c| !c.is_finite()) {
        return Err(invalid(path, "non-finite vertex coordinate"));
    }
    report.welded_vertices = weld(mesh, WELD_TOL_M);
    let before = mesh.triangles.len();
    let verts = &mesh.vertices;
    mesh.triangles.retain(|t| {
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            return false;
        }
        let (a, b, c) = (
            verts[t[0] as usize],
            verts[t[1] as usize],
            verts[t[2] as usize],
        );
        let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let ac = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let n = [
            ab[1] * ac[2] - ab[2] * ac[1],
            ab[2] * ac[0] - ab[0] * ac[2],
            ab[0] * ac[1] - ab[1] * ac[0],
        ];
        0.5 * (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt() > 1e-12
    });
    report.degenerate_dropped = before - mesh.triangles.len();
    if mesh.triangles.is_empty() {
        return Err(invalid(path, "every triangle has zero area"));
    }
    let before = mesh.triangles.len();
    let mut seen = std::collections::HashSet::new();
    mesh.triangles.retain(|t| {
        let mut k = *t;
        k.sort_unstable();
        seen.insert(k)
    });
    report.duplicate_triangles_dropped = before - mesh.triangles.len();
    let nonmanifold: Vec<(u32, u32)> = edge_uses(mesh)
        .into_iter()
        .filter(|(_, c)| *c > 2)
        .map(|(e, _)| e)
        .collect();
    report.nonmanifold_edges = nonmanifold.len();
    if let Some(&(a, _)) = nonmanifold.first() {
        let p = mesh.vertices[a as usize];
        return Err(invalid(
            path,
            format!(
                "{} non-manifold edges (shared by more than 2 triangles; the first at ({:.4}, {:.4}, {:.4}) m): sheets cross or touch along an edge; repair: remove the extra sheet (keep the lumen's inner surface only) or separate the sheets",
                nonmanifold.len(),
                p[0],
                p[1],
                p[2]
            ),
        ));
    }
    let given = centreline.map(|pts| Centreline::from_points(pts, Vec::new()));
    fill_small_holes(mesh, given.as_ref(), report);
    let mut cl = match given {
        Some(cl) => cl,
        None => {
            report.centreline_extracted = true;
            if boundary_loops(mesh).is_empty() {
                return Err(invalid(
                    path,
                    "the mesh is closed (no entry opening) and no centreline was given: give a centreline CSV (`centreline = ...` in the scenario, `--centreline` for `phantom check`), or open the entry (delete the faces that cap it)",
                ));
            }
            extract_centreline(mesh, path)?
        }
    };
    drop_double_walls(mesh, &cl, report);
    if !report.centreline_extracted {
        cl.radius_m = radii_from_mesh(mesh, &cl);
    }
    report.components = orient_components(mesh, &cl);
    if let Some((i, c)) = report
        .components
        .iter()
        .enumerate()
        .find(|(_, c)| c.inward_fraction < 0.65 && c.triangles * 20 > mesh.triangles.len())
    {
        return Err(invalid(
            path,
            format!(
                "component {} ({} triangles) faces both into and out of the lumen ({:.0} % of its area inwards after orienting it as one): an inner and an outer wall joined into one closed shell; repair: export the lumen's inner surface only",
                i + 1,
                c.triangles,
                100.0 * c.inward_fraction
            ),
        ));
    }
    // The openings: at the entry, at the far end, or an open seam.
    let entry_loop = if report.centreline_extracted {
        boundary_edge_loops(mesh).into_iter().next()
    } else {
        None
    };
    report.openings.clear();
    for edges in boundary_edge_loops(mesh) {
        let (nv, perimeter, centroid, elongation) = loop_geometry(mesh, &edges);
        let (s, _) = cl.project(centroid);
        let role = if entry_loop.as_ref() == Some(&edges) {
            "entry"
        } else {
            match at_end(&cl, centroid) {
                Some(true) => "entry",
                Some(false) => "far end",
                None => "seam",
            }
        };
        report.openings.push(Opening {
            vertices: nv,
            perimeter_m: perimeter,
            centroid_m: centroid,
            s_m: s,
            elongation,
            role: role.into(),
        });
    }
    report.entry = match report.openings.iter().find(|o| o.role == "entry") {
        None => "closed".into(),
        Some(o) if o.elongation > 1.3 => "slit".into(),
        Some(_) => "open".into(),
    };
    let seams: Vec<&Opening> = report
        .openings
        .iter()
        .filter(|o| o.role == "seam")
        .collect();
    if let Some(worst) = seams
        .iter()
        .max_by(|a, b| a.perimeter_m.total_cmp(&b.perimeter_m))
    {
        let c = worst.centroid_m;
        return Err(invalid(
            path,
            format!(
                "open seam: {} boundary loops away from the lumen's ends ({} boundary vertices; the largest {:.1} mm long, centred at ({:.4}, {:.4}, {:.4}) m, s = {:.3} m); holes shorter than {:.0} mm were filled; repair: close the seam, or weld the sheets (their edges lie more than {:.0} um apart)",
                seams.len(),
                seams.iter().map(|o| o.vertices).sum::<usize>(),
                worst.perimeter_m * 1e3,
                c[0],
                c[1],
                c[2],
                worst.s_m,
                MAX_HOLE_PERIMETER_M * 1e3,
                WELD_TOL_M * 1e6
            ),
        ));
    }
    report.vertices_out = mesh.vertices.len();
    report.triangles_out = mesh.triangles.len();
    Ok(cl)
}

fn edge_uses(mesh: &TriMesh) -> BTreeMap<(u32, u32), usize> {
    let mut m = BTreeMap::new();
    for t in &mesh.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *m.entry((a.min(b), a.max(b))).or_insert(0) += 1;
        }
    }
    m
}

/// The boundary loops of a mesh (connected sets of vertices on edges used by one triangle),
/// each as a sorted vertex list.
pub fn boundary_loops(mesh: &TriMesh) -> Vec<Vec<u32>> {
    let edges: Vec<(u32, u32)> = edge_uses(mesh)
        .into_iter()
        .filter(|(_, c)| *c == 1)
        .map(|(e, _)| e)
        .collect();
    // Union-find over boundary vertices.
    let mut parent: BTreeMap<u32, u32> = BTreeMap::new();
    fn find(p: &mut BTreeMap<u32, u32>, x: u32) -> u32 {
        let mut r = x;
        while p[&r] != r {
            r = p[&r];
        }
        let mut y = x;
        while p[&y] != r {
            let n = p[&y];
            p.insert(y, r);
            y = n;
        }
        r
    }
    for &(a, b) in &edges {
        parent.entry(a).or_insert(a);
        parent.entry(b).or_insert(b);
        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
        if ra != rb {
            parent.insert(ra.max(rb), ra.min(rb));
        }
    }
    let keys: Vec<u32> = parent.keys().copied().collect();
    let mut groups: BTreeMap<u32, Vec<u32>> = BTreeMap::new();
    for k in keys {
        let r = find(&mut parent, k);
        groups.entry(r).or_default().push(k);
    }
    groups.into_values().collect()
}

/// Extracts a centreline from a tube mesh: surface (edge-graph) distance from the entry
/// boundary loop, vertices binned every 5 mm of that distance, bin centroids as centreline
/// points and the mean vertex distance to them as the radius. An approximation that is good
/// for smooth tubes; give a centreline CSV for anything else.
pub fn extract_centreline(mesh: &TriMesh, path: &Path) -> Result<Centreline, PhantomError> {
    let nv = mesh.vertices.len();
    let mut adj: Vec<Vec<(u32, f64)>> = vec![Vec::new(); nv];
    for (a, b) in edge_uses(mesh).keys() {
        let pa = mesh.vertices[*a as usize];
        let pb = mesh.vertices[*b as usize];
        let d =
            ((pa[0] - pb[0]).powi(2) + (pa[1] - pb[1]).powi(2) + (pa[2] - pb[2]).powi(2)).sqrt();
        adj[*a as usize].push((*b, d));
        adj[*b as usize].push((*a, d));
    }
    let loops = boundary_loops(mesh);
    let sources: Vec<u32> = match loops.first() {
        Some(l) => l.clone(),
        None => return Err(invalid(path, "closed mesh without an entry opening: cannot extract a centreline (give a centreline CSV)")),
    };
    // Dijkstra with an ordered set (deterministic).
    let mut dist = vec![f64::INFINITY; nv];
    let mut heap = std::collections::BinaryHeap::new();
    #[derive(PartialEq)]
    struct Item(f64, u32);
    impl Eq for Item {}
    impl PartialOrd for Item {
        fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
            Some(self.cmp(o))
        }
    }
    impl Ord for Item {
        fn cmp(&self, o: &Self) -> std::cmp::Ordering {
            o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
        }
    }
    for &s in &sources {
        dist[s as usize] = 0.0;
        heap.push(Item(0.0, s));
    }
    while let Some(Item(d, u)) = heap.pop() {
        if d > dist[u as usize] {
            continue;
        }
        for &(v, w) in &adj[u as usize] {
            let nd = d + w;
            if nd < dist[v as usize] {
                dist[v as usize] = nd;
                heap.push(Item(nd, v));
            }
        }
    }
    let bin = 0.005;
    let mut sums: BTreeMap<i64, ([f64; 3], usize, Vec<u32>)> = BTreeMap::new();
    for (i, d) in dist.iter().enumerate() {
        if d.is_finite() {
            let e = sums
                .entry((d / bin).floor() as i64)
                .or_insert(([0.0; 3], 0, Vec::new()));
            for k in 0..3 {
                e.0[k] += mesh.vertices[i][k];
            }
            e.1 += 1;
            e.2.push(i as u32);
        }
    }
    let mut pts = Vec::new();
    let mut radii = Vec::new();
    for (_, (s, n, members)) in sums {
        if n < 3 {
            continue;
        }
        let c = [s[0] / n as f64, s[1] / n as f64, s[2] / n as f64];
        let r = members
            .iter()
            .map(|&m| {
                let p = mesh.vertices[m as usize];
                ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt()
            })
            .sum::<f64>()
            / n as f64;
        pts.push(c);
        radii.push(r);
    }
    if pts.len() < 2 {
        return Err(invalid(
            path,
            "could not extract a centreline (mesh too small or not a tube)",
        ));
    }
    // Smooth the bin centroids (moving average over 9 bins, ends kept) and keep every 4th:
    // binned centroids of a triangulated surface zigzag, which would inflate the length.
    let w = 4usize;
    let n = pts.len();
    let smooth: Vec<[f64; 3]> = (0..n)
        .map(|i| {
            let lo = i.saturating_sub(w);
            let hi = (i + w).min(n - 1);
            let k = (i - lo).min(hi - i);
            let (lo, hi) = (i - k, i + k);
            let m = (hi - lo + 1) as f64;
            (lo..=hi).fold([0.0; 3], |a, j| {
                [
                    a[0] + pts[j][0] / m,
                    a[1] + pts[j][1] / m,
                    a[2] + pts[j][2] / m,
                ]
            })
        })
        .collect();
    let mut keep: Vec<usize> = (0..n).step_by(4).collect();
    if keep.last() != Some(&(n - 1)) {
        keep.push(n - 1);
    }
    Ok(Centreline::from_points(
        keep.iter().map(|&i| smooth[i]).collect(),
        keep.iter().map(|&i| radii[i]).collect(),
    ))
}

/// Mean distance of the mesh's vertices to each centreline point they project nearest to.
pub fn radii_from_mesh(mesh: &TriMesh, cl: &Centreline) -> Vec<f64> {
    let n = cl.points.len();
    let mut sum = vec![0.0; n];
    let mut cnt = vec![0usize; n];
    for v in &mesh.vertices {
        let (s, d) = cl.project(*v);
        let i = match cl.s_m.binary_search_by(|x| x.total_cmp(&s)) {
            Ok(i) => i,
            Err(i) => {
                if i == 0 {
                    0
                } else if i >= n {
                    n - 1
                } else if (cl.s_m[i] - s) < (s - cl.s_m[i - 1]) {
                    i
                } else {
                    i - 1
                }
            }
        };
        sum[i] += d;
        cnt[i] += 1;
    }
    let mean_all = sum.iter().sum::<f64>() / cnt.iter().sum::<usize>().max(1) as f64;
    (0..n)
        .map(|i| {
            if cnt[i] > 0 {
                sum[i] / cnt[i] as f64
            } else {
                mean_all
            }
        })
        .collect()
}

/// Writes a mesh as Wavefront OBJ (metres, 1-based indices).
pub fn write_obj(mesh: &TriMesh, path: &Path, name: &str) -> Result<(), PhantomError> {
    let mut s = String::with_capacity(mesh.vertices.len() * 40 + mesh.triangles.len() * 24);
    let _ = writeln!(
        s,
        "# endotwin phantom `{name}`, units: metres, normals point into the lumen"
    );
    let _ = writeln!(s, "o {name}");
    for v in &mesh.vertices {
        let _ = writeln!(s, "v {:.9} {:.9} {:.9}", v[0], v[1], v[2]);
    }
    for t in &mesh.triangles {
        let _ = writeln!(s, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    std::fs::write(path, s).map_err(|e| io_err(path, e))
}

/// Writes a binary STL (for tests and exchange).
pub fn write_stl_binary(mesh: &TriMesh, path: &Path) -> Result<(), PhantomError> {
    let mut b = vec![0u8; 80];
    b.extend_from_slice(&(mesh.triangles.len() as u32).to_le_bytes());
    for (i, t) in mesh.triangles.iter().enumerate() {
        let (n, _) = mesh.triangle_normal_area(i);
        for c in n {
            b.extend_from_slice(&(c as f32).to_le_bytes());
        }
        for &k in t {
            for c in mesh.vertices[k as usize] {
                b.extend_from_slice(&(c as f32).to_le_bytes());
            }
        }
        b.extend_from_slice(&[0, 0]);
    }
    std::fs::write(path, b).map_err(|e| io_err(path, e))
}

/// Writes the centreline as CSV: a header `s_m,x_m,y_m,z_m,radius_m`, one point a line.
pub fn write_centreline_csv(cl: &Centreline, path: &Path) -> Result<(), PhantomError> {
    let mut s = String::from("s_m,x_m,y_m,z_m,radius_m\n");
    for i in 0..cl.points.len() {
        let p = cl.points[i];
        let r = cl.radius_m.get(i).copied().unwrap_or(f64::NAN);
        let _ = writeln!(
            s,
            "{:.9},{:.9},{:.9},{:.9},{:.9}",
            cl.s_m[i], p[0], p[1], p[2], r
        );
    }
    std::fs::write(path, s).map_err(|e| io_err(path, e))
}

/// Reads centreline points from CSV: either `x,y,z` per line, or the 5-column form written
/// by [`write_centreline_csv`] (a header line is recognised by non-numeric fields; `#`
/// comments and blank lines are skipped).
pub fn read_centreline_csv(path: &Path) -> Result<Vec<[f64; 3]>, PhantomError> {
    let text = std::fs::read_to_string(path).map_err(|e| io_err(path, e))?;
    let mut pts = Vec::new();
    let mut five = false;
    let mut seen_data = false;
    for (ln, raw) in text.lines().enumerate() {
        let line = ln + 1;
        let l = raw.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = l.split(',').map(|x| x.trim()).collect();
        if !seen_data && f[0].parse::<f64>().is_err() {
            five = f.len() >= 5 && f[0].starts_with('s');
            continue;
        }
        seen_data = true;
        let off = if five || f.len() == 5 { 1 } else { 0 };
        if f.len() < off + 3 {
            return Err(parse_err(
                path,
                line,
                format!("expected x,y,z, got {} fields", f.len()),
            ));
        }
        let x = parse_f64(path, line, Some(f[off]), "x")?;
        let y = parse_f64(path, line, Some(f[off + 1]), "y")?;
        let z = parse_f64(path, line, Some(f[off + 2]), "z")?;
        pts.push([x, y, z]);
    }
    Ok(pts)
}
