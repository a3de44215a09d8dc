//! Sweeps on a Slurm cluster: the sweep's shards as one job array (`sbatch --array`), one shard a
//! task, and a merge job that runs once every task succeeded (`--dependency=afterok`); the state
//! of each shard (done, queued, failed) from its folder and `squeue`; a failed or pre-empted
//! shard submitted again alone.
//!
//! Everything lives in the sweep's `--out` folder: `slurm/plan.json` (the command, the shard
//! count, the options, the jobs submitted), `slurm/shard.sh` and `slurm/merge.sh` (what the jobs
//! run), `slurm/shard-N.log` and `slurm/merge.log` (their output), `shards/shard-N/` (each
//! shard's files, `shard.json` last, [`super::report::ShardMark`]) and, once merged, the sweep's
//! files themselves. The merge refuses a sweep with a shard missing or given twice, naming it,
//! and the merged summary is the one-machine sweep's, bit for bit (the trials are seeded).

use std::path::{Path, PathBuf};
use std::process::Command;

use super::report::read_shard_mark;

/// Errors of the Slurm driver.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SlurmError {
    /// A file of the sweep could not be written or read.
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// `plan.json` is not a plan.
    #[error("{path}: not a teletwin Slurm plan")]
    Plan {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: serde_json::Error,
    },
    /// A Slurm command could not be run (not installed, or not on the PATH).
    #[error("running `{command}`: {source} (is Slurm installed, and its client on the PATH?)")]
    Spawn {
        /// The command.
        command: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A Slurm command failed.
    #[error("`{command}` failed ({status}): {stderr}")]
    Failed {
        /// The command.
        command: String,
        /// Its exit status.
        status: String,
        /// What it said.
        stderr: String,
    },
    /// A shard's folder could not be read.
    #[error(transparent)]
    Shard(#[from] super::report::ReportError),
}

/// What `sbatch` is told beyond the jobs themselves.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SlurmOptions {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--account`.
    pub account: Option<String>,
    /// `--time` (per shard and for the merge).
    pub time: Option<String>,
    /// `--cpus-per-task` (each shard runs its trials on this many threads).
    pub cpus_per_task: Option<usize>,
}

/// A sweep on the cluster: what runs, and what was submitted so far.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Plan {
    /// The teletwin executable the jobs run.
    pub exe: PathBuf,
    /// The sweep's `teletwin` arguments (from `trials` on), without `--out`, `--shard` or the
    /// Slurm options.
    pub args: Vec<String>,
    /// Shards.
    pub shards: usize,
    /// The sweep's output folder (absolute).
    pub out: PathBuf,
    /// Where the jobs run (the scene's relative paths are read from there).
    pub workdir: PathBuf,
    /// `sbatch`'s options.
    pub options: SlurmOptions,
    /// Every job array submitted (the first, then each resubmission), by job id.
    pub arrays: Vec<String>,
    /// The merge job now waiting for them.
    pub merge: Option<String>,
}

/// What a submission queued.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Submitted {
    /// The array's job id.
    pub array: String,
    /// The shards it runs.
    pub shards: Vec<usize>,
    /// The merge job's id.
    pub merge: String,
}

/// Where a shard stands.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ShardState {
    /// Finished: its folder is marked, with this many trials.
    Done {
        /// Trials run.
        trials: usize,
    },
    /// In Slurm's queue, in this state (`PENDING`, `RUNNING`, ...), as array task `job`.
    Queued {
        /// The array task (`JOB_INDEX`).
        job: String,
        /// Its state as `squeue` says it.
        state: String,
    },
    /// Neither done nor queued: it failed, was cancelled or pre-empted (resubmit it).
    Failed,
}

impl std::fmt::Display for ShardState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ShardState::Done { trials } => write!(f, "done ({trials} trials)"),
            ShardState::Queued { job, state } => write!(f, "{} (job {job})", state.to_lowercase()),
            ShardState::Failed => write!(f, "failed (not done and not queued: resume it)"),
        }
    }
}

impl Plan {
    /// The folder of shard `i`.
    pub fn shard_dir(&self, i: usize) -> PathBuf {
        shard_dir(&self.out, i)
    }

    fn slurm_dir(&self) -> PathBuf {
        self.out.join("slurm")
    }

    /// Save the plan in `OUT/slurm/plan.json`.
    pub fn save(&self) -> Result<(), SlurmError> {
        let p = self.slurm_dir().join("plan.json");
        let text = serde_json::to_string_pretty(self).map_err(|source| SlurmError::Plan {
            path: p.clone(),
            source,
        })?;
        std::fs::write(&p, text).map_err(io(&p))
    }

    /// The plan saved in the sweep folder `out`.
    pub fn load(out: &Path) -> Result<Self, SlurmError> {
        let p = out.join("slurm").join("plan.json");
        let text = std::fs::read_to_string(&p).map_err(io(&p))?;
        serde_json::from_str(&text).map_err(|source| SlurmError::Plan { path: p, source })
    }

