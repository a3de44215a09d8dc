//! User studies run by teletwin (`teletwin study`): a protocol file names the conditions
//! (latency × predictor × display), the repeats, the practice trials and the breaks; each
//! participant gets the conditions in the order of one row of a balanced Latin square; every
//! finished trial is appended to the participant's record file and flushed to disk before the
//! next begins, so a crash or Ctrl-C loses at most the trial in progress and `--resume` goes on
//! from the next one; [`report`] turns the records into tables with confidence intervals and
//! paired tests.
//!
//! **Counterbalancing** (a Williams design, the balanced Latin square): with n conditions the
//! first row is 0, 1, n−1, 2, n−2, 3, …, and row r adds r to each entry modulo n. Over n rows
//! every condition is in every position once and follows every other condition once, so
//! first-order carry-over effects balance; with n odd the n rows are followed by the same rows
//! reversed (2n rows). Participant k (the k-th to start in a study folder, from 0, or
//! `--slot k`) takes row k modulo the number of rows: a study balances fully when its
//! participants are a multiple of it.
//!
//! **Blocks**: a condition's trials run as one block, the protocol's practice trials first
//! (recorded, marked as practice and left out of the analysis), with a break between blocks
//! (and every `break_every` trials where given). Participants see only "trial k of n",
//! "practice" and "break", never the condition.
//!
//! **Virtual participants** (`virtual:MODEL:SEED`): the scripted operator models run the same
//! protocol through the trials' path ([`crate::trial::run_trial`]). Repeat r of every condition
//! meets the same draw of the operator (its seed comes from the participant's seed and r alone),
//! so within a participant the conditions' repeats are paired as the sweeps' are.

pub mod report;
pub mod stats;

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::human::operator::OperatorConfig;
use crate::session::ghost::Display;
use crate::sim::reality::Reality;
use crate::sim::{Model, Scene};
use crate::trial::{run_trial, TrialConfig, TrialError, TrialMetrics, TrialResult};

/// Why a study could not run, or its records could not be read.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The protocol file is not a valid protocol.
    #[error("protocol {path}: {message}")]
    Protocol {
        /// The file.
        path: PathBuf,
        /// What is wrong, and where.
        message: String,
    },
    /// The participant is not one the study can run.
    #[error("participant `{0}`")]
    Participant(String),
    /// The participant's folder does not fit the command (started already, or not at all), or
    /// holds records that do not match its plan.
    #[error("{path}: {message}")]
    Records {
        /// The folder or file.
        path: PathBuf,
        /// What does not fit.
        message: String,
    },
    /// A trial failed.
    #[error("trial {index}: {source}")]
    Trial {
        /// Its index in the participant's schedule.
        index: usize,
        /// Why.
        source: TrialError,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> StudyError + '_ {
    move |source| StudyError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// A study's protocol (`studies/*.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Protocol {
    /// The study's name.
    pub name: String,
    /// The task's scene, relative to the protocol file (default: the default pick-and-place
    /// scene, as `teletwin trials` takes it).
    #[serde(default)]
    pub scene: Option<PathBuf>,
    /// What the participant is told before the first trial.
    #[serde(default = "default_instructions")]
    pub instructions: String,
    /// Trials per condition that count (default 10, as the thesis's Table 2).
    #[serde(default = "default_repeats")]
    pub repeats: usize,
    /// Practice trials at the start of each condition's block, not analysed (default 2).
    #[serde(default = "default_practice")]
    pub practice: usize,
    /// A break after every this many trials besides the breaks between blocks (0: only between
    /// blocks).
    #[serde(default)]
    pub break_every: usize,
    /// Mixed into every virtual participant's seeds, so that two studies can draw differently.
    #[serde(default)]
    pub seed: u64,
    /// How the remote differs from the operator's model: a reality preset or a `[reality]` file
    /// (default `none`, the thesis's setup).
    #[serde(default = "default_reality")]
    pub reality: String,
    /// A person's trial ends here if the task is not done, seconds (default 60, as the trials').
    #[serde(default = "default_trial_timeout_s")]
    pub trial_timeout_s: f64,
    /// A person is told the next trial this long before it starts, seconds (default 3).
    #[serde(default = "default_ready_s")]
    pub ready_s: f64,
    /// A person's break lasts this long, seconds (default 30).
    #[serde(default = "default_break_s")]
    pub break_s: f64,
    /// The factors whose every combination is a condition.
    pub conditions: Factors,
}

fn default_instructions() -> String {
    "Move the arm to the cube, grasp it, place it on the target and return the arm to where it \
     started, as quickly and accurately as you can. Keep a steady pace in every trial."
        .into()
}

fn default_repeats() -> usize {
    10
}

fn default_practice() -> usize {
    2
}

fn default_reality() -> String {
    "none".into()
}

fn default_trial_timeout_s() -> f64 {
    60.0
}

fn default_ready_s() -> f64 {
    3.0
}

fn default_break_s() -> f64 {
    30.0
}

/// The study's factors: every latency × predictor × display is a condition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Factors {
    /// Round-trip latencies added by the link, milliseconds.
    pub latency_ms: Vec<f64>,
    /// Predictors by name (`hold`: none).
    pub predictor: Vec<String>,
    /// What the display shows (default: the video alone).
    #[serde(default = "default_displays")]
    pub display: Vec<Display>,
}

