//! The trial sweep on a real Slurm cluster: Debian's slurmctld and slurmd with munge
//! (`scripts/setup.sh` installs them), a one-node cluster configured and started here in a
//! temporary folder (its own ports, state, spool and munge socket; stopped at the end by the
//! process ids it started). The sweep is submitted with `teletwin trials --slurm`, one shard is
//! cancelled while it runs (`scancel`, as a pre-emption would), the merge refuses the sweep
//! without it, `teletwin trials resume` runs it again alone, and the merged summary is the
//! one-machine sweep's.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A one-node Slurm cluster of this test's own.
struct Cluster {
    dir: tempfile::TempDir,
    daemons: Vec<(&'static str, Child)>,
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

    /// What the daemons logged, for a failure's message.
    fn logs(&self) -> String {
        ["slurmctld.log", "slurmd.log", "munged.log"]
            .iter()
            .map(|f| {
                let text = std::fs::read_to_string(self.dir.path().join(f)).unwrap_or_default();
                let tail: Vec<&str> = text.lines().rev().take(15).collect();
                format!(
                    "--- {f}\n{}",
                    tail.into_iter().rev().collect::<Vec<_>>().join("\n")
                )
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    fn start() -> Cluster {
        for daemon in ["munged", "slurmctld", "slurmd", "sbatch"] {
            let found = Command::new("sh")
                .args([
                    "-c",
                    &format!("command -v {daemon} || test -x /usr/sbin/{daemon}"),
                ])
                .output()
                .unwrap();
            assert!(
                found.status.success(),
                "{daemon} is not installed: run `bash scripts/setup.sh` (scripts/test.sh does; \
                 it installs Debian's slurmctld, slurmd, slurm-client and munge)"
            );
        }
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().to_path_buf();
        let mut cluster = Cluster {
            dir,
            daemons: Vec::new(),
        };
        // munge: a key of our own, its socket in our folder.
        let munge = d.join("munge");
        std::fs::create_dir(&munge).unwrap();
        set_mode(&munge, 0o711);
        let key = munge.join("munge.key");
        let bytes: Vec<u8> = (0..1024u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8 ^ std::process::id() as u8)
            .collect();
        std::fs::write(&key, bytes).unwrap();
        set_mode(&key, 0o400);
        let socket = munge.join("munge.socket");
        let munged = Command::new(sbin("munged"))
            .arg("--foreground")
            .arg("--force")
            .arg(format!("--socket={}", socket.display()))
            .arg(format!("--key-file={}", key.display()))
            .arg(format!("--pid-file={}", munge.join("munged.pid").display()))
            .arg(format!("--log-file={}", d.join("munged.log").display()))
            .arg(format!(
                "--seed-file={}",
                munge.join("munged.seed").display()
            ))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("starting munged");
        cluster.daemons.push(("munged", munged));
        wait_for("munged's socket", Duration::from_secs(20), || {
            socket.exists()
        });
        // Slurm: this host as the one node, on two free ports, everything under our folder.
        let host = String::from_utf8(Command::new("hostname").arg("-s").output().unwrap().stdout)
            .unwrap()
            .trim()
            .to_string();
        let user = String::from_utf8(Command::new("id").arg("-un").output().unwrap().stdout)
            .unwrap()
            .trim()
            .to_string();
        let cpus = cpus();
        let (ctld_port, d_port) = (common::free_tcp_port(), common::free_tcp_port());
        for sub in ["state", "spool"] {
            std::fs::create_dir(d.join(sub)).unwrap();
        }
        let conf = format!(
            "ClusterName=teletwin-test\n\
             SlurmctldHost={host}(127.0.0.1)\n\
             SlurmctldPort={ctld_port}\n\
             SlurmdPort={d_port}\n\
             SlurmUser={user}\n\
             SlurmdUser={user}\n\
             AuthType=auth/munge\n\
             CredType=cred/munge\n\
             AuthInfo=socket={socket}\n\
             StateSaveLocation={d}/state\n\
             SlurmdSpoolDir={d}/spool\n\
             SlurmctldPidFile={d}/slurmctld.pid\n\
             SlurmdPidFile={d}/slurmd.pid\n\
             SlurmctldLogFile={d}/slurmctld.log\n\
             SlurmdLogFile={d}/slurmd.log\n\
             ProctrackType=proctrack/linuxproc\n\
             TaskPlugin=task/none\n\
             SwitchType=switch/none\n\
             MpiDefault=none\n\
             JobCompType=jobcomp/none\n\
             JobAcctGatherType=jobacct_gather/none\n\
             AccountingStorageType=accounting_storage/none\n\
             SelectType=select/cons_tres\n\
             SelectTypeParameters=CR_CPU\n\
             SchedulerType=sched/backfill\n\
             ReturnToService=2\n\
             MinJobAge=600\n\
             NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN\n\
             PartitionName=test Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n",
            socket = socket.display(),
            d = d.display(),
        );
        std::fs::write(cluster.conf(), conf).unwrap();
        for daemon in ["slurmctld", "slurmd"] {
            let child = Command::new(sbin(daemon))
                .arg("-D")
                .arg("-f")
                .arg(cluster.conf())
                .env("SLURM_CONF", cluster.conf())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap_or_else(|e| panic!("starting {daemon}: {e}"));
            cluster.daemons.push((daemon, child));
            if daemon == "slurmctld" {
                // slurmd registers with a running controller.
                wait_for_ok(&cluster, "slurmctld to answer", || {
                    cluster.command("sinfo").arg("--noheader").output().ok()
                });
            }
        }
        wait_for_ok(&cluster, "the node to be idle", || {
            let o = cluster
                .command("sinfo")
                .args(["--noheader", "--format=%T"])
                .output()
                .ok()?;
            String::from_utf8_lossy(&o.stdout)
                .trim()
                .starts_with("idle")
                .then_some(o)
        });
        cluster
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        // Our jobs first, then the daemons we started, by their ids, the last started first.
        let _ = self
            .command("scancel")
            .arg("--full")
            .arg(format!("--user={}", whoami()))
            .status();
        for (_, child) in self.daemons.iter_mut().rev() {
            let _ = Command::new("kill")
                .arg("-TERM")
                .arg(child.id().to_string())
                .status();
            let waited = Instant::now();
            while child.try_wait().ok().flatten().is_none()
                && waited.elapsed() < Duration::from_secs(10)
            {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// The node's CPUs (as the cluster is configured with).
fn cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn whoami() -> String {
    String::from_utf8(Command::new("id").arg("-un").output().unwrap().stdout)
        .unwrap()
        .trim()
        .to_string()
}

/// A daemon's path: on the PATH, or in /usr/sbin (where Debian puts them).
fn sbin(name: &str) -> PathBuf {
    let sbin = Path::new("/usr/sbin").join(name);
    if sbin.exists() {
        sbin
    } else {
        PathBuf::from(name)
    }
}

fn set_mode(p: &Path, mode: u32) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(p, std::fs::Permissions::from_mode(mode)).unwrap();
}

fn wait_for(what: &str, within: Duration, mut done: impl FnMut() -> bool) {
    let t = Instant::now();
    while !done() {
        assert!(t.elapsed() < within, "{what}: not within {within:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Wait for `done` to give a successful command's output; the cluster's logs if it never does.
fn wait_for_ok(
    cluster: &Cluster,
    what: &str,
    mut done: impl FnMut() -> Option<std::process::Output>,
) {
    let t = Instant::now();
    loop {
        if done().is_some_and(|o| o.status.success()) {
            return;
        }
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the cluster did not start: {what}\n{}",
            cluster.logs()
        );
        std::thread::sleep(Duration::from_millis(100));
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
