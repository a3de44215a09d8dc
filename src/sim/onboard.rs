//! `teletwin robot init`: a working pick-and-place scene for an arm the twin has never seen.
//!
//! From the URDF alone ([`super::robot_check::check`] first):
//! - **The gripper** ([`super::gripper::Geometry`]): the finger joints (detected, or named), each
//!   one's open and closed end measured on its collision shapes; the fingers the URDF does not
//!   couple to the driving joint are coupled by the scene (`[arm.gripper_mimic]`, closing as
//!   the driver closes), finger tips held straight; its open and closed targets in the joint's
//!   own unit (metres or radians).
//! - **The task's layout**, scaled to the arm: the default task's Panda layout (the
//!   `scenes/panda_pick_place.toml` scene: home point, cube, target, the stylus mapping)
//!   scaled by the arm's reach against the Panda's, the cube sized to the gripper's opening;
//!   several scales and four hand yaws tried, each kept only if pose IK reaches the home point
//!   and every grip point with the hand pointing down and its fingers closing square to the
//!   cube's faces; the one farthest from every joint limit (and not singular) wins, and is kept
//!   only if the task's own planning ([`crate::human::task::task_goals`]) takes it.
//! - **The home pose** by IK from many starts: the hand above the table at the task's height,
//!   pointing down, inside every limit, the solution with the largest margin to the nearest
//!   limit.
//! - **Servo gains** from the links' masses and inertias at home: for each joint the inertia
//!   of everything it carries about its axis, stiffness I·ω² and damping 2·I·ω (critically
//!   damped, ω = 25 rad/s), gravity compensated; the gripper's stiffness sized to squeeze the
//!   cube with about 10 N a side, critically damped on its fingers' inertia.
//!
//! The scene is text with a comment on every choice, checked by loading it as any scene is.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Component, Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::gripper::{subtree, Geometry};
use super::ik::ChainIk;
use super::robot_check::{self, Severity};
use super::urdf::{InertiaRepair, JointKind, LoadOptions, Model};
use super::Scene;

/// What to onboard and how.
#[derive(Debug, Clone, Default)]
pub struct InitOptions {
    /// The link whose chain from the root is servoed (default: the gripper's link).
    pub ee: Option<String>,
    /// The gripper's finger joints, the driving one first (default: as detected).
    pub gripper: Vec<String>,
    /// Folders where `package://` meshes are looked for first.
    pub package_paths: Vec<PathBuf>,
}

/// Why no scene could be made, and what to do.
#[derive(Debug, thiserror::Error)]
pub enum InitError {
    /// The URDF does not load, or the check found what stops the twin.
    #[error("{0}")]
    Check(String),
    /// No gripper to grasp with.
    #[error("{0}")]
    Gripper(String),
    /// No layout of the task that the arm reaches.
    #[error("{0}")]
    Layout(String),
    /// The written scene does not load or plan (a bug of this module if it happens).
    #[error("the scene made does not load: {0}")]
    Scene(String),
}

/// The scene made, and what was chosen.
#[derive(Debug, Clone)]
pub struct Onboarded {
    /// The scene file's text.
    pub text: String,
    /// The scene, loaded from `text`.
    pub scene: Scene,
    /// Its arm's model, as the scene reads it.
    pub model: Model,
    /// One line per choice, for the person running it.
    pub notes: Vec<String>,
}

/// The Panda's reach by [`reach`] (`scenes/panda_pick_place.toml`'s arm), the measure the task's
/// layout is scaled by.
const PANDA_REACH_M: f64 = 1.084;
/// Servo bandwidth, rad/s.
const OMEGA: f64 = 25.0;
/// Squeeze per side of the grasp, newtons.
const SQUEEZE_N: f64 = 10.0;
/// The most the grip probe raises the gripper's stiffness to (N/m or N·m/rad).
const GRIPPER_STIFFNESS_MAX: f64 = 1e5;

