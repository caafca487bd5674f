//! A tiny Wavefront OBJ reader: `v x y z`, `vn x y z` and `f` with `i`, `i/t`, `i//n` or `i/t/n`
//! references (1-based, negative = relative to the end). Polygons are triangulated as fans. Every
//! other statement (`vt`, `o`, `g`, `s`, `usemtl`, `mtllib`, comments) is ignored.

use crate::geometry::Mesh;
use crate::SimError;
use glam::DVec3;
use std::path::Path;

/// Parses OBJ text; `file` names it in errors.
///
/// # Errors
/// A malformed number, an index out of range, or a face with fewer than 3 vertices names the line.
pub fn parse_obj(text: &str, file: &Path) -> Result<Mesh, SimError> {
    let mut pos: Vec<DVec3> = Vec::new();
    let mut nrm: Vec<DVec3> = Vec::new();
    let mut tris = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let err = |m: String| SimError::Parse {
            file: file.to_path_buf(),
            line: ln + 1,
            message: m,
        };
        let line = line.split('#').next().unwrap_or("").trim();
        let mut it = line.split_whitespace();
        let Some(tag) = it.next() else { continue };
        match tag {
            "v" | "vn" => {
                let vals: Vec<f64> = it
                    .take(3)
                    .map(str::parse)
                    .collect::<Result<_, _>>()
                    .map_err(|_| err(format!("`{tag}` needs three numbers")))?;
                if vals.len() != 3 {
                    return Err(err(format!("`{tag}` needs three numbers")));
                }
                let v = DVec3::new(vals[0], vals[1], vals[2]);
                if tag == "v" {
                    pos.push(v);
                } else {
                    nrm.push(v.normalize_or_zero());
                }
            }
            "f" => {
                let mut corners = Vec::new();
                for tok in it {
                    let mut parts = tok.split('/');
                    let resolve = |s: Option<&str>, n: usize| -> Result<u32, SimError> {
                        match s {
                            None | Some("") => Ok(u32::MAX),
                            Some(s) => {
                                let i: i64 = s
                                    .parse()
                                    .map_err(|_| err(format!("bad index `{s}` in `{tok}`")))?;
                                let idx = if i > 0 { i - 1 } else { n as i64 + i };
                                if i == 0 || idx < 0 || idx >= n as i64 {
                                    return Err(err(format!("index {i} out of range (have {n})")));
                                }
                                Ok(idx as u32)
                            }
                        }
                    };
                    let p = resolve(parts.next(), pos.len())?;
                    if p == u32::MAX {
                        return Err(err(format!("face corner `{tok}` has no vertex index")));
                    }
                    let _t = parts.next();
                    let n = resolve(parts.next(), nrm.len())?;
                    corners.push((p, n));
                }
                if corners.len() < 3 {
                    return Err(err("a face needs at least 3 vertices".into()));
                }
                for k in 1..corners.len() - 1 {
                    let c = [corners[0], corners[k], corners[k + 1]];
                    let pn = [c[0].0, c[1].0, c[2].0];
                    let nn = if c.iter().all(|x| x.1 != u32::MAX) {
                        [c[0].1, c[1].1, c[2].1]
                    } else {
                        [u32::MAX; 3]
                    };
                    tris.push((pn, nn));
                }
            }
            _ => {}
        }
    }
    if tris.is_empty() {
        return Err(SimError::Parse {
            file: file.to_path_buf(),
            line: 0,
            message: "no faces".into(),
        });
    }
    Ok(Mesh::new(pos, nrm, tris))
}

/// Reads an OBJ file.
///
/// # Errors
/// See [`parse_obj`]; also I/O errors.
pub fn load_obj(path: &Path) -> Result<Mesh, SimError> {
    let text = std::fs::read_to_string(path).map_err(|e| SimError::io(path, e))?;
    parse_obj(&text, path)
}
