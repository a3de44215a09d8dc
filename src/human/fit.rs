//! The kinematics of recorded motion, measured the same way for a person and for the scripted
//! operator: its movements, their durations against their difficulty (Fitts' law), their
//! velocity profiles, how successive sub-movements blend, and how long the hand dwells between
//! movements. `teletwin operator fit` measures the shared reach-to-grasp recordings with it and
//! derives the operator model's defaults ([`Fit::from_kinematics`]); `teletwin operator check`
//! measures the operator's own motion with it, beside the person's.
//!
//! The method, on a trace of Omni joint angles (radians), each segment resampled to 100 Hz:
//! 1. the angles are smoothed by a 70 ms moving average (edges held), and the joint-space speed
//!    is the norm of their central differences;
//! 2. a **movement** is a run of speed above `rest_rad_s` lasting at least `min_move_s`, runs
//!    less than `merge_gap_s` apart being one; its amplitude is the joint-space distance between
//!    its ends, its mean speed its path length over its duration;
//! 3. **sub-movements** are the speed peaks of a movement above 30 % of its largest, two peaks
//!    being one unless the speed between them falls below 80 % of the smaller; a **junction** is
//!    the speed minimum between two sub-movements, as a fraction of the smaller peak (0: the hand
//!    stopped; near 1: one stroke);
//! 4. movements longer than `large_rad` are **large**; they are split into two classes by the
//!    sign of their displacement along the principal axis of all large displacements (for the
//!    reach-to-grasp data: reaches to the object and movements away from it), and the small ones
//!    are the **corrective** class, which aims at the same targets as the reaches;
//! 5. each class's **effective width** is W_e = 4.133·σ, σ the spread of its end points along its
//!    mean direction (MacKenzie 1992; ISO 9241-9; for the corrective class, the reaches' σ), its
//!    index of difficulty ID = log2(1 + A/W_e) per movement (Shannon form), and Fitts' law
//!    T = a + b·ID is fitted by least squares over all movements;
//! 6. the **dwell** is the time between the end of a large movement and the start of the next
//!    large one in the same segment (for reach-to-grasp: the grasp).

use serde::{Deserialize, Serialize};

use super::profile::Shape;
use crate::trace::Trace;

/// How movements are found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MeasureConfig {
    /// Joint-space speed above which the hand moves, rad/s (default 0.05).
    pub rest_rad_s: f64,
    /// Shortest movement, seconds (default 0.1).
    pub min_move_s: f64,
    /// Runs closer than this are one movement, seconds (default 0.05).
    pub merge_gap_s: f64,
    /// Amplitude above which a movement is large, radians (default 0.2).
    pub large_rad: f64,
}

impl Default for MeasureConfig {
    fn default() -> Self {
        MeasureConfig {
            rest_rad_s: 0.05,
            min_move_s: 0.1,
            merge_gap_s: 0.05,
            large_rad: 0.2,
        }
    }
}

/// One movement.
#[derive(Debug, Clone, PartialEq)]
pub struct Movement {
    /// Segment of the trace.
    pub segment: usize,
    /// Start and end, seconds.
    pub t0: f64,
    /// End, seconds.
    pub t1: f64,
    /// Joint angles at the start, radians.
    pub from: [f64; 3],
    /// Joint angles at the end, radians.
    pub to: [f64; 3],
    /// Joint-space distance between the ends, radians.
    pub amplitude_rad: f64,
    /// Largest speed, rad/s.
    pub peak_rad_s: f64,
    /// Path length over duration, rad/s.
    pub mean_rad_s: f64,
    /// When the speed peaks, as a fraction of the duration.
    pub time_to_peak: f64,
    /// Sub-movements.
    pub submovements: usize,
}

impl Movement {
    /// End minus start, radians.
    pub fn displacement(&self) -> [f64; 3] {
        [
            self.to[0] - self.from[0],
            self.to[1] - self.from[1],
            self.to[2] - self.from[2],
        ]
    }

