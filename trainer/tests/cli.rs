//! CLI smoke tests with tiny budgets: output format, determinism, exit codes.

use std::process::Command;

fn acssil(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_acssil")).args(args).output().unwrap()
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("acssil-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn demos_writes_a_file_and_a_json_summary() {
    let out = tmp("d.safetensors");
    let o = acssil(&[
        "demos",
        "--task",
        "gauze-retrieve",
        "--episodes",
        "4",
        "--seed",
        "3",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let line = String::from_utf8(o.stdout).unwrap();
    let v: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
    assert_eq!(v["task"], "gauze-retrieve");
    assert_eq!(v["episodes"], 4);
    let attempts = v["attempts"].as_u64().unwrap();
    assert!(attempts >= 4);
    assert!((v["success_rate"].as_f64().unwrap() - 4.0 / attempts as f64).abs() < 1e-9);
    assert!(v["seconds"].as_f64().unwrap() > 0.0);
    let bytes = std::fs::read(&out).unwrap();
    let set = acssil_core::io::demos::load_demo_set(&bytes, acssil_core::env::Task::GauzeRetrieve).unwrap();
    assert_eq!(set.episodes, 4);
    assert!(set.action.is_some());

    // The same seed gives the same bytes; --state-only drops the actions.
    let again = tmp("d2.safetensors");
    assert!(acssil(&[
        "demos",
        "--task",
        "gauze-retrieve",
        "--episodes",
        "4",
        "--seed",
        "3",
        "--out",
        again.to_str().unwrap()
    ])
    .status
    .success());
    assert_eq!(bytes, std::fs::read(&again).unwrap());
    let so = tmp("so.safetensors");
    assert!(acssil(&[
        "demos",
        "--task",
        "gauze-retrieve",
        "--episodes",
        "4",
        "--seed",
        "3",
        "--state-only",
        "--out",
        so.to_str().unwrap()
    ])
    .status
    .success());
    let set =
        acssil_core::io::demos::load_demo_set(&std::fs::read(&so).unwrap(), acssil_core::env::Task::GauzeRetrieve)
            .unwrap();
    assert!(set.action.is_none());
}

#[test]
fn user_errors_exit_2_with_a_message() {
    let o = acssil(&["demos", "--task", "needle-poke", "--out", "x.safetensors"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("valid tasks: needle-pick, gauze-retrieve, peg-transfer, needle-regrasp"), "{err}");
    let o = acssil(&["demos", "--task", "needle-pick", "--episodes", "0", "--out", "x.safetensors"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("at least 1"));
    // An output path that cannot be created.
    let o = acssil(&["demos", "--task", "needle-pick", "--episodes", "1", "--out", "/proc/acssil/x.safetensors"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).starts_with("error: "));
}

#[test]
fn bench_env_prints_one_json_line_per_policy() {
    let o = acssil(&["bench", "env", "--task", "needle-regrasp", "--episodes", "2", "--json"]);
    assert!(o.status.success());
    let lines: Vec<serde_json::Value> =
        String::from_utf8(o.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 2);
    assert_eq!(lines[0]["policy"], "expert");
    assert_eq!(lines[1]["policy"], "random");
    for l in &lines {
        assert_eq!(l["task"], "needle-regrasp");
        assert!(l["steps_per_s"].as_f64().unwrap() > 0.0);
        assert!(l["steps_per_s_with_reset"].as_f64().unwrap() <= l["steps_per_s"].as_f64().unwrap());
    }
}

#[test]
fn output_into_a_closed_pipe_ends_without_a_panic() {
    // The reader is gone before the first line is written, as with `acssil bench env | head -0`.
    let mut child = Command::new(env!("CARGO_BIN_EXE_acssil"))
        .args(["bench", "env", "--task", "needle-pick", "--episodes", "2", "--json"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(o.status.signal(), Some(13), "ended by SIGPIPE, not {:?}", o.status);
    }
}

#[test]
fn bench_update_times_a_method_of_each_backbone() {
    for method in ["ddpgbc", "amp"] {
        let o = acssil(&["bench", "update", "--method", method, "--iterations", "3", "--json"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let lines: Vec<serde_json::Value> =
            String::from_utf8(o.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
        let updates: Vec<_> = lines.iter().filter(|l| l["bench"] == "update").collect();
        assert_eq!(updates.len(), 1, "{lines:?}");
        assert_eq!(updates[0]["method"], method);
        assert!(updates[0]["ms_per_update"].as_f64().unwrap() > 0.0);
        // Neither searches for neighbours.
        assert_eq!(updates[0]["knn_ms_per_update"].as_f64().unwrap(), 0.0);
        assert_eq!(lines.iter().filter(|l| l["bench"] == "knn").count(), 2);
    }
}

/// The fixture the browser test replays (web/tests/browser.rs) is what `acssil eval --trace`
/// writes for the shipped NeedlePick policy today, byte for byte.
#[test]
fn eval_trace_of_the_shipped_policy_equals_the_browser_fixture() {
    let root = format!("{}/..", env!("CARGO_MANIFEST_DIR"));
    let trace = tmp("shipped-trace.jsonl");
    let policy = format!("{root}/assets/policies/needle-pick.safetensors");
    let out = acssil(&[
        "eval",
        "--policy",
        &policy,
        "--task",
        "needle-pick",
        "--episodes",
        "1",
        "--seed",
        "1",
        "--trace",
        trace.to_str().unwrap(),
        "--json",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let fixture = std::fs::read_to_string(format!("{root}/tests/fixtures/trace-needle-pick-s1.jsonl")).unwrap();
    assert!(
        std::fs::read_to_string(&trace).unwrap() == fixture,
        "tests/fixtures/trace-needle-pick-s1.jsonl is stale: regenerate it with the command in web/tests/browser.rs"
    );
}

/// `--policy expert` and `--policy random` evaluate the scripted expert and uniform random
/// actions on the same episodes as a policy file would get.
#[test]
fn eval_runs_the_expert_and_random_actions() {
    let eval = |policy: &str, trace: &std::path::Path| {
        let out = acssil(&[
            "eval",
            "--policy",
            policy,
            "--task",
            "peg-transfer",
            "--episodes",
            "3",
            "--seed",
            "2",
            "--trace",
            trace.to_str().unwrap(),
            "--json",
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
        let lines = std::fs::read_to_string(trace).unwrap();
        assert_eq!(lines.lines().count(), 150);
        (v["success_rate"].as_f64().unwrap(), lines)
    };
    let (expert, expert_trace) = eval("expert", &tmp("expert.jsonl"));
    assert_eq!(expert, 1.0);
    let (random, random_trace) = eval("random", &tmp("random.jsonl"));
    assert_eq!(random, 0.0);
    // The same episodes: the first observation of each agrees.
    let first =
        |t: &str| serde_json::from_str::<serde_json::Value>(t.lines().next().unwrap()).unwrap()["observation"].clone();
    assert_eq!(first(&expert_trace), first(&random_trace));
    assert_eq!(eval("random", &tmp("random2.jsonl")).1, random_trace, "random actions are seeded");
    let out = acssil(&["eval", "--policy", "expert", "--task", "peg-transfer", "--noise", "0.1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--noise applies to a policy file"));
}

/// `--noise` explores as training does: seeded, and not the deterministic rollout.
#[test]
fn eval_noise_is_seeded_exploration() {
    let root = format!("{}/..", env!("CARGO_MANIFEST_DIR"));
    let policy = format!("{root}/assets/policies/needle-pick.safetensors");
    let trace = |noise: &str, name: &str| {
        let path = tmp(name);
        let out = acssil(&[
            "eval",
            "--policy",
            &policy,
            "--task",
            "needle-pick",
            "--episodes",
            "1",
            "--seed",
            "1",
            "--noise",
            noise,
            "--trace",
            path.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        std::fs::read_to_string(path).unwrap()
    };
    let noisy = trace("0.1", "noisy.jsonl");
    assert_eq!(noisy, trace("0.1", "noisy2.jsonl"));
    assert_ne!(noisy, trace("0", "plain.jsonl"));
    let out = acssil(&["eval", "--policy", &policy, "--task", "needle-pick", "--noise", "-1"]);
    assert_eq!(out.status.code(), Some(2));
}
