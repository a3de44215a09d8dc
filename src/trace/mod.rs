//! Recorded operator motion: loading, checking and resampling traces.
//!
//! Three formats (see [`TraceFormat`]):
//! - **csv**, the project's own: `t,q1,q2,q3[,x,y,z][,buttons]` (seconds, radians, metres, a
//!   button bit mask), comma-separated, with an optional header line starting with `t`; lines
//!   starting with `#` are comments;
//! - **mvp360**, head orientation from a VR headset (MultiViewpoint360, Corbillon et al.,
//!   MMSys 2018): `timestamp viewpoint w x y z`, a unit quaternion in Unity's y-up frame,
//!   turned into heading, pitch and roll (decomposed Y, then X, then Z) and fed to the predictors
//!   as the three joint angles;
//! - **kinesis**, reach-to-grasp index and thumb markers (kinesis R package, Campagnoli): the
//!   hand point (midway between index and thumb) is scaled into the Omni's workspace and turned
//!   into Omni joint angles by inverse kinematics, giving a haptic-like trace with a real stylus
//!   path ([`kinesis`]).
//!
//! Every loader checks its input and reports the file, line and column of what is wrong. Time
//! must increase strictly. A step longer than `max_gap_s` splits the trace into segments:
//! nothing is interpolated or predicted across a gap. [`Trace::resample`] then puts each
//! segment on a uniform frame clock by linear interpolation.

pub mod kinesis;
pub mod mvp360;

use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::filters::{Angles, Sample};

/// One sample of a trace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceSample {
    /// Time, seconds.
    pub t: f64,
    /// Joint angles, radians.
    pub q: Angles,
    /// Stylus position, metres, where the trace has one.
    pub stylus: Option<[f64; 3]>,
    /// Button bit mask, where the trace has one.
    pub buttons: Option<u32>,
}

impl TraceSample {
    /// As a predictor's sample.
    pub fn sample(&self) -> Sample {
        Sample {
            t: self.t,
            q: self.q,
            stylus: self.stylus,
        }
    }
}

/// A stretch of a trace without gaps.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Segment {
    /// The samples, in strictly increasing time.
    pub samples: Vec<TraceSample>,
}

impl Segment {
    /// Duration from the first to the last sample, seconds.
    pub fn duration(&self) -> f64 {
        match (self.samples.first(), self.samples.last()) {
            (Some(a), Some(b)) => b.t - a.t,
            _ => 0.0,
        }
    }
}

/// A loaded trace: gap-free segments of samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    /// Where it came from.
    pub path: PathBuf,
    /// Its format.
    pub format: TraceFormat,
    /// Gap-free stretches, in time order.
    pub segments: Vec<Segment>,
    /// How many gaps split it.
    pub gaps: usize,
    /// Samples left out (occluded markers, single-sample segments).
    pub dropped: usize,
}

/// The trace formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TraceFormat {
    /// Decide from the first line.
    Auto,
    /// `t,q1,q2,q3[,x,y,z][,buttons]`.
    Csv,
    /// MultiViewpoint360 head-orientation quaternions.
    Mvp360,
    /// kinesis reach-to-grasp markers, retargeted to the Omni.
    Kinesis,
}

impl fmt::Display for TraceFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            TraceFormat::Auto => "auto",
            TraceFormat::Csv => "csv",
            TraceFormat::Mvp360 => "mvp360",
            TraceFormat::Kinesis => "kinesis",
        })
    }
}

/// Errors of trace loading; each names the file and, where there is one, the line and column.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TraceError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A line is malformed.
    #[error("{path}:{line}:{column}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// 1-based column (field) number.
        column: usize,
        /// What is wrong.
        message: String,
    },
    /// The file holds no samples.
    #[error("{path}: no samples")]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// A loading option is out of its domain.
    #[error("invalid trace option: {0}")]
    Option(String),
}

/// Options of trace loading.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoadOptions {
    /// A step between samples longer than this splits the trace, seconds (default: 0.1).
    pub max_gap_s: f64,
    /// How reach-to-grasp traces are retargeted into the Omni's workspace.
    pub kinesis: kinesis::Retarget,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            max_gap_s: 0.1,
            kinesis: kinesis::Retarget::default(),
        }
    }
}

/// A parse error at a place (file, 1-based line and column).
pub fn parse_err(
    path: &Path,
    line: usize,
    column: usize,
    message: impl Into<String>,
) -> TraceError {
    TraceError::Parse {
        path: path.to_path_buf(),
        line,
        column,
        message: message.into(),
    }
}