    /// Duration, seconds.
    pub fn duration(&self) -> f64 {
        self.t1 - self.t0
    }
}

/// A class of movements and its Fitts figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Class {
    /// Name.
    pub name: String,
    /// Movements.
    pub n: usize,
    /// Median amplitude, radians.
    pub amplitude_rad: f64,
    /// Median duration, seconds.
    pub duration_s: f64,
    /// Effective width, radians.
    pub we_rad: f64,
    /// ID of the median amplitude, bits.
    pub id_bits: f64,
    /// Median peak over mean speed.
    pub peak_over_mean: f64,
    /// Median time to peak speed, fraction of the duration.
    pub time_to_peak: f64,
}

/// What [`measure`] found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Kinematics {
    /// Movements found.
    pub movements: usize,
    /// Of which large.
    pub large: usize,
    /// Median duration of the large ones, seconds.
    pub large_duration_s: f64,
    /// Median amplitude of the large ones, radians.
    pub large_amplitude_rad: f64,
    /// Median peak speed of the large ones, rad/s.
    pub large_peak_rad_s: f64,
    /// Median peak over mean speed of the large ones (a minimum-jerk profile: 1.875; measured so,
    /// about 1.67: [`minimum_jerk_reference`]).
    pub large_peak_over_mean: f64,
    /// Median time to peak of the large ones, fraction (minimum jerk: 0.5).
    pub large_time_to_peak: f64,
    /// Mean sub-movements per large movement.
    pub submovements_per_large: f64,
    /// Junctions between sub-movements found.
    pub junctions: usize,
    /// Median junction speed over the smaller peak.
    pub junction_ratio: f64,
    /// Dwells between large movements found.
    pub dwells: usize,
    /// Median dwell, seconds.
    pub dwell_s: f64,
    /// The classes (empty without large movements in both directions).
    pub classes: Vec<Class>,
    /// Fitts' law over the classes, if it could be fitted.
    pub fitts: Option<Fitts>,
}

/// T = a + b·ID.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Fitts {
    /// Intercept, seconds.
    pub a_s: f64,
    /// Slope, seconds per bit.
    pub b_s_per_bit: f64,
    /// Coefficient of determination.
    pub r2: f64,
    /// Movements fitted.
    pub n: usize,
    /// Root-mean-square deviation of the durations from the fit, relative to the fitted duration,
    /// over the movements it gives at least 0.3 s.
    pub relative_sd: f64,
}

fn median(v: &[f64]) -> f64 {
    crate::stats::quantile(v, 0.5)
}

/// Moving average over `n` samples, the edges held.
fn smooth(x: &[f64], n: usize) -> Vec<f64> {
    let h = n / 2;
    (0..x.len())
        .map(|i| {
            let s: f64 = (0..n)
                .map(|k| x[(i + k).saturating_sub(h).min(x.len() - 1)])
                .sum();
            s / n as f64
        })
        .collect()
}