fn default_displays() -> Vec<Display> {
    vec![Display::Video]
}

/// One condition of a study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Condition {
    /// Its index in the protocol's factorial order (display, then predictor, then latency).
    pub index: usize,
    /// Round-trip latency, milliseconds.
    pub latency_ms: f64,
    /// Predictor.
    pub predictor: String,
    /// What the display shows.
    pub display: Display,
}

impl Condition {
    /// How tables name it (`400 ms sg-lkf`, `400 ms sg-lkf + ghost`).
    pub fn label(&self) -> String {
        format!(
            "{} ms {}",
            self.latency_ms,
            crate::trial::report::label(self.display, &self.predictor)
        )
    }
}

impl Protocol {
    /// Read and check a protocol file.
    pub fn from_file(path: &Path) -> Result<Self, StudyError> {
        let text = std::fs::read_to_string(path).map_err(io_err(path))?;
        Self::from_toml(&text, path)
    }

    /// Parse and check a protocol (`path` names it in errors and anchors its scene).
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, StudyError> {
        let bad = |message: String| StudyError::Protocol {
            path: path.to_path_buf(),
            message,
        };
        let de = toml::Deserializer::new(text);
        let p: Protocol = serde_path_to_error::deserialize(de).map_err(|e| {
            let at = e.path().to_string();
            let inner = crate::text::bounded(&e.into_inner().to_string());
            bad(if at == "." {
                inner
            } else {
                format!("`{at}`: {inner}")
            })
        })?;
        if p.repeats == 0 {
            return Err(bad("`repeats` must be at least 1".into()));
        }
        for (name, v, low) in [
            ("trial_timeout_s", p.trial_timeout_s, 1.0),
            ("ready_s", p.ready_s, 0.0),
            ("break_s", p.break_s, 0.0),
        ] {
            if !(v.is_finite() && (low..=3600.0).contains(&v)) {
                return Err(bad(format!("`{name}` must be in {low}..=3600 s (got {v})")));
            }
        }
        let f = &p.conditions;
        if f.latency_ms.is_empty() || f.predictor.is_empty() || f.display.is_empty() {
            return Err(bad(
                "`conditions` needs at least one latency_ms, predictor and display".into(),
            ));
        }
        if let Some(l) = f.latency_ms.iter().find(|l| !(l.is_finite() && **l >= 0.0)) {
            return Err(bad(format!(
                "`conditions.latency_ms` values must be finite and >= 0 (got {l})"
            )));
        }
        for name in &f.predictor {
            crate::filters::build(name, &crate::filters::PredictorConfig::default())
                .map_err(|e| bad(format!("`conditions.predictor`: {e}")))?;
        }
        if p.conditions().len() > MAX_CONDITIONS {
            return Err(bad(format!(
                "{} conditions: at most {MAX_CONDITIONS}",
                p.conditions().len()
            )));
        }
        p.reality().map_err(|e| bad(format!("`reality`: {e}")))?;
        Ok(p)
    }

    /// The conditions, in factorial order (display, then predictor, then latency), each name
    /// once.
    pub fn conditions(&self) -> Vec<Condition> {
        let mut out: Vec<Condition> = Vec::new();
        let f = &self.conditions;
        for &display in &f.display {
            for predictor in &f.predictor {
                for &latency_ms in &f.latency_ms {
                    let c = Condition {
                        index: out.len(),
                        latency_ms,
                        predictor: predictor.clone(),
                        display,
                    };
                    if !out.iter().any(|o| o.label() == c.label()) {
                        out.push(c);
                    }
                }
            }
        }
        out
    }

    /// The task's scene: the protocol's, relative to the protocol file `origin`, or the default
    /// pick-and-place scene.
    pub fn scene_path(&self, origin: &Path) -> PathBuf {
        match &self.scene {
            Some(s) if s.is_relative() => origin.parent().unwrap_or(Path::new(".")).join(s),
            Some(s) => s.clone(),
            None => PathBuf::from(DEFAULT_SCENE),
        }
    }

    /// The remote's departure from the model.
    pub fn reality(&self) -> Result<Reality, crate::sim::reality::RealityError> {
        Reality::named(&self.reality).map(|(_, r)| r)
    }
}

/// The scene of a protocol that names none, relative to the working folder (as `teletwin
/// trials` takes it).
pub const DEFAULT_SCENE: &str = "scenes/pick_place.toml";

/// The most conditions a protocol may have (a participant does every one).
pub const MAX_CONDITIONS: usize = 64;

/// The rows of a balanced Latin square (Williams design) of `n` conditions: n rows when n is
/// even, 2n when it is odd (see the module docs).
pub fn balanced_latin_square(n: usize) -> Vec<Vec<usize>> {
    if n == 0 {
        return Vec::new();
    }
    // 0, 1, n−1, 2, n−2, …
    let mut first = vec![0usize];
    let (mut low, mut high) = (1usize, n);
    for j in 1..n {
        if j % 2 == 1 {
            first.push(low);
            low += 1;
        } else {
            high -= 1;
            first.push(high);
        }
    }
    let mut rows: Vec<Vec<usize>> = (0..n)
        .map(|r| first.iter().map(|c| (c + r) % n).collect())
        .collect();
    if n % 2 == 1 {
        let reversed: Vec<Vec<usize>> = rows
            .iter()
            .map(|r| r.iter().rev().copied().collect())
            .collect();
        rows.extend(reversed);
    }
    rows
}