    /// Write the two job scripts.
    fn write_scripts(&self) -> Result<(), SlurmError> {
        let dir = self.slurm_dir();
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        let mut args: Vec<String> = self.args.iter().map(|a| quote(a)).collect();
        if !self
            .args
            .iter()
            .any(|a| a == "--threads" || a.starts_with("--threads="))
        {
            args.push("--threads \"${SLURM_CPUS_PER_TASK:-1}\"".into());
        }
        let shard = format!(
            "#!/bin/sh\n# One shard of the sweep: Slurm's array task $SLURM_ARRAY_TASK_ID of {n}.\nset -eu\ni=\"$SLURM_ARRAY_TASK_ID\"\nexec {exe} {args} --shard \"$i/{n}\" --out {out}/shards/shard-\"$i\"\n",
            n = self.shards,
            exe = quote(&self.exe.display().to_string()),
            args = args.join(" "),
            out = quote(&self.out.display().to_string()),
        );
        let dirs: Vec<String> = (0..self.shards)
            .map(|i| quote(&self.shard_dir(i).display().to_string()))
            .collect();
        let merge = format!(
            "#!/bin/sh\n# The sweep's shards merged into its folder (refused if one is missing).\nset -eu\nexec {exe} trials merge {dirs} --out {out}\n",
            exe = quote(&self.exe.display().to_string()),
            dirs = dirs.join(" "),
            out = quote(&self.out.display().to_string()),
        );
        for (name, text) in [("shard.sh", shard), ("merge.sh", merge)] {
            let p = dir.join(name);
            std::fs::write(&p, text).map_err(io(&p))?;
        }
        Ok(())
    }

    /// `sbatch`'s common options.
    fn sbatch(&self) -> Command {
        let mut c = Command::new("sbatch");
        c.arg("--parsable")
            .arg(format!("--chdir={}", self.workdir.display()));
        let o = &self.options;
        if let Some(p) = &o.partition {
            c.arg(format!("--partition={p}"));
        }
        if let Some(a) = &o.account {
            c.arg(format!("--account={a}"));
        }
        if let Some(t) = &o.time {
            c.arg(format!("--time={t}"));
        }
        c
    }

    /// Submit `shards` as one array, and a merge job once they all succeed (cancelling the
    /// merge job that waited for an earlier array, which can no longer run).
    fn submit_shards(&mut self, shards: &[usize]) -> Result<Submitted, SlurmError> {
        self.write_scripts()?;
        let list: Vec<String> = shards.iter().map(|i| i.to_string()).collect();
        let slurm = self.slurm_dir();
        let mut array = self.sbatch();
        array
            .arg(format!("--array={}", list.join(",")))
            .arg("--job-name=teletwin-trials")
            .arg(format!("--output={}", slurm.join("shard-%a.log").display()));
        if let Some(c) = self.options.cpus_per_task {
            array.arg(format!("--cpus-per-task={c}"));
        }
        array.arg(slurm.join("shard.sh"));
        let array_id = job_id(run(array)?);
        if let Some(old) = self.merge.take() {
            // Waiting on an array with a failed task, it would never run.
            let mut cancel = Command::new("scancel");
            cancel.arg(&old);
            run(cancel)?;
        }
        let mut merge = self.sbatch();
        merge
            .arg(format!("--dependency=afterok:{array_id}"))
            .arg("--job-name=teletwin-merge")
            .arg(format!("--output={}", slurm.join("merge.log").display()))
            .arg(slurm.join("merge.sh"));
        let merge_id = job_id(run(merge)?);
        self.arrays.push(array_id.clone());
        self.merge = Some(merge_id.clone());
        self.save()?;
        Ok(Submitted {
            array: array_id,
            shards: shards.to_vec(),
            merge: merge_id,
        })
    }
}

/// The folder of shard `i` of the sweep in `out`.
pub fn shard_dir(out: &Path, i: usize) -> PathBuf {
    out.join("shards").join(format!("shard-{i}"))
}

/// Submit the sweep `teletwin ARGS` (without `--out`, `--shard` or the Slurm options) as
/// `shards` shards writing under `out`, run from `workdir` by `exe`.
pub fn submit(
    exe: &Path,
    args: Vec<String>,
    shards: usize,
    out: &Path,
    workdir: &Path,
    options: SlurmOptions,
) -> Result<Submitted, SlurmError> {
    let out = absolute(out)?;
    let mut plan = Plan {
        exe: absolute(exe)?,
        args,
        shards: shards.max(1),
        out,
        workdir: absolute(workdir)?,
        options,
        arrays: Vec::new(),
        merge: None,
    };
    let all: Vec<usize> = (0..plan.shards).collect();
    plan.submit_shards(&all)
}