/// Euclidean distance of two joint-space points.
pub(crate) fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The movements of a trace (see the module docs), with the junction ratios of their
/// sub-movements. The trace should have a constant rate (resample it).
pub fn movements(trace: &Trace, cfg: &MeasureConfig) -> (Vec<Movement>, Vec<f64>) {
    let mut out = Vec::new();
    let mut junctions = Vec::new();
    for (si, seg) in trace.segments.iter().enumerate() {
        let s = &seg.samples;
        if s.len() < 10 {
            continue;
        }
        let dt = (s[s.len() - 1].t - s[0].t) / (s.len() - 1) as f64;
        if dt <= 0.0 {
            continue;
        }
        let window = ((0.07 / dt).round() as usize).max(1) | 1;
        let q: Vec<Vec<f64>> = (0..3)
            .map(|j| smooth(&s.iter().map(|x| x.q[j]).collect::<Vec<_>>(), window))
            .collect();
        let at = |i: usize| [q[0][i], q[1][i], q[2][i]];
        let n = s.len();
        let speed: Vec<f64> = (0..n)
            .map(|i| {
                let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
                dist(&at(b), &at(a)) / ((b - a) as f64 * dt)
            })
            .collect();
        // Runs above the rest speed, close ones merged, short ones dropped.
        let mut runs: Vec<(usize, usize)> = Vec::new();
        let mut i = 0;
        while i < n {
            if speed[i] > cfg.rest_rad_s {
                let j0 = i;
                while i < n && speed[i] > cfg.rest_rad_s {
                    i += 1;
                }
                match runs.last_mut() {
                    Some(r) if (j0 - r.1) as f64 * dt < cfg.merge_gap_s => r.1 = i - 1,
                    _ => runs.push((j0, i - 1)),
                }
            } else {
                i += 1;
            }
        }
        for (a, b) in runs {
            let t0 = s[a].t;
            let t1 = s[b].t;
            if t1 - t0 < cfg.min_move_s {
                continue;
            }
            let v = &speed[a..=b];
            let (ip, peak) =
                v.iter()
                    .enumerate()
                    .fold((0, 0.0f64), |m, (k, x)| if *x > m.1 { (k, *x) } else { m });
            let path: f64 = (a..b).map(|k| dist(&at(k + 1), &at(k))).sum();
            // Prominent peaks: above 30 % of the largest, merged unless the speed between them
            // dips below 80 % of the smaller.
            let mut peaks: Vec<usize> = Vec::new();
            for k in 1..v.len().saturating_sub(1) {
                if !(v[k] > v[k - 1] && v[k] >= v[k + 1] && v[k] > 0.3 * peak) {
                    continue;
                }
                match peaks.last_mut() {
                    Some(p) => {
                        let dip = v[*p..=k].iter().cloned().fold(f64::INFINITY, f64::min);
                        if dip > 0.8 * v[*p].min(v[k]) {
                            if v[k] > v[*p] {
                                *p = k;
                            }
                        } else {
                            peaks.push(k);
                        }
                    }
                    None => peaks.push(k),
                }
            }
            for w in peaks.windows(2) {
                let dip = v[w[0]..=w[1]].iter().cloned().fold(f64::INFINITY, f64::min);
                junctions.push(dip / v[w[0]].min(v[w[1]]));
            }
            out.push(Movement {
                segment: si,
                t0,
                t1,
                from: at(a),
                to: at(b),
                amplitude_rad: dist(&at(b), &at(a)),
                peak_rad_s: peak,
                mean_rad_s: path / (t1 - t0),
                time_to_peak: ip as f64 / (b - a).max(1) as f64,
                submovements: peaks.len().max(1),
            });
        }
    }
    (out, junctions)
}

/// Measure a trace's kinematics (see the module docs).
pub fn measure(trace: &Trace, cfg: &MeasureConfig) -> Kinematics {
    let (moves, junctions) = movements(trace, cfg);
    let large: Vec<&Movement> = moves
        .iter()
        .filter(|m| m.amplitude_rad > cfg.large_rad)
        .collect();
    let med = |f: &dyn Fn(&Movement) -> f64, v: &[&Movement]| {
        median(&v.iter().map(|m| f(m)).collect::<Vec<_>>())
    };
    let mut dwells = Vec::new();
    for w in large.windows(2) {
        if w[0].segment == w[1].segment {
            dwells.push(w[1].t0 - w[0].t1);
        }
    }
    let (classes, fitts) = fit_classes(&moves, &large, cfg);
    Kinematics {
        movements: moves.len(),
        large: large.len(),
        large_duration_s: med(&|m| m.duration(), &large),
        large_amplitude_rad: med(&|m| m.amplitude_rad, &large),
        large_peak_rad_s: med(&|m| m.peak_rad_s, &large),
        large_peak_over_mean: med(&|m| m.peak_rad_s / m.mean_rad_s, &large),
        large_time_to_peak: med(&|m| m.time_to_peak, &large),
        submovements_per_large: large.iter().map(|m| m.submovements as f64).sum::<f64>()
            / large.len().max(1) as f64,
        junctions: junctions.len(),
        junction_ratio: median(&junctions),
        dwells: dwells.len(),
        dwell_s: median(&dwells),
        classes,
        fitts,
    }
}