/// Who operates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Participant {
    /// A person, by the experimenter's id for them.
    Person(String),
    /// A scripted operator model: a preset by name, or operator parameters (TOML, as `teletwin
    /// operator fit --out` writes) over the calibrated model; and its seed.
    Virtual {
        /// The preset's name (`human`, `calibrated`, `shaped`, `curved`, `legacy`) or the
        /// parameters' file.
        model: String,
        /// The seed its trials' seeds come from.
        seed: u64,
    },
}

impl Participant {
    /// Parse `virtual:MODEL:SEED` or a person's id (letters, digits, `-` and `_`, at most 64).
    pub fn parse(s: &str) -> Result<Self, StudyError> {
        let bad =
            |why: &str| StudyError::Participant(format!("{}: {why}", crate::text::excerpt(s)));
        if let Some(rest) = s.strip_prefix("virtual:") {
            let (model, seed) = rest
                .rsplit_once(':')
                .ok_or_else(|| bad("a virtual participant is virtual:MODEL:SEED"))?;
            let seed: u64 = seed
                .parse()
                .map_err(|_| bad("its SEED must be a whole number"))?;
            let p = Participant::Virtual {
                model: model.to_string(),
                seed,
            };
            p.operator()?;
            return Ok(p);
        }
        let ok = !s.is_empty()
            && s.len() <= 64
            && s.chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !ok {
            return Err(bad(
                "an id is 1 to 64 letters, digits, `-` or `_` (or virtual:MODEL:SEED)",
            ));
        }
        Ok(Participant::Person(s.to_string()))
    }

    /// The participant's folder name in the study folder.
    pub fn id(&self) -> String {
        match self {
            Participant::Person(id) => id.clone(),
            Participant::Virtual { model, seed } => {
                let stem = Path::new(model)
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default();
                let stem: String = stem
                    .chars()
                    .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
                    .collect();
                format!("virtual-{stem}-{seed}")
            }
        }
    }

    /// A virtual participant's operator model (its seed is set per trial).
    pub fn operator(&self) -> Result<OperatorConfig, StudyError> {
        let Participant::Virtual { model, .. } = self else {
            return Err(StudyError::Participant(format!(
                "{}: a person has no operator model",
                self.id()
            )));
        };
        if model.ends_with(".toml") {
            let path = Path::new(model);
            let text = std::fs::read_to_string(path).map_err(io_err(path))?;
            return OperatorConfig::default()
                .with_params(&text)
                .map_err(|e| StudyError::Participant(format!("{model}: {e}")));
        }
        OperatorConfig::named(model).map_err(|e| StudyError::Participant(e.to_string()))
    }
}

/// One trial of a participant's schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Planned {
    /// Its place in the schedule, from 0.
    pub index: usize,
    /// A practice trial (not analysed).
    pub practice: bool,
    /// The block it belongs to: the condition's place in the participant's order, from 0.
    pub block: usize,
    /// Which repeat (or practice trial) of the block, from 0.
    pub repeat: usize,
    /// The condition's index in [`Protocol::conditions`].
    pub condition: usize,
    /// A break comes before it.
    pub break_before: bool,
}

/// A participant's schedule: the blocks in the order of row `slot` of the balanced Latin square.
pub fn schedule(protocol: &Protocol, slot: usize) -> Vec<Planned> {
    let n = protocol.conditions().len();
    let rows = balanced_latin_square(n);
    let Some(order) = rows.get(slot % rows.len().max(1)) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for (block, &condition) in order.iter().enumerate() {
        let trials = (0..protocol.practice)
            .map(|r| (true, r))
            .chain((0..protocol.repeats).map(|r| (false, r)));
        for (k, (practice, repeat)) in trials.enumerate() {
            let index = out.len();
            let every = protocol.break_every > 0 && index > 0 && index % protocol.break_every == 0;
            out.push(Planned {
                index,
                practice,
                block,
                repeat,
                condition,
                break_before: (block > 0 && k == 0) || every,
            });
        }
    }
    out
}

/// What a participant's folder holds before any record: who, which row of the square, the
/// protocol (its text and fingerprint) and the schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// The participant.
    pub participant: Participant,
    /// The row of the balanced Latin square.
    pub slot: usize,
    /// The protocol as read.
    pub protocol: Protocol,
    /// SHA-256 of the protocol's settings (hex): a resumed study must have the same.
    pub fingerprint: String,
    /// The conditions.
    pub conditions: Vec<Condition>,
    /// Every trial, in order.
    pub schedule: Vec<Planned>,
}