/// Make a scene for the arm at `urdf`, to be written at `scene_path` (its paths are made
/// relative to that file's folder).
pub fn init(urdf: &Path, scene_path: &Path, opts: &InitOptions) -> Result<Onboarded, InitError> {
    let load = LoadOptions {
        package_paths: opts.package_paths.clone(),
        ..LoadOptions::from_env()
    };
    let (report, model) = robot_check::check(urdf, &load);
    let Some(mut model) = model else {
        return Err(InitError::Check(format!(
            "{}: it does not load:\n{report}",
            urdf.display()
        )));
    };
    let repair = report.loads_with.unwrap_or(InertiaRepair::Strict);
    let mut notes = Vec::new();
    if let Some(f) = report
        .findings
        .iter()
        .find(|f| f.severity == Severity::Error)
    {
        return Err(InitError::Check(format!(
            "{}: {}{}",
            urdf.display(),
            f.what,
            f.fix
                .as_ref()
                .map(|x| format!(" ({x})"))
                .unwrap_or_default()
        )));
    }
    if repair != InertiaRepair::Strict {
        notes.push(format!(
            "its inertias load only repaired: the scene reads it with `inertia = \"{}\"`",
            repair.name()
        ));
    }
    // The gripper's joints.
    let mut attached: Option<(usize, Isometry3<f64>)> = None;
    let joint = |model: &Model, name: &str| {
        model.joint(name).ok_or_else(|| {
            InitError::Gripper(format!("--gripper: `{name}` is not a joint of the URDF"))
        })
    };
    let (driver, others): (usize, Vec<usize>) =
        if let Some((first, rest)) = opts.gripper.split_first() {
            (
                joint(&model, first)?,
                rest.iter()
                    .map(|n| joint(&model, n))
                    .collect::<Result<_, _>>()?,
            )
        } else if let Some(g) = &report.gripper {
            (
                joint(&model, &g.joint)?,
                g.undriven
                    .iter()
                    .map(|n| joint(&model, n))
                    .collect::<Result<_, _>>()?,
            )
        } else {
            // No gripper: a simple one fixed to the end of the chain.
            let site = report
                .chain
                .last()
                .and_then(|j| model.joint(j))
                .map(|j| attach_site(&model, j))
                .ok_or_else(|| {
                    InitError::Gripper(format!(
                        "{}: no gripper found and no chain of movable joints to attach one to",
                        urdf.display()
                    ))
                })?;
            super::gripper::attach_parallel_jaw(&mut model, site.0, site.1);
            notes.push(format!(
                "no gripper in the URDF: a simple parallel-jaw one attached to `{}` \
             ([arm.attached_gripper]; name finger joints with --gripper to use the arm's own)",
                model.links[site.0].name
            ));
            attached = Some(site);
            (
                joint(&model, super::gripper::ATTACHED_FINGERS[0])?,
                Vec::new(),
            )
        };
    // Tips: movable joints below the fingers that follow nothing of the gripper's.
    let commanded: Vec<usize> = std::iter::once(driver).chain(others.clone()).collect();
    let follows = |ji: usize| {
        model.joints[ji]
            .mimic
            .is_some_and(|(t, _, _)| commanded.contains(&t))
    };
    let mut tips: Vec<usize> = Vec::new();
    for &f in &commanded {
        for l in subtree(&model, model.joints[f].child) {
            for (ji, j) in model.joints.iter().enumerate() {
                if j.parent == l
                    && j.kind != JointKind::Fixed
                    && !commanded.contains(&ji)
                    && !follows(ji)
                    && !tips.contains(&ji)
                {
                    tips.push(ji);
                }
            }
        }
    }
    let straight = |ji: usize| {
        let (lo, hi) = model.joints[ji].limits;
        0.0f64.clamp(lo.min(hi), hi.max(lo))
    };
    let mut base_q = vec![0.0; model.joints.len()];
    for &t in &tips {
        base_q[t] = straight(t);
    }
    let geometry = Geometry::of(&model, driver, &others, &base_q)
        .map_err(|e| InitError::Gripper(format!("{}: {e}", urdf.display())))?;
    let d = geometry.fingers[0];
    let mut couplings: BTreeMap<String, [f64; 2]> = BTreeMap::new();
    for e in &geometry.fingers[1..] {
        let mult = (e.closed - e.open) / (d.closed - d.open);
        couplings.insert(
            model.joints[e.joint].name.clone(),
            [round6(mult), round6(e.open - mult * d.open)],
        );
    }
    for &t in &tips {
        couplings.insert(model.joints[t].name.clone(), [0.0, round6(straight(t))]);
    }
    model
        .couple(driver, &couplings)
        .map_err(|e| InitError::Gripper(e.to_string()))?;
    let unit = if model.joints[driver].kind == JointKind::Prismatic {
        "m"
    } else {
        "rad"
    };
    notes.push(format!(
        "gripper `{}` ({} {unit} open, {} {unit} closed){}{}",
        model.joints[driver].name,
        round6(d.open),
        round6(d.closed),
        if others.is_empty() {
            String::new()
        } else {
            format!(
                ", coupled to it: {}",
                others
                    .iter()
                    .map(|&o| format!("`{}`", model.joints[o].name))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        },
        if tips.is_empty() {
            String::new()
        } else {
            format!(
                ", held straight: {}",
                tips.iter()
                    .map(|&o| format!("`{}`", model.joints[o].name))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        }
    ));
    // The cube, sized to the opening.
    if geometry.gap_open_m < 0.02 {
        return Err(InitError::Gripper(format!(
            "{}: the gripper opens {:.1} mm between its pads: the task's cube needs at least 20 \
             (name other finger joints with --gripper?)",
            urdf.display(),
            geometry.gap_open_m * 1e3
        )));
    }
    let size = ((0.6 * geometry.gap_open_m).min(0.04) * 1000.0).round() / 1000.0;
    let size = size.max(0.015);
    let tip_below = (0.75 * size - 0.005).min(0.015);
    // The driven point: between the pads, `tip_below` up from the tips, in the hand's frame.
    let grasp =
        geometry.grasp_point + geometry.approach.into_inner() * (geometry.tip_below_m - tip_below);
    // The servoed chain and the link the stylus drives.
    let hand = geometry.hand;
    // The link the stylus drives, and the hand's pose in it.
    let (link, hand_in_link) = match &opts.ee {
        None => (hand, Isometry3::identity()),
        Some(name) => {
            let ee = model.link(name).ok_or_else(|| {
                InitError::Check(format!("--ee: `{name}` is not a link of the URDF"))
            })?;
            // The hand must ride on it.
            let mut at = hand;
            let mut offset = Isometry3::identity();
            while at != ee {
                let Some(j) = model.joints.iter().find(|j| j.child == at) else {
                    return Err(InitError::Check(format!(
                        "--ee: the gripper's link `{}` does not hang below `{name}`",
                        model.links[hand].name
                    )));
                };
                if j.kind != JointKind::Fixed {
                    return Err(InitError::Check(format!(
                        "--ee: joint `{}` moves between `{name}` and the gripper's link `{}`: \
                         name a link the hand is fixed to",
                        j.name, model.links[hand].name
                    )));
                }
                offset = j.origin * offset;
                at = j.parent;
            }
            (ee, offset)
        }
    };
    let point = (hand_in_link * Point3::from(grasp)).coords;
    let chain = ChainIk::new(&model, link).joints;
    if chain.len() < 3 {
        return Err(InitError::Check(format!(
            "{}: {} movable joints lead to `{}`: the task needs the hand placed in three \
             dimensions (name the end effector with --ee?)",
            urdf.display(),
            chain.len(),
            model.links[link].name
        )));
    }
    let approach = hand_in_link.rotation * geometry.approach.into_inner();
    let closing = hand_in_link.rotation * geometry.closing.into_inner();
    // Layouts: scales and yaws, each with its IK.
    let r = reach(&model, &chain, link, &point);
    let s0 = r / PANDA_REACH_M;
    let mut best: Option<(f64, Layout)> = None;
    let mut tried = Vec::new();
    for f in [1.0, 0.9, 1.1, 0.8, 1.2, 0.7, 0.6, 0.5, 1.35, 0.4] {
        let s = s0 * f;
        for yaw in 0..4 {
            let layout = Layout::new(s, size);
            let rot = hand_rotation(
                &approach,
                &closing,
                yaw as f64 * std::f64::consts::FRAC_PI_2,
            );
            match solve_layout(&model, &chain, link, &point, &rot, &layout) {
                Ok(Solved {
                    home,
                    grips,
                    margin,
                }) => {
                    let score = margin - 0.05 * f.ln().abs();
                    if best.as_ref().is_none_or(|b| score > b.0) {
                        best = Some((
                            score,
                            Layout {
                                home,
                                grips,
                                yaw,
                                margin,
                                ..layout
                            },
                        ));
                    }
                }
                Err(why) => tried.push(format!("scale {s:.2}, yaw {}°: {why}", yaw * 90)),
            }
        }
        if best.as_ref().is_some_and(|b| b.1.margin > 0.1) && f <= 0.8 {
            break;
        }
    }
    let Some((_, layout)) = best else {
        tried.truncate(6);
        return Err(InitError::Layout(format!(
            "{}: no layout of the task is reached with the hand pointing down (reach measured \
             {r:.2} m); tried:\n  {}",
            urdf.display(),
            tried.join("\n  ")
        )));
    };
    notes.push(format!(
        "layout scaled {:.2} from the Panda's (reach {r:.3} m), cube {:.0} mm, home {} mm from \
         the base at {:.0} mm, the fingers closing along the world's {}, nearest joint limit \
         {:.0} % of its range away",
        layout.s,
        size * 1e3,
        (layout.home_point[0] * 1e3).round(),
        layout.home_point[2] * 1e3,
        ["y", "-x", "-y", "x"][layout.yaw % 4],
        layout.margin * 100.0
    ));
    // Gains at home.
    let mut q = vec![0.0; model.joints.len()];
    for (k, &ji) in chain.iter().enumerate() {
        q[ji] = layout.home[k];
    }
    q[driver] = d.open;
    let q = model.resolve_mimics(&q);
    let gains: Vec<(f64, f64)> = chain
        .iter()
        .map(|&ji| {
            let i = carried_inertia(&model, ji, &q);
            let floor = if model.joints[ji].kind == JointKind::Prismatic {
                0.5
            } else {
                0.01
            };
            let i = i.max(floor);
            (i * OMEGA * OMEGA, 2.0 * i * OMEGA)
        })
        .collect();
    let (gk, gd) = gripper_gains(&model, driver, &geometry, size, &q);
    // The scene's text.
    let dir = scene_path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let urdf_rel = relative(urdf, dir);
    let mut parts = SceneParts {
        model: &model,
        attached,
        urdf: &urdf_rel,
        package_paths: &opts
            .package_paths
            .iter()
            .map(|p| relative(p, dir))
            .collect::<Vec<_>>(),
        chain: &chain,
        driver,
        ends: (d.open, d.closed),
        unit,
        couplings: &couplings,
        gains: &gains,
        gripper_gains: (gk, gd),
        link,
        point,
        layout: &layout,
        repair,
        background: background(dir),
    };
    // The grip measured in the twin, the gripper's stiffness raised until it holds.
    let mut text = scene_text(&parts);
    let mut round = 0;
    let (scene, loaded) = loop {
        let scene = load_scene(&text, scene_path, dir)?;
        let loaded = scene.model().map_err(|e| InitError::Scene(e.to_string()))?;
        let grip =
            probe_grip(&scene, &loaded, &layout).map_err(|e| InitError::Scene(e.to_string()))?;
        let weakest = grip.force_n[0].min(grip.force_n[1]);
        let holds = weakest >= 0.6 * SQUEEZE_N && grip.lifted_m > 0.05;
        let (k, d) = parts.gripper_gains;
        let verdict = if holds {
            Some(String::new())
        } else if k >= GRIPPER_STIFFNESS_MAX {
            Some(format!(
                ", at the largest stiffness tried ({GRIPPER_STIFFNESS_MAX}): the fingers do not \
                 close on the cube (name the finger joints with --gripper?)"
            ))
        } else if round == 3 {
            Some(" (weak: raise gripper_stiffness, or check the fingers' effort limits)".into())
        } else {
            None
        };
        if let Some(verdict) = verdict {
            notes.push(format!(
                "grip measured in the twin: {:.1} N and {:.1} N a side, the cube lifted {:.0} mm\
                 {verdict}",
                grip.force_n[0],
                grip.force_n[1],
                grip.lifted_m * 1e3
            ));
            break (scene, loaded);
        }
        let scale = (SQUEEZE_N / weakest.max(0.5)).clamp(1.5, 10.0);
        let k2 = (k * scale).min(GRIPPER_STIFFNESS_MAX);
        parts.gripper_gains = (round_sig(k2), round_sig(d * (k2 / k).sqrt()));
        text = scene_text(&parts);
        round += 1;
    };
    crate::human::task::task_goals(&scene, &loaded).map_err(|e| {
        InitError::Layout(format!(
            "{}: the task cannot be planned on the layout found: {e}",
            urdf.display()
        ))
    })?;
    Ok(Onboarded {
        text,
        scene,
        model: loaded,
        notes,
    })
}

fn round6(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

/// Where a gripper goes on an arm without one: the link at the end of `last` (the chain's last
/// joint) and the fixed links below it, the pose on its far face along the joint's axis (the
/// side away from the rest of the arm), the gripper's +z along that axis.
fn attach_site(model: &Model, last: usize) -> (usize, Isometry3<f64>) {
    let mut link = model.joints[last].child;
    loop {
        let below: Vec<&super::urdf::Joint> =
            model.joints.iter().filter(|j| j.parent == link).collect();
        match below.as_slice() {
            [j] if j.kind == JointKind::Fixed => link = j.child,
            _ => break,
        }
    }
    // Everything fixed to the chain's end (a flange, fingers fixed in place): the gripper goes
    // beyond it.
    let carried = super::gripper::subtree_through(model, model.joints[last].child, |j| {
        j.kind == JointKind::Fixed
    });
    let poses = model.link_poses(&vec![0.0; model.joints.len()]);
    let inv = poses[link].inverse();
    let axis =
        (inv * poses[model.joints[last].child]).rotation * model.joints[last].axis.into_inner();
    let points: Vec<Point3<f64>> = carried
        .iter()
        .flat_map(|&l| {
            let to_link = inv * poses[l];
            model.links[l]
                .collisions
                .iter()
                .flat_map(|c| super::gripper::shape_points(c, true))
                .map(move |p| to_link * p)
                .collect::<Vec<_>>()
        })
        .collect();
    let extent = |a: &Vector3<f64>| {
        points
            .iter()
            .map(|p| p.coords.dot(a))
            .fold(0.0f64, f64::max)
    };
    // Away from the rest of the arm (the other links' origins, in this link's frame); where
    // the arm lies square to the axis, toward the side the link's shapes reach farther.
    let rest: Vector3<f64> = (0..model.links.len())
        .filter(|l| !carried.contains(l))
        .map(|l| (inv * poses[l]).translation.vector)
        .sum();
    let toward_arm = rest.dot(&axis);
    let a = if toward_arm.abs() > 1e-6 {
        if toward_arm > 0.0 {
            -axis
        } else {
            axis
        }
    } else if extent(&-axis) > extent(&axis) {
        -axis
    } else {
        axis
    };
    let rot = UnitQuaternion::rotation_between(&Vector3::z(), &a).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    (
        link,
        Isometry3::from_parts(Translation3::from(a * extent(&a)), rot),
    )
}

/// The arm's length: the joint origins' offsets along the chain after its first joint, then the
/// driven point's offset from the last.
pub fn reach(model: &Model, chain: &[usize], link: usize, point: &Vector3<f64>) -> f64 {
    let Some(&first) = chain.first() else {
        return 0.0;
    };
    let mut total = point.norm();
    let mut at = link;
    while at != model.joints[first].child {
        let Some(j) = model.joints.iter().find(|j| j.child == at) else {
            break;
        };
        total += j.origin.translation.vector.norm();
        at = j.parent;
    }
    total
}

/// The task's layout for scale `s` (the Panda's, `scenes/panda_pick_place.toml`, at 1).
#[derive(Debug, Clone)]
struct Layout {
    s: f64,
    size: f64,
    home_point: [f64; 3],
    object: [f64; 2],
    target: [f64; 2],
    home: Vec<f64>,
    /// The chain's angles at each grip point (IK from home).
    grips: Vec<Vec<f64>>,
    yaw: usize,
    margin: f64,
}

impl Layout {
    fn new(s: f64, size: f64) -> Self {
        let grip_z = 0.75 * size;
        Layout {
            s,
            size,
            home_point: [0.35 * s, 0.0, (0.30 * s).max(grip_z + 0.15)],
            object: [0.5 * s, 0.0],
            target: [0.4 * s, (0.2 * s).max(0.1)],
            home: Vec::new(),
            grips: Vec::new(),
            yaw: 0,
            margin: 0.0,
        }
    }

    /// The grip points the scripted task goes through ([`crate::human::task`]'s).
    fn grip_points(&self) -> [[f64; 3]; 5] {
        let z = 0.75 * self.size;
        let (o, t) = (self.object, self.target);
        [
            [o[0], o[1], z + 0.07],
            [o[0], o[1], z],
            [o[0], o[1], z + 0.107],
            [t[0], t[1], z + 0.107],
            [t[0], t[1], z + 0.005],
        ]
    }
}

/// The hand's rotation that points `approach` down and `closing` along the world's y turned
/// by `yaw` about the vertical.
fn hand_rotation(approach: &Vector3<f64>, closing: &Vector3<f64>, yaw: f64) -> UnitQuaternion<f64> {
    let a = approach.normalize();
    let c = (closing - a * closing.dot(&a)).normalize();
    let local = Matrix3::from_columns(&[a, c, a.cross(&c)]);
    let down = -Vector3::z();
    let across = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw) * Vector3::y();
    let world = Matrix3::from_columns(&[down, across, down.cross(&across)]);
    UnitQuaternion::from_matrix(&(world * local.transpose()))
}

/// Why a layout is not taken.
#[derive(Debug, thiserror::Error)]
enum Miss {
    #[error("the home point is not reached")]
    Home,
    #[error("the arm is singular at home")]
    Singular,
    #[error("grip point {point:.3?}: {source}")]
    Grip {
        point: [f64; 3],
        source: super::ik::IkError,
    },
    #[error("the task brings a joint within {:.1} % of its limit", .0 * 100.0)]
    NearLimit(f64),
}

/// A layout's IK: the chain's angles at home and at each grip point, the smallest margin to a
/// limit met (a share of the joint's range).
struct Solved {
    home: Vec<f64>,
    grips: Vec<Vec<f64>>,
    margin: f64,
}

/// Pose IK of the home point from many starts, then every grip point from home: the home
/// pose (the chain's angles) and the smallest margin to a limit (a share of the range) met.
fn solve_layout(
    model: &Model,
    chain: &[usize],
    link: usize,
    point: &Vector3<f64>,
    rot: &UnitQuaternion<f64>,
    layout: &Layout,
) -> Result<Solved, Miss> {
    let mut ik = ChainIk::new(model, link);
    ik.point = *point;
    ik.joints = chain.to_vec();
    let target = |p: [f64; 3]| Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), *rot);
    let home_target = target(layout.home_point);
    let mut best: Option<(f64, Vec<f64>)> = None;
    let golden = [
        0.618_034, 0.754_878, 0.569_840, 0.819_173, 0.671_679, 0.535_898, 0.877_057, 0.724_740,
    ];
    for k in 0..12 {
        let mut start = ik.rest.clone();
        if k > 0 {
            for (c, &ji) in chain.iter().enumerate() {
                let (lo, hi) = finite_range(&model.joints[ji]);
                let u = (k as f64 * golden[c % golden.len()] + 0.1 * c as f64).fract();
                start[ji] = lo + u * (hi - lo);
            }
        }
        let Ok(sol) = ik.solve(&start, &home_target, true, (1e-4, 1e-3), 100) else {
            continue;
        };
        let margin = margin(model, chain, &sol.q);
        if best.as_ref().is_none_or(|b| margin > b.0) {
            best = Some((margin, sol.q));
        }
    }
    let Some((mut worst, home)) = best else {
        return Err(Miss::Home);
    };
    if singular(&ik, &home) {
        return Err(Miss::Singular);
    }
    // The grip points, from home, the rest drawn to home as the drive's IK is.
    ik.rest = home.clone();
    let mut q = home.clone();
    let mut grips = Vec::new();
    for p in layout.grip_points() {
        let sol = ik
            .solve(&q, &target(p), true, (1e-4, 1e-3), 300)
            .map_err(|source| Miss::Grip { point: p, source })?;
        worst = worst.min(margin(model, chain, &sol.q));
        q = sol.q;
        grips.push(chain.iter().map(|&ji| q[ji]).collect());
    }
    if worst < 0.02 {
        return Err(Miss::NearLimit(worst));
    }
    Ok(Solved {
        home: chain.iter().map(|&ji| home[ji]).collect(),
        grips,
        margin: worst,
    })
}