/// Parse one numeric field, finite; errors name the place.
pub fn number(path: &Path, line: usize, column: usize, field: &str) -> Result<f64, TraceError> {
    let v: f64 = field.trim().parse().map_err(|_| {
        parse_err(
            path,
            line,
            column,
            format!("`{}` is not a number", crate::text::excerpt(field.trim())),
        )
    })?;
    if !v.is_finite() {
        return Err(parse_err(
            path,
            line,
            column,
            format!(
                "`{}` is not a finite number",
                crate::text::excerpt(field.trim())
            ),
        ));
    }
    Ok(v)
}

/// Collects samples into segments, checking time order and splitting at gaps.
pub(crate) struct Segmenter<'a> {
    path: &'a Path,
    max_gap: f64,
    segments: Vec<Segment>,
    current: Segment,
    last: Option<(f64, usize)>,
    gaps: usize,
}

impl<'a> Segmenter<'a> {
    pub(crate) fn new(path: &'a Path, max_gap: f64) -> Self {
        Segmenter {
            path,
            max_gap,
            segments: Vec::new(),
            current: Segment::default(),
            last: None,
            gaps: 0,
        }
    }

    /// Add a sample read at `line`; `time_column` names the time field in errors.
    pub(crate) fn push(
        &mut self,
        s: TraceSample,
        line: usize,
        time_column: usize,
    ) -> Result<(), TraceError> {
        if let Some((t, l)) = self.last {
            if s.t <= t {
                return Err(parse_err(
                    self.path,
                    line,
                    time_column,
                    format!("time {} does not increase (line {l} has {t})", s.t),
                ));
            }
            if s.t - t > self.max_gap {
                self.gaps += 1;
                self.split();
            }
        }
        self.last = Some((s.t, line));
        self.current.samples.push(s);
        Ok(())
    }

    /// End the current segment (at a gap, or where the source starts a new recording).
    pub(crate) fn split(&mut self) {
        if !self.current.samples.is_empty() {
            self.segments.push(std::mem::take(&mut self.current));
        }
    }

    /// Samples in the current segment.
    pub(crate) fn current_len(&self) -> usize {
        self.current.samples.len()
    }

    /// Replace the angles of the last sample pushed (used to unwrap angles).
    pub(crate) fn set_last_q(&mut self, q: Angles) {
        if let Some(s) = self.current.samples.last_mut() {
            s.q = q;
        }
    }

    /// Forget the last time, so the next sample may start anew (a new trial).
    pub(crate) fn restart(&mut self) {
        self.split();
        self.last = None;
    }

    pub(crate) fn finish(mut self, format: TraceFormat) -> Result<Trace, TraceError> {
        self.split();
        let total: usize = self.segments.iter().map(|s| s.samples.len()).sum();
        if total == 0 {
            return Err(TraceError::Empty {
                path: self.path.to_path_buf(),
            });
        }
        let mut dropped = 0;
        self.segments.retain(|s| {
            let keep = s.samples.len() >= 2;
            if !keep {
                dropped += s.samples.len();
            }
            keep
        });
        Ok(Trace {
            path: self.path.to_path_buf(),
            format,
            segments: self.segments,
            gaps: self.gaps,
            dropped,
        })
    }
}

