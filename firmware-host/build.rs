//! Sets `TESTBED_GIT_HASH` for the crate: the short commit hash of the tree it is built from
//! (`git rev-parse --short=7 HEAD`), with `-dirty` when tracked files differ from it, or
//! `unknown` outside a git tree. A build from an exported tree can set `TESTBED_GIT_HASH`
//! itself. Shared by firmware-host and ground-station (`build = "../firmware-host/build.rs"`).

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    if !out.status.success() {
        return None;
    }
    Some(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    println!("cargo:rerun-if-env-changed=TESTBED_GIT_HASH");
    let hash = match std::env::var("TESTBED_GIT_HASH") {
        Ok(h) if !h.is_empty() => h,
        _ => match git(&["rev-parse", "--short=7", "HEAD"]) {
            Some(h) if !h.is_empty() => {
                let dirty = git(&["status", "--porcelain", "--untracked-files=no"])
                    .is_some_and(|s| !s.is_empty());
                if dirty { format!("{h}-dirty") } else { h }
            }
            _ => "unknown".to_string(),
        },
    };
    println!("cargo:rustc-env=TESTBED_GIT_HASH={hash}");
    // Run again when the commit or the index moves, and when this crate's sources change (an
    // edit makes the tree dirty).
    for what in ["HEAD", "index"] {
        if let Some(p) = git(&["rev-parse", "--git-path", what]) {
            println!("cargo:rerun-if-changed={p}");
        }
    }
    if let Some(r) = git(&["symbolic-ref", "-q", "HEAD"]) {
        if let Some(p) = git(&["rev-parse", "--git-path", &r]) {
            println!("cargo:rerun-if-changed={p}");
        }
    }
    println!("cargo:rerun-if-changed=src");
    println!("cargo:rerun-if-changed=Cargo.toml");
}
