//! The per-tick law of one follower, read from the design file `phalanx up` hands over
//! (`--design FILE`, format `phalanx-design/1`; under `tick_maps["<dt>"]`, format
//! `phalanx-tickmap/1`: `phalanx/core/tickmap.py`, docs/protocol.md):
//!
//! ```text
//!     z(k+1) = (A0 + d A1) z(k) + By y^c(k) + Bs s(k)
//!     s = Σ weight · state over the delivery's inputs,  d = Σ weight
//!     y = Cy z, ŷ = Y z, ζ = Z z, and the telemetry's yh, u, xhat, ya_hat, eps_hat
//! ```
//!
//! The matrices are the ones the Python agent steps with (`Swarm.affine_map`), exact at the
//! ticks for the dt they were computed for: executing them is executing Phalanx's law. No
//! matrix exponential, no Phalanx code.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;
use serde_json::Value;

pub const DESIGN_FORMAT: &str = "phalanx-design/1";
pub const TICKMAP_FORMAT: &str = "phalanx-tickmap/1";

/// A dense row-major matrix.
#[derive(Clone, Debug, PartialEq)]
pub struct Mat {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f64>,
}

impl Mat {
    /// From a list of rows (`[]`: 0 × `cols`); every row must have `cols` entries.
    fn from_rows(rows: &[Vec<f64>], cols: usize, what: &str) -> Result<Mat, String> {
        let mut data = Vec::with_capacity(rows.len() * cols);
        for (n, r) in rows.iter().enumerate() {
            if r.len() != cols {
                return Err(format!(
                    "{what}: row {n} has {} entries, expected {cols}",
                    r.len()
                ));
            }
            data.extend_from_slice(r);
        }
        Ok(Mat {
            rows: rows.len(),
            cols,
            data,
        })
    }

    fn check_rows(self, rows: usize, what: &str) -> Result<Mat, String> {
        if self.rows != rows {
            return Err(format!("{what}: {} rows, expected {rows}", self.rows));
        }
        Ok(self)
    }

    /// out = M v
    pub fn mul(&self, v: &[f64]) -> Vec<f64> {
        debug_assert_eq!(v.len(), self.cols);
        self.data
            .chunks_exact(self.cols.max(1))
            .take(self.rows)
            .map(|row| row.iter().zip(v).map(|(a, b)| a * b).sum())
            .collect()
    }
}

/// The read-outs a map carries (each nz columns; a method without one has 0 rows).
#[derive(Clone, Debug)]
pub struct Readouts {
    pub y: Mat,
    pub yhat: Mat,
    pub zeta: Mat,
    pub yh: Mat,
    pub u: Mat,
    pub xhat: Mat,
    pub ya_hat: Mat,
    pub eps_hat: Mat,
}

/// One follower's map at one dt.
#[derive(Clone, Debug)]
pub struct Law {
    pub id: i64,
    pub method: String,
    pub nz: usize,
    pub p: usize,
    pub r: usize,
    pub a0: Mat,
    pub a1: Mat,
    pub by: Mat,
    pub bs: Mat,
    pub z0: Vec<f64>,
    pub readouts: Readouts,
    /// the ids this agent may hear under any topology
    pub sources: Vec<i64>,
    /// A0 + d A1 per in-degree seen (a handful: one per topology)
    cache: Vec<(u64, Mat)>,
}

