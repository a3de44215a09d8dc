//! The trial sweep on a real Slurm cluster: Debian's slurmctld and slurmd with munge
//! (`scripts/setup.sh` installs them), a one-node cluster configured and started in a temporary
//! folder by `scripts/slurm_local.sh` (its own ports, state, spool and munge socket; stopped at
//! the end by the process ids it recorded). The sweep is submitted with `teletwin trials --slurm`, one shard is
//! cancelled while it runs (`scancel`, as a pre-emption would), the merge refuses the sweep
//! without it, `teletwin trials resume` runs it again alone, and the merged summary is the
//! one-machine sweep's.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// A one-node Slurm cluster of this test's own (`scripts/slurm_local.sh`).
struct Cluster {
    dir: tempfile::TempDir,
}

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/slurm_local.sh")
}

impl Cluster {
    fn conf(&self) -> PathBuf {
        self.dir.path().join("slurm.conf")
    }

    /// A Slurm client command against this cluster.
    fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", self.conf());
        c
    }

    fn start() -> Cluster {
        let cluster = Cluster {
            dir: tempfile::tempdir().unwrap(),
        };
        let o = Command::new("bash")
            .arg(script())
            .arg("start")
            .arg(cluster.dir.path())
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "the one-node Slurm cluster did not start: {}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        cluster
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        // Our jobs first, then the daemons the script started (by the ids it recorded).
        let _ = self
            .command("scancel")
            .arg(format!("--user={}", whoami()))
            .status();
        let _ = Command::new("bash")
            .arg(script())
            .arg("stop")
            .arg(self.dir.path())
            .status();
    }
}

/// The node's CPUs (as the script configures it with).
fn cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn whoami() -> String {
    String::from_utf8(Command::new("id").arg("-un").output().unwrap().stdout)
        .unwrap()
        .trim()
        .to_string()
}

fn wait_for(what: &str, within: Duration, mut done: impl FnMut() -> bool) {
    let t = Instant::now();
    while !done() {
        assert!(t.elapsed() < within, "{what}: not within {within:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The sweep, as both the one machine and the cluster run it.
const SWEEP: [&str; 9] = [
    "trials",
    "--repeats",
    "3",
    "--filter",
    "hold,lkf",
    "--latency-ms",
    "0,400",
    "--threads",
    "1",
];

fn teletwin(cluster: &Cluster) -> Command {
    let mut c = cluster.command(env!("CARGO_BIN_EXE_teletwin"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn ok(o: std::process::Output) -> String {
    assert!(
        o.status.success(),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).to_string()
}

/// `teletwin trials status`'s line for each shard.
fn status(cluster: &Cluster, out: &Path) -> Vec<String> {
    let text = ok(teletwin(cluster)
        .args(["trials", "status"])
        .arg(out)
        .output()
        .unwrap());
    text.lines()
        .filter(|l| l.starts_with("shard "))
        .map(str::to_string)
        .collect()
}

/// The summary's rows without the predictor's compute time (wall time, the one measure that is
/// not the seed's).
fn rows(dir: &Path) -> Vec<serde_json::Value> {
    let mut v: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    for r in &mut v {
        r.as_object_mut().unwrap().remove("compute_ms");
    }
    v
}

#[test]
fn a_sweep_runs_on_a_slurm_cluster_survives_a_cancelled_shard_and_merges_into_the_whole() {
    let cluster = Cluster::start();
    let work = tempfile::tempdir().unwrap();
    // The one machine's sweep.
    let direct = work.path().join("direct");
    ok(teletwin(&cluster)
        .args(SWEEP)
        .arg("--out")
        .arg(&direct)
        .output()
        .unwrap());
    // The cluster's: four shards (three trials each) and the merge; one shard at a time on
    // the node (each takes two CPUs), so that one can be caught running.
    let out = work.path().join("cluster");
    let said = ok(teletwin(&cluster)
        .args(SWEEP)
        .args(["--slurm", "4", "--cpus-per-task", &cpus().to_string()])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap());
    let array = said
        .split("job array ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .unwrap_or_else(|| panic!("no job array in: {said}"))
        .to_string();
    // The first shard seen running is cancelled, as a pre-emption would end it.
    let mut running = None;
    wait_for("a shard to run", Duration::from_secs(300), || {
        let s = status(&cluster, &out);
        assert!(
            !s.iter().all(|l| l.contains("done")),
            "every shard finished before one could be cancelled: {s:?}"
        );
        running = s.iter().position(|l| l.contains("running"));
        running.is_some()
    });
    let k = running.unwrap();
    let cancel = cluster
        .command("scancel")
        .arg(format!("{array}_{k}"))
        .output()
        .unwrap();
    assert!(cancel.status.success(), "{cancel:?}");
    // The others finish; the cancelled one shows as failed, and no merge ran.
    wait_for(
        "the other shards to finish",
        Duration::from_secs(600),
        || {
            let s = status(&cluster, &out);
            s.len() == 4
                && s.iter()
                    .enumerate()
                    .all(|(i, l)| l.contains(if i == k { "failed" } else { "done" }))
        },
    );
    assert!(
        !out.join("summary.json").exists(),
        "merged without shard {k}"
    );
    // Merging without it is refused, naming it; merging a shard twice too.
    let shards: Vec<PathBuf> = (0..4)
        .map(|i| out.join(format!("shards/shard-{i}")))
        .collect();
    let refused = teletwin(&cluster)
        .args(["trials", "merge"])
        .args(&shards)
        .arg("--out")
        .arg(work.path().join("bad"))
        .output()
        .unwrap();
    let why = String::from_utf8_lossy(&refused.stderr).to_string();
    assert!(
        !refused.status.success() && why.contains(&format!("shard {k} of 4 is missing")),
        "{why}"
    );
    let done: Vec<&PathBuf> = (0..4).filter(|i| *i != k).map(|i| &shards[i]).collect();
    let twice = teletwin(&cluster)
        .args(["trials", "merge"])
        .args([done[0], done[1], done[2], done[1]])
        .arg("--out")
        .arg(work.path().join("bad"))
        .output()
        .unwrap();
    let why = String::from_utf8_lossy(&twice.stderr).to_string();
    assert!(
        !twice.status.success() && why.contains("is given twice"),
        "{why}"
    );
    // Resumed: the cancelled shard alone, and a merge that runs once it is done.
    let resumed = ok(teletwin(&cluster)
        .args(["trials", "resume"])
        .arg(&out)
        .output()
        .unwrap());
    assert!(
        resumed.contains(&format!("shards [{k}] again")),
        "{resumed}"
    );
    let merge_log = || std::fs::read_to_string(out.join("slurm/merge.log")).unwrap_or_default();
    wait_for("the merge", Duration::from_secs(600), || {
        merge_log().contains("\nwrote ")
    });
    // The merged sweep is the one machine's.
    assert!(
        merge_log().contains("12 trials from 4 shards"),
        "{}",
        merge_log()
    );
    assert_eq!(rows(&out), rows(&direct));
    let s = status(&cluster, &out);
    assert!(s.iter().all(|l| l.contains("done (3 trials)")), "{s:?}");
}
