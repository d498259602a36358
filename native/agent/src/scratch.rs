//! Tests only: a directory of scratch files, removed with everything in it when dropped.

use std::path::PathBuf;

pub struct Scratch(PathBuf);

impl Scratch {
    /// A fresh directory named after `what` (unique per process and per test).
    pub fn new(what: &str) -> Scratch {
        let d = std::env::temp_dir().join(format!("phalanx-agent-{what}-{}", std::process::id()));
        std::fs::create_dir_all(&d).expect("a scratch directory");
        Scratch(d)
    }

    /// Write `text` to `name` in it; its path.
    pub fn file(&self, name: &str, text: impl AsRef<[u8]>) -> PathBuf {
        let p = self.0.join(name);
        std::fs::write(&p, text).expect("a scratch file");
        p
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