/// What a minimum-jerk movement of `amplitude_rad` whose measured duration is `duration_s` looks
/// like through this measurement, (time to peak, peak/mean speed): the reference to read a
/// measured velocity profile against. The measurement is not neutral: the rest threshold cuts a
/// movement's slow ends (a 0.6 rad minimum-jerk movement of 1.07 s reads as 0.95 s), so its
/// peak/mean reads about 1.67, not the profile's 1.875. `None` if no such movement is found
/// (an amplitude too small to rise above the threshold).
pub fn minimum_jerk_reference(
    amplitude_rad: f64,
    duration_s: f64,
    cfg: &MeasureConfig,
) -> Option<(f64, f64)> {
    profile_reference(
        &|tau| tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau),
        amplitude_rad,
        duration_s,
        cfg,
    )
}

/// [`minimum_jerk_reference`] for any profile: `position` gives the position fraction at time
/// fraction τ ∈ [0, 1].
pub fn profile_reference(
    position: &dyn Fn(f64) -> f64,
    amplitude_rad: f64,
    duration_s: f64,
    cfg: &MeasureConfig,
) -> Option<(f64, f64)> {
    if !(amplitude_rad > 0.0 && duration_s > 0.0) {
        return None;
    }
    let run = |nominal: f64| {
        let trace = trace_of(
            |t| {
                let u = position(((t - 0.5) / nominal).clamp(0.0, 1.0));
                [amplitude_rad * u, 0.0, 0.0]
            },
            nominal + 1.0,
        );
        movements(&trace, cfg).0.into_iter().next()
    };
    // The nominal duration whose measured duration is the one asked for (it grows with it).
    let (mut lo, mut hi) = (0.5 * duration_s, 3.0 * duration_s);
    for _ in 0..30 {
        let mid = 0.5 * (lo + hi);
        match run(mid) {
            Some(m) if m.duration() >= duration_s => hi = mid,
            _ => lo = mid,
        }
    }
    let m = run(0.5 * (lo + hi))?;
    Some((m.time_to_peak, m.peak_rad_s / m.mean_rad_s))
}

/// A one-segment trace at 100 Hz of `f` from 0 to `secs` seconds.
fn trace_of(f: impl Fn(f64) -> [f64; 3], secs: f64) -> Trace {
    let samples = (0..=(secs * 100.0) as usize)
        .map(|k| {
            let t = k as f64 / 100.0;
            crate::trace::TraceSample {
                t,
                q: f(t),
                stylus: None,
                buttons: None,
            }
        })
        .collect();
    Trace {
        path: "synthetic".into(),
        format: crate::trace::TraceFormat::Csv,
        segments: vec![crate::trace::Segment { samples }],
        gaps: 0,
        dropped: 0,
    }
}

/// The spread of `ends` along `dir` (unit), sample standard deviation.
fn spread(ends: &[[f64; 3]], dir: &[f64; 3]) -> f64 {
    let n = ends.len() as f64;
    let p: Vec<f64> = ends
        .iter()
        .map(|e| e[0] * dir[0] + e[1] * dir[1] + e[2] * dir[2])
        .collect();
    let m = p.iter().sum::<f64>() / n;
    (p.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt()
}

/// The spread of the movements' end points along their mean direction.
fn end_spread(members: &[&Movement]) -> f64 {
    let dir = unit(members.iter().fold([0.0; 3], |acc, m| {
        let d = m.displacement();
        [acc[0] + d[0], acc[1] + d[1], acc[2] + d[2]]
    }));
    spread(&members.iter().map(|m| m.to).collect::<Vec<_>>(), &dir)
}

fn unit(v: [f64; 3]) -> [f64; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-12);
    [v[0] / n, v[1] / n, v[2] / n]
}

