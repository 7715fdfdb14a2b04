//! `acssil sweep` on grids/smoke.toml: a local grid killed mid-way and continued, the same grid
//! through a real one-node Slurm (tests/slurm/cluster.sh; root, Debian's slurm-wlm and munge),
//! and the refusals of a grid that cannot run.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_acssil");

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn smoke_grid() -> PathBuf {
    repo().join("grids/smoke.toml")
}

fn sweep(grid: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut c = Command::new(BIN);
    c.arg("sweep").arg("--grid").arg(grid).arg("--out").arg(out).args(extra);
    c.output().unwrap()
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// The run folders of the smoke grid, in its order.
const CELLS: [&str; 8] = [
    "needle-pick/base-ac/s1",
    "needle-pick/base-ac/s2",
    "needle-pick/ac-ssil/s1",
    "needle-pick/ac-ssil/s2",
    "peg-transfer/base-ac/s1",
    "peg-transfer/base-ac/s2",
    "peg-transfer/ac-ssil/s1",
    "peg-transfer/ac-ssil/s2",
];

mod common;
use common::{created_dir, metrics_without_clock};

/// The one-node cluster, stopped by its pid files when the test ends, passed or not.
struct Cluster {
    dir: PathBuf,
    conf: String,
}

impl Cluster {
    fn start(dir: &Path) -> Cluster {
        let o = Command::new("bash").arg(repo().join("tests/slurm/cluster.sh")).arg("start").arg(dir).output().unwrap();
        // Built before the check, so that a half-started cluster is stopped too.
        let mut cluster = Cluster { dir: dir.to_path_buf(), conf: String::new() };
        assert!(o.status.success(), "the one-node Slurm did not start (run scripts/setup.sh first): {}", text(&o));
        let conf =
            String::from_utf8_lossy(&o.stdout).lines().find_map(|l| l.strip_prefix("SLURM_CONF=").map(str::to_string));
        cluster.conf = conf.expect("cluster.sh prints SLURM_CONF");
        cluster
    }
}

/// `acssil sweep --slurm` of the smoke grid into `out`, on `cluster`.
fn submit_to(out: &Path, cluster: &Cluster) -> Output {
    let mut c = Command::new(BIN);
    c.arg("sweep")
        .arg("--grid")
        .arg(smoke_grid())
        .arg("--out")
        .arg(out)
        .arg("--slurm")
        .env("SLURM_CONF", &cluster.conf);
    c.output().unwrap()
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = Command::new("bash").arg(repo().join("tests/slurm/cluster.sh")).arg("stop").arg(&self.dir).status();
    }
}