impl Law {
    /// z(k+1) from z(k), y^c(k), the neighbour sum s(k) and the in-degree d(k).
    pub fn step(&mut self, z: &[f64], yc: &[f64], s: &[f64], d: f64) -> Vec<f64> {
        let bits = d.to_bits();
        let idx = match self.cache.iter().position(|(b, _)| *b == bits) {
            Some(i) => i,
            None => {
                let data = self
                    .a0
                    .data
                    .iter()
                    .zip(&self.a1.data)
                    .map(|(a0, a1)| a0 + d * a1)
                    .collect();
                if self.cache.len() >= 64 {
                    self.cache.clear(); // (weights from a foreign netem: never grow without bound)
                }
                self.cache.push((
                    bits,
                    Mat {
                        rows: self.nz,
                        cols: self.nz,
                        data,
                    },
                ));
                self.cache.len() - 1
            }
        };
        let a = &self.cache[idx].1;
        let (nz, p, r) = (self.nz, self.p, self.r);
        (0..nz)
            .map(|i| {
                let mut acc = 0.0;
                for (aij, zj) in a.data[i * nz..(i + 1) * nz].iter().zip(z) {
                    acc += aij * zj;
                }
                for (b, y) in self.by.data[i * p..(i + 1) * p].iter().zip(yc) {
                    acc += b * y;
                }
                for (b, x) in self.bs.data[i * r..(i + 1) * r].iter().zip(s) {
                    acc += b * x;
                }
                acc
            })
            .collect()
    }
}

#[derive(Deserialize)]
struct RawAgent {
    id: i64,
    p: usize,
    r: usize,
    nz: usize,
    #[serde(rename = "A0")]
    a0: Vec<Vec<f64>>,
    #[serde(rename = "A1")]
    a1: Vec<Vec<f64>>,
    #[serde(rename = "By")]
    by: Vec<Vec<f64>>,
    #[serde(rename = "Bs")]
    bs: Vec<Vec<f64>>,
    z0: Vec<f64>,
    readouts: BTreeMap<String, Vec<Vec<f64>>>,
    #[serde(default)]
    sources: Vec<i64>,
}

/// The design file's top level, what this agent needs of it.
#[derive(Debug)]
pub struct DesignFile {
    pub scenario: String,
    /// dt -> (method, the tick map's `agents` object)
    maps: Vec<(f64, String, Value)>,
}

impl DesignFile {
    /// Read and check `path` (one line naming the file on any problem).
    pub fn read(path: &Path) -> Result<DesignFile, String> {
        let what = format!("--design {}", path.display());
        let text = std::fs::read(path).map_err(|e| format!("{what}: cannot read ({e})"))?;
        let obj: Value =
            serde_json::from_slice(&text).map_err(|e| format!("{what}: not JSON ({e})"))?;
        if obj.get("format").and_then(Value::as_str) != Some(DESIGN_FORMAT) {
            return Err(format!(
                "{what}: not a Phalanx design file (expected format {DESIGN_FORMAT})"
            ));
        }
        let scenario = obj
            .get("scenario")
            .and_then(Value::as_str)
            .unwrap_or("")
            .to_owned();
        let mut maps = Vec::new();
        if let Some(Value::Object(tms)) = obj.get("tick_maps") {
            for (key, tm) in tms {
                if tm.get("format").and_then(Value::as_str) != Some(TICKMAP_FORMAT) {
                    return Err(format!(
                        "{what}: tick_maps[\"{key}\"] is not of format {TICKMAP_FORMAT}"
                    ));
                }
                let dt = tm
                    .get("dt")
                    .and_then(Value::as_f64)
                    .or_else(|| key.parse().ok())
                    .ok_or_else(|| format!("{what}: tick_maps[\"{key}\"] has no dt"))?;
                let method = tm
                    .get("method")
                    .and_then(Value::as_str)
                    .unwrap_or("")
                    .to_owned();
                maps.push((dt, method, tm.get("agents").cloned().unwrap_or(Value::Null)));
            }
        }
        if maps.is_empty() {
            let method = obj.get("method").and_then(Value::as_str).unwrap_or("?");
            return Err(format!(
                "{what}: no per-tick law in it (tick_maps is empty: method '{method}' is nonlinear, or an \
                 older `phalanx up` wrote it); phalanx-agent runs the linear methods, the paper's agents stay Python"
            ));
        }
        Ok(DesignFile { scenario, maps })
    }

    /// The method its laws are of (`phalanx up` writes them all for the run's method).
    pub fn method(&self) -> &str {
        &self.maps[0].1
    }

    /// The dts the file has a law for.
    pub fn dts(&self) -> Vec<f64> {
        self.maps.iter().map(|m| m.0).collect()
    }