fn finite_range(j: &super::urdf::Joint) -> (f64, f64) {
    if j.limits.0.is_finite() && j.limits.1.is_finite() {
        j.limits
    } else {
        (-std::f64::consts::PI, std::f64::consts::PI)
    }
}

/// The smallest distance of a chain joint from its nearer limit, as a share of its range
/// (unlimited joints: 0.5).
fn margin(model: &Model, chain: &[usize], q: &[f64]) -> f64 {
    chain
        .iter()
        .map(|&ji| {
            let j = &model.joints[ji];
            if j.limits.0.is_finite() && j.limits.1.is_finite() && j.limits.1 > j.limits.0 {
                let (lo, hi) = j.limits;
                ((q[ji] - lo).min(hi - q[ji]) / (hi - lo)).max(0.0)
            } else {
                0.5
            }
        })
        .fold(f64::INFINITY, f64::min)
}

/// Whether the position Jacobian at `q` has lost a direction (smallest singular value under
/// 1 cm per radian).
fn singular(ik: &ChainIk, q: &[f64]) -> bool {
    let poses = ik.model.link_poses(q);
    let at = (poses[ik.link] * Point3::from(ik.point)).coords;
    ik.jacobian(&poses, &at, false).singular_values().min() < 0.01
}

/// The inertia about joint `ji`'s axis (mass along it, for a prismatic joint) of everything it
/// carries, at joint positions `q`.
fn carried_inertia(model: &Model, ji: usize, q: &[f64]) -> f64 {
    let poses = model.link_poses(q);
    let j = &model.joints[ji];
    let frame = poses[j.child];
    let axis = frame.rotation * j.axis.into_inner();
    let mut total = 0.0;
    for l in subtree(model, j.child) {
        let link = &model.links[l];
        if link.mass <= 0.0 {
            continue;
        }
        if j.kind == JointKind::Prismatic {
            total += link.mass;
            continue;
        }
        let com = poses[l] * link.inertial_pose;
        let r = com.translation.vector - frame.translation.vector;
        let perp = r - axis * r.dot(&axis);
        let rot = com.rotation.to_rotation_matrix();
        let i_world = rot.matrix() * link.inertia * rot.matrix().transpose();
        total += (axis.transpose() * i_world * axis)[0] + link.mass * perp.norm_squared();
    }
    total
}

