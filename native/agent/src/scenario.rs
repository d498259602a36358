//! What the agent takes from the scenario itself: its name (the design file must be of it), the
//! follower and leader ids (the sources a delivery may carry), the timing (the base dt of a
//! `--rate auto` probe and the sample grid) and the default method. The law itself comes from
//! the design file, never from here.
//!
//! `SCENARIO` is resolved as `phalanx/core/scenario.py` `load_scenario` does: a `.yaml`/`.yml`/
//! `.json` file (or any existing path, or one with a `/`), else a preset name, looked up in the
//! presets of the checkout this binary was built from (`phalanx/core/presets/<name>.yaml`).

use std::path::{Path, PathBuf};

use serde::Deserialize;

#[derive(Clone, Debug, PartialEq)]
pub struct ScenarioInfo {
    pub name: String,
    pub follower_ids: Vec<i64>,
    pub leader_ids: Vec<i64>,
    pub dt: f64,
    pub sample_s: f64,
    pub method: String,
}

#[derive(Deserialize)]
struct Id {
    id: i64,
}

fn default_dt() -> f64 {
    0.001 // phalanx/core/scenario.py Timing
}
fn default_sample() -> f64 {
    0.01
}
fn default_name() -> String {
    "scenario".to_owned()
}
fn default_method() -> String {
    "resilient".to_owned()
}

#[derive(Deserialize)]
struct Timing {
    #[serde(default = "default_dt")]
    dt: f64,
    #[serde(default = "default_sample")]
    sample_s: f64,
}

impl Default for Timing {
    fn default() -> Self {
        Timing {
            dt: default_dt(),
            sample_s: default_sample(),
        }
    }
}

#[derive(Deserialize, Default)]
struct Controller {
    #[serde(default = "default_method")]
    method: String,
}

/// The parts of a scenario file read here (everything else is ignored).
#[derive(Deserialize)]
struct Raw {
    #[serde(default = "default_name")]
    name: String,
    #[serde(default)]
    followers: Vec<Id>,
    #[serde(default)]
    leaders: Vec<Id>,
    #[serde(default)]
    timing: Timing,
    #[serde(default)]
    controller: Option<Controller>,
    /// what the Python agent adds to its reading / runs on its innovation; not this one
    #[serde(default)]
    sensor_noise: Option<serde_yaml::Value>,
    #[serde(default)]
    detector: Option<serde_yaml::Value>,
}

/// Where presets are looked for: the checkout this binary was built from, and the checkout
/// around the binary (native/target/release/phalanx-agent).
fn preset_dirs() -> Vec<PathBuf> {
    let mut dirs = vec![Path::new(env!("CARGO_MANIFEST_DIR")).join("../../phalanx/core/presets")];
    if let Ok(exe) = std::env::current_exe() {
        if let Some(up4) = exe.ancestors().nth(4) {
            dirs.push(up4.join("phalanx/core/presets"));
        }
    }
    dirs
}

/// Read `reference` (a file or a preset name); one line naming it on any problem.
pub fn load(reference: &str) -> Result<ScenarioInfo, String> {
    let path = Path::new(reference);
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_lowercase)
        .unwrap_or_default();
    let is_file =
        matches!(ext.as_str(), "yaml" | "yml" | "json") || path.exists() || reference.contains('/');
    let text = if is_file {
        std::fs::read_to_string(path)
            .map_err(|e| format!("scenario {reference}: cannot read ({e})"))?
    } else {
        let dirs = preset_dirs();
        let found = dirs
            .iter()
            .map(|d| d.join(format!("{reference}.yaml")))
            .find(|p| p.is_file());
        match found {
            Some(p) => std::fs::read_to_string(&p)
                .map_err(|e| format!("scenario {reference}: cannot read {} ({e})", p.display()))?,
            None => {
                return Err(format!(
                "scenario {reference}: no such preset in {} (give the scenario's .yaml/.json file)",
                dirs[0].display()
            ))
            }
        }
    };
    let raw: Raw = if ext == "json" {
        serde_json::from_str(&text).map_err(|e| format!("scenario {reference}: {e}"))?
    } else {
        serde_yaml::from_str(&text).map_err(|e| format!("scenario {reference}: {e}"))?
    };
    let set = |v: &Option<serde_yaml::Value>| v.as_ref().is_some_and(|x| !x.is_null());
    if set(&raw.sensor_noise) || set(&raw.detector) {
        return Err(format!(
            "scenario {reference}: phalanx-agent adds no sensor noise and runs no detector; this scenario's agents \
             stay Python (python -m agents)"
        ));
    }
    if !(raw.timing.dt > 0.0 && raw.timing.sample_s > 0.0) {
        return Err(format!(
            "scenario {reference}: timing.dt and timing.sample_s must be > 0"
        ));
    }
    Ok(ScenarioInfo {
        name: raw.name,
        follower_ids: raw.followers.iter().map(|f| f.id).collect(),
        leader_ids: raw.leaders.iter().map(|l| l.id).collect(),
        dt: raw.timing.dt,
        sample_s: raw.timing.sample_s,
        method: raw
            .controller
            .map(|c| c.method)
            .unwrap_or_else(default_method),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_found_and_read() {
        let s = load("paper-case2").unwrap();
        assert_eq!(s.name, "paper-case2");
        assert_eq!(s.follower_ids, vec![1, 2, 3, 4, 5, 6]);
        assert_eq!(s.leader_ids, vec![7, 8, 9]);
        assert_eq!((s.dt, s.sample_s), (0.001, 0.01));
        assert_eq!(load("paper-case1").unwrap().leader_ids, vec![0]);
    }

    #[test]
    fn files_and_defaults() {
        let dir = crate::scratch::Scratch::new("sc");
        let f = dir.file(
            "s.json",
            r#"{"name": "mine", "followers": [{"id": 4, "A": [[1]]}], "leaders": [{"id": 0}],
                "timing": {"dt": 0.002}, "controller": {"method": "standard"}}"#,
        );
        let s = load(f.to_str().unwrap()).unwrap();
        assert_eq!(
            (s.name.as_str(), s.dt, s.sample_s, s.method.as_str()),
            ("mine", 0.002, 0.01, "standard")
        );
        let f = dir.file("noisy.yaml", "name: n\nsensor_noise: {std: 0.01}\n");
        let e = load(f.to_str().unwrap()).unwrap_err();
        assert!(e.ends_with("adds no sensor noise and runs no detector; this scenario's agents stay Python (python -m agents)"), "{e}");
        let f = dir.file(
            "quiet.yaml",
            "name: q\nsensor_noise: null\ndetector: null\n",
        );
        assert!(load(f.to_str().unwrap()).is_ok());
        let e = load("no-such-preset").unwrap_err();
        assert!(
            e.starts_with("scenario no-such-preset: no such preset in"),
            "{e}"
        );
        let e = load("/nonexistent/x.yaml").unwrap_err();
        assert!(
            e.starts_with("scenario /nonexistent/x.yaml: cannot read"),
            "{e}"
        );
    }
}