#[test]
fn an_interrupted_grid_continues_and_slurm_runs_the_same_grid() {
    let root = created_dir("grid");
    let local = root.join("local");

    // Killed (the sweep and its workers, -9) once some run has a checkpoint but no policy.
    let mut child = {
        use std::os::unix::process::CommandExt;
        let mut c = Command::new(BIN);
        c.arg("sweep").arg("--grid").arg(smoke_grid()).arg("--out").arg(&local).arg("--jobs").arg("2");
        c.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null()).process_group(0);
        c.spawn().unwrap()
    };
    let started = Instant::now();
    let mid_run = || {
        CELLS.iter().any(|c| {
            local.join(c).join("checkpoint.safetensors").exists() && !local.join(c).join("policy.safetensors").exists()
        })
    };
    while !mid_run() {
        assert!(child.try_wait().unwrap().is_none(), "the sweep ended before any run was caught mid-way");
        assert!(started.elapsed() < Duration::from_secs(600), "no checkpoint within 600 s");
        std::thread::sleep(Duration::from_millis(20));
    }
    // The run caught mid-way has about half its steps to go: while its worker holds the lock,
    // a second process is refused the cell, and --status reads it as running.
    let busy = CELLS
        .iter()
        .position(|c| {
            local.join(c).join("checkpoint.safetensors").exists() && !local.join(c).join("policy.safetensors").exists()
        })
        .unwrap();
    let twice = sweep(&smoke_grid(), &local, &["--index", &busy.to_string()]);
    assert_eq!(twice.status.code(), Some(2), "{}", text(&twice));
    assert!(text(&twice).contains("is being trained by another process"), "{}", text(&twice));
    let status = text(&sweep(&smoke_grid(), &local, &["--status"]));
    assert!(status.lines().any(|l| l.contains(CELLS[busy]) && l.contains(" running ")), "{status}");
    assert!(Command::new("kill").args(["-9", "--"]).arg(format!("-{}", child.id())).status().unwrap().success());
    child.wait().unwrap();

    // The kill reaches the workers asynchronously; their locks go when they have exited.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    let status = loop {
        let status = sweep(&smoke_grid(), &local, &["--status"]);
        assert!(status.status.success(), "{}", text(&status));
        let status = text(&status);
        if !status.contains(" running ") || std::time::Instant::now() > deadline {
            break status;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    assert!(status.contains(" interrupted "), "a killed run reads as interrupted: {status}");
    // It goes on from its last checkpoint (every 1,000 steps), which metrics.csv may be past.
    for line in status.lines().filter(|l| l.contains(" interrupted ")) {
        let resumes: u64 = line
            .rsplit_once("resumes from step ")
            .and_then(|(_, n)| n.strip_suffix(')')?.parse().ok())
            .unwrap_or_else(|| panic!("{line}"));
        let logged: u64 = line.split_whitespace().find_map(|w| w.split_once('/')?.0.parse().ok()).unwrap();
        assert!(resumes > 0 && resumes.is_multiple_of(1000) && resumes <= logged, "{line}");
    }
    assert!(status.contains("8 runs under"), "{status}");

    let o = sweep(&smoke_grid(), &local, &["--jobs", "2"]);
    assert!(o.status.success(), "the grid continues: {}", text(&o));
    let status = text(&sweep(&smoke_grid(), &local, &["--status"]));
    assert!(status.contains("8 finished, 0 running or interrupted, 0 not started"), "{status}");
    let again = sweep(&smoke_grid(), &local, &[]);
    assert!(again.status.success() && text(&again).contains("every run is finished"), "{}", text(&again));

    // A user's own grid (not the paper's protocol) still gets every cell's numbers and curves.
    let report = root.join("report");
    let o = Command::new(BIN).arg("report").arg(&local).arg("--out").arg(&report).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(md.contains("No cell under the paper's protocol has a finished run"), "{md}");
    for cell in ["needle-pick/base-ac", "needle-pick/ac-ssil", "peg-transfer/base-ac", "peg-transfer/ac-ssil"] {
        let line = md
            .lines()
            .find(|l| l.starts_with(&format!("| {} |", local.join(cell).display())))
            .unwrap_or_else(|| panic!("{cell} in {md}"));
        assert!(line.contains("| 1, 2 | 2 |") && line.ends_with(" (2) |"), "two finished seeds, summarised: {line}");
    }
    let svg = std::fs::read_to_string(report.join("cells.svg")).unwrap();
    assert!(md.contains("](cells.svg)") && svg.contains("needle-pick") && svg.contains("peg-transfer"), "{md}");
    assert!(!report.join("curves-table1.svg").exists(), "no Table I cell, no Table I figure");

    // A folder that holds a run of other settings is refused, naming the difference.
    let clash = root.join("clash");
    std::fs::create_dir_all(clash.join("needle-pick/base-ac")).unwrap();
    let copy = Command::new("cp").arg("-r").arg(local.join(CELLS[0])).arg(clash.join(CELLS[1])).status().unwrap();
    assert!(copy.success());
    let o = sweep(&smoke_grid(), &clash, &["--jobs", "1"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("holds a run with other settings") && text(&o).contains("seed"), "{}", text(&o));

    // The same grid on Slurm: one array task per run, one CPU each; the same runs, bit for bit.
    let cluster = Cluster::start(&root.join("cluster"));
    let on_slurm = root.join("slurm");
    let script = sweep(&smoke_grid(), &on_slurm, &["--slurm", "--dry-run", "--max-parallel", "2"]);
    let script = text(&script);
    for line in [
        "#SBATCH --array=0-7%2",
        "#SBATCH --cpus-per-task=1",
        "#SBATCH --requeue",
        "#SBATCH --open-mode=append",
        "--index \"$SLURM_ARRAY_TASK_ID\"",
    ] {
        assert!(script.contains(line), "the script has {line:?}: {script}");
    }
    let submit = submit_to(&on_slurm, &cluster);
    assert!(submit.status.success(), "{}", text(&submit));
    let job = String::from_utf8_lossy(&submit.stdout).trim().to_string();
    assert!(job.parse::<u64>().is_ok(), "sbatch's job id on stdout: {job:?}");
    // Preempted: one array task requeued (`scontrol requeue`, as a cluster does to a preempted
    // or failed-node job) once its run has a checkpoint and no policy. Slurm holds a requeued
    // job back for a while (Reason=BeginTime); the test lets it start again at once.
    let scontrol = |args: &[&str]| {
        let o = Command::new("scontrol").args(args).env("SLURM_CONF", &cluster.conf).output().unwrap();
        assert!(o.status.success(), "scontrol {args:?}: {}", text(&o));
    };
    let task_state = |task: &str| {
        let q = Command::new("squeue")
            .args(["-h", "-j", task, "-o", "%T"])
            .env("SLURM_CONF", &cluster.conf)
            .output()
            .unwrap();
        String::from_utf8_lossy(&q.stdout).trim().to_string()
    };
    let started = Instant::now();
    let preempted = loop {
        let mid = CELLS.iter().position(|c| {
            on_slurm.join(c).join("checkpoint.safetensors").exists()
                && !on_slurm.join(c).join("policy.safetensors").exists()
        });
        if let Some(i) = mid {
            break i;
        }
        assert!(started.elapsed() < Duration::from_secs(600), "no array task was caught mid-run within 600 s");
        std::thread::sleep(Duration::from_millis(20));
    };
    let task = format!("{job}_{preempted}");
    scontrol(&["requeue", &task]);
    while task_state(&task) != "PENDING" {
        assert!(started.elapsed() < Duration::from_secs(600), "{task} was not requeued: {}", task_state(&task));
        std::thread::sleep(Duration::from_millis(100));
    }
    scontrol(&["update", &format!("jobid={task}"), "StartTime=now"]);
    let started = Instant::now();
    loop {
        let q = Command::new("squeue")
            .args(["-h", "-j", &job, "-o", "%i %T"])
            .env("SLURM_CONF", &cluster.conf)
            .output()
            .unwrap();
        if q.status.success() && q.stdout.is_empty() {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(900),
            "the job array did not finish within 900 s: {}",
            text(&q)
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    for cell in CELLS {
        let (a, b) = (local.join(cell), on_slurm.join(cell));
        assert!(
            b.join("policy.safetensors").exists(),
            "{cell} finished on Slurm; logs under {}",
            on_slurm.join("slurm/logs").display()
        );
        assert_eq!(metrics_without_clock(&a), metrics_without_clock(&b), "{cell}: the same metrics");
        assert_eq!(
            std::fs::read(a.join("policy.safetensors")).unwrap(),
            std::fs::read(b.join("policy.safetensors")).unwrap(),
            "{cell}"
        );
    }
    let logs: Vec<PathBuf> =
        std::fs::read_dir(on_slurm.join("slurm/logs")).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(logs.len(), 8, "one log per array task");
    // The requeued task's log holds both attempts: the kill, then the resume from the checkpoint.
    let log = logs.iter().find(|p| p.to_string_lossy().ends_with(&format!("_{preempted}.log"))).unwrap();
    let log = std::fs::read_to_string(log).unwrap();
    assert!(log.contains("DUE TO JOB REQUEUE"), "{log}");
    assert!(log.contains("resumed from its checkpoint at step 1000"), "{log}");
    let resubmit = submit_to(&on_slurm, &cluster);
    assert!(resubmit.status.success() && text(&resubmit).contains("nothing to submit"), "{}", text(&resubmit));
    drop(cluster);
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_grid_that_cannot_run_is_refused_with_a_reason() {
    let dir = created_dir("bad");
    let base = "out = \"x\"\nsteps = 2000\n";
    let cases = [
        ("[[cells]]\ntasks = [\"needle-poke\"]\nmethods = [\"ac-ssil\"]\nseeds = [1]\n", "unknown task 'needle-poke'"),
        ("[[cells]]\ntasks = [\"needle-pick\"]\nmethods = [\"ppo\"]\nseeds = [1]\n", "ppo"),
        ("[[cells]]\ntasks = [\"needle-pick\"]\nmethods = [\"ac-ssil\"]\nseeds = [1]\nvariants = [\"k9\"]\n", "no variant \"k9\""),
        ("[settings]\n\"ssil.k_neighbors\" = 3\n[[cells]]\ntasks = [\"needle-pick\"]\nmethods = [\"ac-ssil\"]\nseeds = [1]\n", "unknown config key 'k_neighbors'"),
        ("[[cells]]\ntasks = [\"needle-pick\"]\nmethods = [\"ac-ssil\"]\nseed = [1]\n", "unknown field `seed`"),
        ("cells = []\n", "no runs"),
        // 4 x 10 x 50 x 60 = 120,000 runs: refused before a single config is built.
        (
            "[[cells]]\ntasks = [\"needle-pick\", \"gauze-retrieve\", \"peg-transfer\", \"needle-regrasp\"]\nmethods = [\"ac-ssil\", \"dex\", \"base-ac\", \"amp\", \"awac\", \"col\", \"ddpgbc\", \"ac-bc\", \"ac-std\", \"actor-ssil\"]\nvariants = [VARIANTS]\nseeds = [SEEDS]\n",
            "120000 runs listed; a grid holds at most 100000",
        ),
    ];
    for (i, (body, expected)) in cases.iter().enumerate() {
        let grid = dir.join(format!("bad{i}.toml"));
        let variants: Vec<String> = (0..50).map(|v| format!("\"v{v}\"")).collect();
        let seeds: Vec<String> = (0..60).map(|s| s.to_string()).collect();
        let body = body.replace("VARIANTS", &variants.join(", ")).replace("SEEDS", &seeds.join(", "));
        std::fs::write(&grid, format!("{base}{body}")).unwrap();
        let o = sweep(&grid, &dir.join("out"), &["--status"]);
        assert_eq!(o.status.code(), Some(2), "{body}: {}", text(&o));
        assert!(text(&o).contains(expected), "{body}: expected {expected:?} in {}", text(&o));
    }
    let o = sweep(&smoke_grid(), &dir.join("out"), &["--index", "8"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("the grid has runs 0 to 7"), "{}", text(&o));
    assert!(!dir.join("out").exists(), "a refused grid writes nothing");
    let _ = std::fs::remove_dir_all(&dir);
}