fn fit_classes(
    moves: &[Movement],
    large: &[&Movement],
    cfg: &MeasureConfig,
) -> (Vec<Class>, Option<Fitts>) {
    if large.len() < 4 {
        return (Vec::new(), None);
    }
    // The principal axis of the large displacements (power iteration on their scatter matrix).
    let mut s = [[0.0; 3]; 3];
    for v in large.iter().map(|m| m.displacement()) {
        for i in 0..3 {
            for j in 0..3 {
                s[i][j] += v[i] * v[j];
            }
        }
    }
    let mut axis = [1.0, 1.0, 1.0];
    for _ in 0..100 {
        let mut next = [0.0; 3];
        for i in 0..3 {
            for j in 0..3 {
                next[i] += s[i][j] * axis[j];
            }
        }
        axis = unit(next);
    }
    let along = |v: &[f64; 3]| v[0] * axis[0] + v[1] * axis[1] + v[2] * axis[2];
    let mut classes = Vec::new();
    // (ID, duration) of every movement fitted.
    let mut points: Vec<(f64, f64)> = Vec::new();
    let mut class = |name: &str, members: Vec<&Movement>, sigma: Option<f64>| -> Option<f64> {
        if members.len() < 3 {
            return None;
        }
        let sd = sigma.unwrap_or_else(|| end_spread(&members));
        let we = 4.133 * sd;
        if we.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return None;
        }
        for m in &members {
            points.push(((1.0 + m.amplitude_rad / we).log2(), m.duration()));
        }
        let amp = median(&members.iter().map(|m| m.amplitude_rad).collect::<Vec<_>>());
        classes.push(Class {
            name: name.into(),
            n: members.len(),
            amplitude_rad: amp,
            duration_s: median(&members.iter().map(|m| m.duration()).collect::<Vec<_>>()),
            we_rad: we,
            id_bits: (1.0 + amp / we).log2(),
            peak_over_mean: median(
                &members
                    .iter()
                    .map(|m| m.peak_rad_s / m.mean_rad_s)
                    .collect::<Vec<_>>(),
            ),
            time_to_peak: median(&members.iter().map(|m| m.time_to_peak).collect::<Vec<_>>()),
        });
        Some(sd)
    };
    let (pos, neg): (Vec<&Movement>, Vec<&Movement>) =
        large.iter().partition(|m| along(&m.displacement()) > 0.0);
    // Name the classes by what they do in a reach-to-grasp recording: the class whose
    // movements end most consistently (the smaller spread) is the reach to the object.
    let spread_of = |v: &[&Movement]| {
        if v.len() < 3 {
            f64::INFINITY
        } else {
            end_spread(v)
        }
    };
    let (reach, away) = if spread_of(&pos) <= spread_of(&neg) {
        (pos, neg)
    } else {
        (neg, pos)
    };
    let reach_sd = class("reach", reach, None);
    class("away", away, None);
    let corrective: Vec<&Movement> = moves
        .iter()
        .filter(|m| m.amplitude_rad <= cfg.large_rad)
        .collect();
    if let Some(sd) = reach_sd {
        class("corrective", corrective, Some(sd));
    }
    if points.len() < 3 {
        return (classes, None);
    }
    let n = points.len() as f64;
    let (mx, my) = (
        points.iter().map(|p| p.0).sum::<f64>() / n,
        points.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let syy: f64 = points.iter().map(|p| (p.1 - my).powi(2)).sum();
    if sxx <= 0.0 || syy <= 0.0 {
        return (classes, None);
    }
    let b = sxy / sxx;
    let a = my - b * mx;
    // The scatter of durations about the law, relative, over the movements it gives at least
    // 0.3 s (those of a task's strokes; a correction's few tens of ms are noise-dominated).
    let rel: Vec<f64> = points
        .iter()
        .filter(|p| a + b * p.0 >= 0.3)
        .map(|p| p.1 / (a + b * p.0) - 1.0)
        .collect();
    let rel_sd = (rel.iter().map(|r| r * r).sum::<f64>() / rel.len().max(1) as f64).sqrt();
    let fitts = Fitts {
        a_s: a,
        b_s_per_bit: b,
        r2: sxy * sxy / (sxx * syy),
        n: points.len(),
        relative_sd: rel_sd,
    };
    (classes, Some(fitts))
}