/// Where each shard of the sweep in `out` stands.
pub fn status(out: &Path) -> Result<Vec<(usize, ShardState)>, SlurmError> {
    let plan = Plan::load(out)?;
    let queued = queued(&plan.arrays)?;
    (0..plan.shards)
        .map(|i| {
            if let Some(m) = read_shard_mark(&plan.shard_dir(i))? {
                return Ok((i, ShardState::Done { trials: m.trials }));
            }
            // The newest array that holds the shard.
            let q = queued.iter().rev().find(|(_, idx, _)| *idx == i);
            Ok((
                i,
                match q {
                    Some((job, idx, state)) => ShardState::Queued {
                        job: format!("{job}_{idx}"),
                        state: state.clone(),
                    },
                    None => ShardState::Failed,
                },
            ))
        })
        .collect()
}

/// Submit again, as one array, every shard of the sweep in `out` that failed (neither done nor
/// queued), with a new merge job; None when none did.
pub fn resume(out: &Path) -> Result<Option<Submitted>, SlurmError> {
    let failed: Vec<usize> = status(out)?
        .into_iter()
        .filter(|(_, s)| *s == ShardState::Failed)
        .map(|(i, _)| i)
        .collect();
    if failed.is_empty() {
        return Ok(None);
    }
    let mut plan = Plan::load(out)?;
    plan.submit_shards(&failed).map(Some)
}

/// The array tasks of `arrays` in Slurm's queue: (array job, index, state).
fn queued(arrays: &[String]) -> Result<Vec<(String, usize, String)>, SlurmError> {
    if arrays.is_empty() {
        return Ok(Vec::new());
    }
    let mut c = Command::new("squeue");
    // One line per array task (-r), for these jobs only.
    c.args(["--noheader", "--array", "--format=%i %T"])
        .arg(format!("--jobs={}", arrays.join(",")));
    let text = match run(c) {
        Ok(t) => t,
        // Jobs Slurm no longer knows (all finished long ago) are not an error: none is queued.
        Err(SlurmError::Failed { stderr, .. }) if stderr.contains("Invalid job id") => {
            String::new()
        }
        Err(e) => return Err(e),
    };
    Ok(text
        .lines()
        .filter_map(|l| {
            let (task, state) = l.trim().split_once(' ')?;
            let (job, idx) = task.split_once('_')?;
            Some((job.to_string(), idx.parse().ok()?, state.trim().to_string()))
        })
        .collect())
}

/// Run `c`; its standard output, or why it failed.
fn run(mut c: Command) -> Result<String, SlurmError> {
    let command = format!("{c:?}");
    let out = c.output().map_err(|source| SlurmError::Spawn {
        command: command.clone(),
        source,
    })?;
    if !out.status.success() {
        return Err(SlurmError::Failed {
            command,
            status: out.status.to_string(),
            stderr: crate::text::excerpt(String::from_utf8_lossy(&out.stderr).trim()),
        });
    }
    Ok(String::from_utf8_lossy(&out.stdout).to_string())
}

/// The job id `sbatch --parsable` printed (`ID` or `ID;CLUSTER`).
fn job_id(printed: String) -> String {
    printed
        .trim()
        .split(';')
        .next()
        .unwrap_or_default()
        .to_string()
}

/// `s` quoted for the shell.
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

fn absolute(p: &Path) -> Result<PathBuf, SlurmError> {
    std::path::absolute(p).map_err(io(p))
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SlurmError + '_ {
    move |source| SlurmError::Io {
        path: path.to_path_buf(),
        source,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arguments_are_quoted_for_the_shell_and_job_ids_read_as_sbatch_prints_them() {
        assert_eq!(quote("a b"), "'a b'");
        assert_eq!(quote("it's"), "'it'\\''s'");
        assert_eq!(job_id("1234\n".into()), "1234");
        assert_eq!(job_id("1234;cluster\n".into()), "1234");
    }

    #[test]
    fn the_shard_script_runs_the_sweep_on_its_shard_with_the_tasks_cpus() {
        let dir = tempfile::tempdir().unwrap();
        let plan = Plan {
            exe: "/opt/teletwin".into(),
            args: vec!["trials".into(), "--filter".into(), "hold,lkf".into()],
            shards: 4,
            out: dir.path().join("sweep"),
            workdir: dir.path().to_path_buf(),
            options: SlurmOptions::default(),
            arrays: Vec::new(),
            merge: None,
        };
        plan.write_scripts().unwrap();
        let shard = std::fs::read_to_string(dir.path().join("sweep/slurm/shard.sh")).unwrap();
        assert!(shard.contains("exec '/opt/teletwin' 'trials' '--filter' 'hold,lkf' --threads \"${SLURM_CPUS_PER_TASK:-1}\" --shard \"$i/4\""), "{shard}");
        let merge = std::fs::read_to_string(dir.path().join("sweep/slurm/merge.sh")).unwrap();
        for i in 0..4 {
            assert!(merge.contains(&format!("shards/shard-{i}'")), "{merge}");
        }
    }
}