/// The fingerprint of a protocol's settings.
pub fn fingerprint(protocol: &Protocol) -> String {
    use sha2::Digest;
    let text = serde_json::to_string(protocol).unwrap_or_default();
    sha2::Sha256::digest(text.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// One finished trial, as the record file keeps it (one JSON object a line).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyRecord {
    /// The participant's id.
    pub participant: String,
    /// Whether the participant was a scripted operator model.
    pub virtual_participant: bool,
    /// Their row of the balanced Latin square.
    pub slot: usize,
    /// The trial's place in the schedule, from 0.
    pub index: usize,
    /// How many trials the schedule has.
    pub of: usize,
    /// A practice trial.
    pub practice: bool,
    /// The condition's place in the participant's order (the order index), from 0.
    pub block: usize,
    /// Which repeat of the block.
    pub repeat: usize,
    /// The condition.
    pub condition: Condition,
    /// The operator's seed (virtual participants).
    pub seed: u64,
    /// What the trial measured (completion time, success, drops, the display's SSE, …).
    pub metrics: TrialMetrics,
    /// The device trace, relative to the participant's folder.
    pub trace: String,
}

impl StudyRecord {
    /// The record of `trial` of `plan`, which measured `metrics` (its device trace at `trace`).
    fn of(plan: &Plan, trial: &Planned, seed: u64, metrics: TrialMetrics, trace: String) -> Self {
        StudyRecord {
            participant: plan.participant.id(),
            virtual_participant: matches!(plan.participant, Participant::Virtual { .. }),
            slot: plan.slot,
            index: trial.index,
            of: plan.schedule.len(),
            practice: trial.practice,
            block: trial.block,
            repeat: trial.repeat,
            condition: plan.conditions[trial.condition].clone(),
            seed,
            metrics,
            trace,
        }
    }
}

/// The participant's record file in their folder.
pub const RECORDS: &str = "records.jsonl";
/// The participant's plan in their folder.
pub const PLAN: &str = "plan.json";

/// Read a participant folder's plan.
pub fn read_plan(dir: &Path) -> Result<Plan, StudyError> {
    let path = dir.join(PLAN);
    let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
    serde_json::from_str(&text).map_err(|e| StudyError::Records {
        path,
        message: format!("not a study plan: {e}"),
    })
}

/// Read a participant folder's records, every one whole: a last line cut short (the process
/// ended while writing it) is dropped, and with `repair` cut from the file so that appending
/// goes on after the last whole record. Records must follow the schedule: record k is trial k.
pub fn read_records(dir: &Path, repair: bool) -> Result<Vec<StudyRecord>, StudyError> {
    let path = dir.join(RECORDS);
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(io_err(&path)(e)),
    };
    let mut records = Vec::new();
    let mut whole = 0usize;
    let mut start = 0usize;
    let mut line_no = 0usize;
    while let Some(nl) = bytes[start..].iter().position(|b| *b == b'\n') {
        line_no += 1;
        let line = &bytes[start..start + nl];
        let r: StudyRecord = serde_json::from_slice(line).map_err(|e| StudyError::Records {
            path: path.clone(),
            message: format!("line {line_no}: not a trial record: {e}"),
        })?;
        if r.index != records.len() {
            return Err(StudyError::Records {
                path: path.clone(),
                message: format!(
                    "line {line_no}: trial {} where trial {} was due",
                    r.index,
                    records.len()
                ),
            });
        }
        records.push(r);
        start += nl + 1;
        whole = start;
    }
    if whole < bytes.len() && repair {
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .map_err(io_err(&path))?;
        f.set_len(whole as u64).map_err(io_err(&path))?;
        f.sync_all().map_err(io_err(&path))?;
    }
    Ok(records)
}

/// What a study run is told as it goes: the participant's view (trial k of n, practice, break)
/// and, for the experimenter, the condition.
pub trait Observer {
    /// A trial is about to start.
    fn starting(&mut self, plan: &Plan, trial: &Planned);
    /// A trial ended and its record is on disk.
    fn finished(&mut self, plan: &Plan, record: &StudyRecord);
}

/// An observer that says nothing.
pub struct Quiet;

impl Observer for Quiet {
    fn starting(&mut self, _: &Plan, _: &Planned) {}
    fn finished(&mut self, _: &Plan, _: &StudyRecord) {}
}

/// How a study run starts.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The study folder (one subfolder per participant).
    pub out: PathBuf,
    /// Go on with a participant already started (without it, a started participant is refused).
    pub resume: bool,
    /// The row of the balanced Latin square (default: how many participants the study folder
    /// holds already).
    pub slot: Option<usize>,
}

/// A participant's study, started or resumed: their folder and plan.
#[derive(Debug, Clone)]
pub struct Started {
    /// The participant.
    pub participant: Participant,
    /// Their folder.
    pub dir: PathBuf,
    /// Their plan.
    pub plan: Plan,
}

/// What a study run did.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSummary {
    /// The participant's folder.
    pub dir: PathBuf,
    /// Trials on record before this run.
    pub before: usize,
    /// Trials on record now.
    pub done: usize,
    /// Trials in the schedule.
    pub of: usize,
}

/// The row of the next participant to start in the study folder `out`: how many participant
/// folders with a plan it holds, besides `own`.
fn next_slot(out: &Path, own: &str) -> Result<usize, StudyError> {
    let entries = match std::fs::read_dir(out) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(io_err(out)(e)),
    };
    let mut n = 0;
    for e in entries {
        let e = e.map_err(io_err(out))?;
        if e.file_name() != own && e.path().join(PLAN).is_file() {
            n += 1;
        }
    }
    Ok(n)
}

/// Write `bytes` to `path` whole or not at all (a temporary file renamed over it).
fn write_whole(path: &Path, bytes: &[u8]) -> Result<(), StudyError> {
    let tmp = path.with_extension("part");
    let mut f = std::fs::File::create(&tmp).map_err(io_err(&tmp))?;
    f.write_all(bytes).map_err(io_err(&tmp))?;
    f.sync_all().map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err(path))
}