    /// The law of follower `id` at `dt` (the map computed for that dt, to 1e-12 relative).
    pub fn law(&self, id: i64, dt: f64) -> Result<Law, String> {
        let (_, method, agents) = self
            .maps
            .iter()
            .find(|m| m.0 == dt)
            .or_else(|| {
                self.maps
                    .iter()
                    .find(|m| (m.0 - dt).abs() <= 1e-12 * dt.abs())
            })
            .ok_or_else(|| {
                let have: Vec<String> = self.dts().iter().map(|d| format!("{d}")).collect();
                format!(
                    "no per-tick law at dt = {dt} s in the design file (it has dt = {})",
                    have.join(", ")
                )
            })?;
        let raw = agents.get(id.to_string()).ok_or_else(|| {
            let mut ids: Vec<i64> = agents
                .as_object()
                .map(|o| o.keys().filter_map(|k| k.parse().ok()).collect())
                .unwrap_or_default();
            ids.sort();
            let ids: Vec<String> = ids.iter().map(|i| i.to_string()).collect();
            format!(
                "agent {id}: not a follower of scenario '{}' (followers: {})",
                self.scenario,
                ids.join(", ")
            )
        })?;
        let raw: RawAgent = serde_json::from_value(raw.clone())
            .map_err(|e| format!("the tick map of agent {id}: {e}"))?;
        build(raw, method.clone())
    }
}

fn build(a: RawAgent, method: String) -> Result<Law, String> {
    let who = format!("the tick map of agent {}", a.id);
    let (nz, p, r) = (a.nz, a.p, a.r);
    let m = |rows: &[Vec<f64>], n: usize, cols: usize, name: &str| {
        Mat::from_rows(rows, cols, &format!("{who}: {name}"))?
            .check_rows(n, &format!("{who}: {name}"))
    };
    let a0 = m(&a.a0, nz, nz, "A0")?;
    let a1 = m(&a.a1, nz, nz, "A1")?;
    let by = m(&a.by, nz, p, "By")?;
    let bs = m(&a.bs, nz, r, "Bs")?;
    if a.z0.len() != nz {
        return Err(format!(
            "{who}: z0 has {} entries, expected {nz}",
            a.z0.len()
        ));
    }
    let ro = |name: &str, want: Option<usize>| -> Result<Mat, String> {
        let rows = a.readouts.get(name).map(Vec::as_slice).unwrap_or(&[]);
        let mat = Mat::from_rows(rows, nz, &format!("{who}: readouts.{name}"))?;
        match want {
            Some(n) => mat.check_rows(n, &format!("{who}: readouts.{name}")),
            None => Ok(mat),
        }
    };
    let readouts = Readouts {
        y: ro("y", Some(p))?,
        yhat: ro("yhat", Some(p))?,
        zeta: ro("zeta", Some(r))?,
        yh: ro("yh", Some(p))?,
        u: ro("u", None)?,
        xhat: ro("xhat", None)?,
        ya_hat: ro("ya_hat", None)?,
        eps_hat: ro("eps_hat", None)?,
    };
    Ok(Law {
        id: a.id,
        method,
        nz,
        p,
        r,
        a0,
        a1,
        by,
        bs,
        z0: a.z0,
        readouts,
        sources: a.sources,
        cache: Vec::new(),
    })
}

#[cfg(test)]
pub mod tests {
    use super::*;

    /// A hand-made two-state agent (p = r = 1): small enough to check by hand.
    pub fn tiny_design(dt: f64) -> Value {
        serde_json::json!({
            "format": DESIGN_FORMAT,
            "scenario": "tiny",
            "method": "resilient",
            "tick_maps": {
                format!("{dt}"): {
                    "format": TICKMAP_FORMAT, "method": "resilient", "dt": dt,
                    "agents": {"1": {
                        "id": 1, "n": 1, "p": 1, "r": 1, "m": 1, "nz": 2,
                        "blocks": [["x", 1], ["zeta", 1]],
                        "A0": [[0.5, 0.25], [0.0, 1.0]],
                        "A1": [[0.0, 0.0], [0.0, -0.5]],
                        "By": [[0.125], [0.0]],
                        "Bs": [[0.0], [0.5]],
                        "z0": [1.0, 2.0],
                        "readouts": {"y": [[1.0, 0.0]], "yhat": [[0.0, 1.0]], "zeta": [[0.0, 1.0]],
                                     "yh": [[0.0, 0.0]], "u": [[-2.0, 1.0]], "xhat": [],
                                     "ya_hat": [], "eps_hat": []},
                        "sources": [0], "degrees": [0.0, 1.0]
                    }}
                }
            }
        })
    }

