//! Bakes the git revision the binary was built from into it, so that run.json names the code
//! that ran, not whatever the checkout holds when a run starts (a copied binary, a later commit).
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok().filter(|o| o.status.success())?;
    Some(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let revision = match git(&["rev-parse", "HEAD"]) {
        Some(rev) => {
            // Uncommitted changes to tracked files under the crates that build the binary.
            let dirty = git(&[
                "status",
                "--porcelain",
                "--untracked-files=no",
                "--",
                "../core",
                "../trainer",
                "../Cargo.toml",
                "../Cargo.lock",
            ])
            .is_some_and(|s| !s.is_empty());
            format!("{rev}{}", if dirty { "-dirty" } else { "" })
        }
        None => "unknown".into(),
    };
    println!("cargo:rustc-env=ACSSIL_GIT_REVISION={revision}");
    if let Some(git_dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        for f in ["HEAD", "index", "refs", "packed-refs"] {
            println!("cargo:rerun-if-changed={git_dir}/{f}");
        }
    }
    for dir in ["../core/src", "src", "../Cargo.toml", "../Cargo.lock", "../core/Cargo.toml", "Cargo.toml"] {
        println!("cargo:rerun-if-changed={dir}");
    }
}