/// Start a participant's study, or resume it: their plan read back (resuming, checked against
/// the protocol) or made and written (starting; the row of the square is the next free one
/// unless `opts.slot` gives it). Start participants one after another: the row counts the
/// folders there.
pub fn start(
    protocol: &Protocol,
    participant: &Participant,
    opts: &RunOptions,
) -> Result<Started, StudyError> {
    let (dir, plan) = open_plan(protocol, participant, opts)?;
    Ok(Started {
        participant: participant.clone(),
        dir,
        plan,
    })
}

fn open_plan(
    protocol: &Protocol,
    participant: &Participant,
    opts: &RunOptions,
) -> Result<(PathBuf, Plan), StudyError> {
    let id = participant.id();
    let dir = opts.out.join(&id);
    let started = dir.join(PLAN).is_file();
    let records = |dir: &Path| read_records(dir, false).map(|r| r.len());
    match (started, opts.resume) {
        (true, false) => {
            let done = records(&dir)?;
            Err(StudyError::Records {
                path: dir,
                message: format!(
                    "participant `{id}` has started this study ({done} trials on record): \
                     --resume goes on from the next trial"
                ),
            })
        }
        (false, true) => Err(StudyError::Records {
            path: dir,
            message: format!("participant `{id}` has not started: nothing to resume"),
        }),
        (true, true) => {
            let plan = read_plan(&dir)?;
            if plan.fingerprint != fingerprint(protocol) || plan.participant != *participant {
                return Err(StudyError::Records {
                    path: dir,
                    message: "the protocol (or the participant) differs from the one this \
                              participant started with: resume with the same protocol file"
                        .into(),
                });
            }
            Ok((dir, plan))
        }
        (false, false) => {
            let slot = match opts.slot {
                Some(s) => s,
                None => next_slot(&opts.out, &id)?,
            };
            std::fs::create_dir_all(dir.join("traces")).map_err(io_err(&dir))?;
            let plan = Plan {
                participant: participant.clone(),
                slot,
                protocol: protocol.clone(),
                fingerprint: fingerprint(protocol),
                conditions: protocol.conditions(),
                schedule: schedule(protocol, slot),
            };
            let json = serde_json::to_vec_pretty(&plan).map_err(|e| StudyError::Records {
                path: dir.join(PLAN),
                message: e.to_string(),
            })?;
            write_whole(&dir.join(PLAN), &json)?;
            Ok((dir, plan))
        }
    }
}

/// The participant seed a person's trials draw their remote with (see [`run_person`]).
pub const PERSON_SEED: u64 = 0;

/// The seed of a participant's repeat (practice trials draw their own): a virtual participant's
/// operator and remote, a person's remote ([`PERSON_SEED`]).
pub fn trial_seed(protocol: &Protocol, participant_seed: u64, trial: &Planned) -> u64 {
    let salt = if trial.practice {
        0x7072_6163_7469_6365 ^ ((trial.block as u64) << 32)
    } else {
        0
    };
    let mut r = crate::rng::SplitMix::new(
        participant_seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ protocol.seed.rotate_left(17)
            ^ salt
            ^ trial.repeat as u64,
    );
    r.next_u64() >> 1
}

/// Run (or go on with) a virtual participant's study: every trial of the schedule not yet on
/// record (at most `max_trials` of them), each appended and flushed to disk as it ends. `base`
/// gives the trials' other settings (its latency, predictor, display, operator and reality are
/// the study's).
pub fn run_virtual(
    started: &Started,
    scene: &Scene,
    model: &Model,
    base: &TrialConfig,
    max_trials: Option<usize>,
    observer: &mut dyn Observer,
) -> Result<RunSummary, StudyError> {
    let (participant, dir, plan) = (&started.participant, &started.dir, &started.plan);
    let protocol = &plan.protocol;
    let Participant::Virtual { seed, .. } = participant else {
        return Err(StudyError::Participant(format!(
            "{}: a person operates through the page ([`run_person`])",
            participant.id()
        )));
    };
    let operator = participant.operator()?;
    let reality = protocol.reality().map_err(|e| StudyError::Protocol {
        path: PathBuf::from(&protocol.name),
        message: e.to_string(),
    })?;
    let (before, path, mut file) = open_records(dir)?;
    let of = plan.schedule.len();
    let mut done = before;
    for trial in plan.schedule.iter().skip(before) {
        if max_trials.is_some_and(|m| done - before >= m) {
            break;
        }
        observer.starting(plan, trial);
        let condition = &plan.conditions[trial.condition];
        let seed = trial_seed(protocol, *seed, trial);
        let cfg = TrialConfig {
            latency_ms: condition.latency_ms,
            filter: condition.predictor.clone(),
            display: condition.display,
            reality,
            operator: OperatorConfig { seed, ..operator },
            ..base.clone()
        };
        let result = run_trial(scene, model, &cfg).map_err(|source| StudyError::Trial {
            index: trial.index,
            source,
        })?;
        let trace = format!("traces/trial-{:04}.csv", trial.index);
        write_whole(&dir.join(&trace), hand_csv(&result).as_bytes())?;
        let record = StudyRecord::of(plan, trial, seed, result.metrics, trace);
        append(&mut file, &path, &record)?;
        done += 1;
        observer.finished(plan, &record);
    }
    Ok(RunSummary {
        dir: dir.clone(),
        before,
        done,
        of,
    })
}