/// The gripper servo's stiffness and damping: about `SQUEEZE_N` a side once the fingers meet a
/// cube of `size`, critically damped on the fingers' inertia (each coupled finger's times its
/// multiplier squared). By virtual work the driver's effort τ squeezes each side with F where
/// τ = F · d(gap)/dq, the gap's closing per unit of the driver (its mean over the stroke), and
/// τ = k · the stroke left once the pads meet the cube. [`probe_grip`] then measures it.
fn gripper_gains(model: &Model, driver: usize, g: &Geometry, size: f64, q: &[f64]) -> (f64, f64) {
    let d = g.fingers[0];
    let stroke = (d.closed - d.open).abs();
    let travel = (g.gap_open_m - g.gap_closed_m).max(1e-3);
    // The share of the driver's stroke left once the pads meet the cube's faces.
    let left = (1.0 - (g.gap_open_m - size) / travel).clamp(0.05, 1.0);
    let k = SQUEEZE_N * (travel / stroke) / (left * stroke);
    let mut inertia = 0.0;
    for (ji, j) in model.joints.iter().enumerate() {
        let mult = if ji == driver {
            1.0
        } else {
            match j.mimic {
                Some((t, m, _)) if t == driver => m,
                _ => continue,
            }
        };
        inertia += mult * mult * carried_inertia(model, ji, q);
    }
    let inertia = inertia.max(1e-5);
    (round_sig(k), round_sig(2.0 * (k * inertia).sqrt()))
}