/// The start of a second minimum-jerk sub-movement, as a fraction of the first's duration, at
/// which two equal, collinear sub-movements leave a junction speed of `ratio` of their peak
/// (Flash & Henis 1991: a sub-movement is added to the one under way). 1 = no overlap (the hand
/// stops between them: ratio 0); it falls as the ratio rises.
pub fn overlap_for_junction(ratio: f64) -> f64 {
    onset_for_junction(ratio, &|tau| 30.0 * tau * tau * (1.0 - tau) * (1.0 - tau))
}

/// [`overlap_for_junction`] for sub-movements whose speed over their time fraction τ ∈ [0, 1] is
/// `speed` (any single-peaked profile): the junction is measured as [`movements`] measures it,
/// the speed minimum between the two peaks over the smaller peak.
pub fn onset_for_junction(ratio: f64, speed: &dyn Fn(f64) -> f64) -> f64 {
    let v = |tau: f64| {
        if (0.0..=1.0).contains(&tau) {
            speed(tau)
        } else {
            0.0
        }
    };
    // The junction of onset f: 1 while the sum has one peak.
    let junction = |f: f64| {
        let n = 2000;
        let s: Vec<f64> = (0..=n)
            .map(|k| {
                let t = (1.0 + f) * k as f64 / n as f64;
                v(t) + v(t - f)
            })
            .collect();
        let peaks: Vec<usize> = (1..n)
            .filter(|&k| s[k] > s[k - 1] && s[k] >= s[k + 1])
            .collect();
        match (peaks.first(), peaks.last()) {
            (Some(&a), Some(&b)) if b > a => {
                let dip = s[a..=b].iter().cloned().fold(f64::INFINITY, f64::min);
                dip / s[a].min(s[b])
            }
            _ => 1.0,
        }
    };
    let target = ratio.clamp(0.0, 0.99);
    let (mut lo, mut hi) = (0.02, 1.0);
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if junction(mid) > target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// The scripted operator's parameters that follow from a measurement of human motion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Fit {
    /// Fitts' law intercept, seconds.
    pub fitts_a_s: f64,
    /// Fitts' law slope, seconds per bit.
    pub fitts_b_s_per_bit: f64,
    /// Scatter of movement durations about the law, relative.
    pub duration_spread: f64,
    /// Onset of a minimum-jerk sub-movement added to one under way, fraction of its duration.
    pub overlap: f64,
    /// The junction speed between blended sub-movements, over the smaller peak (median).
    pub junction: f64,
    /// Dwell at the object before moving on, seconds.
    pub grasp_dwell_s: f64,
    /// End-point scatter of the reaches, relative to their amplitude (standard deviation).
    pub scatter: f64,
    /// The reaches' velocity profile (median time to peak and peak/mean speed).
    pub reach_shape: Shape,
    /// The movements away from the object's.
    pub away_shape: Shape,
    /// The corrective movements'.
    pub corrective_shape: Shape,
}

/// Why no operator parameters follow from a measurement.
#[derive(Debug, thiserror::Error)]
#[error("the recording has too few movements to fit ({0})")]
pub struct FitError(String);