/// Read a trace file in the given format (or detected from its first line).
pub fn load(path: &Path, format: TraceFormat, opts: &LoadOptions) -> Result<Trace, TraceError> {
    if opts.max_gap_s.is_nan() || opts.max_gap_s <= 0.0 {
        return Err(TraceError::Option(format!(
            "max_gap_s must be > 0 (got {})",
            opts.max_gap_s
        )));
    }
    let text = std::fs::read_to_string(path).map_err(|source| TraceError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let format = match format {
        TraceFormat::Auto => detect(&text),
        f => f,
    };
    match format {
        TraceFormat::Csv | TraceFormat::Auto => parse_csv(path, &text, opts),
        TraceFormat::Mvp360 => mvp360::parse(path, &text, opts),
        TraceFormat::Kinesis => kinesis::parse(path, &text, opts),
    }
}

/// The format a text is in, judging by its first non-empty line.
pub fn detect(text: &str) -> TraceFormat {
    let first = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
    let words: Vec<&str> = first.split_whitespace().collect();
    if words.first() == Some(&"timestamp") && words.contains(&"viewpoint") {
        TraceFormat::Mvp360
    } else if first.contains("trialN") && first.contains("globalTime") {
        TraceFormat::Kinesis
    } else {
        TraceFormat::Csv
    }
}

/// Parse the project's CSV format.
pub fn parse_csv(path: &Path, text: &str, opts: &LoadOptions) -> Result<Trace, TraceError> {
    let mut seg = Segmenter::new(path, opts.max_gap_s);
    let mut width: Option<usize> = None;
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let l = raw.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = l.split(',').collect();
        if width.is_none() && fields[0].trim().eq_ignore_ascii_case("t") {
            // Header line.
            width = Some(fields.len());
            check_width(path, line, fields.len())?;
            continue;
        }
        check_width(path, line, fields.len())?;
        if let Some(w) = width {
            if w != fields.len() {
                return Err(parse_err(
                    path,
                    line,
                    fields.len().min(w) + 1,
                    format!(
                        "expected {w} columns like the first line, found {}",
                        fields.len()
                    ),
                ));
            }
        }
        width = Some(fields.len());
        let t = number(path, line, 1, fields[0])?;
        let mut q = [0.0; 3];
        for k in 0..3 {
            q[k] = number(path, line, k + 2, fields[k + 1])?;
        }
        let stylus = if fields.len() >= 7 {
            let mut p = [0.0; 3];
            for k in 0..3 {
                p[k] = number(path, line, k + 5, fields[k + 4])?;
            }
            Some(p)
        } else {
            None
        };
        let buttons = if fields.len() == 5 || fields.len() == 8 {
            let c = fields.len();
            let b: u32 = fields[c - 1].trim().parse().map_err(|_| {
                parse_err(
                    path,
                    line,
                    c,
                    format!(
                        "`{}` is not a button mask (an unsigned integer)",
                        fields[c - 1].trim()
                    ),
                )
            })?;
            Some(b)
        } else {
            None
        };
        seg.push(
            TraceSample {
                t,
                q,
                stylus,
                buttons,
            },
            line,
            1,
        )?;
    }
    seg.finish(TraceFormat::Csv)
}

fn check_width(path: &Path, line: usize, n: usize) -> Result<(), TraceError> {
    if matches!(n, 4 | 5 | 7 | 8) {
        Ok(())
    } else {
        Err(parse_err(
            path,
            line,
            n.min(8) + 1,
            format!("expected 4, 5, 7 or 8 columns (t,q1,q2,q3[,x,y,z][,buttons]), found {n}"),
        ))
    }
}

/// Write a trace in the project's CSV format (with a header).
pub fn write_csv(trace: &Trace, w: &mut impl std::io::Write) -> std::io::Result<()> {
    let has_stylus = trace
        .segments
        .iter()
        .flat_map(|s| &s.samples)
        .all(|s| s.stylus.is_some());
    let has_buttons = trace
        .segments
        .iter()
        .flat_map(|s| &s.samples)
        .all(|s| s.buttons.is_some());
    write!(w, "t,q1,q2,q3")?;
    if has_stylus {
        write!(w, ",x,y,z")?;
    }
    if has_buttons {
        write!(w, ",buttons")?;
    }
    writeln!(w)?;
    for s in trace.segments.iter().flat_map(|s| &s.samples) {
        write!(w, "{},{},{},{}", s.t, s.q[0], s.q[1], s.q[2])?;
        if let (true, Some(p)) = (has_stylus, s.stylus) {
            write!(w, ",{},{},{}", p[0], p[1], p[2])?;
        }
        if let (true, Some(b)) = (has_buttons, s.buttons) {
            write!(w, ",{b}")?;
        }
        writeln!(w)?;
    }
    Ok(())
}

fn lerp(a: f64, b: f64, u: f64) -> f64 {
    a + (b - a) * u
}

impl Trace {
    /// Number of samples over all segments.
    pub fn len(&self) -> usize {
        self.segments.iter().map(|s| s.samples.len()).sum()
    }

    /// Whether the trace holds no sample.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Total duration of the segments, seconds.
    pub fn duration(&self) -> f64 {
        self.segments.iter().map(Segment::duration).sum()
    }