fn load_scene(text: &str, scene_path: &Path, dir: &Path) -> Result<Scene, InitError> {
    let mut scene = Scene::parse_str(text, &scene_path.display().to_string())
        .map_err(|e| InitError::Scene(format!("{e}\n{text}")))?;
    scene.dir = dir.to_path_buf();
    Ok(scene)
}

/// What [`probe_grip`] measured.
struct Grip {
    /// Each side's normal force on the cube once closed, newtons.
    force_n: [f64; 2],
    /// How far the cube rose with the hand, metres.
    lifted_m: f64,
}

/// The grip in the twin: the arm from home down to the cube (min-jerk over the first two grip
/// points), the gripper closed for 0.6 s, each side's force read, the hand raised to the third
/// grip point; how far the cube came with it.
fn probe_grip(scene: &Scene, model: &Model, layout: &Layout) -> Result<Grip, super::PhysicsError> {
    let mut twin = super::Twin::new(scene, model)?;
    let mut at = layout.home.clone();
    let mut go = |twin: &mut super::Twin, to: &[f64], seconds: f64| {
        let from = at.clone();
        let steps = (seconds * 1000.0) as usize;
        for k in 1..=steps {
            let s = super::script::min_jerk(k as f64 / steps as f64);
            let q: Vec<f64> = from.iter().zip(to).map(|(a, b)| a + s * (b - a)).collect();
            twin.set_arm_targets(&q);
            twin.step();
        }
        at = to.to_vec();
    };
    // (A layout is kept only with every grip point solved; an empty one would hold the arm.)
    let [above, down, up] = [0, 1, 2].map(|k| layout.grips.get(k).cloned().unwrap_or_default());
    go(&mut twin, &above, 1.5);
    go(&mut twin, &down, 1.0);
    go(&mut twin, &down, 0.2);
    twin.set_gripper_closed(true);
    go(&mut twin, &down, 0.6);
    let force_n = twin.finger_forces();
    let z0 = scene.table.top_z_m + scene.object.size_m[2] / 2.0;
    go(&mut twin, &up, 1.0);
    go(&mut twin, &up, 0.3);
    Ok(Grip {
        force_n,
        lifted_m: twin.object_pose().translation.z - z0,
    })
}

