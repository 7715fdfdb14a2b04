//! Faults a long run meets: kill -9 at any moment (a checkpoint write included), a stop in the
//! middle of a logging window, a full disk, and run folders that are not runs. Each ends in
//! the same run as an uninterrupted one, or in a refusal that says what is wrong.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{acssil, fresh_dir, metrics_without_clock, TINY};

fn tiny_args(dir: &Path, steps: &str, task: &str) -> Vec<String> {
    let mut args: Vec<String> =
        ["train", "--task", task, "--method", "ac-ssil", "--seed", "3", "--steps", steps, "--out"]
            .map(String::from)
            .to_vec();
    args.push(dir.to_str().unwrap().to_string());
    args.extend(TINY.iter().map(|s| s.to_string()));
    args
}

fn train(dir: &Path, steps: &str) -> std::process::Output {
    let args = tiny_args(dir, steps, "needle-pick");
    acssil(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

fn resume(dir: &Path, steps: &str) -> std::process::Output {
    acssil(&["train", "--resume", dir.to_str().unwrap(), "--steps", steps])
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// A refusal: exit 2 (an error for the user, never a panic's 101) whose message holds `needle`.
fn assert_refused(o: &std::process::Output, needle: &str) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains(needle), "expected {needle:?} in: {err}");
}

fn same_run(a: &Path, b: &Path) {
    assert_eq!(metrics_without_clock(a), metrics_without_clock(b), "metrics.csv differs");
    let policy = |d: &Path| std::fs::read(d.join("policy.safetensors")).unwrap();
    assert!(policy(a) == policy(b), "policy bytes differ");
}

/// A stop between two train rows (600 steps logged every 100, stopped at 150) resumes the
/// window's running averages: metrics.csv is the uninterrupted run's plus the eval row of 150.
#[test]
fn a_stop_mid_window_resumes_its_averages() {
    let straight = fresh_dir("window-straight");
    assert!(train(&straight, "600").status.success());
    let stopped = fresh_dir("window-stopped");
    assert!(train(&stopped, "150").status.success());
    let o = resume(&stopped, "600");
    assert!(o.status.success(), "{}", stderr(&o));
    let mut resumed = metrics_without_clock(&stopped);
    let extra = resumed.iter().position(|l| l.starts_with("150,") && l.contains(",eval,")).expect("eval row at 150");
    resumed.remove(extra);
    assert_eq!(resumed, metrics_without_clock(&straight));
    let policy = |d: &Path| std::fs::read(d.join("policy.safetensors")).unwrap();
    assert!(policy(&stopped) == policy(&straight));
}

/// How many kills the kill test makes: 4 in the test command, more from scripts/faults.sh.
fn kills_wanted() -> usize {
    std::env::var("ACSSIL_KILLS").ok().and_then(|v| v.parse().ok()).unwrap_or(4)
}

/// splitmix64: the kill moments are seeded, so a failing sequence can be replayed.
fn next(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

fn spawn(args: &[String]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_acssil")).args(args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap()
}

/// Kills the child once `ready` holds (polled without sleeping) or `deadline` passes; false when
/// it ended first.
fn kill_when(child: &mut Child, deadline: Instant, ready: impl Fn() -> bool) -> bool {
    loop {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        if ready() || Instant::now() >= deadline {
            child.kill().unwrap();
            child.wait().unwrap();
            return true;
        }
    }
}

/// kill -9 at seeded random moments, and every other time while a checkpoint is being written
/// (its temporary file exists); each time the run is continued (`--resume`, or started again
/// when no checkpoint was written yet). It ends as the uninterrupted run: the same metrics.csv
/// (wall clock aside) and the same policy bytes.
#[test]
fn kill_9_at_any_moment_loses_nothing() {
    let steps = "1000";
    let straight = fresh_dir("kill-straight");
    let t0 = Instant::now();
    assert!(train(&straight, steps).status.success());
    let run_time = t0.elapsed();
    let dir = fresh_dir("kill");
    let ckpt = dir.join("checkpoint.safetensors");
    let tmp = dir.join("checkpoint.safetensors.tmp");
    let mut state: u64 = std::env::var("ACSSIL_KILL_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(1);
    let (wanted, mut kills, mut during_writes) = (kills_wanted(), 0, 0);
    for attempt in 0.. {
        assert!(attempt < 20 * wanted + 20, "the run never finished");
        let args = if ckpt.exists() {
            ["train", "--resume", dir.to_str().unwrap(), "--steps", steps].map(String::from).to_vec()
        } else {
            let _ = std::fs::remove_dir_all(&dir);
            tiny_args(&dir, steps, "needle-pick")
        };
        // A temporary left by an earlier kill is not this run's write.
        let _ = std::fs::remove_file(&tmp);
        let mut child = spawn(&args);
        if kills >= wanted {
            assert!(child.wait().unwrap().success(), "the last resume failed");
            break;
        }
        let at_write = attempt % 2 == 1;
        let delay = Duration::from_micros(next(&mut state) % run_time.as_micros().max(1) as u64);
        let deadline = Instant::now() + if at_write { run_time * 2 } else { delay };
        if kill_when(&mut child, deadline, || at_write && tmp.exists()) {
            kills += 1;
            // Killed before the rename: the temporary stays, the last checkpoint is untouched.
            during_writes += (at_write && tmp.exists()) as usize;
        } else if dir.join("policy.safetensors").exists() {
            // It finished before the kill came: another cycle from scratch, for the rest.
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
    eprintln!("survived {kills} kills ({during_writes} during a checkpoint write)");
    same_run(&straight, &dir);
}

/// Unmounts on drop, so that a failing test leaves no tmpfs behind.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, bytes: u64) -> Tmpfs {
        std::fs::create_dir_all(dir).unwrap();
        let o =
            Command::new("mount").args(["-t", "tmpfs", "-o", &format!("size={bytes}")]).arg("tmpfs").arg(dir).output();
        let o = o.expect("the full-disk test runs `mount`");
        assert!(o.status.success(), "the full-disk test mounts a tmpfs (as root): {}", stderr(&o));
        Tmpfs(dir.to_path_buf())
    }

    fn resize(&self, bytes: u64) {
        let o = Command::new("mount").args(["-o", &format!("remount,size={bytes}")]).arg(&self.0).output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).output();
    }
}

/// What a folder's files take on a tmpfs: whole pages.
fn pages(dir: &Path) -> u64 {
    let mut total = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let entry = entry.unwrap();
        let meta = entry.metadata().unwrap();
        total += if meta.is_dir() { pages(&entry.path()) } else { meta.len().div_ceil(4096) * 4096 };
    }
    total
}

/// A run folder on a disk that fills after the first checkpoint: the run stops with an error
/// that says so and names the checkpoint to resume from, that checkpoint is intact, and once
/// there is room again `--resume` ends as the uninterrupted run.
#[test]
fn a_full_disk_stops_the_run_and_resume_continues_once_space_is_back() {
    let straight = fresh_dir("disk-straight");
    assert!(train(&straight, "600").status.success());
    // What the run folder holds after its first checkpoint, plus a little: room for the next
    // rows and policy, not for a second checkpoint beside the first.
    let probe = fresh_dir("disk-probe");
    assert!(train(&probe, "200").status.success());
    let room = pages(&probe) + 32 * 1024;
    let mnt = fresh_dir("disk");
    let disk = Tmpfs::mount(&mnt, room);
    let dir = mnt.join("run");
    let o = train(&dir, "600");
    assert_refused(&o, "the disk is full");
    let err = stderr(&o);
    assert!(err.contains("checkpoint of step 200 is intact") && err.contains("--resume"), "{err}");
    assert!(!dir.join("checkpoint.safetensors.tmp").exists(), "the half-written temporary is removed");
    disk.resize(64 << 20);
    let o = resume(&dir, "600");
    assert!(o.status.success(), "{}", stderr(&o));
    same_run(&straight, &dir);
}

/// Folders `--resume` cannot continue, and checkpoints that must not be used, are refused
/// with what is wrong; nothing panics.
#[test]
fn resume_says_what_is_wrong_with_a_folder_or_checkpoint() {
    let good = fresh_dir("refuse-good");
    assert!(train(&good, "200").status.success());
    let copy = |name: &str| {
        let d = fresh_dir(name);
        std::fs::create_dir_all(d.join("policies")).unwrap();
        for f in ["run.json", "config.toml", "metrics.csv", "checkpoint.safetensors"] {
            std::fs::copy(good.join(f), d.join(f)).unwrap();
        }
        d
    };
    let empty = fresh_dir("refuse-empty");
    std::fs::create_dir_all(&empty).unwrap();
    assert_refused(&resume(&empty, "400"), "not a run folder: it has no run.json");

    let no_ckpt = copy("refuse-no-ckpt");
    std::fs::remove_file(no_ckpt.join("checkpoint.safetensors")).unwrap();
    assert_refused(&resume(&no_ckpt, "400"), "stopped before its first checkpoint");

    let zero = copy("refuse-zero");
    std::fs::write(zero.join("checkpoint.safetensors"), b"").unwrap();
    assert_refused(&resume(&zero, "400"), "the file is empty");

    let cut_ckpt = copy("refuse-cut-ckpt");
    let bytes = std::fs::read(cut_ckpt.join("checkpoint.safetensors")).unwrap();
    std::fs::write(cut_ckpt.join("checkpoint.safetensors"), &bytes[..bytes.len() / 2]).unwrap();
    assert_refused(&resume(&cut_ckpt, "400"), "cut off or corrupt");

    let cut_metrics = copy("refuse-cut-metrics");
    let text = std::fs::read_to_string(cut_metrics.join("metrics.csv")).unwrap();
    std::fs::write(cut_metrics.join("metrics.csv"), &text[..text.len() - 10]).unwrap();
    assert_refused(&resume(&cut_metrics, "400"), "complete lines, but the checkpoint of step 200 covers");

    // NaN in the first actor weight: refused by name before anything runs (it once panicked
    // at the first action).
    let nan = copy("refuse-nan");
    let path = nan.join("checkpoint.safetensors");
    let mut bytes = std::fs::read(&path).unwrap();
    let offset = {
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let data = st.tensor("actor.0").unwrap().data().as_ptr() as usize;
        data - bytes.as_ptr() as usize
    };
    bytes[offset..offset + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    assert_refused(&resume(&nan, "400"), "tensor 'actor.0' holds a NaN or infinite value at flat index 0");

    // Another task's checkpoint in this folder.
    let other = fresh_dir("refuse-other-task");
    let args = tiny_args(&other, "200", "gauze-retrieve");
    assert!(acssil(&args.iter().map(String::as_str).collect::<Vec<_>>()).status.success());
    let mixed = copy("refuse-mixed");
    std::fs::copy(other.join("checkpoint.safetensors"), mixed.join("checkpoint.safetensors")).unwrap();
    assert_refused(
        &resume(&mixed, "400"),
        "task is \"gauze-retrieve\" in the checkpoint and \"needle-pick\" in config.toml",
    );

    // The untouched copy resumes.
    let fine = copy("refuse-fine");
    assert!(resume(&fine, "400").status.success());
}