    /// `v` as the file `name` in a scratch directory of its own (gone with the guard).
    pub fn write(name: &str, v: &Value) -> (crate::scratch::Scratch, std::path::PathBuf) {
        let dir = crate::scratch::Scratch::new(name.trim_end_matches(".json"));
        let p = dir.file(name, serde_json::to_vec(v).unwrap());
        (dir, p)
    }

    #[test]
    fn the_map_steps_as_checked_by_hand() {
        let (_dir, f) = write("tiny.json", &tiny_design(0.01));
        let d = DesignFile::read(&f).unwrap();
        let mut law = d.law(1, 0.01).unwrap();
        assert_eq!(
            (law.nz, law.p, law.r, law.method.as_str()),
            (2, 1, 1, "resilient")
        );
        let z = law.z0.clone();
        // d = 0: z1 = 0.5·1 + 0.25·2 + 0.125·y^c = 1 + 0.125·4 = 1.5; z2 = 2 + 0.5·s = 2 + 0.5·3 = 3.5
        assert_eq!(law.step(&z, &[4.0], &[3.0], 0.0), vec![1.5, 3.5]);
        // d = 2: z2 = (1 − 2·0.5)·2 + 0.5·3 = 1.5
        assert_eq!(law.step(&z, &[4.0], &[3.0], 2.0), vec![1.5, 1.5]);
        assert_eq!(law.readouts.u.mul(&z), vec![0.0]);
        assert_eq!(law.readouts.y.mul(&z), vec![1.0]);
        assert_eq!(
            law.readouts.xhat.mul(&z),
            Vec::<f64>::new(),
            "an empty read-out"
        );
    }

    #[test]
    fn the_law_at_a_dt_it_was_not_computed_for_is_refused() {
        let (_dir, f) = write("tiny2.json", &tiny_design(0.01));
        let d = DesignFile::read(&f).unwrap();
        let e = d.law(1, 0.02).unwrap_err();
        assert!(
            e.contains("no per-tick law at dt = 0.02 s") && e.contains("0.01"),
            "{e}"
        );
        let e = d.law(7, 0.01).unwrap_err();
        assert_eq!(
            e,
            "agent 7: not a follower of scenario 'tiny' (followers: 1)"
        );
    }

    #[test]
    fn bad_design_files_are_one_line() {
        let mut v = tiny_design(0.01);
        v["format"] = "x".into();
        let e = DesignFile::read(&write("bad1.json", &v).1).unwrap_err();
        assert!(
            e.ends_with("not a Phalanx design file (expected format phalanx-design/1)"),
            "{e}"
        );
        let mut v = tiny_design(0.01);
        v["tick_maps"] = serde_json::json!({});
        v["method"] = "paper".into();
        let e = DesignFile::read(&write("bad2.json", &v).1).unwrap_err();
        assert!(
            e.contains("method 'paper' is nonlinear") && e.contains("stay Python"),
            "{e}"
        );
        let mut v = tiny_design(0.01);
        v["tick_maps"]["0.01"]["agents"]["1"]["A0"] = serde_json::json!([[1.0, 0.0]]);
        let e = DesignFile::read(&write("bad3.json", &v).1)
            .unwrap()
            .law(1, 0.01)
            .unwrap_err();
        assert_eq!(e, "the tick map of agent 1: A0: 1 rows, expected 2");
        let e = DesignFile::read(Path::new("/nonexistent/d.json")).unwrap_err();
        assert!(
            e.starts_with("--design /nonexistent/d.json: cannot read"),
            "{e}"
        );
    }
}