/// Three significant figures.
fn round_sig(v: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let p = 10f64.powi(2 - v.abs().log10().floor() as i32);
    (v * p).round() / p
}

/// `path` as seen from folder `dir` (relative where both can be made absolute).
fn relative(path: &Path, dir: &Path) -> PathBuf {
    let abs = |p: &Path| {
        std::fs::canonicalize(p).unwrap_or_else(|_| {
            std::env::current_dir()
                .map(|c| c.join(p))
                .unwrap_or_else(|_| p.to_path_buf())
        })
    };
    let (p, d) = (abs(path), abs(dir));
    let pc: Vec<Component> = p.components().collect();
    let dc: Vec<Component> = d.components().collect();
    let common = pc.iter().zip(&dc).take_while(|(a, b)| a == b).count();
    if common == 0 {
        return p;
    }
    let mut out = PathBuf::new();
    for _ in common..dc.len() {
        out.push("..");
    }
    for c in &pc[common..] {
        out.push(c.as_os_str());
    }
    out
}

/// The default background (this source tree's `backgrounds/lab.png`) as seen from `dir`, if it
/// is there; a camera otherwise (only video trials open it).
fn background(dir: &Path) -> String {
    let lab = Path::new(env!("CARGO_MANIFEST_DIR")).join("backgrounds/lab.png");
    if lab.exists() {
        relative(&lab, dir).display().to_string()
    } else {
        "camera:0".into()
    }
}