/// A participant's record file opened to append after its last whole record (a torn last line
/// cut off): how many it holds, its path, the file.
fn open_records(dir: &Path) -> Result<(usize, PathBuf, std::fs::File), StudyError> {
    let before = read_records(dir, true)?.len();
    let path = dir.join(RECORDS);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(io_err(&path))?;
    Ok((before, path, file))
}

/// Append `record` to the record file `file` (at `path`) as one line, and flush it to disk.
fn append(file: &mut std::fs::File, path: &Path, record: &StudyRecord) -> Result<(), StudyError> {
    let mut line = serde_json::to_vec(record).map_err(|e| StudyError::Records {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    line.push(b'\n');
    file.write_all(&line).map_err(io_err(path))?;
    file.sync_data().map_err(io_err(path))
}

/// What a person's trials run with: the page they see and operate through, and the two sites'
/// settings (each trial's latency, predictor and display are the condition's).
pub struct PersonSetup<'a> {
    /// The page's server: it shows the participant the trial, the breaks and the end.
    pub server: &'a crate::vr::server::MjpegServer,
    /// The page's input, which the server feeds.
    pub input: &'a crate::haptics::browser::BrowserInput,
    /// The person's device for a trial, made fresh for each, given the hand angles of the arm's
    /// home (`None`: the page's input, the hand starting there); an Omni, a gamepad, a 3D mouse,
    /// or a recorded trace for tests.
    pub device: Option<&'a DeviceMaker<'a>>,
    /// The remote site.
    pub remote: crate::session::RemoteSiteConfig,
    /// The operator site (its predictor and horizon are set per condition).
    pub operator: crate::session::OperatorSiteConfig,
}

/// Makes a person's device for each trial.
pub type DeviceMaker<'a> = dyn Fn([f64; 3]) -> Result<Box<dyn crate::haptics::HapticDevice>, crate::haptics::HapticError>
    + 'a;

/// What a live trial measures of the station as it runs: the display's SSE and the drops.
#[derive(Default)]
struct LiveMeasure {
    sse_deg2: f64,
    frames: usize,
    drops: usize,
    grasped: bool,
}

/// The measure, and the scene's mapping from the arm shown back to the hand angles it implies.
struct Measuring<'m>(&'m mut LiveMeasure, &'m crate::sim::scene::Mapping);

impl<T: crate::net::transport::Transport> crate::session::StationObserver<T> for Measuring<'_> {
    fn station(
        &mut self,
        _t: f64,
        station: &crate::session::station::Station<T>,
        tick: &crate::session::station::Tick,
    ) -> Result<(), crate::session::ObserverError> {
        let m = &mut *self.0;
        let (Some(hand), Some(state)) = (
            tick.hand.as_ref(),
            station.site().latest().and_then(|d| d.state.as_ref()),
        ) else {
            return Ok(());
        };
        if tick.shown {
            m.frames += 1;
            // As the trials measure it: the hand against the hand angles the arm shown implies.
            let implied = self.1.hand_for(&state.arm_q);
            m.sse_deg2 += hand
                .joints
                .iter()
                .zip(&implied)
                .map(|(h, s)| (h - s).to_degrees().powi(2))
                .sum::<f64>();
        }
        // A grasp lost while the person still holds the gripper closed: the object dropped.
        if m.grasped && !state.grasped && hand.buttons & 1 == 1 {
            m.drops += 1;
        }
        m.grasped = state.grasped;
        Ok(())
    }

    fn event(
        &mut self,
        _: f64,
        _: &crate::session::Event,
    ) -> Result<(), crate::session::ObserverError> {
        Ok(())
    }
}