    /// The trace on a uniform clock of `fps` frames per second: each segment is sampled at
    /// t0 + k/fps (k = 0, 1, … while within the segment) by linear interpolation between the
    /// samples around each instant; buttons hold their last value. Segments shorter than one
    /// frame keep a single sample.
    pub fn resample(&self, fps: f64) -> Result<Trace, TraceError> {
        if !(fps > 0.0 && fps.is_finite()) {
            return Err(TraceError::Option(format!("fps must be > 0 (got {fps})")));
        }
        let dt = 1.0 / fps;
        let mut segments = Vec::with_capacity(self.segments.len());
        for seg in &self.segments {
            let s = &seg.samples;
            let (Some(first), Some(last)) = (s.first(), s.last()) else {
                continue;
            };
            let n = ((last.t - first.t) / dt + 1e-9).floor() as usize + 1;
            let mut out = Vec::with_capacity(n);
            let mut i = 0;
            for k in 0..n {
                let t = first.t + k as f64 * dt;
                while i + 1 < s.len() && s[i + 1].t < t {
                    i += 1;
                }
                let a = &s[i];
                let b = if i + 1 < s.len() { &s[i + 1] } else { a };
                let u = if b.t > a.t {
                    ((t - a.t) / (b.t - a.t)).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let q = [
                    lerp(a.q[0], b.q[0], u),
                    lerp(a.q[1], b.q[1], u),
                    lerp(a.q[2], b.q[2], u),
                ];
                let stylus = match (a.stylus, b.stylus) {
                    (Some(pa), Some(pb)) => Some([
                        lerp(pa[0], pb[0], u),
                        lerp(pa[1], pb[1], u),
                        lerp(pa[2], pb[2], u),
                    ]),
                    _ => None,
                };
                let buttons = if u >= 1.0 { b.buttons } else { a.buttons };
                out.push(TraceSample {
                    t,
                    q,
                    stylus,
                    buttons,
                });
            }
            segments.push(Segment { samples: out });
        }
        Ok(Trace {
            path: self.path.clone(),
            format: self.format,
            segments,
            gaps: self.gaps,
            dropped: self.dropped,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn csv(text: &str) -> Result<Trace, TraceError> {
        parse_csv(Path::new("m.csv"), text, &LoadOptions::default())
    }

    #[test]
    fn reads_all_widths() {
        let t = csv("t,q1,q2,q3\n0,0.1,0.2,0.3\n0.01,0.1,0.2,0.3\n").unwrap();
        assert_eq!(t.len(), 2);
        let t = csv("0,1,2,3,4,5,6,1\n0.01,1,2,3,4,5,6,0\n").unwrap();
        assert_eq!(t.segments[0].samples[0].stylus, Some([4.0, 5.0, 6.0]));
        assert_eq!(t.segments[0].samples[1].buttons, Some(0));
    }

    #[test]
    fn errors_name_line_and_column() {
        let e = csv("t,q1,q2,q3\n0,0.1,0.2,0.3\n0.1,0.1,abc,0.3\n")
            .unwrap_err()
            .to_string();
        assert_eq!(e, "m.csv:3:3: `abc` is not a number");
        let e = csv("0,0.1,0.2\n").unwrap_err().to_string();
        assert!(
            e.starts_with("m.csv:1:4: expected 4, 5, 7 or 8 columns"),
            "{e}"
        );
        let e = csv("0,0,0,0\n0.1,0,0,0\n0.05,0,0,0\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("m.csv:3:1: time 0.05 does not increase"),
            "{e}"
        );
        let e = csv("0,0,0,nan\n").unwrap_err().to_string();
        assert_eq!(e, "m.csv:1:4: `nan` is not a finite number");
        assert!(matches!(csv("# nothing\n"), Err(TraceError::Empty { .. })));
        let e = csv("0,0,0,0\n0.01,0,0,0,1\n").unwrap_err().to_string();
        assert!(e.contains("m.csv:2:"), "{e}");
    }

    #[test]
    fn gaps_split_segments_and_resampling_is_uniform() {
        let t = csv("0,0,0,0\n0.05,1,0,0\n0.1,2,0,0\n1.0,0,0,0\n1.05,0,1,0\n").unwrap();
        assert_eq!(t.segments.len(), 2);
        assert_eq!(t.gaps, 1);
        let r = t.resample(40.0).unwrap();
        let s = &r.segments[0].samples;
        assert_eq!(s.len(), 5);
        assert!((s[1].t - 0.025).abs() < 1e-12 && (s[1].q[0] - 0.5).abs() < 1e-12);
        assert!((s[4].q[0] - 2.0).abs() < 1e-12);
    }

    #[test]
    fn csv_round_trip() {
        let t = csv("t,q1,q2,q3,x,y,z,buttons\n0,0.1,0.2,0.3,1,2,3,1\n0.01,0.1,0.25,0.3,1,2,3,0\n")
            .unwrap();
        let mut out = Vec::new();
        write_csv(&t, &mut out).unwrap();
        let back = csv(std::str::from_utf8(&out).unwrap()).unwrap();
        assert_eq!(t.segments, back.segments);
    }
}