impl Fit {
    /// The parameters that follow from `k` (see the module docs): Fitts' law as fitted, the
    /// overlap whose minimum-jerk junction matches the median junction measured
    /// ([`overlap_for_junction`]), the median dwell, and the reaches' end-point scatter σ = W_e /
    /// 4.133 over their amplitude.
    pub fn from_kinematics(k: &Kinematics) -> Result<Self, FitError> {
        let fitts = k
            .fitts
            .ok_or_else(|| FitError(format!("{} large movements", k.large)))?;
        let class = |name: &str| {
            k.classes
                .iter()
                .find(|c| c.name == name)
                .ok_or_else(|| FitError(format!("no {name} class")))
        };
        let reach = class("reach")?;
        let shape = |c: &Class| Shape {
            time_to_peak: c.time_to_peak,
            peak_over_mean: c.peak_over_mean,
        };
        if !(k.junction_ratio.is_finite() && k.dwell_s.is_finite()) {
            return Err(FitError(format!(
                "{} junctions, {} dwells",
                k.junctions, k.dwells
            )));
        }
        Ok(Fit {
            fitts_a_s: fitts.a_s,
            fitts_b_s_per_bit: fitts.b_s_per_bit,
            duration_spread: fitts.relative_sd,
            overlap: overlap_for_junction(k.junction_ratio),
            junction: k.junction_ratio,
            grasp_dwell_s: k.dwell_s,
            scatter: reach.we_rad / 4.133 / reach.amplitude_rad,
            reach_shape: shape(reach),
            away_shape: shape(class("away")?),
            corrective_shape: shape(class("corrective")?),
        })
    }

    /// As TOML, the operator configuration's keys.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }
}

impl std::fmt::Display for Fit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "operator parameters: fitts_a_s = {:.3}, fitts_b_s_per_bit = {:.3}, duration_spread = {:.3}, overlap = {:.3}, junction = {:.3}, grasp_dwell_s = {:.3}, scatter = {:.4}; velocity profiles (time to peak, peak/mean): reach {:.3}, {:.3}; away {:.3}, {:.3}; corrective {:.3}, {:.3}",
            self.fitts_a_s,
            self.fitts_b_s_per_bit,
            self.duration_spread,
            self.overlap,
            self.junction,
            self.grasp_dwell_s,
            self.scatter,
            self.reach_shape.time_to_peak,
            self.reach_shape.peak_over_mean,
            self.away_shape.time_to_peak,
            self.away_shape.peak_over_mean,
            self.corrective_shape.time_to_peak,
            self.corrective_shape.peak_over_mean,
        )
    }
}

/// [`minimum_jerk_reference`]'s (time to peak, peak/mean), for printing.
fn reference(amplitude_rad: f64, duration_s: f64) -> (String, String) {
    minimum_jerk_reference(amplitude_rad, duration_s, &MeasureConfig::default()).map_or_else(
        || ("–".into(), "–".into()),
        |r| (format!("{:.2}", r.0), format!("{:.2}", r.1)),
    )
}