/// Run (or go on with) a person's study through the page: each trial a live session at the
/// condition's latency, predictor and display, operated from the page (`--operator browser`),
/// ended when the display shows the task done ([`crate::human::task::TaskJudge`]) or at the
/// protocol's `trial_timeout_s`; the page shows the participant only "trial k of n", practice,
/// the breaks and the end. Each record is appended and flushed as the trial ends.
pub fn run_person(
    started: &Started,
    scene: &Scene,
    model: &Model,
    setup: &PersonSetup<'_>,
    max_trials: Option<usize>,
    observer: &mut dyn Observer,
) -> Result<RunSummary, StudyError> {
    use crate::haptics::browser::BrowserDevice;
    use crate::session::live;
    use crate::session::station::{OperatorDevice, StationOptions, StationParts};
    let (dir, plan) = (&started.dir, &started.plan);
    let protocol = &plan.protocol;
    let live_err = |index: usize| {
        move |e: crate::session::SessionError| StudyError::Trial {
            index,
            source: TrialError::Session(e),
        }
    };
    let arm_err = |e| StudyError::Participant(format!("the scene's arm: {e}"));
    let home = crate::sim::drive::Drive::new(scene, model)
        .map_err(arm_err)?
        .home_view();
    // A fresh one each trial (it keeps when it saw the task done).
    let judge = crate::human::task::TaskJudge::new(scene, model, PERSON_HOME_TOLERANCE_RAD)
        .map_err(arm_err)?;
    let reality = protocol.reality().map_err(|e| StudyError::Protocol {
        path: PathBuf::from(&protocol.name),
        message: e.to_string(),
    })?;
    let (before, path, mut file) = open_records(dir)?;
    let of = plan.schedule.len();
    let notice = |text: String| setup.server.set_notice(&text);
    // The first trial waits for the participant's page.
    if setup.input.counts().connections == 0 {
        println!("waiting for the participant to open {}", setup.server.url());
    }
    while setup.input.counts().connections == 0 && !crate::session::live::stopped() {
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let mut done = before;
    for trial in plan.schedule.iter().skip(before) {
        if max_trials.is_some_and(|m| done - before >= m) || crate::session::live::stopped() {
            break;
        }
        if trial.break_before && protocol.break_s > 0.0 {
            notice(format!(
                "Break. The next trial starts in {:.0} s.",
                protocol.break_s
            ));
            std::thread::sleep(std::time::Duration::from_secs_f64(protocol.break_s));
        }
        let name = if trial.practice {
            format!("Practice trial (trial {} of {of})", trial.index + 1)
        } else {
            format!("Trial {} of {of}", trial.index + 1)
        };
        if protocol.ready_s > 0.0 {
            let first = if trial.index == before {
                format!("{}\n", protocol.instructions.trim())
            } else {
                String::new()
            };
            notice(format!(
                "{first}{name} starts in {:.0} s.",
                protocol.ready_s
            ));
            std::thread::sleep(std::time::Duration::from_secs_f64(protocol.ready_s));
        }
        notice(format!("{name}: go."));
        observer.starting(plan, trial);
        let condition = &plan.conditions[trial.condition];
        // The remote as the protocol's reality draws it for this repeat: every person meets the
        // same remotes (the draw depends on the protocol's seed and the repeat, not on who
        // operates), as virtual participants of one seed do. Its pushes and link jitter are the
        // trials' only: a live link has its own.
        let seed = trial_seed(protocol, PERSON_SEED, trial);
        let drawn = reality.draw(seed, scene.arm.joints.len());
        let remote_scene = (!drawn.is_none()).then(|| drawn.apply(scene));
        let remote = crate::session::RemoteSiteConfig {
            joint_offsets_rad: drawn.joint_offsets_rad.clone(),
            ..setup.remote.clone()
        };
        let fps = setup.operator.fps;
        let operator = crate::session::OperatorSiteConfig {
            filter: condition.predictor.clone(),
            horizon_s: crate::filters::Horizon::from_latency_ms(condition.latency_ms, fps)
                .seconds(),
            ..setup.operator.clone()
        };
        let link = |seed: u64| crate::net::transport::NetemConfig {
            delay_ms: condition.latency_ms / 2.0,
            seed,
            ..Default::default()
        };
        let options = StationOptions {
            display: condition.display,
            vr: true,
            head: false,
        };
        let parts = StationParts::build(scene, model, &options, setup.remote.video.is_some())
            .map_err(live_err(trial.index))?;
        let device = OperatorDevice::Device(match setup.device {
            Some(make) => {
                make(home).map_err(|e| StudyError::Participant(format!("the device: {e}")))?
            }
            None => Box::new(BrowserDevice::new(setup.input.clone(), home)),
        });
        let trace = format!("traces/trial-{:04}.csv", trial.index);
        let trace_path = dir.join(&trace);
        let out: Box<dyn std::io::Write + Send> = Box::new(std::io::BufWriter::new(
            std::fs::File::create(&trace_path).map_err(io_err(&trace_path))?,
        ));
        let recording = crate::haptics::TraceWriter::new(out, trace_path);
        let mut measure = LiveMeasure::default();
        let view = scene.view_mapping();
        let outputs = live::Outputs {
            parts,
            vr_server: Some(setup.server),
            record: Some(recording),
            observer: Some(Box::new(Measuring(&mut measure, &view))),
            judge: Some(judge.clone()),
            ..Default::default()
        };
        let (_, o) = live::run_session(
            remote_scene.as_ref().unwrap_or(scene),
            model,
            &crate::session::robot::RobotSpec::Twin,
            &remote,
            &operator,
            device,
            &link(2 * trial.index as u64 + 1),
            &link(2 * trial.index as u64 + 2),
            None,
            protocol.trial_timeout_s,
            outputs,
            None,
        )
        .map_err(live_err(trial.index))?;
        if crate::session::live::stopped() {
            // Ctrl-C in the middle of the trial: it is not a trial the participant finished.
            break;
        }
        let metrics = TrialMetrics {
            completion_s: o.task_done_s,
            success: o.task_placed,
            submovements: 0,
            aims: 0,
            frames: o.shown as usize,
            frames_lost: o.skipped as usize,
            frames_repaired: o.video.repaired as usize,
            frames_concealed: o.video.concealed as usize,
            rtt_ms: o.rtt_ms.median,
            rejected: o.rejected,
            compute_ms: 0.0,
            sse_deg2: measure.sse_deg2,
            drops: measure.drops,
            knocked_over: false,
            glass_to_glass_ms: o.glass_to_glass_ms.median,
            horizon_ms: operator.horizon_s * 1e3,
            ghost_arm_deg: None,
            ghost_object_mm: None,
            ghost_arm_p95_deg: None,
            ghost_corrections: None,
            ghost_fallbacks: None,
            ghost_wrong_acts: None,
            ghost_adopted: None,
        };
        let record = StudyRecord::of(plan, trial, seed, metrics, trace);
        append(&mut file, &path, &record)?;
        done += 1;
        observer.finished(plan, &record);
    }
    if done == of {
        notice("The end. Thank you!".into());
    }
    Ok(RunSummary {
        dir: dir.clone(),
        before,
        done,
        of,
    })
}

/// How near its home pose a person must bring the arm for the task to count as done, radians
/// in each of its three mapped angles (coarser than the scripted operator's 0.05: people park
/// the arm, they do not servo it).
pub const PERSON_HOME_TOLERANCE_RAD: f64 = 0.15;

/// The operator's hand every 10 ms as CSV (`t,q1,q2,q3`, seconds and radians): the device trace
/// of a virtual participant's trial.
fn hand_csv(result: &TrialResult) -> String {
    let mut s = String::from("t,q1,q2,q3\n");
    for (t, q) in &result.hand {
        s.push_str(&format!("{t:.3},{:.6},{:.6},{:.6}\n", q[0], q[1], q[2]));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn protocol(text: &str) -> Result<Protocol, StudyError> {
        Protocol::from_toml(text, Path::new("test.toml"))
    }

    #[test]
    fn the_square_is_balanced_for_even_and_odd_sizes() {
        for n in 1..=9 {
            let rows = balanced_latin_square(n);
            assert_eq!(rows.len(), if n % 2 == 0 { n } else { 2 * n }, "n = {n}");
            for pos in 0..n {
                // Every condition in every position equally often.
                let mut seen = vec![0usize; n];
                for r in &rows {
                    seen[r[pos]] += 1;
                }
                assert!(
                    seen.iter().all(|&s| s == rows.len() / n),
                    "n = {n}: {seen:?}"
                );
            }
            if n > 1 {
                // Every ordered pair (a then b) equally often.
                let mut follows = vec![vec![0usize; n]; n];
                for r in &rows {
                    for w in r.windows(2) {
                        follows[w[0]][w[1]] += 1;
                    }
                }
                let want = rows.len() * (n - 1) / (n * (n - 1));
                for (a, row) in follows.iter().enumerate() {
                    for (b, &c) in row.iter().enumerate() {
                        assert_eq!(c, if a == b { 0 } else { want }, "n = {n}: {a} then {b}");
                    }
                }
            }
        }
        assert_eq!(balanced_latin_square(4)[0], vec![0, 1, 3, 2]);
    }

    #[test]
    fn a_protocol_is_checked_and_its_schedule_follows_the_square() {
        let p = protocol(
            "name = \"t\"\nrepeats = 3\npractice = 1\n[conditions]\nlatency_ms = [0, 400]\npredictor = [\"hold\", \"sg-lkf\"]\n",
        )
        .unwrap();
        let c = p.conditions();
        assert_eq!(c.len(), 4);
        assert_eq!(c[1].label(), "400 ms hold");
        let s = schedule(&p, 1);
        assert_eq!(s.len(), 16);
        let order: Vec<usize> = s.iter().step_by(4).map(|t| t.condition).collect();
        assert_eq!(order, balanced_latin_square(4)[1]);
        assert!(s[0].practice && !s[1].practice && s[4].practice);
        assert!(!s[0].break_before && s[4].break_before && !s[5].break_before);
        for (text, says) in [
            ("name = \"t\"\n[conditions]\nlatency_ms = [0]\npredictor = [\"nope\"]\n", "conditions.predictor"),
            ("name = \"t\"\nrepeats = 0\n[conditions]\nlatency_ms = [0]\npredictor = [\"hold\"]\n", "repeats"),
            ("name = \"t\"\n[conditions]\nlatency_ms = [-1]\npredictor = [\"hold\"]\n", "latency_ms"),
            ("name = \"t\"\nrepeat = 3\n[conditions]\nlatency_ms = [0]\npredictor = [\"hold\"]\n", "repeat"),
            ("name = \"t\"\n[conditions]\nlatency_ms = [0]\npredictor = [\"hold\"]\ndisplay = [\"tv\"]\n", "conditions.display"),
            ("name = \"t\"\nreality = \"wild\"\n[conditions]\nlatency_ms = [0]\npredictor = [\"hold\"]\n", "reality"),
        ] {
            let e = protocol(text).unwrap_err().to_string();
            assert!(e.starts_with("protocol test.toml: ") && e.contains(says), "{e}");
        }
    }

    #[test]
    fn participants_parse_and_bad_ones_are_refused() {
        let v = Participant::parse("virtual:shaped:7").unwrap();
        assert_eq!(v.id(), "virtual-shaped-7");
        assert!(v.operator().unwrap().stroke_timing);
        assert_eq!(Participant::parse("P07").unwrap().id(), "P07");
        for bad in [
            "",
            "../x",
            "virtual:nobody:1",
            "virtual:shaped:x",
            "virtual:shaped",
        ] {
            assert!(Participant::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn repeats_share_their_seed_across_conditions_and_practice_draws_its_own() {
        let p = protocol(
            "name = \"t\"\nrepeats = 2\npractice = 1\n[conditions]\nlatency_ms = [0, 400]\npredictor = [\"hold\"]\n",
        )
        .unwrap();
        let s = schedule(&p, 0);
        let seed = |i: usize| trial_seed(&p, 3, &s[i]);
        // Blocks: [practice, r0, r1] × 2.
        assert_eq!(seed(1), seed(4));
        assert_eq!(seed(2), seed(5));
        assert_ne!(seed(1), seed(2));
        assert_ne!(seed(0), seed(3));
        assert_ne!(seed(0), seed(1));
    }
}