struct SceneParts<'a> {
    model: &'a Model,
    attached: Option<(usize, Isometry3<f64>)>,
    urdf: &'a Path,
    package_paths: &'a [PathBuf],
    chain: &'a [usize],
    driver: usize,
    ends: (f64, f64),
    unit: &'a str,
    couplings: &'a BTreeMap<String, [f64; 2]>,
    gains: &'a [(f64, f64)],
    gripper_gains: (f64, f64),
    link: usize,
    point: Vector3<f64>,
    layout: &'a Layout,
    repair: InertiaRepair,
    background: String,
}

fn list<T>(items: &[T], f: impl Fn(&T) -> String) -> String {
    items.iter().map(f).collect::<Vec<_>>().join(", ")
}

fn scene_text(p: &SceneParts) -> String {
    let l = p.layout;
    let s = l.s;
    let m = p.model;
    let size = l.size;
    let sz = format!("{size:?}");
    let mass = (0.05 * (size / 0.04).powi(3)).max(0.005);
    let r3 = |v: f64| format!("{:?}", (v * 1000.0).round() / 1000.0);
    let n = |v: f64| format!("{v:?}");
    let mut t = String::new();
    let _ = writeln!(
        t,
        "# A pick-and-place scene for `{}`, made by `teletwin robot init` from its URDF alone.\n\
         # The default task (thesis 4.1) laid out as the Panda scene's, scaled {s:.2} to this \
         arm's reach;\n# the stylus drives the point between the finger pads by IK \
         (`[cartesian]`). World frame: z up,\n# metres, the arm's base on the table top at the \
         origin.\n",
        m.name
    );
    let _ = writeln!(
        t,
        "[table]\nsize_m = [{}, {}, 0.04]\ntop_z_m = 0.0\ncentre_xy_m = [{}, 0.0]\nfriction = 0.6\n",
        r3((1.4 * s).max(0.6)),
        r3((1.0 * s).max(0.6)),
        r3(0.4 * s)
    );
    let _ = writeln!(
        t,
        "# A wooden cube sized to the gripper's opening (at most the default task's 4 cm).\n\
         [object]\nsize_m = [{sz}, {sz}, {sz}]\nmass_kg = {}\nfriction = 0.9\n\
         start_m = [{}, {}, 0.0]\nstart_yaw_rad = 0.0\n",
        r3(mass),
        r3(l.object[0]),
        r3(l.object[1])
    );
    let _ = writeln!(
        t,
        "[target]\ncentre_xy_m = [{}, {}]\nsize_xy_m = [0.08, 0.08]\n",
        r3(l.target[0]),
        r3(l.target[1])
    );
    let _ = writeln!(t, "[arm]\nurdf = {:?}", p.urdf.display().to_string());
    if !p.package_paths.is_empty() {
        let _ = writeln!(
            t,
            "package_paths = [{}]",
            list(p.package_paths, |x| format!(
                "{:?}",
                x.display().to_string()
            ))
        );
    }
    let _ = writeln!(t, "base_m = [0.0, 0.0, 0.0]\nbase_yaw_rad = 0.0");
    if let Some((link, at)) = p.attached {
        let (r, pi, y) = at.rotation.euler_angles();
        let v = at.translation.vector;
        let _ = writeln!(
            t,
            "# The URDF has no gripper: a simple parallel-jaw one fixed to the end of the chain, \
             its approach\n# along the last joint's axis.\n\
             attached_gripper = {{ link = {:?}, xyz_m = [{}, {}, {}], rpy_rad = [{}, {}, {}] }}",
            m.links[link].name,
            n(round6(v.x)),
            n(round6(v.y)),
            n(round6(v.z)),
            n(round6(r)),
            n(round6(pi)),
            n(round6(y))
        );
    }
    let _ = writeln!(
        t,
        "joints = [{}]",
        list(p.chain, |&j| format!("{:?}", m.joints[j].name))
    );
    let _ = writeln!(
        t,
        "# Solved by pose IK: the point between the pads {:.0} mm above the table, the hand \
         pointing down,\n# the fingers closing square to the cube's faces; the nearest joint \
         limit {:.0} % of its range away.\nhome_rad = [{}]",
        l.home_point[2] * 1e3,
        l.margin * 100.0,
        list(&l.home, |v| format!("{:.4}", v))
    );
    let _ = writeln!(
        t,
        "# The gripper's joint and its targets in its own unit ({}), open and closed: the ends of \
         its range,\n# open where its finger is farthest from the others.\n\
         gripper_joint = {:?}\ngripper_open = {}\ngripper_closed = {}",
        if p.unit == "m" { "metres" } else { "radians" },
        m.joints[p.driver].name,
        n(round6(p.ends.0)),
        n(round6(p.ends.1))
    );
    if !p.couplings.is_empty() {
        let _ = writeln!(
            t,
            "# Finger joints the URDF leaves uncoupled, driven with the gripper: [multiplier, \
             offset],\n# closing as it closes (a multiplier of 0 holds a finger tip straight)."
        );
        let _ = writeln!(
            t,
            "gripper_mimic = {{ {} }}",
            p.couplings
                .iter()
                .map(|(k, v)| format!("{k:?} = [{}, {}]", n(v[0]), n(v[1])))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let _ = writeln!(
        t,
        "# Stiffness I·ω² and damping 2·I·ω, I the inertia each joint carries at home about its \
         axis\n# (critically damped, ω = {OMEGA} rad/s); the arm's weight held by gravity \
         compensation.\nservo_stiffness = [{}]\nservo_damping = [{}]\ngravity_compensation = true",
        list(p.gains, |g| n(round_sig(g.0))),
        list(p.gains, |g| n(round_sig(g.1)))
    );
    let _ = writeln!(
        t,
        "# About {SQUEEZE_N} N a side on the cube, critically damped on the fingers' inertia.\n\
         gripper_stiffness = {}\ngripper_damping = {}\nfinger_friction = 1.0\n",
        n(p.gripper_gains.0),
        n(p.gripper_gains.1)
    );
    let grip_z = 0.75 * size;
    let _ = writeln!(
        t,
        "# The stylus drives the point between the pads; the Panda scene's mapping, scaled.\n\
         [cartesian]\nlink = {:?}\npoint_m = [{}, {}, {}]\nscale = {}\ncentre_m = [{}, {}, {}]\n\
         stylus_axes = [\"y\", \"z\", \"x\"]\nbounds_m = [[{}, {}, {}], [{}, {}, {}]]\n",
        m.links[p.link].name,
        n(round6(p.point.x)),
        n(round6(p.point.y)),
        n(round6(p.point.z)),
        r3(3.0 * s),
        r3(0.43 * s),
        r3(0.1 * s),
        r3(grip_z - 0.045 * s),
        r3(0.2 * s),
        r3(-0.35 * s),
        r3((grip_z - 0.01).max(0.005)),
        r3(0.75 * s),
        r3((0.45 * s).max(l.target[1] + 0.1)),
        r3((0.6 * s).max(l.home_point[2] + 0.1))
    );
    let view = s.max(0.5);
    let _ = writeln!(
        t,
        "[camera]\neye_m = [{}, {}, {}]\nlook_at_m = [{}, {}, {}]\nwidth = 640\nheight = 480\n\
         fov_y_deg = 45.0\n\n[[lights]]\ndirection = [-0.4, 0.3, -1.0]\nintensity = 0.8\n\n\
         [[lights]]\ndirection = [0.5, 0.5, -0.3]\nintensity = 0.3\n\n[background]\n\
         source = {:?}\n\n[physics]\ninertia = {:?}",
        r3(1.5 * view),
        r3(-0.9 * view),
        r3(0.9 * view),
        r3(0.4 * s),
        r3(0.05 * s),
        r3(0.15 * s),
        p.background,
        p.repair.name()
    );
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hand_points_down_and_closes_along_the_yaw_asked_for() {
        // A hand approaching along its x and closing along its z.
        let (a, c) = (Vector3::x(), Vector3::z());
        for yaw in 0..4 {
            let r = hand_rotation(&a, &c, yaw as f64 * std::f64::consts::FRAC_PI_2);
            assert!((r * a - (-Vector3::z())).norm() < 1e-12, "{yaw}");
            let across = Rotation3::from_axis_angle(
                &Vector3::z_axis(),
                yaw as f64 * std::f64::consts::FRAC_PI_2,
            ) * Vector3::y();
            assert!((r * c - across).norm() < 1e-12, "{yaw}: {}", r * c);
        }
        // A closing axis not square to the approach is made square first.
        let r = hand_rotation(&Vector3::z(), &Vector3::new(1.0, 0.0, 0.5), 0.0);
        assert!((r * Vector3::x() - Vector3::y()).norm() < 1e-12);
    }

    #[test]
    fn paths_are_written_as_seen_from_the_scene() {
        let d = tempfile::tempdir().unwrap();
        let a = d.path().join("robots/arm");
        let s = d.path().join("scenes");
        std::fs::create_dir_all(&a).unwrap();
        std::fs::create_dir_all(&s).unwrap();
        std::fs::write(a.join("x.urdf"), "").unwrap();
        assert_eq!(
            relative(&a.join("x.urdf"), &s),
            PathBuf::from("../robots/arm/x.urdf")
        );
        assert_eq!(relative(&s.join("y.toml"), &s), PathBuf::from("y.toml"));
    }

    #[test]
    fn three_significant_figures() {
        assert_eq!(round_sig(1234.5), 1230.0);
        assert_eq!(round_sig(0.012345), 0.0123);
        assert_eq!(round_sig(0.0), 0.0);
    }
}