impl std::fmt::Display for Kinematics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (large_ttp, large_pom) = reference(self.large_amplitude_rad, self.large_duration_s);
        writeln!(
            f,
            "{} movements, {} large: median {:.2} s for {:.2} rad, peak {:.2} rad/s, peak/mean {:.2} ({}), time to peak {:.2} ({}); {:.2} sub-movements each; {} junctions, median speed {:.2} of the peak; {} dwells, median {:.2} s",
            self.movements,
            self.large,
            self.large_duration_s,
            self.large_amplitude_rad,
            self.large_peak_rad_s,
            self.large_peak_over_mean,
            large_pom,
            self.large_time_to_peak,
            large_ttp,
            self.submovements_per_large,
            self.junctions,
            self.junction_ratio,
            self.dwells,
            self.dwell_s
        )?;
        if !self.classes.is_empty() {
            writeln!(f, "| class | n | amplitude (rad) | duration (s) | W_e (rad) | ID (bits) | peak/mean (minimum jerk) | time to peak (minimum jerk) |\n|---|---:|---:|---:|---:|---:|---:|---:|")?;
            for c in &self.classes {
                let (ttp, pom) = reference(c.amplitude_rad, c.duration_s);
                writeln!(
                    f,
                    "| {} | {} | {:.3} | {:.2} | {:.3} | {:.2} | {:.2} ({}) | {:.2} ({}) |",
                    c.name,
                    c.n,
                    c.amplitude_rad,
                    c.duration_s,
                    c.we_rad,
                    c.id_bits,
                    c.peak_over_mean,
                    pom,
                    c.time_to_peak,
                    ttp,
                )?;
            }
            writeln!(f, "(minimum jerk: a minimum-jerk movement of the same amplitude and measured duration, measured the same way)")?;
        }
        if let Some(x) = &self.fitts {
            write!(
                f,
                "Fitts: T = {:.3} s + {:.3} s/bit · ID (r² {:.2}, n {}, durations scatter {:.0} % about it)",
                x.a_s,
                x.b_s_per_bit,
                x.r2,
                x.n,
                100.0 * x.relative_sd
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mj(tau: f64) -> f64 {
        let t = tau.clamp(0.0, 1.0);
        t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)
    }

    #[test]
    fn a_minimum_jerk_movement_is_measured_as_one() {
        // 0.6 rad in 1 s from t = 0.5 s, then rest.
        let tr = trace_of(|t| [0.6 * mj(t - 0.5), 0.0, 0.0], 3.0);
        let k = measure(&tr, &MeasureConfig::default());
        assert_eq!((k.movements, k.large), (1, 1));
        // Above 0.05 rad/s of a 1.125 rad/s peak: a little less than the whole second.
        assert!((0.8..1.0).contains(&k.large_duration_s), "{k}");
        assert!((k.large_amplitude_rad - 0.6).abs() < 0.02, "{k}");
        assert!((k.large_peak_rad_s - 1.125).abs() < 0.03, "{k}");
        assert!((k.large_time_to_peak - 0.5).abs() < 0.03, "{k}");
        assert_eq!(k.submovements_per_large, 1.0);
        // The threshold cuts the slow ends: the peak/mean reads below the profile's 1.875, and
        // the reference for this amplitude and measured duration is this movement's reading.
        assert!((1.55..1.8).contains(&k.large_peak_over_mean), "{k}");
        let (ttp, pom) =
            minimum_jerk_reference(0.6, k.large_duration_s, &MeasureConfig::default()).unwrap();
        assert!((pom - k.large_peak_over_mean).abs() < 0.02, "{pom} {k}");
        assert!((ttp - k.large_time_to_peak).abs() < 0.02, "{ttp} {k}");
    }

    #[test]
    fn blended_sub_movements_are_two_with_a_junction() {
        // Two 0.3 rad sub-movements of 0.6 s, the second starting 0.45 s after the first.
        let tr = trace_of(
            |t| {
                [
                    0.3 * mj((t - 0.5) / 0.6) + 0.3 * mj((t - 0.95) / 0.6),
                    0.0,
                    0.0,
                ]
            },
            3.0,
        );
        let (m, j) = movements(&tr, &MeasureConfig::default());
        assert_eq!(m.len(), 1);
        assert_eq!(m[0].submovements, 2);
        assert_eq!(j.len(), 1);
        assert!(j[0] > 0.2 && j[0] < 0.9, "{j:?}");
        // The overlap that gives that junction is near the one used.
        let f = overlap_for_junction(j[0]);
        assert!((f - 0.75).abs() < 0.1, "{f}");
    }

    #[test]
    fn overlap_falls_as_the_junction_rises() {
        let (a, b, c) = (
            overlap_for_junction(0.0),
            overlap_for_junction(0.5),
            overlap_for_junction(0.9),
        );
        assert!(a > 0.95 && b < a && c < b, "{a} {b} {c}");
    }
}
